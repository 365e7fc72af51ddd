"""Training-free baselines on the standard ETH/UCY test windows (Social-GAN loader, data_prep/standard.py).

    python -m eval.cv_eth_ucy [--data PATH]

PATH is the leave-one-out root <PATH>/<fold>/{train,val,test}/*.txt (default: $CTXJAX_SHARED_DATA/eth_ucy,
else <repo>/../shared/data/eth_ucy). Prints per scene the agent-window count and ADE/FDE [m] of

  cv_last   constant velocity, last step: pred_k = last + k (last - previous)   (eval.baselines.constant_velocity)
  cv_mean   constant velocity, mean of the 7 observed displacements: pred_k = last + k (last - first) / 7
  ls_line   ordinary least squares of x(t) and y(t) on t separately over the 8 observed steps
            (t = 0..7), evaluated at t = 7 + k

for k = 1..12; ADE = mean over agent-windows and the 12 steps, FDE = mean error at step 12, AVG =
mean of the 5 scene values; and compares them with /work/shared/REFERENCE.md §3 (REFERENCE below).
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

from data_prep.formats.eth_ucy import FOLDS
from eval.baselines import constant_velocity, cv_mean, ls_line

# REFERENCE.md §3: (ADE, FDE) per fold, then AVG
REFERENCE = {
    "cv_last": {"eth": (0.995, 2.234), "hotel": (0.323, 0.617), "univ": (0.524, 1.165), "zara1": (0.431, 0.960),
                "zara2": (0.326, 0.728), "AVG": (0.520, 1.141)},
    "cv_mean": {"eth": (0.959, 2.127), "hotel": (0.239, 0.453), "univ": (0.676, 1.370), "zara1": (0.557, 1.141),
                "zara2": (0.422, 0.862), "AVG": (0.571, 1.191)},
    "ls_line": {"eth": (1.021, 2.184), "hotel": (0.256, 0.468), "univ": (0.737, 1.429), "zara1": (0.609, 1.192),
                "zara2": (0.458, 0.896), "AVG": (0.616, 1.234)},
}
REFERENCE_COUNTS = {"eth": 181, "hotel": 1053, "univ": 24334, "zara1": 2253, "zara2": 5833}
TOLERANCE = 0.002


def default_data() -> Path:
    env = os.environ.get("CTXJAX_SHARED_DATA")
    base = Path(env) if env else Path(__file__).resolve().parents[1].parent / "shared" / "data"
    return base / "eth_ucy"


def predict(name, arrays, t_pred):
    if name == "cv_last":
        return constant_velocity(arrays["obs_xy"].astype(np.float64), arrays["obs_mask"], t_pred)
    if name == "cv_mean":
        return cv_mean(arrays["obs_xy"], t_pred)
    if name == "ls_line":
        return ls_line(arrays["obs_xy"], t_pred)
    raise ValueError(name)


def ade_fde(pred, fut):
    e = np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(fut, np.float64), axis=-1)
    return float(e.mean()), float(e[:, -1].mean())


def evaluate(root) -> tuple[dict, dict]:
    """({fold: n_windows}, {baseline: {fold or "AVG": (ADE, FDE)}}) on the standard test windows."""
    from data_prep.standard import standard_split

    counts, table = {}, {name: {} for name in REFERENCE}
    for fold in FOLDS:
        arrays, meta = standard_split(root, fold, "test", features=False)
        counts[fold] = int(arrays["label"].shape[0])
        for name in REFERENCE:
            table[name][fold] = ade_fde(predict(name, arrays, meta["t_pred"]), arrays["fut_xy"])
    for name in table:
        table[name]["AVG"] = tuple(float(np.mean([table[name][f][i] for f in FOLDS])) for i in range(2))
    return counts, table


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.cv_eth_ucy", description=__doc__.splitlines()[0])
    parser.add_argument("--data", default=None, help="leave-one-out root <PATH>/<fold>/<split>/*.txt "
                                                     "(default: $CTXJAX_SHARED_DATA/eth_ucy or ../shared/data/eth_ucy)")
    args = parser.parse_args(argv)
    root = Path(args.data) if args.data else default_data()
    if not root.is_dir():
        print(f"error: ETH/UCY data not found at {root}", file=sys.stderr)
        return 2
    try:
        counts, table = evaluate(root)
    except ValueError as e:  # data_prep.tracks.TrackFileError: one line naming the file and the problem
        print(f"error: {e}", file=sys.stderr)
        return 2
    cols = [*FOLDS, "AVG"]
    print(f"standard ETH/UCY test windows ({root}), ADE/FDE [m]")
    print(f"| {'model':8s} | " + " | ".join(f"{c:>11s}" for c in cols) + " |")
    print("| --- | " + " | ".join("---" for _ in cols) + " |")
    print(f"| {'windows':8s} | " + " | ".join(f"{counts[f]:>11d}" for f in FOLDS) + f" | {sum(counts.values()):>11d} |")
    ok = all(counts[f] == REFERENCE_COUNTS[f] for f in FOLDS)
    for name, row in table.items():
        print(f"| {name:8s} | " + " | ".join(f"{row[c][0]:.3f}/{row[c][1]:.3f}" for c in cols) + " |")
        ok &= all(abs(row[c][i] - REFERENCE[name][c][i]) <= TOLERANCE for c in cols for i in range(2))
    print("matches REFERENCE.md §3 (counts exact, ADE/FDE within ±0.002)" if ok else
          "DIFFERS from REFERENCE.md §3 (counts exact, ADE/FDE within ±0.002)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
