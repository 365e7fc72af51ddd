"""Tests of export/robot/features.py: the numpy re-implementations against
scikit-learn, hand-computed cases, degenerate rules and the grid features."""

from pathlib import Path

import numpy as np
import pytest
from _util import import_roots
from sklearn import metrics
from sklearn.cluster import DBSCAN

from export.robot import clustering
from export.robot import features as ft

FEATURES_PATH = Path(__file__).resolve().parents[1] / "export" / "robot" / "features.py"


# ------------------------------------------------------------- helpers


def _random_points(rng, n, dim):
    """Blobs plus uniform background, sometimes with duplicated rows."""
    n_blobs = int(rng.randint(1, 4))
    centres = rng.uniform(-3.0, 3.0, size=(n_blobs, dim))
    which = rng.randint(0, n_blobs, size=n)
    spread = rng.uniform(0.1, 0.6)
    X = centres[which] + spread * rng.randn(n, dim)
    n_bg = n // 4
    if n_bg:
        X[:n_bg] = rng.uniform(-4.0, 4.0, size=(n_bg, dim))
    if n >= 4 and rng.rand() < 0.4:
        k = int(rng.randint(1, n // 2 + 1))
        src = rng.randint(0, n, size=k)
        dst = rng.randint(0, n, size=k)
        X[dst] = X[src]
    return X


def _sk_labels(X, eps, min_samples):
    return DBSCAN(eps=eps, min_samples=min_samples).fit(X).labels_


def _random_clustering(rng, n, dim, k):
    """Points of k blobs, cluster labels 0..k-1 (each used), some -1."""
    centres = rng.uniform(-5.0, 5.0, size=(k, dim))
    labels = np.concatenate([np.arange(k), rng.randint(0, k, size=n - k)])
    rng.shuffle(labels)
    X = centres[labels] + rng.uniform(0.2, 2.0) * rng.randn(n, dim)
    noise = rng.rand(n) < 0.15
    # keep every cluster non-empty after the noise labelling
    for j in range(k):
        if np.all(noise[labels == j]):
            noise[np.flatnonzero(labels == j)[0]] = False
    labels = labels.copy()
    labels[noise] = -1
    if rng.rand() < 0.5:  # non-contiguous label values
        labels = np.where(labels >= 0, 3 * labels + 2, -1)
    return X, labels


# --------------------------------------------------------------- DBSCAN


@pytest.mark.parametrize("dim", [2, 4])
def test_dbscan_matches_sklearn_random(dim):
    rng = np.random.RandomState(1234 + dim)
    n_compared = 0
    for n in [1, 2, 3, 5, 8, 13, 21, 40, 70, 100]:
        for _ in range(3):
            X = _random_points(rng, n, dim)
            for eps in [0.05, 0.3, 0.7, 1.5]:
                for min_samples in [1, 2, 3, 5]:
                    ours = clustering.dbscan(X, eps, min_samples)
                    ref = _sk_labels(X, eps, min_samples)
                    assert ours.dtype == np.int64
                    np.testing.assert_array_equal(ours, ref)
                    n_compared += 1
    assert n_compared == 10 * 3 * 4 * 4


def test_dbscan_shared_border_point():
    # Cores of cluster A at x = 0, 0.1, 0.2 and of B at x = 1.8, 1.9, 2.0;
    # the point at x = 1.0 is within eps = 0.85 of A's 0.2 and B's 1.8 but
    # has only 3 neighbours (itself, 0.2, 1.8) < min_samples = 4: a border
    # point shared by both clusters.  It goes to the cluster reached first.
    a = [[0.0, 0.0], [0.1, 0.0], [0.2, 0.0]]
    b = [[1.8, 0.0], [1.9, 0.0], [2.0, 0.0]]
    border = [[1.0, 0.0]]
    for order in (a + border + b, b + border + a, border + a + b,
                  border + b + a, a + b + border):
        X = np.array(order)
        ours = clustering.dbscan(X, 0.85, 4)
        np.testing.assert_array_equal(ours, _sk_labels(X, 0.85, 4))
        i_border = order.index(border[0])
        assert ours[i_border] == 0          # the lowest-numbered cluster
        assert sorted(set(ours.tolist())) == [0, 1]


def test_dbscan_shared_border_random():
    # Many small sets where border points touch several clusters.
    rng = np.random.RandomState(7)
    for _ in range(60):
        k = rng.randint(2, 5)
        centres = rng.uniform(0.0, 3.0, size=(k, 2))
        X = np.concatenate([c + 0.15 * rng.randn(4, 2) for c in centres]
                           + [rng.uniform(0.0, 3.0, size=(6, 2))])
        rng.shuffle(X)
        for eps, ms in [(0.5, 4), (0.8, 5), (0.4, 3)]:
            np.testing.assert_array_equal(clustering.dbscan(X, eps, ms),
                                          _sk_labels(X, eps, ms))


def test_dbscan_duplicates_and_lattice():
    X = np.array([[0.0, 0.0]] * 3 + [[5.0, 5.0]] * 2 + [[1.0, 0.0]])
    for eps, ms in [(0.5, 2), (0.5, 3), (1.0, 3), (1.0, 4), (1e-9, 2), (1e-9, 3)]:
        np.testing.assert_array_equal(clustering.dbscan(X, eps, ms),
                                      _sk_labels(X, eps, ms))
    # integer lattice: many distances exactly equal to eps = 1
    g = np.array([[i, j] for i in range(4) for j in range(3)], float)
    for ms in [1, 2, 3, 4, 5, 6]:
        np.testing.assert_array_equal(clustering.dbscan(g, 1.0, ms),
                                      _sk_labels(g, 1.0, ms))
    np.testing.assert_array_equal(clustering.dbscan(g, 1.0, 5)[[0, 5]], [-1, 0])


def test_dbscan_small_and_empty():
    out = clustering.dbscan(np.zeros((0, 2)), 0.5, 2)
    assert out.shape == (0,) and out.dtype == np.int64
    np.testing.assert_array_equal(clustering.dbscan([[1.0, 2.0]], 0.5, 1), [0])
    np.testing.assert_array_equal(clustering.dbscan([[1.0, 2.0]], 0.5, 2), [-1])
    far = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    np.testing.assert_array_equal(clustering.dbscan(far, 1.0, 2), [-1, -1, -1])
    np.testing.assert_array_equal(clustering.dbscan(far, 1.0, 1), [0, 1, 2])


# ------------------------------------------------ indices vs scikit-learn


def test_indices_match_sklearn_random():
    rng = np.random.RandomState(99)
    n_compared = 0
    n_singleton = 0
    for _ in range(80):
        dim = 2 if rng.rand() < 0.5 else 4
        k = int(rng.randint(2, 6))
        n = int(rng.randint(k + 2, 40))
        X, labels = _random_clustering(rng, n, dim, k)
        keep = labels >= 0
        Xk, lk = X[keep], labels[keep]
        if not 1 < len(np.unique(lk)) < len(lk):
            continue
        np.testing.assert_allclose(clustering.silhouette(X, labels),
                                   metrics.silhouette_score(Xk, lk),
                                   rtol=1e-10, atol=1e-12)
        # sklearn measures point-to-centroid distances as
        # sqrt(|x|^2 - 2 x.c + |c|^2): for a singleton cluster (x == c)
        # this is sqrt(rounding) ~ 1e-7 instead of 0, so DB agrees only to
        # ~1e-7 there; ours uses the exact 0 (see the module docstring).
        singleton = np.any(np.unique(lk, return_counts=True)[1] == 1)
        np.testing.assert_allclose(clustering.davies_bouldin(X, labels),
                                   metrics.davies_bouldin_score(Xk, lk),
                                   rtol=1e-10, atol=1e-6 if singleton else 0)
        n_singleton += int(singleton)
        np.testing.assert_allclose(clustering.calinski_harabasz(X, labels),
                                   metrics.calinski_harabasz_score(Xk, lk),
                                   rtol=1e-10)
        samples = clustering.silhouette_samples(X, labels)
        assert samples.shape == (n,)
        np.testing.assert_array_equal(samples[~keep], 0.0)
        np.testing.assert_allclose(samples[keep],
                                   metrics.silhouette_samples(Xk, lk),
                                   rtol=1e-10, atol=1e-12)
        n_compared += 1
    assert n_compared >= 70
    assert 0 < n_singleton < n_compared - 40   # both kinds were compared


def test_indices_singleton_cluster_matches_sklearn():
    # a singleton cluster has silhouette 0 in sklearn
    X = np.array([[0.0, 0.0], [0.5, 0.0], [0.0, 0.4], [6.0, 6.0],
                  [3.0, -2.0], [3.2, -2.1]])
    labels = np.array([0, 0, 0, 1, 2, 2])
    samples = clustering.silhouette_samples(X, labels)
    assert samples[3] == 0.0
    np.testing.assert_allclose(samples, metrics.silhouette_samples(X, labels),
                               rtol=1e-10)
    np.testing.assert_allclose(clustering.silhouette(X, labels),
                               metrics.silhouette_score(X, labels), rtol=1e-10)
    # DB: sklearn's singleton scatter is 0 only up to its sqrt(rounding)
    # ~ 1e-7 (see test_indices_match_sklearn_random); ours is exactly 0,
    # checked below against the definition with exact distances
    np.testing.assert_allclose(clustering.davies_bouldin(X, labels),
                               metrics.davies_bouldin_score(X, labels),
                               rtol=1e-10, atol=1e-6)
    cents = np.array([X[:3].mean(0), X[3], X[4:].mean(0)])
    S = np.array([np.linalg.norm(X[:3] - cents[0], axis=1).mean(), 0.0,
                  np.linalg.norm(X[4:] - cents[2], axis=1).mean()])
    R = [max((S[i] + S[j]) / np.linalg.norm(cents[i] - cents[j])
             for j in range(3) if j != i) for i in range(3)]
    assert clustering.davies_bouldin(X, labels) == pytest.approx(np.mean(R),
                                                         rel=1e-12)
    np.testing.assert_allclose(clustering.calinski_harabasz(X, labels),
                               metrics.calinski_harabasz_score(X, labels),
                               rtol=1e-10)


def test_frame_indices_match_sklearn_pipeline():
    rng = np.random.RandomState(5)
    for _ in range(25):
        n = int(rng.randint(3, 30))
        xy = _random_points(rng, n, 2)
        vel = rng.randn(n, 2)
        for w in [0.0, 0.5]:
            P = clustering.clustering_points(xy, vel, w)
            lab = _sk_labels(P, 0.6, 3)
            keep = lab >= 0
            k = len(np.unique(lab[keep]))
            got = clustering.frame_indices(xy, vel, 0.6, 3, w)
            assert got.dtype == np.float64 and got.shape == (5,)
            assert got[0] == k
            if 1 < k < keep.sum():
                Pk, lk = P[keep], lab[keep]
                np.testing.assert_allclose(
                    got[1:4],
                    [metrics.silhouette_score(Pk, lk),
                     metrics.davies_bouldin_score(Pk, lk),
                     metrics.calinski_harabasz_score(Pk, lk)],
                    rtol=1e-10, atol=1e-12)
                assert 0.0 <= got[4] <= clustering.DUNN_MAX
            else:
                np.testing.assert_array_equal(got[1:], 0.0)


# ------------------------------------------------------------------ Dunn


def test_dunn_hand_cases():
    # {(0,0),(1,0)} and {(4,0),(6,0)}: min inter-cluster distance = 4 - 1
    # = 3, diameters 1 and 2, max diameter = 2 -> 3 / 2 = 1.5
    X = np.array([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0], [6.0, 0.0]])
    assert clustering.dunn(X, [0, 0, 1, 1]) == pytest.approx(1.5, rel=1e-12)
    # same with a noise point at (2,0) (excluded): still 1.5
    Xn = np.vstack([X, [[2.0, 0.0]]])
    assert clustering.dunn(Xn, [0, 0, 1, 1, -1]) == pytest.approx(1.5, rel=1e-12)
    # {(0,0),(0,3)}, {(4,0)}, {(4,2),(4,2.5)}: inter distances: (4,0)-(4,2)
    # = 2, (0,0)-(4,0) = 4, (0,3)-(4,2) = sqrt(17), ... min = 2; diameters
    # 3, 0, 0.5 -> max 3 -> 2 / 3
    X3 = np.array([[0.0, 0.0], [0.0, 3.0], [4.0, 0.0], [4.0, 2.0],
                   [4.0, 2.5]])
    assert clustering.dunn(X3, [5, 5, 1, 7, 7]) == pytest.approx(2.0 / 3.0,
                                                         rel=1e-12)
    # clusters {(0,0),(0,1)} and {(0,1.5),(0,4)}: min inter = 0.5,
    # diameters 1 and 2.5 -> 0.5 / 2.5 = 0.2
    X4 = np.array([[0.0, 0.0], [0.0, 1.0], [0.0, 1.5], [0.0, 4.0]])
    assert clustering.dunn(X4, [0, 0, 1, 1]) == pytest.approx(0.2, rel=1e-12)


def test_dunn_zero_diameter_and_clip():
    # every cluster is one duplicated point: max diameter 0 -> DUNN_MAX
    X = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [1.0, 0.0]])
    assert clustering.dunn(X, [0, 0, 1, 1]) == clustering.DUNN_MAX
    # 1000 / 0.001 = 1e6 -> clipped to DUNN_MAX
    Y = np.array([[0.0, 0.0], [0.001, 0.0], [1000.0, 0.0], [1000.001, 0.0]])
    assert clustering.dunn(Y, [0, 0, 1, 1]) == clustering.DUNN_MAX


# ------------------------------------------------------------ degenerate

INDEX_FUNCS = (clustering.silhouette, clustering.davies_bouldin, clustering.calinski_harabasz,
               clustering.dunn)


@pytest.mark.parametrize("X,labels", [
    (np.zeros((0, 2)), np.zeros(0, np.int64)),                # n = 0
    (np.array([[1.0, 2.0]]), np.array([0])),                  # one person
    (np.array([[1.0, 2.0]]), np.array([-1])),                 # one, noise
    (np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 3.0]]),
     np.array([-1, -1, -1])),                                 # all noise
    (np.array([[0.0, 0.0], [0.1, 0.0], [0.0, 0.1]]),
     np.array([0, 0, 0])),                                    # one cluster
    (np.array([[0.0, 0.0], [0.1, 0.0], [9.0, 9.0]]),
     np.array([0, 0, -1])),                                   # 1 + noise
    (np.array([[0.0, 0.0], [5.0, 0.0], [9.0, 9.0]]),
     np.array([0, 1, -1])),                                   # n == k
    (np.array([[2.0, 2.0]] * 4), np.array([0, 0, 0, 0])),     # duplicates
])
def test_degenerate_indices_are_zero(X, labels):
    for f in INDEX_FUNCS:
        v = f(X, labels)
        assert isinstance(v, float) and v == 0.0
    s = clustering.silhouette_samples(X, labels)
    assert s.shape == (len(labels),)
    np.testing.assert_array_equal(s, 0.0)


def test_degenerate_frame_level():
    np.testing.assert_array_equal(
        clustering.frame_indices(np.zeros((0, 2)), np.zeros((0, 2)), 1.0, 2, 1.0),
        np.zeros(5))
    assert clustering.frame_structure(np.zeros((0, 2)), np.zeros((0, 2)),
                              1.0, 2, 1.0) == (0.0, 0)
    one = np.array([[3.0, 4.0]])
    v = np.array([[1.0, 0.0]])
    # one person, min_samples 2: noise -> -1; min_samples 1: one cluster
    np.testing.assert_array_equal(clustering.frame_indices(one, v, 1.0, 2, 1.0),
                                  np.zeros(5))
    np.testing.assert_array_equal(clustering.frame_indices(one, v, 1.0, 1, 1.0),
                                  [1.0, 0.0, 0.0, 0.0, 0.0])
    assert clustering.frame_structure(one, v, 1.0, 2, 1.0) == (-1.0, 1)
    assert clustering.frame_structure(one, v, 1.0, 1, 1.0) == (1.0, 1)
    # min_samples 1, everyone alone: 3 singleton clusters, n == k -> the
    # silhouette samples are all 0 -> score 0
    far = np.array([[0.0, 0.0], [10.0, 0.0], [0.0, 10.0]])
    np.testing.assert_array_equal(
        clustering.frame_indices(far, np.zeros((3, 2)), 1.0, 1, 0.0),
        [3.0, 0.0, 0.0, 0.0, 0.0])
    assert clustering.frame_structure(far, np.zeros((3, 2)), 1.0, 1, 0.0) == (0.0, 3)


def test_duplicated_points_two_clusters():
    # two clusters, each one point repeated 3 times: sklearn gives
    # silhouette 1 (a = 0, b > 0), DB 0.0 (all intra distances 0), CH 1.0
    # (within dispersion exactly 0); Dunn: max diameter 0 -> DUNN_MAX
    X = np.array([[0.0, 0.0]] * 3 + [[5.0, 5.0]] * 3)
    lab = np.array([0, 0, 0, 1, 1, 1])
    np.testing.assert_array_equal(clustering.dbscan(X, 0.5, 2), lab)
    got = clustering.frame_indices(X, None, 0.5, 2, 0.0)
    np.testing.assert_array_equal(got, [2.0, 1.0, 0.0, 1.0, clustering.DUNN_MAX])
    assert metrics.silhouette_score(X, lab) == 1.0
    assert metrics.davies_bouldin_score(X, lab) == 0.0
    assert metrics.calinski_harabasz_score(X, lab) == 1.0
    # a duplicated point whose mean is not exactly representable: within
    # dispersion is rounding-tiny but not 0; must still match sklearn and
    # be finite
    Y = np.array([[0.1, 0.7]] * 3 + [[5.3, 5.1]] * 3 + [[5.3, 5.2]])
    laby = np.array([0, 0, 0, 1, 1, 1, 1])
    for f, ref in [(clustering.calinski_harabasz, metrics.calinski_harabasz_score),
                   (clustering.davies_bouldin, metrics.davies_bouldin_score),
                   (clustering.silhouette, metrics.silhouette_score)]:
        v = f(Y, laby)
        assert np.isfinite(v)
        np.testing.assert_allclose(v, ref(Y, laby), rtol=1e-10)


def test_davies_bouldin_zero_centroid_distance_matches_sklearn():
    # clusters 0 and 1 have the same centroid (0, 0); cluster 2 is away.
    # sklearn treats the zero centroid distance as infinite.
    X = np.array([[-1.0, 0.0], [1.0, 0.0], [0.0, -1.0], [0.0, 1.0],
                  [8.0, 8.0], [8.0, 9.0]])
    lab = np.array([0, 0, 1, 1, 2, 2])
    v = clustering.davies_bouldin(X, lab)
    assert np.isfinite(v)
    np.testing.assert_allclose(v, metrics.davies_bouldin_score(X, lab),
                               rtol=1e-10)
    # only two clusters, same centroid: every centroid distance is 0 -> 0.0
    assert clustering.davies_bouldin(X[:4], lab[:4]) == 0.0
    assert metrics.davies_bouldin_score(X[:4], lab[:4]) == 0.0


# ------------------------------------------------ clustering points, class


def test_clustering_points():
    xy = np.array([[1.0, 2.0], [3.0, 4.0]])
    vel = np.array([[0.5, -1.0], [2.0, 0.0]])
    np.testing.assert_array_equal(clustering.clustering_points(xy, vel, 2.0),
                                  [[1.0, 2.0, 1.0, -2.0], [3.0, 4.0, 4.0, 0.0]])
    np.testing.assert_array_equal(clustering.clustering_points(xy, vel, 0.0), xy)
    assert clustering.clustering_points(xy, vel, 0.0).shape == (2, 2)


def test_context_class_thresholds():
    assert clustering.context_class(-0.5) == 1
    assert clustering.context_class(0.5) == 1
    assert clustering.context_class(0.0) == 1
    assert clustering.context_class(-0.5000001) == 0
    assert clustering.context_class(0.5000001) == 2
    assert clustering.context_class(-1.0) == 0 and clustering.context_class(1.0) == 2
    assert isinstance(clustering.context_class(0.9), int)
    out = clustering.context_class(np.array([-1.0, -0.5, 0.0, 0.5, 0.51]))
    assert out.dtype == np.int64
    np.testing.assert_array_equal(out, [0, 1, 1, 1, 2])
    assert clustering.CONTEXT_CLASSES[clustering.context_class(-0.9)] == "chaotic"


def test_frame_structure_two_tight_pairs_structured():
    xy = np.array([[0.0, 0.0], [0.1, 0.0], [10.0, 0.0], [10.1, 0.0]])
    vel = np.tile([[1.0, 0.0]], (4, 1))
    s, n = clustering.frame_structure(xy, vel, 0.5, 2, 1.0)
    assert n == 4
    # velocities equal -> distances are the position distances:
    # (0,0): a = 0.1, b = (10 + 10.1)/2 = 10.05 -> (10.05-0.1)/10.05
    # (0.1,0): a = 0.1, b = (9.9 + 10)/2 = 9.95 -> (9.95-0.1)/9.95
    # the second pair mirrors the first
    expect = 2 * (9.95 / 10.05 + 9.85 / 9.95)
    assert s == pytest.approx(expect, rel=1e-12)
    assert clustering.context_class(s / n) == 2
    # opposite velocities inside each pair split nothing (weight 0) ...
    vel2 = np.array([[1.0, 0.0], [-1.0, 0.0], [1.0, 0.0], [-1.0, 0.0]])
    assert clustering.frame_structure(xy, vel2, 0.5, 2, 0.0)[0] == \
        pytest.approx(expect, rel=1e-12)
    # ... but with weight 1 s they are 2 m apart in velocity: all noise
    assert clustering.frame_structure(xy, vel2, 0.5, 2, 1.0) == (-4.0, 4)


def test_frame_structure_far_apart_chaotic_and_single_cluster():
    xy = np.array([[0.0, 0.0], [5.0, 0.0], [0.0, 5.0], [5.0, 5.0]])
    vel = np.zeros((4, 2))
    s, n = clustering.frame_structure(xy, vel, 1.0, 2, 1.0)
    assert (s, n) == (-4.0, 4)
    assert clustering.context_class(s / n) == 0
    # one group of 3 plus one loner: (3 * 1 + (-1)) / 4 = 0.5 -> mixed
    xy2 = np.array([[0.0, 0.0], [0.2, 0.0], [0.0, 0.2], [9.0, 9.0]])
    s2, n2 = clustering.frame_structure(xy2, np.zeros((4, 2)), 0.5, 2, 1.0)
    assert (s2, n2) == (2.0, 4)
    assert clustering.context_class(s2 / n2) == 1
    # everyone in one cluster -> +1 each -> structured
    s3, n3 = clustering.frame_structure(xy2[:3], np.zeros((3, 2)), 0.5, 2, 1.0)
    assert (s3, n3) == (3.0, 3) and clustering.context_class(s3 / n3) == 2


# --------------------------------------------------------- grid features


def _hand_grid():
    # 3 frames, 2 agents, dt = 0.5 s.  Agent 0: (0,0) -> (3,4) -> (3,4).
    # Agent 1: (10,0), absent (NaN) at frame 1, (10,1) at frame 2.
    xy = np.array([[[0.0, 0.0], [10.0, 0.0]],
                   [[3.0, 4.0], [np.nan, np.nan]],
                   [[3.0, 4.0], [10.0, 1.0]]])
    mask = np.array([[True, True], [True, False], [True, True]])
    return xy, mask


def test_grid_features_hand_values():
    xy, mask = _hand_grid()
    out = ft.grid_features(xy, mask, 0.5, 1.0, 2, 1.0)
    assert out.shape == (3, 2, 10) and out.dtype == np.float32
    assert np.all(np.isfinite(out))
    # first frame: no previous frame -> motion columns 0
    np.testing.assert_array_equal(out[0, :, :5], 0.0)
    # agent 0 at frame 1: d = (3, 4), |d| = 5, speed = 5 / 0.5 = 10,
    # heading (3/5, 4/5)
    np.testing.assert_allclose(out[1, 0, :5], [3.0, 4.0, 10.0, 0.6, 0.8],
                               rtol=1e-6)
    # agent 0 at frame 2: no displacement -> speed 0, heading (0, 0)
    np.testing.assert_array_equal(out[2, 0, :5], 0.0)
    # agent 1 absent at frame 1 -> all zeros; at frame 2 no previous
    # presence -> motion zeros
    np.testing.assert_array_equal(out[1, 1], 0.0)
    np.testing.assert_array_equal(out[2, 1, :5], 0.0)
    # frame columns: 2 people 10 m apart, eps 1 -> all noise -> zeros;
    # one person alone at frame 1 -> noise -> zeros
    np.testing.assert_array_equal(out[:, :, 5:], 0.0)
    # min_samples 1: every present person is its own cluster
    out1 = ft.grid_features(xy, mask, 0.5, 1.0, 1, 1.0)
    np.testing.assert_array_equal(out1[:, :, 5], [[2, 2], [1, 0], [2, 2]])


def test_grid_features_frame_columns_equal_frame_indices():
    rng = np.random.RandomState(3)
    F, A, dt = 5, 8, 0.4
    xy = np.cumsum(rng.randn(F, A, 2) * 0.3, axis=0)
    xy[:, :4] *= 0.2
    xy[:, 4:6] = xy[:, 4:6] * 0.2 + 5.0  # a second tight group -> frames with 2 clusters
    mask = rng.rand(F, A) < 0.8
    out = ft.grid_features(xy, mask, dt, 0.5, 2, 0.5)
    n_ch_frames = 0
    for f in range(F):
        p = mask[f]
        prev = mask[f - 1] & p if f > 0 else np.zeros(A, bool)
        disp = np.zeros((A, 2))
        if f > 0:
            disp[prev] = xy[f, prev] - xy[f - 1, prev]
        idx = clustering.frame_indices(xy[f, p], disp[p] / dt, 0.5, 2, 0.5)
        n_ch_frames += idx[3] > 0
        idx[3] = np.log1p(idx[3])  # the feature column is log1p(CH)
        np.testing.assert_allclose(out[f, p, 5:],
                                   np.tile(idx, (p.sum(), 1)).astype(
                                       np.float32), rtol=1e-6)
        np.testing.assert_allclose(out[f, p, 0:2], disp[p], rtol=1e-5,
                                   atol=1e-6)
        np.testing.assert_array_equal(out[f, ~p], 0.0)
    assert n_ch_frames > 0, "the case must have frames with >= 2 clusters"


def test_grid_features_masked_values_do_not_leak():
    rng = np.random.RandomState(11)
    F, A = 6, 7
    xy = rng.uniform(0.0, 3.0, size=(F, A, 2))
    mask = rng.rand(F, A) < 0.7
    a = xy.copy()
    a[~mask] = np.nan
    b = xy.copy()
    b[~mask] = 1e6
    with np.errstate(all="raise"):
        fa = ft.grid_features(a, mask, 0.5, 0.8, 2, 0.5)
    fb = ft.grid_features(b, mask, 0.5, 0.8, 2, 0.5)
    assert np.all(np.isfinite(fa))
    np.testing.assert_array_equal(fa, fb)
    sa = ft.structure_scores(a, mask, 0.5, 0.8, 2, 0.5)
    sb = ft.structure_scores(b, mask, 0.5, 0.8, 2, 0.5)
    assert np.all(np.isfinite(sa[0]))
    np.testing.assert_array_equal(sa[0], sb[0])
    np.testing.assert_array_equal(sa[1], sb[1])


def test_grid_features_no_future_leakage():
    rng = np.random.RandomState(21)
    F, A = 6, 6
    xy = rng.uniform(0.0, 2.0, size=(F, A, 2))
    mask = rng.rand(F, A) < 0.8
    base = ft.grid_features(xy, mask, 0.5, 0.7, 2, 0.5)
    base_s = ft.structure_scores(xy, mask, 0.5, 0.7, 2, 0.5)
    for f in range(F - 1):
        xy2 = xy.copy()
        mask2 = mask.copy()
        xy2[f + 1:] = rng.uniform(0.0, 2.0, size=xy2[f + 1:].shape)
        mask2[f + 1:] = rng.rand(F - f - 1, A) < 0.5
        got = ft.grid_features(xy2, mask2, 0.5, 0.7, 2, 0.5)
        np.testing.assert_array_equal(got[:f + 1], base[:f + 1])
        got_s = ft.structure_scores(xy2, mask2, 0.5, 0.7, 2, 0.5)
        np.testing.assert_array_equal(got_s[0][:f + 1], base_s[0][:f + 1])
    # and the later frames do depend on what changed (the check bites)
    xy3 = xy.copy()
    xy3[-1] += 0.37
    assert not np.array_equal(ft.grid_features(xy3, mask, 0.5, 0.7, 2,
                                               0.5)[-1, :, :3][mask[-1]],
                              base[-1, :, :3][mask[-1]])


def test_structure_scores_and_window_score():
    rng = np.random.RandomState(8)
    F, A, dt = 5, 6, 0.4
    xy = rng.uniform(0.0, 2.0, size=(F, A, 2))
    mask = rng.rand(F, A) < 0.75
    mask[2] = False                       # a frame with nobody
    sums, counts = ft.structure_scores(xy, mask, dt, 0.6, 2, 0.5)
    assert sums.shape == (F,) and counts.shape == (F,)
    assert counts.dtype == np.int64
    np.testing.assert_array_equal(counts, mask.sum(axis=1))
    assert sums[2] == 0.0
    for f in range(F):
        p = mask[f]
        disp = np.zeros((A, 2))
        if f > 0:
            both = p & mask[f - 1]
            disp[both] = xy[f, both] - xy[f - 1, both]
        s, n = clustering.frame_structure(xy[f, p], disp[p] / dt, 0.6, 2, 0.5)
        assert sums[f] == pytest.approx(s, abs=1e-12) and counts[f] == n
    w = ft.window_structure_score(xy, mask, dt, 0.6, 2, 0.5)
    assert w == pytest.approx(sums.sum() / counts.sum(), abs=1e-12)
    assert -1.0 <= w <= 1.0
    # a block restarts the velocities: frame 3 as the block's first frame
    blk = ft.structure_scores(xy[3:], mask[3:], dt, 0.6, 2, 0.5)
    s3, n3 = clustering.frame_structure(xy[3, mask[3]], np.zeros((mask[3].sum(), 2)),
                                0.6, 2, 0.5)
    assert blk[0][0] == pytest.approx(s3, abs=1e-12) and blk[1][0] == n3
    # nobody at all -> 0.0
    assert ft.window_structure_score(xy, np.zeros((F, A), bool), dt,
                                     0.6, 2, 0.5) == 0.0


def test_window_structure_score_hand():
    # 2 frames, 4 people all far apart -> all noise -> -1
    xy = np.array([[[0.0, 0.0], [5.0, 0.0], [0.0, 5.0], [5.0, 5.0]]] * 2)
    mask = np.ones((2, 4), bool)
    assert ft.window_structure_score(xy, mask, 0.5, 1.0, 2, 1.0) == -1.0
    # 2 frames, 3 people in one tight group -> +1
    g = np.array([[[0.0, 0.0], [0.2, 0.0], [0.0, 0.2]]] * 2)
    assert ft.window_structure_score(g, np.ones((2, 3), bool), 0.5,
                                     0.5, 2, 1.0) == 1.0


# ----------------------------------------------------- robot constraints


def test_module_imports_only_numpy_and_stdlib():
    roots = import_roots(FEATURES_PATH)  # numpy, and its siblings in export/robot/ (as a package or as lone files)
    assert roots <= {"numpy", "math", "__future__", "export", "clustering", "geometry"}, roots
    assert import_roots(FEATURES_PATH.parent / "clustering.py") <= {"numpy", "math", "__future__"}
    assert ft.FEATURE_NAMES[5:] == ("n_clusters", "silhouette",
                                    "davies_bouldin", "log1p_calinski_harabasz",
                                    "dunn")
    assert len(ft.FEATURE_NAMES) == 10


def test_scene_noise_hand_computed():
    """features.scene_noise: the median of every |second difference| in the window's frames, pooled over agents."""
    from export.robot.features import SCENE_JITTER_FLOOR_M, scene_noise

    # agent 0 walks straight at 1 m/step with one 0.3 m sidestep in y at frame 3 (|d| = 0.3, 0.6, 0.3 at frames
    # 3, 4, 5, else 0); agent 1 jumps +-0.1 m in y every frame (|d| = 0.4); agent 2 appears at frame 4, standing
    xy = np.zeros((7, 3, 2))
    xy[:, 0, 0] = np.arange(7.0)
    xy[3, 0, 1] = 0.3
    xy[:, 1, 1] = 0.1 * (-1.0) ** np.arange(7)
    xy[:, 2, 0] = 5.0
    mask = np.ones((7, 3), bool)
    mask[:4, 2] = False
    xy[~mask] = np.nan  # never read
    got = scene_noise(xy, mask, [0, 1, 2, 4, 6], t_obs=3)
    # frame 2 (t_obs 3: frames 0..2, one second difference per agent, g = 2): agent 0's 0, agent 1's 0.4
    np.testing.assert_allclose(got[2], [np.log(0.2), np.log1p(2)], rtol=1e-6)
    # frame 4 (g = 3, 4): agent 0: |d3| = 0.6, |d4| = 0.3; agent 1: 0.4, 0.4; agent 2 not there for 3 frames
    np.testing.assert_allclose(got[3], [np.log(0.4), np.log1p(4)], rtol=1e-6)
    # frame 6 (g = 5, 6): agent 0: 0.3, 0; agent 1: 0.4, 0.4; agent 2 (present 4..6): 0 at g = 6
    np.testing.assert_allclose(got[4], [np.log(0.3), np.log1p(5)], rtol=1e-6)
    # a scene that does not move at all: the floor
    still = scene_noise(np.zeros((4, 2, 2)), np.ones((4, 2), bool), [3], t_obs=3)
    np.testing.assert_allclose(still[0], [np.log(SCENE_JITTER_FLOOR_M), np.log1p(4)], rtol=1e-6)
    np.testing.assert_array_equal(got[:2], 0.0)  # no three frames yet: (0, 0)
    # white noise of std s: median |d| = sqrt(6) s sqrt(2 ln 2) = 2.88 s
    rng = np.random.default_rng(0)
    noisy = rng.normal(0.0, 0.1, (400, 50, 2))
    est = np.exp(scene_noise(noisy, np.ones((400, 50), bool), [399], t_obs=399)[0, 0])
    assert abs(est / 0.1 - np.sqrt(12 * np.log(2))) < 0.05


def test_scene_noise_median_is_numpys():
    """features._median (scene_noise's) is np.median bitwise: odd and even sizes, ties, one value."""
    rng = np.random.default_rng(7)
    for n in (1, 2, 3, 4, 7, 8, 120, 121):
        v = rng.lognormal(-3.0, 1.5, n)
        assert ft._median(v) == float(np.median(v))
        w = np.round(v, 2)  # ties
        assert ft._median(w) == float(np.median(w))
    assert ft._median(np.array([0.1, 0.3])) == 0.2
