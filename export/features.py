"""Numpy-only context features of a crowd: DBSCAN, cluster-validity indices,
per-agent motion features and the scene structure score.

This module is shared by the training-data preparation and by the robot
runtime (Python 3.8, numpy 1.17).  It imports only numpy and the standard
library, uses Python 3.8 syntax and only numpy APIs that exist in 1.17.

Why hand-written: the robot runtime cannot depend on scikit-learn, so DBSCAN
and the cluster-validity indices are re-implemented here in numpy and tested
against scikit-learn (tests/test_features.py).

Definitions
-----------
FEATURE_NAMES
    The 10 columns of ``grid_features``: dx, dy, speed, cos_heading,
    sin_heading (per agent) and n_clusters, silhouette, davies_bouldin,
    log1p_calinski_harabasz, dunn (per frame, the same for every agent
    present).  Calinski-Harabasz enters as log1p(CH): CH is unbounded (it
    reaches 1e12 and more when a cluster is a near-duplicated point) and
    would swamp the standardisation of the model inputs.
CONTEXT_CLASSES
    ("chaotic", "mixed", "structured"), class index 0, 1, 2.
CHAOTIC_BELOW, STRUCTURED_ABOVE
    The thesis thresholds -0.5 and 0.5 on the structure score.
DUNN_MAX
    Upper clip (100.0) of the Dunn index; also its value when the largest
    cluster diameter is 0.

dbscan(X, eps, min_samples)
    Same labels as ``sklearn.cluster.DBSCAN(eps, min_samples).fit(X).labels_``
    (euclidean).  The neighbourhood of a point is every point at euclidean
    distance <= eps, the point itself included (compared as squared distance
    <= eps**2, as sklearn's neighbour search does).  A point is core if its
    neighbourhood has >= min_samples points.  Clusters are the connected
    components of core points (core-core within eps), numbered 0, 1, ... in
    the order of their lowest-index core point (sklearn's loop over i and
    depth-first expansion).  A border (non-core) point within eps of cores of
    several clusters gets the lowest-numbered of them (the one that reaches
    it first in sklearn's loop).  Everything else is noise, label -1.
    n = 0 gives an empty int64 array.

Cluster-validity indices (silhouette, davies_bouldin, calinski_harabasz, dunn)
    Degenerate rule: noise points (label -1) are excluded from all four
    indices.  If fewer than 2 clusters remain, or the number of non-noise
    points is not larger than the number of clusters, all four indices are
    0.0 (and ``silhouette_samples`` is all zeros).  Otherwise:

    silhouette
        ``sklearn.metrics.silhouette_score`` on the non-noise points: mean of
        s_i = (b_i - a_i) / max(a_i, b_i), a_i = mean distance to the other
        points of its own cluster, b_i = lowest mean distance to the points
        of another cluster; s_i = 0 for a point of a singleton cluster and
        whenever max(a_i, b_i) = 0 (sklearn's nan -> 0).
    silhouette_samples
        (n,) float64, the s_i above for non-noise points, 0.0 for noise.
    davies_bouldin
        ``sklearn.metrics.davies_bouldin_score`` on the non-noise points:
        mean over clusters i of max_j (S_i + S_j) / d(c_i, c_j), S_i = mean
        distance of cluster i's points to its centroid c_i.  As in sklearn:
        0.0 if every S_i is close to 0 (|S_i| <= 1e-8) or every centroid
        distance is close to 0 (<= 1e-8); a centroid distance exactly 0
        counts as infinite (its ratio is 0).  Distances here are computed
        directly; sklearn uses sqrt(|x|^2 - 2 x.c + |c|^2), which gives a
        singleton cluster a rounding-noise S_i of ~1e-7 instead of the exact
        0 used here, so with singleton clusters the two agree to ~1e-7
        only (to ~1e-10 relative otherwise).
    calinski_harabasz
        ``sklearn.metrics.calinski_harabasz_score`` on the non-noise points:
        [B / (k - 1)] / [W / (n - k)], B = sum_k n_k |c_k - c|^2,
        W = sum of squared distances to the own centroid.  As in sklearn:
        exactly 1.0 when W == 0.0 (e.g. every cluster is one duplicated
        point).  Note that W can be tiny but nonzero from rounding (a
        duplicated point whose mean is not exactly representable), which
        gives a huge (finite) value, exactly as sklearn does.
    dunn
        Textbook Dunn index on the non-noise points: smallest distance
        between two points of different clusters divided by the largest
        cluster diameter (largest distance between two points of the same
        cluster).  DUNN_MAX if the largest diameter is 0; clipped to
        [0, DUNN_MAX].
    Never NaN, never inf, never an exception (n = 0, n = 1, duplicated
    points included); any non-finite value is replaced by 0.0 as a last
    guard (which does not happen for finite inputs in practice).

clustering_points(xy, vel, vel_weight_s)
    (n, 4) [x, y, w*vx, w*vy] with w = vel_weight_s seconds (a velocity in
    m/s times w is a distance in m); vel_weight_s == 0 gives the (n, 2)
    positions only.

frame_indices(xy, vel, eps, min_samples, vel_weight_s)
    float64 [n_clusters, silhouette, davies_bouldin, calinski_harabasz,
    dunn] of the people of one frame: DBSCAN on clustering_points, then the
    indices with the degenerate rule.  n_clusters does not count noise.
    n = 0 gives all zeros.

frame_structure(xy, vel, eps, min_samples, vel_weight_s)
    (score_sum, n_people) of one frame.  Per-person value: -1 for a DBSCAN
    noise point; with >= 2 clusters, the person's silhouette sample (see
    silhouette_samples, including its degenerate rule); with exactly 1
    cluster, +1 for each clustered person.  score_sum is the sum of the
    values.  n = 0 gives (0.0, 0).

context_class(score)
    0 (chaotic) if score < CHAOTIC_BELOW, 2 (structured) if score >
    STRUCTURED_ABOVE, else 1 (mixed); exactly -0.5 and 0.5 are mixed.
    A scalar gives an int, an array gives an int64 array.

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
"""

import numpy as np

FEATURE_NAMES = ("dx", "dy", "speed", "cos_heading", "sin_heading",
                 "n_clusters", "silhouette", "davies_bouldin",
                 "log1p_calinski_harabasz", "dunn")
CONTEXT_CLASSES = ("chaotic", "mixed", "structured")  # class index 0, 1, 2
CHAOTIC_BELOW = -0.5
STRUCTURED_ABOVE = 0.5
DUNN_MAX = 100.0

_HEADING_MIN_DISP = 1e-9  # metres
_ISCLOSE_ATOL = 1e-8      # sklearn's isclose(x, 0) in davies_bouldin_score


def _as_points(X):
    """float64 (n, d) array; (0, 0) for an empty input."""
    X = np.asarray(X, dtype=np.float64)
    if X.size == 0:
        return np.zeros((0, X.shape[-1] if X.ndim == 2 else 0), np.float64)
    if X.ndim == 1:
        X = X.reshape(-1, 1)
    return X


def _sq_dists(X):
    """(n, n) squared euclidean distances, computed directly."""
    diff = X[:, None, :] - X[None, :, :]
    return np.sum(diff * diff, axis=-1)


def _dists(X):
    return np.sqrt(_sq_dists(X))


# ---------------------------------------------------------------- DBSCAN


def dbscan(X, eps, min_samples):
    """DBSCAN labels (n,) int64, -1 = noise; identical to
    sklearn.cluster.DBSCAN(eps=eps, min_samples=min_samples).fit(X).labels_
    """
    X = _as_points(X)
    n = X.shape[0]
    labels = np.full(n, -1, dtype=np.int64)
    if n == 0:
        return labels
    neigh = _sq_dists(X) <= float(eps) * float(eps)
    is_core = neigh.sum(axis=1) >= min_samples
    neighbourhoods = [np.flatnonzero(row) for row in neigh]
    # Same loop as sklearn's dbscan_inner: a new cluster at each unlabelled
    # core point, expanded depth-first through core points.
    label_num = 0
    for start in range(n):
        if labels[start] != -1 or not is_core[start]:
            continue
        stack = [start]
        while stack:
            i = stack.pop()
            if labels[i] != -1:
                continue
            labels[i] = label_num
            if is_core[i]:
                for j in neighbourhoods[i]:
                    if labels[j] == -1:
                        stack.append(j)
        label_num += 1
    return labels


# ------------------------------------------------------ validity indices


def _clustered(X, labels):
    """(X of non-noise points, labels re-encoded 0..k-1 in sorted order, k),
    or None when the degenerate rule applies (k < 2 or n_points <= k)."""
    X = _as_points(X)
    labels = np.asarray(labels).reshape(-1)
    if X.shape[0] == 0 or labels.shape[0] == 0:
        return None
    keep = labels >= 0
    Xc = X[keep]
    if Xc.shape[0] == 0:
        return None
    uniq, enc = np.unique(labels[keep], return_inverse=True)
    k = uniq.shape[0]
    if k < 2 or Xc.shape[0] <= k:
        return None
    return Xc, enc.reshape(-1).astype(np.int64), k


def _finite(value):
    value = float(value)
    if not np.isfinite(value):
        return 0.0
    return value


def _silhouette_values(Xc, enc, k):
    D = _dists(Xc)
    onehot = np.zeros((Xc.shape[0], k), np.float64)
    onehot[np.arange(Xc.shape[0]), enc] = 1.0
    freqs = onehot.sum(axis=0)
    cluster_sums = D.dot(onehot)                      # (m, k)
    rows = np.arange(Xc.shape[0])
    own_sum = cluster_sums[rows, enc]
    own_count = freqs[enc] - 1.0
    other = cluster_sums / freqs[None, :]
    other[rows, enc] = np.inf
    b = other.min(axis=1)
    s = np.zeros(Xc.shape[0], np.float64)
    ok = own_count > 0
    a = np.zeros(Xc.shape[0], np.float64)
    a[ok] = own_sum[ok] / own_count[ok]
    denom = np.maximum(a, b)
    ok = ok & (denom > 0)
    s[ok] = (b[ok] - a[ok]) / denom[ok]
    return s


def silhouette_samples(X, labels):
    """(n,) float64 per-point silhouette of the non-noise points (values of
    sklearn.metrics.silhouette_samples on X[labels >= 0]; singleton cluster
    -> 0), 0.0 for noise points; all zeros under the degenerate rule."""
    labels = np.asarray(labels).reshape(-1)
    out = np.zeros(labels.shape[0], np.float64)
    c = _clustered(X, labels)
    if c is None:
        return out
    s = _silhouette_values(*c)
    s[~np.isfinite(s)] = 0.0
    out[labels >= 0] = s
    return out


def silhouette(X, labels):
    """sklearn.metrics.silhouette_score on the non-noise points (0.0 under
    the degenerate rule)."""
    c = _clustered(X, labels)
    if c is None:
        return 0.0
    return _finite(np.mean(_silhouette_values(*c)))


def davies_bouldin(X, labels):
    """sklearn.metrics.davies_bouldin_score on the non-noise points (0.0
    under the degenerate rule)."""
    c = _clustered(X, labels)
    if c is None:
        return 0.0
    Xc, enc, k = c
    intra = np.zeros(k, np.float64)
    centroids = np.zeros((k, Xc.shape[1]), np.float64)
    for j in range(k):
        pts = Xc[enc == j]
        centroid = pts.mean(axis=0)
        centroids[j] = centroid
        diff = pts - centroid[None, :]
        intra[j] = np.mean(np.sqrt(np.sum(diff * diff, axis=1)))
    cdist = _dists(centroids)
    np.fill_diagonal(cdist, 0.0)
    if np.all(np.abs(intra) <= _ISCLOSE_ATOL) or \
            np.all(np.abs(cdist) <= _ISCLOSE_ATOL):
        return 0.0
    cdist[cdist == 0] = np.inf
    combined = intra[:, None] + intra[None, :]
    scores = np.max(combined / cdist, axis=1)
    return _finite(np.mean(scores))


def calinski_harabasz(X, labels):
    """sklearn.metrics.calinski_harabasz_score on the non-noise points (0.0
    under the degenerate rule; 1.0 when the within dispersion is 0)."""
    c = _clustered(X, labels)
    if c is None:
        return 0.0
    Xc, enc, k = c
    n = Xc.shape[0]
    extra = 0.0
    intra = 0.0
    mean = Xc.mean(axis=0)
    for j in range(k):
        pts = Xc[enc == j]
        mean_j = pts.mean(axis=0)
        extra += pts.shape[0] * np.sum((mean_j - mean) ** 2)
        intra += np.sum((pts - mean_j) ** 2)
    if intra == 0.0:
        return 1.0
    return _finite(extra * (n - k) / (intra * (k - 1.0)))


def dunn(X, labels):
    """Textbook Dunn index on the non-noise points: min distance between
    points of different clusters / max cluster diameter; DUNN_MAX if the
    max diameter is 0; clipped to DUNN_MAX; 0.0 under the degenerate rule."""
    c = _clustered(X, labels)
    if c is None:
        return 0.0
    Xc, enc, _ = c
    D = _dists(Xc)
    same = enc[:, None] == enc[None, :]
    max_diam = float(np.max(D[same]))
    min_inter = float(np.min(D[~same]))
    if max_diam == 0.0:
        return DUNN_MAX
    value = _finite(min_inter / max_diam)
    return float(min(max(value, 0.0), DUNN_MAX))


# -------------------------------------------------------- frame features


def clustering_points(xy, vel, vel_weight_s):
    """(n, 4) [x, y, w*vx, w*vy] with w = vel_weight_s seconds; with
    vel_weight_s == 0, the (n, 2) positions only."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if vel_weight_s == 0:
        return xy.copy()
    vel = np.asarray(vel, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([xy, float(vel_weight_s) * vel], axis=1)


def frame_indices(xy, vel, eps, min_samples, vel_weight_s):
    """float64 [n_clusters, silhouette, davies_bouldin, calinski_harabasz,
    dunn] of the people present in one frame (DBSCAN on clustering_points,
    then the indices with the degenerate rule)."""
    P = clustering_points(xy, vel, vel_weight_s)
    out = np.zeros(5, np.float64)
    if P.shape[0] == 0:
        return out
    labels = dbscan(P, eps, min_samples)
    out[0] = float(np.unique(labels[labels >= 0]).shape[0])
    out[1] = silhouette(P, labels)
    out[2] = davies_bouldin(P, labels)
    out[3] = calinski_harabasz(P, labels)
    out[4] = dunn(P, labels)
    return out


def frame_structure(xy, vel, eps, min_samples, vel_weight_s):
    """(score_sum, n_people) for one frame: per person -1 if noise; with >= 2
    clusters its silhouette sample; with exactly 1 cluster +1."""
    P = clustering_points(xy, vel, vel_weight_s)
    n = P.shape[0]
    if n == 0:
        return 0.0, 0
    labels = dbscan(P, eps, min_samples)
    clustered = labels >= 0
    n_clusters = np.unique(labels[clustered]).shape[0]
    values = np.full(n, -1.0)
    if n_clusters >= 2:
        values[clustered] = silhouette_samples(P, labels)[clustered]
    elif n_clusters == 1:
        values[clustered] = 1.0
    return float(np.sum(values)), int(n)


def context_class(score):
    """0 chaotic if score < -0.5, 2 structured if score > 0.5, else 1
    mixed; int for a scalar, int64 array for an array."""
    s = np.asarray(score, dtype=np.float64)
    cls = np.where(s < CHAOTIC_BELOW, 0,
                   np.where(s > STRUCTURED_ABOVE, 2, 1)).astype(np.int64)
    if cls.ndim == 0:
        return int(cls)
    return cls


# --------------------------------------------------------- grid features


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


def grid_features(xy, mask, dt, eps, min_samples, vel_weight_s, cache=None,
                  from_frame=0):
    """(F, A, 10) float32 features (columns FEATURE_NAMES) of every agent at
    every frame of one scene; zeros where mask is False; backward
    differences only.  Cluster indices for frames >= from_frame, reused
    from `cache` (a dict kept by the caller) where a frame's inputs are
    bitwise those of a cached frame."""
    disp, safe, mask = _backward_displacements(xy, mask)
    F, A = mask.shape
    out = np.zeros((F, A, len(FEATURE_NAMES)), np.float64)
    norm = np.sqrt(np.sum(disp * disp, axis=-1))
    moving = norm > _HEADING_MIN_DISP
    out[..., 0] = disp[..., 0]
    out[..., 1] = disp[..., 1]
    out[..., 2] = norm / dt
    safe_norm = np.where(moving, norm, 1.0)
    out[..., 3] = np.where(moving, disp[..., 0] / safe_norm, 0.0)
    out[..., 4] = np.where(moving, disp[..., 1] / safe_norm, 0.0)
    vel = disp / dt
    for f in range(max(int(from_frame), 0), F):
        present = mask[f]
        if not np.any(present):
            continue
        pts, pvel = safe[f][present], vel[f][present]
        key = idx = None
        if cache is not None:
            key = (pts.tobytes(), pvel.tobytes())
            idx = cache.pop(key, None)
        if idx is None:
            idx = frame_indices(pts, pvel, eps, min_samples, vel_weight_s)
            idx[3] = np.log1p(idx[3])  # unbounded index -> log scale (see FEATURE_NAMES)
        if cache is not None:
            cache[key] = idx  # (re)inserted last: least recently used first
        out[f, present, 5:] = idx[None, :]
    out[~mask] = 0.0
    return out.astype(np.float32)


def structure_scores(xy, mask, dt, eps, min_samples, vel_weight_s):
    """(score_sum (F,) float64, n_people (F,) int64) of frame_structure at
    every frame, with grid_features' backward-difference velocities."""
    disp, safe, mask = _backward_displacements(xy, mask)
    F = mask.shape[0]
    sums = np.zeros(F, np.float64)
    counts = np.zeros(F, np.int64)
    vel = disp / dt
    for f in range(F):
        present = mask[f]
        s, n = frame_structure(safe[f][present], vel[f][present],
                               eps, min_samples, vel_weight_s)
        sums[f] = s
        counts[f] = n
    return sums, counts


def window_structure_score(xy, mask, dt, eps, min_samples, vel_weight_s):
    """Structure score of a block of frames: sum of per-frame score sums /
    total people-frames, in [-1, 1]; 0.0 if there are no people."""
    sums, counts = structure_scores(xy, mask, dt, eps, min_samples,
                                    vel_weight_s)
    total = int(np.sum(counts))
    if total == 0:
        return 0.0
    return float(np.sum(sums) / total)
