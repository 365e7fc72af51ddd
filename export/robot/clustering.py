"""Numpy-only clustering of the people in view: DBSCAN, the four cluster-validity indices, the
per-frame structure score and the context classes.

This module is shared by the training-data preparation and by the robot
runtime (Python 3.8, numpy 1.17).  It imports only numpy and the standard
library, uses Python 3.8 syntax and only numpy APIs that exist in 1.17.

Why hand-written: the robot runtime cannot depend on scikit-learn, so DBSCAN
and the cluster-validity indices are re-implemented here in numpy and tested
against scikit-learn (tests/test_features.py).

Definitions
-----------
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

cluster_frames(points, eps, min_samples)
    The batched path behind all of the above: (labels (B, n), indices
    (B, 5), score_sum (B,)) of B frames of n people each, points (B, n, d);
    frame b's values are those of dbscan, frame_indices and
    frame_structure on points[b] -- bitwise, whatever the other frames
    of the batch (every sum runs over one frame's own points, or over the
    cluster numbers in order, where padded clusters add exact zeros).
    DBSCAN there: core points joined by min-label propagation with pointer
    jumping (a core component is identified by its lowest core index),
    which gives sklearn's numbering and border rule above.
    grid_features and structure_scores batch the frames with the same
    number of people present, so a frame's values do not depend on which
    other frames are in a call (a whole scene offline, or the last few
    frames on the robot).

context_class(score)
    0 (chaotic) if score < CHAOTIC_BELOW, 2 (structured) if score >
    STRUCTURED_ABOVE, else 1 (mixed); exactly -0.5 and 0.5 are mixed.
    A scalar gives an int, an array gives an int64 array.
"""

import numpy as np

CONTEXT_CLASSES = ("chaotic", "mixed", "structured")  # class index 0, 1, 2
CHAOTIC_BELOW = -0.5
STRUCTURED_ABOVE = 0.5
DUNN_MAX = 100.0

_ISCLOSE_ATOL = 1e-8      # sklearn's isclose(x, 0) in davies_bouldin_score

_CHUNK_PAIRS = 1 << 18  # point pairs per batch of frames in cluster_frames (bounds its temporaries)


def _as_points(X):
    """float64 (n, d) array; (0, 0) for an empty input."""
    X = np.asarray(X, dtype=np.float64)
    if X.size == 0:
        return np.zeros((0, X.shape[-1] if X.ndim == 2 else 0), np.float64)
    if X.ndim == 1:
        X = X.reshape(-1, 1)
    return X


def _sq_dists(a, b):
    """Squared euclidean distances between the points a (..., d) and b
    (..., d), broadcast against each other, summed over d in order (as
    np.sum does for d < 8, so the same bits as the direct per-frame
    formula)."""
    sq = np.zeros(np.broadcast(a[..., 0], b[..., 0]).shape, np.float64)  # numpy >= 1.17 (no broadcast_shapes)
    for j in range(a.shape[-1]):
        diff = a[..., j] - b[..., j]
        sq += diff * diff
    return sq


def _pair_sq_dists(P):
    """(B, n, n) squared euclidean distances between the points of each
    frame of P (B, n, d)."""
    return _sq_dists(P[:, :, None, :], P[:, None, :, :])


# ---------------------------------------------------------------- DBSCAN


def check_dbscan(eps, min_samples):
    """eps as float; ValueError unless eps > 0 (eps = -1 would act as 1,
    being squared; NaN would make everyone noise) and min_samples >= 1."""
    eps = float(eps)
    if not eps > 0:
        raise ValueError("DBSCAN eps must be > 0, got {!r}".format(eps))
    if not min_samples >= 1:
        raise ValueError("DBSCAN min_samples must be >= 1, got {!r}".format(min_samples))
    return eps


def _batch_dbscan(sq, eps, min_samples):
    """(labels (B, n) int64, n_clusters (B,) int64) of B frames of n >= 1
    points from their squared distances sq (B, n, n); per frame the labels
    of ``dbscan`` (see the module docstring for the rule).

    Core points are joined by min-label propagation with pointer jumping:
    root[i] converges to the lowest core index of i's core component; a
    point's cluster is the lowest root among the cores within eps of it,
    and clusters are numbered in the order of their roots."""
    B, n = sq.shape[:2]
    eps = check_dbscan(eps, min_samples)
    neigh = sq <= eps * eps                               # (B, n, n)
    core = neigh.sum(axis=2) >= min_samples               # (B, n)
    link = neigh & core[:, :, None] & core[:, None, :]   # core-core within eps
    index = np.arange(n)
    rows = np.arange(B)[:, None]  # gathers by fancy indexing (np.take_along_axis costs more at these sizes)
    root = np.where(core, index[None, :], n)              # n: no core
    while True:
        new = np.where(link, root[:, None, :], n).min(axis=2)
        new = np.where(new < n, new[rows, np.minimum(new, n - 1)], n)
        if np.array_equal(new, root):
            break
        root = new
    reach = np.where(neigh & core[:, None, :], root[:, None, :], n).min(axis=2)
    is_root = core & (root == index[None, :])
    number = np.cumsum(is_root, axis=1) - 1               # cluster number of a root index
    labels = np.where(reach < n, number[rows, np.minimum(reach, n - 1)], -1)
    return labels.astype(np.int64), is_root.sum(axis=1).astype(np.int64)


def dbscan(X, eps, min_samples):
    """DBSCAN labels (n,) int64, -1 = noise; identical to
    sklearn.cluster.DBSCAN(eps=eps, min_samples=min_samples).fit(X).labels_
    """
    check_dbscan(eps, min_samples)
    X = _as_points(X)
    if X.shape[0] == 0:
        return np.full(0, -1, dtype=np.int64)
    return _batch_dbscan(_pair_sq_dists(X[None]), eps, min_samples)[0][0]


# ------------------------------------------------------ validity indices


def _batch_indices(P, sq, labels, n_clusters):
    """(indices (B, 4) float64 [silhouette, davies_bouldin,
    calinski_harabasz, dunn], silhouette samples (B, n) float64) of B
    frames: points P (B, n, d), their squared distances sq (B, n, n),
    labels (B, n) with clusters 0 .. n_clusters-1 and -1 = noise.

    The degenerate rule and the guards of the module docstring apply per
    frame.  Every sum runs over a frame's own n points, or over the cluster
    numbers in order, one addition after another (np.cumsum; padded
    clusters add exact zeros), so a frame's values do not depend on the
    other frames of the batch.  All clusters are handled at once as (B, K,
    ...) arrays (for a robot's single frame the per-cluster Python loops
    this replaced cost more than the arithmetic); each sum over points is
    along a contiguous last axis, the same elements in the same order."""
    B, n = P.shape[:2]
    K = int(n_clusters.max()) if B else 0
    indices = np.zeros((B, 4), np.float64)
    samples = np.zeros((B, n), np.float64)
    valid = labels >= 0
    m = valid.sum(axis=1).astype(np.float64)              # clustered points
    k = n_clusters.astype(np.float64)
    ok = (n_clusters >= 2) & (m > k)
    if not ok.any():
        return indices, samples
    D = np.sqrt(sq)
    Wk = (labels[:, None, :] == np.arange(K)[None, :, None]).astype(np.float64)   # (B, K, n) membership
    cnt = Wk.sum(axis=2)                                                         # (B, K)
    safe_cnt = np.maximum(cnt, 1.0)
    lab = np.maximum(labels, 0)

    # silhouette: a = mean distance within the own cluster, b = lowest mean distance to another
    sums = np.empty((B, n, K), np.float64)
    step = max(1, _CHUNK_PAIRS // max(1, B * n * n))  # clusters per product (bounds the (B, n, k, n) temporary)
    for lo in range(0, K, step):
        sums[:, :, lo:lo + step] = (D[:, :, None, :] * Wk[:, None, lo:lo + step, :]).sum(axis=3)
    rows = np.arange(B)[:, None]  # gathers by fancy indexing: np.take_along_axis's index building costs more here
    own_sum = sums[rows, np.arange(n)[None, :], lab]
    own_cnt = cnt[rows, lab] - 1.0
    other = (cnt[:, None, :] > 0) & (np.arange(K)[None, None, :] != lab[:, :, None])
    b = np.where(other, sums / safe_cnt[:, None, :], np.inf).min(axis=2)
    a = np.where(own_cnt > 0, own_sum / np.maximum(own_cnt, 1.0), 0.0)
    denom = np.maximum(a, b)
    good = valid & ok[:, None] & (own_cnt > 0) & (denom > 0) & np.isfinite(b)
    samples = np.where(good, (b - a) / np.where(good, denom, 1.0), 0.0)
    indices[:, 0] = samples.sum(axis=1) / np.maximum(m, 1.0)

    # Davies-Bouldin: S = mean distance to the own centroid, centroid distances
    Pt = np.ascontiguousarray(np.transpose(P, (0, 2, 1)))             # (B, d, n)
    cent = (Pt[:, None, :, :] * Wk[:, :, None, :]).sum(axis=3) / safe_cnt[:, :, None]  # (B, K, d)
    to_cent = _sq_dists(P[:, None, :, :], cent[:, :, None, :])       # (B, K, n) squared
    S = (np.sqrt(to_cent) * Wk).sum(axis=2) / safe_cnt               # (B, K)
    cd = np.sqrt(_pair_sq_dists(cent))                                # (B, K, K)
    real = np.arange(K)[None, :] < n_clusters[:, None]               # (B, K)
    pair = real[:, :, None] & real[:, None, :]
    s_small = np.all(~real | (np.abs(S) <= _ISCLOSE_ATOL), axis=1)
    c_small = np.all(~pair | (np.abs(cd) <= _ISCLOSE_ATOL), axis=(1, 2))
    ratio = (S[:, :, None] + S[:, None, :]) / np.where(cd == 0, np.inf, cd)
    worst = np.where(pair, ratio, 0.0).max(axis=2)                    # (B, K)
    total = np.cumsum(worst, axis=1)[:, -1]  # in cluster order, one addition after another (K >= 2 here)
    indices[:, 1] = np.where(s_small | c_small, 0.0, total / np.maximum(k, 1.0))

    # Calinski-Harabasz: between / within dispersion
    mean = (Pt * valid[:, None, :]).sum(axis=2) / np.maximum(m, 1.0)[:, None]   # (B, d)
    between = cnt * _sq_dists(cent, mean[:, None, :])                 # (B, K)
    within_k = (to_cent * Wk).sum(axis=2)                             # (B, K)
    extra = np.cumsum(between, axis=1)[:, -1]
    intra = np.cumsum(within_k, axis=1)[:, -1]
    zero_w = intra == 0.0
    within = np.where(ok & ~zero_w, intra * (k - 1.0), 1.0)
    indices[:, 2] = np.where(zero_w, 1.0, extra * (m - k) / within)

    # Dunn: smallest inter-cluster distance / largest cluster diameter
    both = valid[:, :, None] & valid[:, None, :]
    same = labels[:, :, None] == labels[:, None, :]
    diam = np.where(both & same, D, -np.inf).max(axis=(1, 2))
    gap = np.where(both & ~same, D, np.inf).min(axis=(1, 2))
    ratio_dunn = np.clip(gap / np.where(diam > 0, diam, 1.0), 0.0, DUNN_MAX)
    indices[:, 3] = np.where(diam == 0, DUNN_MAX, ratio_dunn)

    indices = np.where(ok[:, None] & np.isfinite(indices), indices, 0.0)
    samples = np.where(np.isfinite(samples), samples, 0.0)
    return indices, samples


def _encoded(X, labels):
    """(points (1, n, d), sq (1, n, n), labels (1, n) re-encoded 0..k-1 in
    sorted order with -1 kept, k (1,)) of one frame, or None if empty."""
    X = _as_points(X)
    labels = np.asarray(labels).reshape(-1)
    if X.shape[0] == 0 or labels.shape[0] == 0:
        return None
    keep = labels >= 0
    uniq, enc = np.unique(labels[keep], return_inverse=True)
    lab = np.full(labels.shape[0], -1, np.int64)
    lab[keep] = enc.reshape(-1)
    return X[None], _pair_sq_dists(X[None]), lab[None], np.array([uniq.shape[0]], np.int64)


def _index(X, labels, column):
    frame = _encoded(X, labels)
    if frame is None:
        return 0.0
    return float(_batch_indices(*frame)[0][0, column])


def silhouette_samples(X, labels):
    """(n,) float64 per-point silhouette of the non-noise points (values of
    sklearn.metrics.silhouette_samples on X[labels >= 0]; singleton cluster
    -> 0), 0.0 for noise points; all zeros under the degenerate rule."""
    labels = np.asarray(labels).reshape(-1)
    frame = _encoded(X, labels)
    if frame is None:
        return np.zeros(labels.shape[0], np.float64)
    return _batch_indices(*frame)[1][0]


def silhouette(X, labels):
    """sklearn.metrics.silhouette_score on the non-noise points (0.0 under
    the degenerate rule)."""
    return _index(X, labels, 0)


def davies_bouldin(X, labels):
    """sklearn.metrics.davies_bouldin_score on the non-noise points (0.0
    under the degenerate rule)."""
    return _index(X, labels, 1)


def calinski_harabasz(X, labels):
    """sklearn.metrics.calinski_harabasz_score on the non-noise points (0.0
    under the degenerate rule; 1.0 when the within dispersion is 0)."""
    return _index(X, labels, 2)


def dunn(X, labels):
    """Textbook Dunn index on the non-noise points: min distance between
    points of different clusters / max cluster diameter; DUNN_MAX if the
    max diameter is 0; clipped to DUNN_MAX; 0.0 under the degenerate rule."""
    return _index(X, labels, 3)


# -------------------------------------------------------- frame features


def clustering_points(xy, vel, vel_weight_s):
    """(n, 4) [x, y, w*vx, w*vy] with w = vel_weight_s seconds; with
    vel_weight_s == 0, the (n, 2) positions only."""
    xy = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if vel_weight_s == 0:
        return xy.copy()
    vel = np.asarray(vel, dtype=np.float64).reshape(-1, 2)
    return np.concatenate([xy, float(vel_weight_s) * vel], axis=1)


def cluster_frames(points, eps, min_samples):
    """DBSCAN and every cluster index of B frames of n people at once.

    points: (B, n, d) float, the clustering points of each frame (e.g.
    clustering_points of its people).  Returns (labels (B, n) int64,
    indices (B, 5) float64 [n_clusters, silhouette, davies_bouldin,
    calinski_harabasz, dunn], score_sum (B,) float64 of frame_structure);
    frame b's values are those of dbscan / frame_indices / frame_structure
    on points[b], bitwise, whatever the other frames."""
    check_dbscan(eps, min_samples)
    P = np.asarray(points, dtype=np.float64)
    B, n = P.shape[:2]
    labels = np.full((B, n), -1, np.int64)
    indices = np.zeros((B, 5), np.float64)
    score_sum = np.zeros(B, np.float64)
    if n == 0:
        return labels, indices, score_sum
    step = max(1, _CHUNK_PAIRS // (n * n))
    for lo in range(0, B, step):
        Pc = P[lo:lo + step]
        sq = _pair_sq_dists(Pc)
        lab, k = _batch_dbscan(sq, eps, min_samples)
        idx, samples = _batch_indices(Pc, sq, lab, k)
        labels[lo:lo + step] = lab
        indices[lo:lo + step, 0] = k
        indices[lo:lo + step, 1:] = idx
        # structure: -1 per noise point; silhouette samples with >= 2 clusters; +1 with one cluster
        values = np.where(lab >= 0, np.where(k[:, None] >= 2, samples, 1.0), -1.0)
        score_sum[lo:lo + step] = values.sum(axis=1)
    return labels, indices, score_sum


def frame_indices(xy, vel, eps, min_samples, vel_weight_s):
    """float64 [n_clusters, silhouette, davies_bouldin, calinski_harabasz,
    dunn] of the people present in one frame (DBSCAN on clustering_points,
    then the indices with the degenerate rule)."""
    P = clustering_points(xy, vel, vel_weight_s)
    return cluster_frames(P[None], eps, min_samples)[1][0]


def frame_structure(xy, vel, eps, min_samples, vel_weight_s):
    """(score_sum, n_people) for one frame: per person -1 if noise; with >= 2
    clusters its silhouette sample; with exactly 1 cluster +1."""
    P = clustering_points(xy, vel, vel_weight_s)
    if P.shape[0] == 0:
        return 0.0, 0
    return float(cluster_frames(P[None], eps, min_samples)[2][0]), int(P.shape[0])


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
