"""The context-feature benchmark's comparison at tiny size, and the batched path's frame independence."""
import numpy as np
import pytest

from eval.bench import features as bench
from export.robot import clustering
from export.robot import features as ft


@pytest.mark.parametrize("min_samples", [2, 3])  # 3: border points exist (with 2 every clustered point is core)
def test_batched_path_equals_sklearn_loop(min_samples):
    for n in (5, 12):
        points = bench.synthetic_frames(12, n, seed=1)
        assert points.shape == (12, n, 4)
        r = bench.compare(points, min_samples=min_samples)
        assert r["labels_equal"]
        assert r["max_rel_diff"] <= bench.TOL
        if n == 12:
            assert r["scored_frames"] >= 6  # the indices were compared on frames with >= 2 clusters, not only zeros
    table = bench.markdown_table([r])
    assert table.splitlines()[2].startswith("| 12 | 12 | ") and "| yes |" in table


def test_dunn_numpy_hand_case():
    # {(0,0),(1,0)} and {(4,0),(6,0)}: min inter-cluster distance 3, max diameter 2
    X = np.array([[0.0, 0.0], [1.0, 0.0], [4.0, 0.0], [6.0, 0.0]])
    assert bench.dunn_numpy(X, np.array([0, 0, 1, 1])) == pytest.approx(1.5, rel=1e-12)
    assert clustering.dunn(X, [0, 0, 1, 1]) == pytest.approx(1.5, rel=1e-12)


def test_cluster_frames_do_not_depend_on_the_batch():
    points = bench.synthetic_frames(30, 9, seed=2)
    labels, indices, scores = clustering.cluster_frames(points, 1.0, 2)
    for b in (0, 7, 29):  # alone, and in another batch
        lab1, idx1, s1 = clustering.cluster_frames(points[b:b + 1], 1.0, 2)
        np.testing.assert_array_equal(lab1[0], labels[b])
        np.testing.assert_array_equal(idx1[0], indices[b])
        assert s1[0] == scores[b]
        np.testing.assert_array_equal(clustering.dbscan(points[b], 1.0, 2), labels[b])
        np.testing.assert_array_equal(clustering.frame_indices(points[b, :, :2], points[b, :, 2:], 1.0, 2, 1.0), indices[b])
    sub = clustering.cluster_frames(points[[29, 3, 11]], 1.0, 2)[1]
    np.testing.assert_array_equal(sub, indices[[29, 3, 11]])


def test_grid_features_same_bits_per_frame_whole_scene_and_cache():
    """A frame's features are bitwise the same computed with the whole scene, alone, or with the runtime's cache."""
    rng = np.random.default_rng(4)
    F, A, dt = 40, 12, 0.4
    xy = np.cumsum(rng.normal(0, 0.25, (F, A, 2)), axis=0) + rng.uniform(0, 6, (1, A, 2))
    mask = rng.random((F, A)) < 0.8
    whole = ft.grid_features(xy, mask, dt, 1.0, 2, 1.0)
    assert len(np.unique(mask.sum(1))) > 3  # several batches of different sizes
    assert (whole[:, :, 5] >= 2).any()      # and frames with >= 2 clusters
    alone = [ft.grid_features(xy[f - 1:f + 1], mask[f - 1:f + 1], dt, 1.0, 2, 1.0, from_frame=1)[1] for f in range(1, F)]
    np.testing.assert_array_equal(np.stack(alone), whole[1:])
    cache = {}
    for lo in range(F - 6):
        got = ft.grid_features(xy[lo:lo + 6], mask[lo:lo + 6], dt, 1.0, 2, 1.0, cache=cache, from_frame=3)
        np.testing.assert_array_equal(got[3:, :, 5:], ft.grid_features(xy[lo:lo + 6], mask[lo:lo + 6], dt, 1.0, 2,
                                                                       1.0)[3:, :, 5:])
        np.testing.assert_array_equal(got[-1], whole[lo + 5])  # the newest frame: its history is in the window
    assert len(cache) > 0
    sums, counts = ft.structure_scores(xy, mask, dt, 1.0, 2, 1.0)
    for f in (1, 17, 39):
        p = mask[f]
        disp = np.where((p & mask[f - 1])[:, None], xy[f] - xy[f - 1], 0.0)
        s, n = clustering.frame_structure(xy[f, p], disp[p] / dt, 1.0, 2, 1.0)
        assert sums[f] == s and counts[f] == n
