"""The window label rules (data.label_rule): the training target of the context head, never computed on the robot.

A rule gives a window a structure score in [-1, 1] (stored as label_score) from everyone present in the window's
t_pred future frames (clean positions) and thresholds it into chaotic / mixed / structured; -1 (no label) where
nobody counts.

"thesis" (the default; data_prep/prepare.py): per future frame, DBSCAN on [x, y, w vx, w vy] (data.dbscan_eps,
    data.dbscan_min_samples, w = data.cluster_vel_weight_s) with the velocity a backward difference over one grid
    step; the per-person values of export.robot.clustering.frame_structure (-1 noise, +1 clustered with one
    cluster, the silhouette sample with two or more) averaged over the people-frames; thresholds
    export.robot.clustering.context_class (chaotic < -0.5, structured > 0.5). One 0.4 s step turns 0.1 m of
    tracker jitter into ~0.35 m/s of velocity noise, and the silhouette moves with every position, so this label
    flips under jitter (python -m eval.label_stability).

"robust" (window_scores, window_labels): every person present in at least MIN_FIT_FRAMES of the future frames
    gets a least-squares line through its future positions: its velocity v (the slope) and its position p at
    the middle of the future (on the line). A person "moves with someone" if it is not DBSCAN noise on [p, W v]
    (W = VEL_WEIGHT_S, eps = EPS_M, min_samples = MIN_SAMPLES = 2: someone within EPS_M in that space). Per-person
    value +1 if so, -1 if not, weighted by the person's future frames, averaged: the score is 2 f - 1, f the
    share of people-frames moving with somebody; chaotic below CHAOTIC_BELOW = -0.4 (f < 30 %), structured
    above STRUCTURED_ABOVE = 0.5 (f > 75 %), else mixed (classify). The line fit over 4.8 s averages the jitter
    away (0.1 m per position -> ~0.02 m/s on v, ~0.03 m on p with 12 frames). People with fewer future frames
    (all t_pred of them when t_pred < MIN_FIT_FRAMES) are left out (a one-step velocity is what makes the thesis
    rule unstable); a window with nobody left has no label.

    The constants are the rule's, not the feature clustering's (data.dbscan_* stay the model inputs'). EPS_M and
    VEL_WEIGHT_S come from a sweep (eps 1 .. 2 m, W 1 .. 2 s, thresholds +-0.5) of the agreement with the true
    kinds of the simulated train split, clean and with 0.1 m jitter, and of the flip rate under that jitter on
    the real scenes (which needs no labels): eps 1 m agrees best on the simulator (0.997) but flips 4-8 % of
    real windows; 1.5 m and 2 s agree 0.98 and flip <= 4.5 % everywhere. The thresholds were then fitted on the
    same noisy simulated train split (grid 0.05, the lower of the clean and noisy agreements): CHAOTIC_BELOW
    -0.5 -> -0.4 lifts it from 0.979 to 0.997 (chaotic scenes where a few people cross in pairs by chance);
    moving STRUCTURED_ABOVE gains <= 0.001, so it stays 0.5.

Only the labels (and label_score) depend on the rule: features, neighbours and the robot's runtime do not
(export/robot never computes a label), so switching the rule needs the data prepared again, not a new runtime.
"""
from __future__ import annotations

import numpy as np

from configs.schema import CHOICES
from export.robot import clustering

RULES = CHOICES["data.label_rule"]  # ("thesis", "robust"): the config's choices, one definition
CHAOTIC_BELOW = -0.4  # "robust": a score below this is chaotic (fewer than 30 % of people-frames move with someone)
STRUCTURED_ABOVE = 0.5  # "robust": a score above this is structured (more than 75 %); in between (both ends) mixed
EPS_M = 1.5  # "robust": DBSCAN radius in [p, W v] space [m]
VEL_WEIGHT_S = 2.0  # "robust": velocity weight W [s] (a velocity difference of 0.75 m/s alone is EPS_M)
MIN_SAMPLES = 2  # "robust": DBSCAN core-point count, the point itself included (2: one companion is enough)
MIN_FIT_FRAMES = 4  # "robust": future frames a person needs to count (1.2 s at 2.5 Hz)
_BLOCK_VALUES = 1 << 22  # floats per block of windows (bounds the (S, T, A) and (S, K, K) temporaries)


def check_rule(rule: str) -> str:
    if rule not in RULES:
        raise ValueError(f"unknown label rule {rule!r}: one of {list(RULES)}")
    return rule


def future_lines(xy, mask, frames, dt):
    """Least-squares lines through each agent's positions at the grid frames `frames` (S, T) of S windows:
    (p (S, A, 2) the line at the middle time of the frames, v (S, A, 2) its slope [m/s], n (S, A) frames
    present). xy (F, A, 2) (NaN where absent is fine), mask (F, A). With one frame present v = 0 and p is that
    position; with none, zeros."""
    frames = np.asarray(frames, np.int64)
    m = np.asarray(mask, bool)[frames]                                   # (S, T, A)
    pos = np.where(m[..., None], np.asarray(xy, np.float64)[frames], 0.0)  # (S, T, A, 2)
    t = (frames - frames[:, :1]).astype(np.float64) * float(dt)          # (S, T)
    w = m.astype(np.float64)
    n = w.sum(axis=1)                                                    # (S, A)
    safe = np.maximum(n, 1.0)
    t_mean = (w * t[:, :, None]).sum(axis=1) / safe                      # (S, A)
    p_mean = (w[..., None] * pos).sum(axis=1) / safe[..., None]          # (S, A, 2)
    dtm = (t[:, :, None] - t_mean[:, None, :]) * w                       # (S, T, A), 0 where absent
    var = (dtm * dtm).sum(axis=1)
    cov = (dtm[..., None] * (pos - p_mean[:, None])).sum(axis=1)
    v = np.where(var[..., None] > 0, cov / np.where(var > 0, var, 1.0)[..., None], 0.0)
    t_mid = 0.5 * (t[:, 0] + t[:, -1])                                   # (S,)
    p = p_mean + v * (t_mid[:, None] - t_mean)[..., None]
    return p, v, n.astype(np.int64)


def members(points, valid, eps, min_samples):
    """(S, K) bool: DBSCAN's non-noise points (labels_ != -1 of sklearn.cluster.DBSCAN(eps, min_samples) on the
    valid points of each of S sets; False where not valid): a core point has >= min_samples valid points within
    eps (itself included, distance <= eps), a member is a core point or within eps of one.

    Written here rather than calling sklearn: only noise or not is needed (not cluster ids, which need the
    expansion), and it runs batched over the S sets of a whole split (tens of thousands of windows of a few
    people each), where one DBSCAN fit per set costs about a millisecond of Python overhead each; tested
    against sklearn.cluster.DBSCAN in tests/test_label_rule.py."""
    eps = clustering.check_dbscan(eps, min_samples)
    P = np.asarray(points, np.float64)
    valid = np.asarray(valid, bool)
    sq = np.zeros(P.shape[:2] + (P.shape[1],), np.float64)
    for j in range(P.shape[2]):
        diff = P[:, :, None, j] - P[:, None, :, j]
        sq += diff * diff
    neigh = (sq <= eps * eps) & valid[:, :, None] & valid[:, None, :]
    core = neigh.sum(axis=2) >= min_samples
    return valid & (core | (neigh & core[:, None, :]).any(axis=2))


def window_scores(xy, mask, frames, dt, eps=EPS_M, min_samples=MIN_SAMPLES, vel_weight_s=VEL_WEIGHT_S,
                  min_frames=MIN_FIT_FRAMES):
    """The "robust" rule (module docstring) for S windows whose future is the grid frames `frames` (S, T):
    (score (S,) float64 in [-1, 1], people-frames counted (S,) int64; score 0 where that is 0). A person counts
    with at least min(min_frames, T) frames present (a future shorter than MIN_FIT_FRAMES: the whole future)."""
    frames = np.asarray(frames, np.int64)
    S, T = frames.shape
    mask = np.asarray(mask, bool)
    A = mask.shape[1]
    score = np.zeros(S, np.float64)
    total = np.zeros(S, np.int64)
    if S == 0 or A == 0:
        return score, total
    step = max(1, _BLOCK_VALUES // max(T * A * 2, 1))
    for s0 in range(0, S, step):
        f = frames[s0:s0 + step]
        p, v, n = future_lines(xy, mask, f, dt)
        use = n >= min(min_frames, T)                                    # (B, A)
        K = int(use.sum(axis=1).max())
        if K == 0:
            continue
        who = np.argsort(~use, axis=1, kind="stable")[:, :K]             # the counted agents first, in index order
        ok = np.take_along_axis(use, who, axis=1)                        # (B, K)
        pts = np.concatenate([np.take_along_axis(p, who[..., None], axis=1),
                              float(vel_weight_s) * np.take_along_axis(v, who[..., None], axis=1)], axis=2)
        wt = np.where(ok, np.take_along_axis(n, who, axis=1), 0)
        inner = max(1, _BLOCK_VALUES // max(K * K, 1))
        for b0 in range(0, f.shape[0], inner):
            sl = slice(b0, b0 + inner)
            mem = members(pts[sl], ok[sl], eps, min_samples)
            tot = wt[sl].sum(axis=1)
            val = (wt[sl] * np.where(mem, 1.0, -1.0)).sum(axis=1)
            score[s0 + b0:s0 + b0 + tot.shape[0]] = np.where(tot > 0, val / np.maximum(tot, 1), 0.0)
            total[s0 + b0:s0 + b0 + tot.shape[0]] = tot
    return score, total


def classify(score):
    """The "robust" rule's class of a score (array): 0 chaotic below CHAOTIC_BELOW, 2 structured above
    STRUCTURED_ABOVE, else 1 mixed (both thresholds themselves are mixed); int64."""
    s = np.asarray(score, np.float64)
    return np.where(s < CHAOTIC_BELOW, 0, np.where(s > STRUCTURED_ABOVE, 2, 1)).astype(np.int64)


def window_labels(xy, mask, frames, dt, eps=EPS_M, min_samples=MIN_SAMPLES, vel_weight_s=VEL_WEIGHT_S,
                  min_frames=MIN_FIT_FRAMES):
    """(score (S,) float64, label (S,) int64, -1 where nobody counts) of the "robust" rule."""
    score, total = window_scores(xy, mask, frames, dt, eps, min_samples, vel_weight_s, min_frames)
    return score, np.where(total > 0, classify(score), -1).astype(np.int64)
