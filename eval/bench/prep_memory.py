"""Memory-limited preparation and training: python -m eval.bench.prep_memory --limit-mb 500

1. generate: a synthetic raw-track data set in a temporary folder, written file by file (never
   whole in memory): scenes of --scene-s seconds at the model rate with --people people in groups
   of 1-4 walking a random walk (0.7-1.5 m/s, smooth heading changes, reflected at the walls of a
   16 m x 16 m area; a group's members 0.6 m apart; every 20-60 s a group leaves and new people
   enter), --files CSV files, as many scenes as make the prepared windows about --factor (2) times
   the limit as arrays in memory.
2. prepare: python -m data_prep shard's code (data_prep.parallel.prepare_shards) in a child process,
   --workers worker processes, --shard-rows rows per shard.
3. train: in a second child, the training split opened lazily (data_prep.shards.ShardedSplit),
   ctxjax.train.train for --steps steps on it (normalisation statistics in chunks, batches read
   on demand; the validation split is opened lazily too and not read before the first epoch end),
   then every batch of one epoch read with ctxjax.train.batch_slice.

Memory of each phase: the sum of the resident sets of the child and all its descendants, sampled
every 0.1 s from /proc ("peak RSS, all processes": what is held at once, shared pages counted in
each process, so an upper bound); the largest single process's own peak (VmHWM); and, as asked of
getrusage, ru_maxrss of the child itself and of its children (RUSAGE_CHILDREN: the largest waited-for
descendant; on Linux ru_maxrss of a fork + exec'd process also keeps its parent's size at the fork,
so VmHWM is the process's own). Prints a markdown table against the limit. Nothing enforces the
limit (no setrlimit: JAX reserves far more address space than it uses); the budget comes from the
design -- bounded workers, bounded shards, lazy reads -- and the numbers show whether it holds.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep import tensors
from data_prep.parallel import peak_rss_kib

AREA_M = 16.0
SPACING_M = 0.6


def window_bytes(cfg) -> int:
    """Bytes of one agent-window over every array of tensors.ARRAYS at the data config's shapes."""
    from export.robot.features import FEATURE_NAMES

    dims = {"N": 1, "O": cfg.t_obs, "P": cfg.t_pred, "F": len(FEATURE_NAMES), "K": getattr(cfg, "k_neighbours", 0)}
    return int(sum(np.dtype(dt).itemsize * np.prod([dims[s] if isinstance(s, str) else s for s in shape])
                   for dt, shape in tensors.ARRAYS.values()))


def synthetic_scene(name: str, duration_s: float, rate_hz: float, n_people: int, rng) -> pd.DataFrame:
    """One scene's raw tracks (scene, t, id, x, y): n_people at every frame, in groups of 1-4 (see the module doc)."""
    n_frames = int(round(duration_s * rate_hz))
    dt = 1.0 / rate_hz
    sizes = []
    while sum(sizes) < n_people:
        sizes.append(int(rng.integers(1, 5)))
    sizes[-1] -= sum(sizes) - n_people
    parts = []
    next_id = 0
    for size in sizes:
        t = 0
        while t < n_frames:  # one group of people from frame t for 20-60 s, then new people in their place
            span = min(n_frames - t, int(rng.uniform(20, 60) * rate_hz))
            heading = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0, 0.15, span))
            speed = rng.uniform(0.7, 1.5)
            step = speed * dt * np.stack([np.cos(heading), np.sin(heading)], axis=1)  # (span, 2)
            path = rng.uniform(0, AREA_M, 2) + np.cumsum(step, axis=0)
            path = AREA_M - np.abs(AREA_M - np.mod(path, 2 * AREA_M))  # reflected at the walls
            offsets = SPACING_M * (np.arange(size) - (size - 1) / 2)[:, None] * np.array([[0.6, 0.8]])
            xy = path[None] + offsets[:, None] + rng.normal(0, 0.03, (size, span, 2))  # (size, span, 2)
            parts.append(pd.DataFrame({
                "scene": name, "t": np.tile(np.arange(t, t + span) * dt, size),
                "id": np.repeat(np.arange(next_id, next_id + size), span),
                "x": xy[..., 0].ravel(), "y": xy[..., 1].ravel(),
            }))
            next_id += size
            t += span
    return pd.concat(parts, ignore_index=True)


def generate(folder: Path, n_scenes: int, n_files: int, duration_s: float, rate_hz: float, n_people: int,
             seed: int) -> dict:
    """Write n_scenes scenes over n_files CSVs, one file's table in memory at a time; {"files", "rows", "bytes"}."""
    from data_prep.tracks import write_tracks_csv

    files, rows = [], 0
    per_file = np.array_split(np.arange(n_scenes), n_files)
    for i, scenes in enumerate(per_file):
        tables = [synthetic_scene(f"scene_{s:05d}", duration_s, rate_hz, n_people, np.random.default_rng([seed, s]))
                  for s in scenes]
        df = pd.concat(tables, ignore_index=True)
        files.append(folder / f"tracks_{i:03d}.csv")
        write_tracks_csv(df, files[-1])
        rows += len(df)
        del df, tables
    return {"files": [str(f) for f in files], "rows": rows, "bytes": sum(f.stat().st_size for f in files)}


# ------------------------------------------------------------------------------------ measurement


def _tree_rss_kib(root: int) -> int:
    """Sum of VmRSS [KiB] of process `root` and all its descendants (from /proc)."""
    parent = {}
    for d in os.listdir("/proc"):
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as f:
                    parent[int(d)] = int(f.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                pass
    tree, todo = set(), [root]
    while todo:
        p = todo.pop()
        tree.add(p)
        todo.extend(c for c, pp in parent.items() if pp == p and c not in tree)
    total = 0
    for p in tree:
        try:
            with open(f"/proc/{p}/status") as f:
                total += next((int(line.split()[1]) for line in f if line.startswith("VmRSS:")), 0)
        except OSError:
            pass
    return total


def run_phase(name: str, args: list) -> dict:
    """Run this module with `args` in a child process, sampling its process tree's RSS; the child's JSON + the peak."""
    root = Path(__file__).resolve().parents[1]
    proc = subprocess.Popen([sys.executable, "-m", "eval.bench.prep_memory", *args], cwd=root,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peak = [0]
    done = threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], _tree_rss_kib(proc.pid))
            done.wait(0.1)

    sampler = threading.Thread(target=sample, daemon=True)
    t0 = time.perf_counter()
    sampler.start()
    out, err = proc.communicate()
    done.set()
    sampler.join()
    if proc.returncode != 0:
        raise SystemExit(f"phase {name} failed:\n{err}")
    result = json.loads(out.strip().splitlines()[-1])
    result.update(seconds=time.perf_counter() - t0, tree_peak_kib=peak[0])
    return result


def _rusage() -> dict:
    import resource

    return {"ru_maxrss_self_kib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss,
            "ru_maxrss_children_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
            "hwm_kib": peak_rss_kib()}


def phase_prepare(data: Path, out: Path, workers: int, shard_rows: int) -> dict:
    """The child of phase 2: every CSV of `data` into shards in `out`."""
    from configs.schema import DataConfig
    from data_prep import parallel

    files = parallel.input_files([data])
    res = parallel.prepare_shards(files, out, DataConfig(), workers=workers, shard_rows=shard_rows)
    windows = {s: idx["n_windows"] for s, idx in res["splits"].items()}
    array_bytes = sum(p.stat().st_size for p in out.glob("*/shard-*/*.npy"))
    return {**_rusage(), "windows": windows, "array_bytes": array_bytes,
            "shards": {s: len(idx["shards"]) for s, idx in res["splits"].items()},
            "worker_hwm_kib": max(res["worker_peak_rss_kib"])}


def phase_read(out: Path) -> dict:
    """The child of phase 3: the lazy training split's normalisation statistics, then every batch of an epoch."""
    from configs.schema import Config
    from ctxjax.train import batch_slice, epoch_order
    from data_prep.normalize import fit_streaming
    from data_prep.shards import ShardedSplit

    cfg = Config()
    split = ShardedSplit(out / "train")
    t = time.perf_counter()
    fit_streaming(split, cfg.model)
    norm_s = time.perf_counter() - t
    bs, n = cfg.train.batch_size, split.n_windows
    order = epoch_order(n, cfg.train.seed, 0)
    t = time.perf_counter()
    rows = 0
    for pos in range(n // bs):
        rows += int(batch_slice(split, order[pos * bs:(pos + 1) * bs], bs)["weight"].sum())
    return {**_rusage(), "norm_s": norm_s, "batches": n // bs, "rows_read": rows, "epoch_read_s": time.perf_counter() - t}


def phase_train(out: Path, workdir: Path, steps: int, in_memory: bool) -> dict:
    """The child of phases 4 and 5: ctxjax.train.train for `steps` steps on the lazy training split, or on its
    first (steps + 1) batches' rows as in-memory arrays (the fixed cost of JAX and the compiled model)."""
    import dataclasses

    from configs.schema import Config
    from ctxjax.train import train
    from data_prep.shards import ShardedSplit

    cfg = Config()
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, epochs=1, checkpoint_every=10**9))
    split, val = ShardedSplit(out / "train"), ShardedSplit(out / "val")  # val: not read before an epoch ends
    if in_memory:
        split = {k: a[:(steps + 1) * cfg.train.batch_size] for k, a in split.items()}
    t = time.perf_counter()
    state = train(cfg, split, val, workdir, stop_at_step=steps, progress=False)
    return {**_rusage(), "train_s": time.perf_counter() - t, "steps": int(state["step"]),
            "rows": int(split["label"].shape[0])}


# ------------------------------------------------------------------------------------------- main


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m eval.bench.prep_memory", description=__doc__.splitlines()[0])
    p.add_argument("--limit-mb", type=float, help="memory budget [MiB] each phase is measured against (required)")
    p.add_argument("--factor", type=float, default=2.0,
                   help="prepared arrays as a multiple of the limit (default: 2)")
    p.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1), help="prepare workers (default: min(2, cores))")
    p.add_argument("--shard-rows", type=int, default=16384, help="agent-windows per shard (default: 16384)")
    p.add_argument("--files", type=int, default=16, help="CSV files of the synthetic data (default: 16)")
    p.add_argument("--people", type=int, default=20, help="people present in every frame (default: 20)")
    p.add_argument("--scene-s", type=float, default=120.0, help="scene length [s] (default: 120)")
    p.add_argument("--steps", type=int, default=20, help="training steps on the lazy split (default: 20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--phase", nargs="+", help=argparse.SUPPRESS)  # internal: run one phase as the child
    args = p.parse_args(argv)
    if args.phase:
        name, *paths = args.phase
        if name == "prepare":
            res = phase_prepare(Path(paths[0]), Path(paths[1]), args.workers, args.shard_rows)
        elif name == "read":
            res = phase_read(Path(paths[0]))
        else:
            res = phase_train(Path(paths[0]), Path(paths[1]), args.steps, in_memory=name == "floor")
        print(json.dumps(res))
        return 0
    if args.limit_mb is None:
        p.error("the following argument is required: --limit-mb")

    from configs.schema import DataConfig

    cfg = DataConfig()
    limit_kib = args.limit_mb * 1024
    per_window = window_bytes(cfg)
    starts = int(round(args.scene_s * cfg.rate_hz)) - cfg.t_obs - cfg.t_pred + 1
    per_scene = 0.95 * args.people * starts  # windows of a scene, nearly everyone has a full window at every start
    n_scenes = max(3, int(np.ceil(args.factor * args.limit_mb * 2**20 / (per_window * per_scene))))
    with tempfile.TemporaryDirectory(prefix="bench_prep_memory_") as tmp:
        tmp = Path(tmp)
        (tmp / "raw").mkdir()
        t = time.perf_counter()
        gen = generate(tmp / "raw", n_scenes, min(args.files, n_scenes), args.scene_s, cfg.rate_hz, args.people, args.seed)
        gen.update(seconds=time.perf_counter() - t, **_rusage())
        print(f"generate: {n_scenes} scenes of {args.scene_s:g} s x {args.people} people, {gen['rows']:,} rows in "
              f"{len(gen['files'])} CSV files ({gen['bytes'] / 2**20:.0f} MiB), {gen['seconds']:.1f} s; "
              f"{per_window} bytes per agent-window", flush=True)
        shard_dir, data = str(tmp / "shards"), str(tmp / "raw")
        prep = run_phase("prepare", ["--workers", str(args.workers), "--shard-rows", str(args.shard_rows),
                                     "--phase", "prepare", data, shard_dir])
        n_win = sum(prep["windows"].values())
        print(f"prepare: {n_win:,} agent-windows ({', '.join(f'{s} {n:,}' for s, n in prep['windows'].items())}), "
              f"{prep['array_bytes'] / 2**20:.0f} MiB of arrays = {prep['array_bytes'] / 2**20 / args.limit_mb:.2f} x "
              f"the limit, in {sum(prep['shards'].values())} shards of <= {args.shard_rows} rows, "
              f"{prep['seconds']:.1f} s", flush=True)
        read = run_phase("read", ["--phase", "read", shard_dir])
        print(f"read: normalisation statistics of the lazy training split in {read['norm_s']:.1f} s, then all "
              f"{read['batches']:,} batches of an epoch ({read['rows_read']:,} rows) in {read['epoch_read_s']:.1f} s",
              flush=True)
        trn = run_phase("train", ["--steps", str(args.steps), "--phase", "train", shard_dir, str(tmp / "w1")])
        floor = run_phase("floor", ["--steps", str(args.steps), "--phase", "floor", shard_dir, str(tmp / "w2")])
        print(f"train: {trn['steps']} steps on the lazy split ({trn['rows']:,} rows) in {trn['train_s']:.1f} s, "
              f"normalisation included; the same {floor['steps']} steps on {floor['rows']:,} rows in memory "
              f"in {floor['train_s']:.1f} s")
    rows = [("generate (this process)", gen["hwm_kib"], gen),
            (f"prepare ({args.workers} workers)", prep["tree_peak_kib"], prep),
            ("read lazily: norm + every batch", read["tree_peak_kib"], read),
            (f"train {trn['steps']} steps, lazy split", trn["tree_peak_kib"], trn),
            (f"train {floor['steps']} steps, {floor['rows']:,} rows in memory", floor["tree_peak_kib"], floor)]
    mib = 1024.0
    print()
    print(f"| phase | peak RSS, all processes | largest process (VmHWM) | ru_maxrss self | ru_maxrss children | "
          f"<= {args.limit_mb:g} MiB |")
    print("|---|---:|---:|---:|---:|:---:|")
    for name, peak, r in rows:
        largest = max(r["hwm_kib"], r.get("worker_hwm_kib", 0))
        print(f"| {name} | {peak / mib:.0f} MiB | {largest / mib:.0f} MiB | {r['ru_maxrss_self_kib'] / mib:.0f} MiB | "
              f"{r['ru_maxrss_children_kib'] / mib:.0f} MiB | {'yes' if peak <= limit_kib else 'no'} |")
    extra = (trn["tree_peak_kib"] - floor["tree_peak_kib"]) / mib
    print(f"\ntraining on the {prep['array_bytes'] / 2**20:.0f} MiB lazy split needs {extra:+.0f} MiB over the same "
          f"steps on {floor['rows']:,} rows in memory; the rest of its peak is JAX and the compiled model")
    data_ok = max(gen["hwm_kib"], prep["tree_peak_kib"], read["tree_peak_kib"]) <= limit_kib
    return 0 if data_ok and extra * mib <= limit_kib else 1


if __name__ == "__main__":
    sys.exit(main())
