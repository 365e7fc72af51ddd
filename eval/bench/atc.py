"""Benchmark of the ATC converter: python -m eval.bench.atc --rows 10000000

Writes a synthetic ATC-format day file of --rows rows into a temporary folder (people walking
straight lines at 0.8-1.6 m/s through a 60 m x 40 m hall, about --people in view at a time, frames
every 25-42 ms like the ~30 Hz ATC tracker, coordinates in integer millimetres, a few rows
dropped and a few 1.5-s occlusions), then converts it in a child process per mode, so that the
peak RSS is the conversion's alone and not the generator's. The peak is the child's VmHWM from
/proc/self/status (getrusage ru_maxrss where there is no /proc): on Linux ru_maxrss of a freshly
exec'd child still holds the parent's peak at the time of the fork, so it would show the generator's:

    as recorded       data_prep.formats.atc.read(path)
    --rate-hz R       data_prep.formats.atc.read(path, rate_hz=R, max_gap_s=...)

and prints rows, seconds, rows/s, peak RSS and output rows. The line "python + imports" is the
RSS of a child that only imports the converter, the floor under both numbers.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pandas as pd

T0_UNIX = 1351651349.820  # 2012-10-31, a date inside the ATC recordings


def write_atc(path, rows: int, people: int = 50, seed: int = 0, block_frames: int = 20_000) -> int:
    """Write a synthetic ATC file of about `rows` rows (returns the exact count), in time order."""
    rng = np.random.default_rng(seed)
    mean_frames = 60 * 30                                      # people stay ~60 s in view
    n_frames = max(2, int(np.ceil(rows / people * 1.03)))      # ~3 % of rows are dropped below
    frame_ms = np.cumsum(np.concatenate(([0], rng.integers(25, 43, n_frames - 1))))
    n_people = max(1, int(n_frames / mean_frames * people * 1.2) + people)
    enter = np.sort(rng.integers(-mean_frames, n_frames, n_people))
    stay = rng.integers(mean_frames // 3, mean_frames * 5 // 3, n_people)
    leave = enter + stay
    start = np.column_stack([rng.uniform(-30_000, 30_000, n_people), rng.uniform(-20_000, 20_000, n_people)])
    angle = rng.uniform(-np.pi, np.pi, n_people)
    speed = rng.uniform(800, 1600, n_people)                  # mm/s
    occl_at = enter + rng.integers(0, np.maximum(stay, 1))     # one 1.5-s occlusion for some people
    occl_on = rng.random(n_people) < 0.3
    written = 0
    with open(path, "w") as f:
        for f0 in range(0, n_frames, block_frames):
            f1 = min(n_frames, f0 + block_frames)
            who = np.flatnonzero((enter < f1) & (leave > f0))
            lo = np.maximum(enter[who], f0)
            hi = np.minimum(leave[who], f1)
            counts = hi - lo
            person = np.repeat(who, counts)
            frame = np.repeat(lo, counts) + (np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts))
            keep = rng.random(len(frame)) > 0.02
            keep &= ~(occl_on[person] & (frame >= occl_at[person]) & (frame < occl_at[person] + 45))
            person, frame = person[keep], frame[keep]
            order = np.lexsort((person, frame))
            person, frame = person[order], frame[order]
            if written + len(frame) > rows:
                person, frame = person[: rows - written], frame[: rows - written]
            t_s = (frame_ms[frame] - frame_ms[np.maximum(enter[person], 0)]) / 1000.0
            a = angle[person]
            d = speed[person] * t_s
            x = np.rint(start[person, 0] + d * np.cos(a) + rng.normal(0, 15, len(frame))).astype(np.int64)
            y = np.rint(start[person, 1] + d * np.sin(a) + rng.normal(0, 15, len(frame))).astype(np.int64)
            block = pd.DataFrame({
                "time": np.round(T0_UNIX + frame_ms[frame] / 1000.0, 3),
                "id": 9_000_000 + person * 100,
                "x": x, "y": y,
                "z": rng.integers(1400, 1800, len(frame)),
                "velocity": np.round(speed[person] + rng.normal(0, 30, len(frame)), 1),
                "angle_of_motion": np.round(a + rng.normal(0, 0.02, len(frame)), 4),
                "facing_angle": np.round(a + rng.normal(0, 0.2, len(frame)), 4),
            })
            block.to_csv(f, header=False, index=False, float_format="%.4f", lineterminator="\n")
            written += len(block)
            if written >= rows:
                break
    return written


_CHILD = """
import json, resource, sys, time
from data_prep.formats import atc
path, rate, gap, chunk = sys.argv[1], sys.argv[2], float(sys.argv[3]), int(sys.argv[4])
out = {}
if path != "-":
    t = time.perf_counter()
    df = atc.read(path, rate_hz=None if rate == "none" else float(rate), max_gap_s=gap, chunksize=chunk)
    out["seconds"] = time.perf_counter() - t
    out["out_rows"] = len(df)
out["maxrss_kib"] = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
try:  # VmHWM: the peak of this process image alone (ru_maxrss can keep the parent's peak across exec)
    with open("/proc/self/status") as f:
        out["hwm_kib"] = next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))
except (OSError, StopIteration):
    pass
print(json.dumps(out))
"""


def _peak(r: dict) -> int:
    return r.get("hwm_kib", r["maxrss_kib"])


def _run_child(path: str, rate, gap: float, chunksize: int) -> dict:
    root = Path(__file__).resolve().parents[1]
    res = subprocess.run([sys.executable, "-c", _CHILD, path, "none" if rate is None else str(rate), str(gap),
                          str(chunksize)], cwd=root, capture_output=True, text=True)
    if res.returncode != 0:
        raise SystemExit(f"conversion failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m eval.bench.atc", description=__doc__.splitlines()[0])
    p.add_argument("--rows", type=int, default=1_000_000, help="rows of the synthetic ATC file (default: 1000000)")
    p.add_argument("--rate-hz", type=float, default=2.5, help="resampling rate of the second run (default: 2.5)")
    p.add_argument("--max-gap", type=float, default=1.0, help="max gap in seconds for resampling (default: 1)")
    p.add_argument("--chunksize", type=int, default=None, help="rows per chunk (default: the converter's)")
    p.add_argument("--people", type=int, default=50, help="people in view at a time (default: 50)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    from data_prep.formats import atc

    chunksize = args.chunksize or atc.DEFAULT_CHUNKSIZE
    with tempfile.TemporaryDirectory(prefix="bench_atc_") as tmp:
        path = Path(tmp) / "atc-synthetic.csv"
        t = time.perf_counter()
        rows = write_atc(path, args.rows, people=args.people, seed=args.seed)
        gen_s = time.perf_counter() - t
        size_mb = path.stat().st_size / 2**20
        print(f"generated {rows} rows ({size_mb:.0f} MiB) in {gen_s:.1f} s; chunksize {chunksize}; "
              f"{Path(sys.executable).name} {sys.version.split()[0]}, pandas {pd.__version__}")
        base = _run_child("-", None, args.max_gap, chunksize)
        runs = [("as recorded", _run_child(str(path), None, args.max_gap, chunksize)),
                (f"--rate-hz {args.rate_hz:g}", _run_child(str(path), args.rate_hz, args.max_gap, chunksize))]
    print()
    print(f"| {'mode':16s} | {'rows':>10s} | {'seconds':>7s} | {'rows/s':>10s} | {'peak RSS':>9s} | {'output rows':>11s} |")
    print(f"| {'-' * 16} | {'-' * 10}:| {'-' * 7}:| {'-' * 10}:| {'-' * 9}:| {'-' * 11}:|")
    print(f"| {'python + imports':16s} | {'':>10s} | {'':>7s} | {'':>10s} | {_peak(base) / 1024:5.0f} MiB | {'':>11s} |")
    for name, r in runs:
        print(f"| {name:16s} | {rows:10d} | {r['seconds']:7.1f} | {rows / r['seconds']:10.0f} | "
              f"{_peak(r) / 1024:5.0f} MiB | {r['out_rows']:11d} |")
    print(f"\npeak RSS: {'VmHWM of the child process' if 'hwm_kib' in base else 'ru_maxrss of the child process'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
