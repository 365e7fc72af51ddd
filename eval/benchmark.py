"""The standard ETH/UCY leave-one-out benchmark: train (or reuse) both models per fold, one table.

    python -m eval.benchmark --data ../shared/data/eth_ucy --workdir runs/ethucy

For each fold (eth, hotel, univ, zara1, zara2) the main job runs in WORKDIR/<fold> with the config
(default configs/ethucy.py): train on the fold's train/, select the checkpoint on val/, evaluate on
test/ in the standard Social-GAN windows. An interrupted benchmark resumes (finished folds are
reused). Writes WORKDIR/benchmark.{md,csv}: ADE/FDE per scene and AVG (mean of the 5 scenes) for the
baselines and both models measured in this run, and the published single-prediction numbers of the
literature (marked "cited"; only their AVG is known here).
"""
from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep.formats.eth_ucy import FOLDS
from eval.names import CV_MEAN, LS

CITED = {  # AVG ADE/FDE on the same protocol, single prediction (REFERENCE.md §3)
    "vanilla LSTM (Social-GAN paper)": (0.70, 1.52),
    "Social-LSTM (Social-GAN paper)": (0.72, 1.54),
    "Trajectron++ (most likely)": (0.52, 1.11),
    "SocialVAE": (0.54, 1.12),
    "EigenTrajectory": (0.53, 1.13),
    "SingularTrajectory (CVPR 2024)": (0.47, 0.90),
    "LMTraj-SUP (CVPR 2024)": (0.48, 0.88),
}


def fold_rows(result: dict, test: dict) -> dict:
    """{model: (ADE, FDE)} of one fold: the pipeline's table plus the two extra baselines."""
    from eval import baselines, metrics

    rows = {r["model"]: (r["ADE"], r["FDE"]) for _, r in result["table"].iterrows()}
    t_pred = test["fut_xy"].shape[1]
    for name, pred in ((CV_MEAN, baselines.cv_mean(test["obs_xy"], t_pred)),
                       (LS, baselines.ls_line(test["obs_xy"], t_pred))):
        sums = metrics.trajectory_sums(pred, test["fut_xy"], test["fut_mask"], 2.0, 0.5)
        m = metrics.finalize(sums)
        rows[name] = (m["ADE"], m["FDE"])
    return rows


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
    for name, (a, f) in CITED.items():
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
    parser.add_argument("--no-progress", action="store_true")
    from configs import schema as config_lib

    config_lib.add_set_argument(parser)
    args = parser.parse_args(argv)

    from eval.pipeline import run
    from data_prep.prepare import load_prepared
    from data_prep.tensors import TensorFileError
    from data_prep.tracks import TrackFileError
    from eval import workdir as layout
    from eval.tables import write_table

    folds = [f.strip() for f in args.folds.split(",") if f.strip()]
    bad = [f for f in folds if f not in FOLDS]
    if bad or not Path(args.data).is_dir():
        print(f"error: unknown folds {bad}" if bad else f"error: {args.data}: ETH/UCY root not found", file=sys.stderr)
        return 2
    t0 = time.time()
    try:
        base = config_lib.load(args.config, args.set + ([f"train.seed={args.seed}"] if args.seed is not None else []))
    except (FileNotFoundError, ValueError) as e:  # config_lib.ConfigError is a ValueError naming the file and field
        print(f"error: {e}", file=sys.stderr)
        return 2
    per_fold, counts = {}, {}
    try:
        for fold in folds:
            cfg = dataclasses.replace(base, data=dataclasses.replace(
                base.data, source="eth_ucy", path=str(Path(args.data).resolve()), options={"fold": fold},
                test_windows="standard"))
            tf = time.time()
            res = run(cfg, Path(args.workdir) / fold, progress=not args.no_progress, log=lambda m: None)
            test = load_prepared(layout.data_dir(Path(args.workdir) / fold))["test"][0]
            per_fold[fold] = fold_rows(res, test)
            counts[fold] = int(test["label"].shape[0])
            print(f"{fold}: done in {time.time() - tf:.0f} s", flush=True)
    except (TrackFileError, TensorFileError, ValueError, FloatingPointError, OSError) as e:
        # FloatingPointError: ctxjax.train.NonFiniteLossError (a training without a usable model); OSError:
        # export.files.OutputError, a work dir that cannot be written ("<path>: cannot write (<cause>)")
        print(f"error: {' '.join(str(e).split()) or type(e).__name__}", file=sys.stderr)
        return 2
    df = table(per_fold, counts)
    out = Path(args.workdir)
    lead = (f"ETH/UCY leave-one-out, standard windows (8 observed / 12 predicted at 2.5 Hz), ADE/FDE [m]; "
            f"AVG = mean of the 5 scenes. Wall time {time.time() - t0:.0f} s.\n\n")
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
