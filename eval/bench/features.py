"""Context-feature throughput: python -m eval.bench.features [--frames 400] [--people 5 20 50]

For each crowd size n, --frames synthetic frames of n people (groups of 2-5 walking side by side
and individuals, at the density of the simulated default data: 14 people per 16 m x 16 m) as
clustering points [x, y, 1 s * vx, 1 s * vy] with the default config's DBSCAN (eps 1 m,
min_samples 2, velocity weight 1 s). Two implementations on the same float64 points, in one run:

    ours      export.robot.clustering.cluster_frames on all frames at once -- the batched numpy path that
              grid_features and structure_scores run (DBSCAN, the four indices and the structure
              score of every frame)
    sklearn   a straightforward loop over frames: sklearn.cluster.DBSCAN, then silhouette_score,
              davies_bouldin_score and calinski_harabasz_score of sklearn.metrics and a numpy Dunn
              index, with the same degenerate rule (noise left out; fewer than 2 clusters, or no more
              clustered points than clusters, gives 0 for all four); run on one thread (threadpoolctl),
              as ours runs: with its default OpenMP pool, DBSCAN's neighbour search on frames of a few
              people is many times slower than on one thread

The values must be identical: DBSCAN labels equal, every index within 1e-9 (relative to max(1, |value|),
as Calinski-Harabasz reaches 1e6 and more). Prints a markdown table of frames per second and the
speed-up; ours is timed as the best of --repeats runs, the sklearn loop once (both after one warm-up frame).
"""
from __future__ import annotations

import argparse
import sys
import time

import numpy as np
import sklearn
from sklearn import metrics
from sklearn.cluster import DBSCAN
from threadpoolctl import threadpool_limits

from export.robot import clustering

EPS_M = 1.0  # the default config's data.dbscan_eps [m]
MIN_SAMPLES = 2  # data.dbscan_min_samples
VEL_WEIGHT_S = 1.0  # data.cluster_vel_weight_s [s]
TOL = 1e-9  # index agreement, relative to max(1, |sklearn value|)
PEOPLE_PER_M2 = 14 / 16.0**2  # density of the simulated default data


def synthetic_frames(n_frames: int, n_people: int, seed: int = 0) -> np.ndarray:
    """(n_frames, n_people, 4) clustering points [x, y, w vx, w vy] (w = VEL_WEIGHT_S) of independent frames.

    Each frame: people in groups of 1-5 (size uniform), a group's centre uniform in a square of
    n_people / PEOPLE_PER_M2 m^2, its walking velocity of 0.6-1.6 m/s in a uniform direction; members
    0.7 m apart side by side (+- 0.15 m) with their group's velocity (+- 0.1 m/s).
    """
    rng = np.random.default_rng([seed, n_people])
    side = np.sqrt(n_people / PEOPLE_PER_M2)
    out = np.zeros((n_frames, n_people, 4), np.float64)
    for f in range(n_frames):
        sizes = []
        while sum(sizes) < n_people:
            sizes.append(int(rng.integers(1, 6)))
        sizes[-1] -= sum(sizes) - n_people
        group = np.repeat(np.arange(len(sizes)), sizes)  # (n,)
        slot = np.concatenate([np.arange(s) - (s - 1) / 2 for s in sizes])  # (n,) position across the row
        centre = rng.uniform(0, side, (len(sizes), 2))
        heading = rng.uniform(-np.pi, np.pi, len(sizes))
        speed = rng.uniform(0.6, 1.6, len(sizes))
        direction = np.stack([np.cos(heading), np.sin(heading)], axis=1)  # (G, 2)
        across = np.stack([-direction[:, 1], direction[:, 0]], axis=1)
        xy = centre[group] + 0.7 * slot[:, None] * across[group] + rng.normal(0, 0.15, (n_people, 2))
        vel = speed[group, None] * direction[group] + rng.normal(0, 0.1, (n_people, 2))
        out[f] = clustering.clustering_points(xy, vel, VEL_WEIGHT_S)
    return out


def dunn_numpy(X: np.ndarray, labels: np.ndarray) -> float:
    """Textbook Dunn index of clustered points (no noise): min inter-cluster / max intra-cluster distance."""
    D = np.sqrt(((X[:, None, :] - X[None, :, :]) ** 2).sum(-1))
    same = labels[:, None] == labels[None, :]
    diameter = D[same].max()
    if diameter == 0:
        return clustering.DUNN_MAX
    return float(min(max(D[~same].min() / diameter, 0.0), clustering.DUNN_MAX))


def sklearn_frame(X: np.ndarray, eps: float, min_samples: int):
    """(labels (n,), [n_clusters, silhouette, davies_bouldin, calinski_harabasz, dunn]) of one frame by scikit-learn."""
    labels = DBSCAN(eps=eps, min_samples=min_samples).fit(X).labels_
    keep = labels >= 0
    Xk, lk = X[keep], labels[keep]
    k = len(np.unique(lk))
    out = np.zeros(5)
    out[0] = k
    if 1 < k < len(lk):
        out[1:] = [metrics.silhouette_score(Xk, lk), metrics.davies_bouldin_score(Xk, lk),
                   metrics.calinski_harabasz_score(Xk, lk), dunn_numpy(Xk, lk)]
    return labels, out


def compare(points: np.ndarray, eps: float = EPS_M, min_samples: int = MIN_SAMPLES, repeats: int = 1) -> dict:
    """Both implementations on points (B, n, d): timings, label agreement and the largest index difference."""
    clustering.cluster_frames(points[:1], eps, min_samples)  # warm-up: first calls pay for lazy imports and caches
    sklearn_frame(points[0], eps, min_samples)
    best = np.inf
    for _ in range(max(repeats, 1)):
        t = time.perf_counter()
        labels, indices, _ = clustering.cluster_frames(points, eps, min_samples)
        best = min(best, time.perf_counter() - t)
    with threadpool_limits(limits=1):  # one thread like ours (its OpenMP pool makes a small DBSCAN many times slower)
        t = time.perf_counter()
        ref = [sklearn_frame(p, eps, min_samples) for p in points]
        sk_s = time.perf_counter() - t
    ref_labels = np.stack([r[0] for r in ref])
    ref_indices = np.stack([r[1] for r in ref])
    rel = np.abs(indices - ref_indices) / np.maximum(1.0, np.abs(ref_indices))
    return {
        "frames": points.shape[0], "people": points.shape[1], "ours_s": best, "sklearn_s": sk_s,
        "labels_equal": bool(np.array_equal(labels, ref_labels)), "max_rel_diff": float(rel.max()),
        "scored_frames": int(np.sum(ref_indices[:, 1:].any(axis=1))),  # frames with >= 2 clusters
    }


def markdown_table(rows: list) -> str:
    """The results as a markdown table, one row per crowd size."""
    lines = ["| people per frame | frames | ours [frames/s] | sklearn loop [frames/s] | speed-up | labels equal | "
             "max index diff |",
             "|---:|---:|---:|---:|---:|:---:|---:|"]
    for r in rows:
        ours, sk = r["frames"] / r["ours_s"], r["frames"] / r["sklearn_s"]
        lines.append(f"| {r['people']} | {r['frames']} | {ours:,.0f} | {sk:,.0f} | {ours / sk:.0f}x | "
                     f"{'yes' if r['labels_equal'] else 'NO'} | {r['max_rel_diff']:.1e} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m eval.bench.features", description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=400, help="frames per crowd size (default: 400)")
    p.add_argument("--people", type=int, nargs="+", default=[5, 20, 50], help="people per frame (default: 5 20 50)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs of ours, the best counts (default: 3)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    rows = [compare(synthetic_frames(args.frames, n, args.seed), repeats=args.repeats) for n in args.people]
    print(f"DBSCAN eps {EPS_M:g} m, min_samples {MIN_SAMPLES}, velocity weight {VEL_WEIGHT_S:g} s; numpy {np.__version__}, "
          f"scikit-learn {sklearn.__version__}, Python {sys.version.split()[0]}\n")
    print(markdown_table(rows))
    bad = [r["people"] for r in rows if not r["labels_equal"] or r["max_rel_diff"] > TOL]
    if bad:
        print(f"\nFAIL: values differ from scikit-learn at {bad} people per frame", file=sys.stderr)
        return 1
    print(f"\nvalues identical: labels equal, indices within {TOL:g}; frames with >= 2 clusters: "
          + ", ".join(f"{r['scored_frames']}/{r['frames']} at {r['people']}" for r in rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
