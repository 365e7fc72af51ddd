"""The standard ETH/UCY leave-one-out benchmark: train (or reuse) both models per fold, one table.

    python -m eval.benchmark --data ../shared/data/eth_ucy --workdir runs/ethucy

For each fold (eth, hotel, univ, zara1, zara2) the main job runs in WORKDIR/<fold> with the config
(default configs/ethucy.py): train on the fold's train/, select the checkpoint on val/, evaluate on
test/ in the standard Social-GAN windows. An interrupted benchmark resumes (finished folds are
reused). Writes WORKDIR/benchmark.{md,csv}: ADE/FDE per scene and AVG (mean of the 5 scenes) for the
baselines and both models measured in this run, and the published single-prediction numbers of the
literature (marked "cited"; only their AVG is known here).

--jobs N (default: every usable core, at most 10 tasks at a time) runs the work side by side: each fold's
data preparation, each of its two trainings and its finish (predict, evaluate, export) are tasks of N
spawned worker processes, each pinned to one core with XLA's compute on one thread, the folds with the
most training data first. Every task computes on one thread whatever N is, so any N >= 2 trains
bitwise the same weights. --jobs 1 runs the folds one after the other in this process with XLA's
default threads (one training keeps about 1.6 of 2 cores busy: XLA's compute and the loop's host
work); XLA on two threads rounds some sums otherwise than on one, so its weights, and the table's
last digits, differ (eth fold, seed 0, context-based: 0.854/1.877 at --jobs 1, 0.849/1.856 at
--jobs 2). The numbers of README "ETH/UCY benchmark" are the default's (N >= 2).
"""
from __future__ import annotations

import argparse
import dataclasses
import multiprocessing
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep.formats.eth_ucy import FOLDS
from eval.names import BEST_OF, CV_MEAN, LS

CITED_BEST_OF_20 = {  # AVG best-of-20 ADE/FDE on the same protocol (issue 14; shown when a model has modes)
    "Social-GAN, best of 20 samples": (0.58, 1.18),
    "EigenTrajectory (LB-EBM), best of 20": (0.21, 0.34),
}
CITED = {  # AVG ADE/FDE on the same protocol, single prediction (REFERENCE.md §3)
    "vanilla LSTM (Social-GAN paper)": (0.70, 1.52),
    "Social-LSTM (Social-GAN paper)": (0.72, 1.54),
    "Trajectron++ (most likely)": (0.52, 1.11),
    "SocialVAE": (0.54, 1.12),
    "EigenTrajectory": (0.53, 1.13),
    "SingularTrajectory (CVPR 2024)": (0.47, 0.90),
    "LMTraj-SUP (CVPR 2024)": (0.48, 0.88),
}


def best_of_k_rows(exports: dict, test: dict) -> dict:
    """{"<model>, best of K": (ADE, FDE)} of the exported mixture models (modes K > 0) among exports ({kind: path}):
    the ADE and FDE of each window's closest mode (eval.uncertainty.best_of_k), on the numpy runtime the robot
    runs; models with one trajectory give no row."""
    from eval.names import KIND_NAMES
    from eval.rollout import predict_mixture
    from eval.uncertainty import best_of_k_ade_fde
    from export.robot.runtime import Model

    rows = {}
    for kind, path in exports.items():
        model = Model.load(path)
        if not model.model_cfg["modes"]:
            continue
        _, means, _ = predict_mixture(model, test)
        rows[f"{KIND_NAMES[kind]}{BEST_OF}{model.model_cfg['modes']}"] = best_of_k_ade_fde(means, test["fut_xy"],
                                                                                          test["fut_mask"])
    return rows


def fold_rows(result: dict, test: dict) -> dict:
    """{model: (ADE, FDE)} of one fold: the pipeline's table (a mixture model's row is its most likely mode),
    the two extra baselines, and the best of K of mixture models."""
    from eval import baselines, metrics

    rows = {r["model"]: (r["ADE"], r["FDE"]) for _, r in result["table"].iterrows()}
    t_pred = test["fut_xy"].shape[1]
    for name, pred in ((CV_MEAN, baselines.cv_mean(test["obs_xy"], t_pred)),
                       (LS, baselines.ls_line(test["obs_xy"], t_pred))):
        sums = metrics.trajectory_sums(pred, test["fut_xy"], test["fut_mask"], 2.0, 0.5)
        m = metrics.finalize(sums)
        rows[name] = (m["ADE"], m["FDE"])
    rows.update(best_of_k_rows(result.get("exports") or {}, test))
    return rows


def run_fold(cfg, workdir: Path, progress: bool, train_log=None) -> tuple[dict, int, float]:
    """One fold's main job in workdir: ({model: (ADE, FDE)}, test agent-windows, seconds)."""
    from data_prep.prepare import load_prepared
    from eval import workdir as layout
    from eval.pipeline import run

    tf = time.time()
    res = run(cfg, workdir, progress=progress, log=lambda m: None, train_log=train_log)
    test = load_prepared(layout.data_dir(workdir))["test"][0]
    return fold_rows(res, test), int(test["label"].shape[0]), time.time() - tf


def _timed(fn, *args):
    t = time.time()
    return fn(*args), time.time() - t


def _task(what: str, cfg, workdir: Path, kind: str | None = None):
    """One task of a worker: ("prepare" | "train" | "finish", seconds); finish returns the fold's rows too."""
    from eval import pipeline

    if what == "prepare":
        t = time.time()
        pipeline.prepare(cfg, workdir, log=lambda m: None)
        return None, time.time() - t
    if what == "train":
        return _timed(pipeline.train_kind, cfg, workdir, kind)
    return _timed(run_fold, cfg, workdir, False, _quiet_restore)


def _quiet_restore(line: str) -> None:
    """train()'s lines at the finish: the models were trained by this benchmark, so "restored, nothing to
    train" is expected and dropped; anything else (a config that differs from the checkpoint's) is shown."""
    if "restored, nothing to train" not in line:
        print(line, file=sys.stderr, flush=True)


def fold_order(data: Path, folds: list) -> list:
    """Folds with the most training data (bytes of <fold>/train/) first: the longest trainings start first,
    so that side-by-side work ends close together."""
    def size(fold):
        return sum(f.stat().st_size for f in (data / fold / "train").glob("*") if f.is_file())
    return sorted(folds, key=lambda f: -size(f))


def _pin_worker(cores) -> None:
    """Pool initializer: this worker on one core of the queue, XLA's compute on one thread (set before jax
    makes its CPU client, at the worker's first task). Unpinned, two workers' XLA thread pools (one thread per
    core each) and their host loops fight over the cores: the eth fold's two trainings took longer side by side
    than one after the other."""
    _die_with_parent()
    os.sched_setaffinity(0, {cores.get()})
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " " + ONE_THREAD).strip()


def _die_with_parent() -> None:
    """Linux: this worker gets SIGTERM when the benchmark process ends, however it ends (a killed benchmark
    left its workers training). By hand with ctypes: prctl(PR_SET_PDEATHSIG) has no wrapper in the standard
    library; elsewhere a no-op (Ctrl-C still reaches the workers, which share the terminal's process group)."""
    if sys.platform.startswith("linux"):
        import ctypes
        import signal

        ctypes.CDLL(None, use_errno=True).prctl(1, int(signal.SIGTERM))  # 1 = PR_SET_PDEATHSIG


ONE_THREAD = "--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
PRIORITY = {"finish": 0, "prepare": 1, "train": 2}  # results early, then what unlocks trainings


def next_task(ready: list, rank: dict) -> tuple:
    """Take the next (step, fold, kind) off `ready`: a finish before a preparation before a training, then the
    fold's rank (its place in the run order)."""
    best = min(range(len(ready)), key=lambda i: (PRIORITY[ready[i][0]], rank[ready[i][1]]))
    return ready.pop(best)


def run_folds(cfgs: dict, root: Path, jobs: int, progress: bool, executor=None):
    """Yield (fold, rows, count, seconds of work) as each fold of cfgs {fold: Config} ends.

    jobs 1: each fold's main job in this process, one after the other. jobs > 1: `jobs` spawned worker
    processes, each pinned to a core with XLA on one thread (_pin_worker); each fold is three steps, each a task
    -- prepare its data, train each model (one task per model, so that the last fold's two models still train
    side by side), then restore both, predict, evaluate and export (the fold's main job, which finds its data
    and models done). At most `jobs` tasks run at a time; a free worker takes a finish first, then a
    preparation, then the next training in cfgs' order. `executor` replaces the pool (tests)."""
    if jobs <= 1 and executor is None:
        for fold, cfg in cfgs.items():
            yield fold, *run_fold(cfg, root / fold, progress)
        return
    if executor is None:
        ctx = multiprocessing.get_context("spawn")
        cores = ctx.Queue()
        for c in sorted(os.sched_getaffinity(0))[:jobs]:
            cores.put(c)
        executor = ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_pin_worker, initargs=(cores,))
    rank = {fold: i for i, fold in enumerate(cfgs)}
    ready = [("prepare", fold, None) for fold in cfgs]
    busy = {fold: 0.0 for fold in cfgs}
    trainings = {}  # fold -> trainings not yet done
    running = {}
    try:
        while ready or running:
            while ready and len(running) < jobs:
                what, fold, kind = next_task(ready, rank)
                running[executor.submit(_task, what, cfgs[fold], root / fold, kind)] = (what, fold)
            done = next(as_completed(running))
            what, fold = running.pop(done)
            try:
                result, seconds = done.result()
            except BrokenProcessPool:
                raise OSError(f"{root / fold}: a worker process died during its {what} step (killed? out of "
                              f"memory?); --jobs 1 runs the folds in this process") from None
            busy[fold] += seconds
            if what == "prepare":
                trainings[fold] = len(cfgs[fold].models)
                ready += [("train", fold, kind) for kind in cfgs[fold].models]
            elif what == "train":
                trainings[fold] -= 1
                if trainings[fold] == 0:
                    ready.append(("finish", fold, None))
            else:
                rows, count, _ = result
                yield fold, rows, count, busy[fold]
    finally:
        executor.shutdown(wait=True, cancel_futures=True)


def table(per_fold: dict, counts: dict) -> pd.DataFrame:
    """One row per model, one "ADE/FDE" column per fold and AVG (the mean of the 5 scenes: left empty unless every
    fold was run), then the cited rows and the test window counts."""
    models = list(next(iter(per_fold.values())))
    out = []
    for name in models:
        row = {"model": name}
        for f in per_fold:
            row[f] = "{:.3f}/{:.3f}".format(*per_fold[f][name])
        row["AVG"] = ("{:.3f}/{:.3f}".format(*(np.mean([per_fold[f][name][i] for f in per_fold]) for i in range(2)))
                      if len(per_fold) == len(FOLDS) else "")
        out.append(row)
    cited = dict(CITED)
    if any(BEST_OF in name for name in models):
        cited.update(CITED_BEST_OF_20)
    for name, (a, f) in cited.items():
        out.append({"model": f"{name} (cited)", **{k: "" for k in per_fold}, "AVG": f"{a:.2f}/{f:.2f}"})
    out.append({"model": "test agent-windows", **{f: str(counts[f]) for f in per_fold},
                "AVG": str(sum(counts.values()))})
    return pd.DataFrame(out)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.benchmark", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--data", required=True, help="ETH/UCY leave-one-out root (<root>/<fold>/{train,val,test}/*.txt)")
    parser.add_argument("--workdir", default="runs/ethucy", help="one sub-directory per fold; reused when present")
    parser.add_argument("--config", default="configs/ethucy.py", help="base config; its data source/path/fold are set here")
    parser.add_argument("--folds", default=",".join(FOLDS), help="comma-separated subset of the folds")
    parser.add_argument("--seed", type=int, help="train.seed (parameter init, dropout, shuffling); default: the config's; "
                        "the same as --set train.seed=N")
    usable = len(os.sched_getaffinity(0))
    parser.add_argument("--jobs", type=int, default=usable,
                        help=f"worker processes, each on one core with XLA on one thread, for the folds' preparations, "
                             f"trainings and finishes (default: the {usable} usable cores; any N >= 2 trains the same "
                             "weights, the README's numbers; 1: the folds one after the other in this process, other "
                             "last digits)")
    parser.add_argument("--no-progress", action="store_true")
    from configs import schema as config_lib

    config_lib.add_set_argument(parser)
    args = parser.parse_args(argv)

    from tqdm.auto import tqdm

    from data_prep.tensors import TensorFileError
    from data_prep.tracks import TrackFileError
    from eval.tables import write_table

    folds = [f.strip() for f in args.folds.split(",") if f.strip()]
    bad = [f for f in folds if f not in FOLDS]
    if bad or not Path(args.data).is_dir():
        print(f"error: unknown folds {bad}" if bad else f"error: {args.data}: ETH/UCY root not found", file=sys.stderr)
        return 2
    if not 1 <= args.jobs <= usable:
        parser.error(f"--jobs must be between 1 and the {usable} usable cores; not {args.jobs}")  # more: no gain
    jobs = min(2 * len(folds), args.jobs)
    t0 = time.time()
    try:
        base = config_lib.load(args.config, args.set + ([f"train.seed={args.seed}"] if args.seed is not None else []))
    except (FileNotFoundError, ValueError) as e:  # config_lib.ConfigError is a ValueError naming the file and field
        print(f"error: {e}", file=sys.stderr)
        return 2
    per_fold, counts = {}, {}
    data = Path(args.data).resolve()
    order = fold_order(data, folds) if jobs > 1 else folds
    cfgs = {fold: dataclasses.replace(base, data=dataclasses.replace(
        base.data, source="eth_ucy", path=str(data), options={"fold": fold}, test_windows="standard"))
        for fold in order}
    bar = tqdm(total=len(folds), desc=f"folds ({jobs} workers)", unit="fold",
               disable=args.no_progress or jobs == 1, leave=False)
    try:
        for fold, rows, count, seconds in run_folds(cfgs, Path(args.workdir), jobs, not args.no_progress):
            per_fold[fold], counts[fold] = rows, count
            bar.write(f"{fold}: done in {seconds:.0f} s")
            bar.update(1)
    except (TrackFileError, TensorFileError, ValueError, FloatingPointError, OSError) as e:
        # FloatingPointError: ctxjax.train.NonFiniteLossError (a training without a usable model); OSError:
        # export.files.OutputError, a work dir that cannot be written ("<path>: cannot write (<cause>)")
        print(f"error: {' '.join(str(e).split()) or type(e).__name__}", file=sys.stderr)
        return 2
    finally:
        bar.close()
    per_fold = {f: per_fold[f] for f in folds}  # the table's columns in the folds' order, whatever ended first
    counts = {f: counts[f] for f in folds}
    df = table(per_fold, counts)
    out = Path(args.workdir)
    lead = (f"ETH/UCY leave-one-out, standard windows (8 observed / 12 predicted at 2.5 Hz), ADE/FDE [m]; "
            f"AVG = mean of the 5 scenes. Wall time {time.time() - t0:.0f} s ({jobs} worker process(es)).\n\n")
    try:  # both or neither
        csv, md = write_table(df, out / "benchmark", lead=lead)
    except OSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(md.read_text())
    print(f"wrote {md} and {csv}; wall time {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
