"""Metrics on hand-computed cases, including masked and single-step ones."""
import numpy as np
import pytest

from eval import metrics
from eval.baselines import constant_velocity


def _case():
    # two agents, three future steps; agent 0 errors 3-4-5 triangle style, agent 1 has a masked last step
    fut = np.zeros((2, 3, 2))
    pred = np.zeros((2, 3, 2))
    pred[0, :, 0] = [3.0, 0.0, 6.0]
    pred[0, :, 1] = [4.0, 1.0, 8.0]  # errors 5, 1, 10
    pred[1, :, 0] = [1.0, 2.0, 99.0]  # errors 1, 2, (99 masked)
    mask = np.array([[True, True, True], [True, True, False]])
    return pred, fut, mask


def test_ade_is_mean_over_valid_steps():
    pred, fut, mask = _case()
    s, c = metrics.ade(pred, fut, mask)
    assert (s, c) == (5 + 1 + 10 + 1 + 2, 5)
    assert metrics.finalize({"ADE": (s, c)})["ADE"] == pytest.approx(19 / 5)


def test_fde_and_miss_use_agents_with_a_valid_final_step():
    pred, fut, mask = _case()
    assert metrics.fde(pred, fut, mask) == (10.0, 1)
    assert metrics.miss_rate(pred, fut, mask, threshold=2.0) == (1.0, 1)
    assert metrics.miss_rate(pred, fut, mask, threshold=10.0) == (0.0, 1)  # "exceeds": 10 is not > 10


def test_max_dist_ignores_masked_steps():
    pred, fut, mask = _case()
    assert metrics.max_dist(pred, fut, mask) == (10.0 + 2.0, 2)


def test_iou_of_offset_squares():
    # box 1 m: offset (0.5, 0) -> I = 0.5, U = 1.5 -> 1/3; offset (0,0) -> 1; offset (2, 0) -> 0
    pred = np.array([[[0.5, 0.0], [0.0, 0.0], [2.0, 0.0]]])
    fut = np.zeros((1, 3, 2))
    s, c = metrics.iou(pred, fut, np.ones((1, 3), bool), box=1.0)
    assert c == 3 and s == pytest.approx(1 / 3 + 1 + 0)
    # diagonal offset (0.5, 0.5): I = 0.25, U = 1.75
    s, c = metrics.iou(np.array([[[0.5, 0.5]]]), np.zeros((1, 1, 2)), np.ones((1, 1), bool), box=1.0)
    assert s == pytest.approx(0.25 / 1.75) and c == 1


def test_single_step_horizon():
    pred = np.array([[[3.0, 4.0]]])
    fut = np.zeros((1, 1, 2))
    m = np.ones((1, 1), bool)
    assert metrics.ade(pred, fut, m) == (5.0, 1)
    assert metrics.fde(pred, fut, m) == (5.0, 1)
    assert metrics.max_dist(pred, fut, m) == (5.0, 1)


def test_fully_masked_gives_zero_counts_and_nan_means():
    pred, fut, _ = _case()
    mask = np.zeros((2, 3), bool)
    sums = metrics.trajectory_sums(pred, fut, mask, 2.0, 0.5)
    assert all(c == 0 for _, c in sums.values())
    assert all(np.isnan(v) for v in metrics.finalize(sums).values())


def test_masked_values_do_not_change_metrics():
    pred, fut, mask = _case()
    fut2, pred2 = fut.copy(), pred.copy()
    fut2[1, 2] = [1e6, -1e6]
    pred2[1, 2] = [np.nan, np.nan]
    a = metrics.trajectory_sums(pred, fut, mask, 2.0, 0.5)
    b = metrics.trajectory_sums(pred2, fut2, mask, 2.0, 0.5)
    assert a == b


def test_by_horizon():
    pred, fut, mask = _case()
    s, c = metrics.by_horizon(pred, fut, mask)
    np.testing.assert_allclose(s, [6.0, 3.0, 10.0])
    np.testing.assert_array_equal(c, [2, 2, 1])


def test_confusion_skips_undefined_labels():
    cm = metrics.context_confusion(np.array([0, 1, 2, 2, 0]), np.array([0, 1, 1, -1, 2]))
    np.testing.assert_array_equal(cm, [[1, 0, 0], [0, 1, 1], [1, 0, 0]])


def test_constant_velocity_baseline():
    obs = np.array([[[0.0, 0.0], [1.0, 0.5]], [[9.0, 9.0], [2.0, 2.0]]])
    mask = np.array([[True, True], [False, True]])  # agent 1: no previous step -> stands still
    cv = constant_velocity(obs, mask, 3)
    np.testing.assert_allclose(cv[0], [[2.0, 1.0], [3.0, 1.5], [4.0, 2.0]])
    np.testing.assert_allclose(cv[1], [[2.0, 2.0]] * 3)
