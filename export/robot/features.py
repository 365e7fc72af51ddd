"""Numpy-only context features of a crowd: per-agent motion features and, per frame, the clustering
indices of export/robot/clustering.py, and the scene structure score over frames.

Shared by the training-data preparation and the robot runtime (Python 3.8, numpy 1.17; numpy and
the standard library only).

Definitions
-----------
FEATURE_NAMES
    The 10 columns of ``grid_features``: dx, dy, speed, cos_heading,
    sin_heading (per agent) and n_clusters, silhouette, davies_bouldin,
    log1p_calinski_harabasz, dunn (per frame, the same for every agent
    present).  Calinski-Harabasz enters as log1p(CH): CH is unbounded (it
    reaches 1e12 and more when a cluster is a near-duplicated point) and
    would swamp the standardisation of the model inputs.
Velocities (grid_features, structure_scores, window_structure_score)
    Backward differences only, never future frames: the displacement
    (dx, dy) of agent a at frame f is xy[f, a] - xy[f-1, a] if the agent is
    present (mask True) at both f and f-1, else (0, 0) (so always (0, 0) at
    the first frame of the given block); vel = (dx, dy) / dt.  Positions
    where mask is False never enter any arithmetic (NaN there cannot leak).

grid_features(xy, mask, dt, eps, min_samples, vel_weight_s, cache=None,
              from_frame=0)
    (F, A, 10) float32 in FEATURE_NAMES order, zeros where mask is False.
    speed = |(dx, dy)| / dt; (cos_heading, sin_heading) = (dx, dy) /
    |(dx, dy)| (the cos and sin of atan2(dy, dx)) when |(dx, dy)| > 1e-9 m,
    else (0, 0).  Columns 5..9 are frame_indices over the agents present in
    that frame, with log1p applied to calinski_harabasz; only for frames
    >= from_frame (earlier frames keep 0 there).  cache: an optional dict
    the caller keeps between calls; a frame whose present agents' positions
    and velocities are bitwise those of a cached frame reuses its indices
    (so identical results), and the dict is left in least-recently-used
    order (the caller trims it from the front).

structure_scores(xy, mask, dt, eps, min_samples, vel_weight_s)
    Two (F,) arrays: frame_structure's score_sum (float64) and n_people
    (int64) per frame, with the velocities above, so a caller can sum any
    frame range.

window_structure_score(xy, mask, dt, eps, min_samples, vel_weight_s)
    sum of score_sum / sum of n_people over the given frames (the
    velocities restart at the first frame of the block), in [-1, 1];
    0.0 if there are no people.

scene_noise(xy, mask, frames, t_obs)
    (len(frames), 2) float32 in SCENE_NOISE_NAMES order: how jittery the
    tracks of the whole scene are over a window's span, per given frame f:
    the second differences d = xy[g] - 2 xy[g-1] + xy[g-2] of every agent
    present at g, g-1 and g-2, for g in f - t_obs + 2 .. f (the t_obs + 1
    frames f - t_obs .. f, the frames a window at f reads), pooled over the
    agents; log_jitter = log(max(median |d|, SCENE_JITTER_FLOOR_M)) [log m],
    log1p_samples = log1p(number of d).  No d at all: (0, 0).  For white
    position noise of std s per axis |d| has median 2.88 s; for people
    walking at 2.5 Hz it is a few cm.  A fresh track says nothing about the
    noise of its positions; the others in view, seen by the same tracker,
    do (model option scene_noise).
"""

import numpy as np

try:  # as `export.robot.features` in the project, as lone files next to each other on the robot
    from export.robot import clustering
    from export.robot.geometry import HEADING_MIN_DISP
except ImportError:  # pragma: no cover - exercised on the robot only
    import clustering  # type: ignore
    from geometry import HEADING_MIN_DISP  # type: ignore

FEATURE_NAMES = ("dx", "dy", "speed", "cos_heading", "sin_heading",
                 "n_clusters", "silhouette", "davies_bouldin",
                 "log1p_calinski_harabasz", "dunn")
SCENE_NOISE_NAMES = ("log_jitter", "log1p_samples")
SCENE_JITTER_FLOOR_M = 1e-3  # [m] below annotation rounding: a perfectly smooth scene is "1 mm"


def _backward_displacements(xy, mask):
    """(disp (F, A, 2) float64, mask (F, A) bool); disp is xy[f] - xy[f-1]
    where the agent is present at f and f-1, else 0.  Masked positions are
    replaced by 0 before any arithmetic."""
    mask = np.asarray(mask, dtype=bool)
    xy = np.asarray(xy, dtype=np.float64)
    safe = np.where(mask[..., None], xy, 0.0)
    disp = np.zeros(safe.shape, np.float64)
    if safe.shape[0] > 1:
        both = mask[1:] & mask[:-1]
        step = safe[1:] - safe[:-1]
        disp[1:] = np.where(both[..., None], step, 0.0)
    return disp, safe, mask


def _grid_clusters(safe, vel, mask, frames, eps, min_samples, vel_weight_s):
    """(indices (len(frames), 5), score_sum (len(frames),)) of clustering.cluster_frames
    on the people present in each of the given grid frames (frames with the
    same number of people go into one batch; nobody present gives zeros)."""
    indices = np.zeros((frames.shape[0], 5), np.float64)
    score_sum = np.zeros(frames.shape[0], np.float64)
    counts = mask[frames].sum(axis=1)
    for n in np.unique(counts):
        if n == 0:
            continue
        sel = np.flatnonzero(counts == n)
        f = frames[sel]
        who = np.argsort(~mask[f], axis=1, kind="stable")[:, :n]   # the present agents, in index order
        xy = safe[f[:, None], who]                                   # (B, n, 2)
        if vel_weight_s == 0:
            P = xy
        else:
            P = np.concatenate([xy, float(vel_weight_s) * vel[f[:, None], who]], axis=2)
        _, idx, score = clustering.cluster_frames(P, eps, min_samples)
        indices[sel] = idx
        score_sum[sel] = score
    return indices, score_sum


def grid_features(xy, mask, dt, eps, min_samples, vel_weight_s, cache=None,
                  from_frame=0):
    """(F, A, 10) float32 features (columns FEATURE_NAMES) of every agent at
    every frame of one scene; zeros where mask is False; backward
    differences only.  Cluster indices for frames >= from_frame, reused
    from `cache` (a dict kept by the caller) where a frame's inputs are
    bitwise those of a cached frame."""
    clustering.check_dbscan(eps, min_samples)
    disp, safe, mask = _backward_displacements(xy, mask)
    F, A = mask.shape
    out = np.zeros((F, A, len(FEATURE_NAMES)), np.float64)
    norm = np.sqrt(np.sum(disp * disp, axis=-1))
    moving = norm > HEADING_MIN_DISP
    out[..., 0] = disp[..., 0]
    out[..., 1] = disp[..., 1]
    out[..., 2] = norm / dt
    safe_norm = np.where(moving, norm, 1.0)
    out[..., 3] = np.where(moving, disp[..., 0] / safe_norm, 0.0)
    out[..., 4] = np.where(moving, disp[..., 1] / safe_norm, 0.0)
    vel = disp / dt
    frames = np.arange(min(max(int(from_frame), 0), F), F)
    frames = frames[mask[frames].any(axis=1)]
    args = (eps, min_samples, vel_weight_s)
    if cache is None:
        idx = _grid_clusters(safe, vel, mask, frames, *args)[0]
        idx[:, 3] = np.log1p(idx[:, 3])  # unbounded index -> log scale (see FEATURE_NAMES)
    else:
        keys = [(safe[f][mask[f]].tobytes(), vel[f][mask[f]].tobytes()) for f in frames]
        first = {}
        for i, key in enumerate(keys):
            if key not in cache and key not in first:
                first[key] = i
        todo = np.array(sorted(first.values()), np.int64)
        new = _grid_clusters(safe, vel, mask, frames[todo], *args)[0]
        new[:, 3] = np.log1p(new[:, 3])
        computed = {keys[i]: new[j] for j, i in enumerate(todo)}
        idx = np.zeros((frames.shape[0], 5), np.float64)
        for i, key in enumerate(keys):  # the cache's order: least recently used first
            value = cache.pop(key, None)
            cache[key] = computed[key] if value is None else value
            idx[i] = cache[key]
    out[frames, :, 5:] = idx[:, None, :]
    out[~mask] = 0.0
    return out.astype(np.float32)


def structure_scores(xy, mask, dt, eps, min_samples, vel_weight_s):
    """(score_sum (F,) float64, n_people (F,) int64) of clustering.frame_structure at
    every frame, with grid_features' backward-difference velocities."""
    disp, safe, mask = _backward_displacements(xy, mask)
    frames = np.arange(mask.shape[0])
    sums = _grid_clusters(safe, disp / dt, mask, frames, eps, min_samples, vel_weight_s)[1]
    return sums, mask.sum(axis=1).astype(np.int64)


def window_structure_score(xy, mask, dt, eps, min_samples, vel_weight_s):
    """Structure score of a block of frames: sum of per-frame score sums /
    total people-frames, in [-1, 1]; 0.0 if there are no people."""
    sums, counts = structure_scores(xy, mask, dt, eps, min_samples,
                                    vel_weight_s)
    total = int(np.sum(counts))
    if total == 0:
        return 0.0
    return float(np.sum(sums) / total)


def _median(v):
    """float(np.median(v)) of a non-empty 1-D float64 array, bitwise (the middle value, or the two middle values'
    sum halved, as np.median's mean of them), without np.median's general-case overhead (most of scene_noise's time
    on a robot's tick)."""
    s = np.sort(v)
    m = s.shape[0] // 2
    return float(s[m]) if s.shape[0] % 2 else float((s[m - 1] + s[m]) / 2.0)


def scene_noise(xy, mask, frames, t_obs):
    """(len(frames), 2) float32 scene jitter at the given frames (see the
    module docstring); each distinct frame is computed once."""
    frames = np.asarray(frames, dtype=np.int64).reshape(-1)
    uniq, back = np.unique(frames, return_inverse=True)
    out = np.zeros((uniq.shape[0], 2), np.float32)
    disp, _, mask = _backward_displacements(xy, mask)
    F = mask.shape[0]
    ok = mask[2:] & mask[1:-1] & mask[:-2]  # (F - 2, A): row g - 2 is frame g
    d = disp[2:] - disp[1:-1]  # the second difference at g where ok
    size = np.sqrt(np.sum(d * d, axis=-1))
    for i, f in enumerate(uniq.tolist()):
        lo = max(f - int(t_obs) + 2, 2)
        if f >= F or f < lo:
            continue
        v = size[lo - 2:f - 1][ok[lo - 2:f - 1]]  # frames lo .. f, every agent present at g, g-1, g-2
        if v.size:
            out[i, 0] = np.log(max(_median(v), SCENE_JITTER_FLOOR_M))
            out[i, 1] = np.log1p(v.size)
    return out[back.reshape(-1)]
