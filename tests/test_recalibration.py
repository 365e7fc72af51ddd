"""eval/recalibration.py: weighted quantiles and online levels by hand, causality, coverage restored on
miscalibrated ranks; eval/uncertainty.py's ranks and area grid; python -m eval.calibration --recalibrate."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from eval import calibration
from eval import recalibration as recal
from eval import uncertainty as unc


def test_weighted_quantiles_by_hand():
    v, ones = np.array([0.3, 0.1, 0.4, 0.2]), np.ones(4)
    np.testing.assert_array_equal(recal.weighted_quantiles(v, ones, [0.25, 0.5, 0.51, 1.0]), [0.1, 0.2, 0.3, 0.4])
    np.testing.assert_array_equal(recal.weighted_quantiles(np.array([0.9, 0.1]), np.array([1.0, 3.0]), [0.75, 0.76]),
                                  [0.1, 0.9])


POOLED = {"history": None, "gamma": 0.0}  # every known rank, no ACI: the estimate before ACI


def test_online_levels_by_hand():
    ranks = np.array([[0.2], [0.8], [0.5]])
    mask = np.ones((3, 1), bool)
    got = recal.levels_online(ranks, mask, np.array([0.0, 1.0, 2.0]), 1.0, [0.5, 0.9], **POOLED)
    # window 0 knows nothing (nominal); window 1 knows window 0's outcome (known at 1 s); window 2 both earlier ones
    np.testing.assert_array_equal(got[:, 0], [[0.5, 0.9], [0.2, 0.2], [0.2, 0.8]])
    prior = np.full((recal.PRIOR_POINTS, 1), 0.6)  # worth 2 windows
    got = recal.levels_online(ranks, mask, np.array([0.0, 1.0, 2.0]), 1.0, [0.5, 0.9], prior, prior_windows=2.0, **POOLED)
    np.testing.assert_array_equal(got[:, 0], [[0.6, 0.6], [0.6, 0.6], [0.6, 0.8]])
    mask[0, 0] = False  # a masked step is never an outcome
    got = recal.levels_online(ranks, mask, np.array([0.0, 1.0, 2.0]), 1.0, [0.5, 0.9], **POOLED)
    np.testing.assert_array_equal(got[:, 0], [[0.5, 0.9], [0.5, 0.9], [0.8, 0.8]])
    np.testing.assert_array_equal(recal.levels_on_val(prior, [0.5, 0.9], 3), np.full((3, 1, 2), 0.6))


def test_online_history_and_aci_by_hand():
    ranks = np.array([[0.2], [0.8], [0.5], [0.9]])
    mask, clock = np.ones((4, 1), bool), np.array([0.0, 1.0, 2.0, 3.0])
    # history 1: only the latest known rank counts
    got = recal.levels_online(ranks, mask, clock, 1.0, [0.5], history=1, gamma=0.0)
    np.testing.assert_array_equal(got[:, 0, 0], [0.5, 0.2, 0.8, 0.5])
    # ACI, gamma 0.25, no prior: window 0 at the nominal 0.5 (its rank 0.2 covered: q 0.5 - 0.25 * 0.5 = 0.375),
    # window 1 asks quantile 0.375 of {0.2} = 0.2 (rank 0.8 missed: q 0.375 + 0.125 = 0.5), window 2 quantile 0.5
    # of {0.2, 0.8} = 0.2 (rank 0.5 missed: q 0.625), window 3 quantile 0.625 of {0.2, 0.5, 0.8} = 0.5
    got = recal.levels_online(ranks, mask, clock, 1.0, [0.5], history=None, gamma=0.25)
    np.testing.assert_array_equal(got[:, 0, 0], [0.5, 0.2, 0.2, 0.5])
    # outcomes that become known together make one step by their share covered (window 2 sees windows 0 and 1 at
    # once: q = 0.5 + 0.25 * (0.5 - 1/2) = 0.5, the median of {0.2, 0.8} is 0.2), not one step each
    got = recal.levels_online(ranks[:3], mask[:3], np.array([0.0, 0.0, 1.0]), 1.0, [0.5], history=None, gamma=0.25)
    np.testing.assert_array_equal(got[:, 0, 0], [0.5, 0.5, 0.2])
    both_missed = np.array([[0.8], [0.9], [0.5]])  # q = 0.5 + 0.25 * (0.5 - 0) = 0.625: of {0.8, 0.9} 0.9
    got = recal.levels_online(both_missed, mask[:3], np.array([0.0, 0.0, 1.0]), 1.0, [0.5], history=None, gamma=0.25)
    np.testing.assert_array_equal(got[:, 0, 0], [0.5, 0.5, 0.9])  # a step per outcome (q 0.75) would give 0.9 too
    got = recal.levels_online(both_missed, mask[:3], np.array([0.0, 0.0, 1.0]), 1.0, [0.5, 0.9], history=None,
                              gamma=0.25, prior=np.full((recal.PRIOR_POINTS, 1), 0.85), prior_windows=2.0)
    # pool {0.85 x2 windows, 0.8, 0.9}: q 0.625 -> 0.85; at 0.9, q = 0.9 + 0.25 * 0.9 = 1.125 -> 1: 0.9
    np.testing.assert_array_equal(got[2, 0], [0.85, 0.9])


def test_levels_stay_nested_when_aci_moves_them_apart():
    """Ranks that the 0.9 level misses and the 0.95 level covers: ACI raises 0.9's quantile and lowers 0.95's until
    they cross; the levels handed on stay nested (by hand: nested() raises the higher level to the lower one)."""
    np.testing.assert_array_equal(robot.nested(np.array([[0.3, 0.8, 0.7], [0.2, 0.5, 0.9]]), [0.5, 0.9, 0.95]),
                                  [[0.3, 0.8, 0.8], [0.2, 0.5, 0.9]])
    np.testing.assert_array_equal(robot.nested(np.array([0.8, 0.3, 0.7]), [0.9, 0.5, 0.95]), [0.8, 0.3, 0.8])
    rng = np.random.default_rng(4)
    n = 400
    ranks, mask = rng.uniform(0.9, 0.95, (n, 1)), np.ones((n, 1), bool)
    clock = np.arange(n, dtype=float)
    raw = {}
    for key, fn in (("nested", robot.nested), ("raw", lambda lv, nominal: np.array(lv))):
        with pytest.MonkeyPatch.context() as mp:
            mp.setattr(recal, "nested", fn)
            raw[key] = recal.levels_online(ranks, mask, clock, 1.0, [0.9, 0.95], history=None, gamma=0.5)
    assert (raw["raw"][:, 0, 0] > raw["raw"][:, 0, 1]).any()  # without it they cross (the test can fail)
    assert (raw["nested"][:, 0, 0] <= raw["nested"][:, 0, 1]).all()


def test_aci_follows_drifting_ranks_that_pooling_lags():
    """Ranks that drift from over- to under-confident through a scene: all pooled ranks lag the drift, ACI keeps the
    share covered at the nominal level over the second half (the test can fail: pooling misses it)."""
    rng = np.random.default_rng(3)
    n = 6000
    drift = np.linspace(0.3, 3.0, n)[:, None]
    ranks = rng.random((n, 1)) ** drift  # exponent < 1: mass towards 1 (over-confident); > 1: towards 0
    mask, clock = np.ones((n, 1), bool), np.repeat(np.arange(n / 10), 10)
    late = clock >= clock.max() / 2
    share = lambda lv: float((ranks[late, 0] <= lv[late, 0, 0]).mean())  # noqa: E731
    pooled = share(recal.levels_online(ranks, mask, clock, 1.0, [0.5], **POOLED))
    aci = share(recal.levels_online(ranks, mask, clock, 1.0, [0.5], history=None, gamma=0.1))
    assert abs(pooled - 0.5) > 0.08 and abs(aci - 0.5) < 0.02, (pooled, aci)


def test_online_levels_use_only_outcomes_known_before_the_window():
    rng = np.random.default_rng(0)
    n, p, rate = 200, 3, 2.5
    ranks, mask = rng.random((n, p)), rng.random((n, p)) > 0.1
    clock = np.sort(rng.integers(0, 60, n)) / rate
    base = recal.levels_online(ranks, mask, clock, rate, [0.5, 0.9])
    j, t = 50, 1
    mask[j, t] = True
    changed = ranks.copy()
    changed[j, t] = 0.0 if ranks[j, t] > 0.5 else 1.0
    a = recal.levels_online(ranks, mask, clock, rate, [0.5, 0.9])
    b = recal.levels_online(changed, mask, clock, rate, [0.5, 0.9])
    known_from = clock[j] + (t + 1) / rate
    before = clock < known_from
    np.testing.assert_array_equal(a[before], b[before])
    assert not np.array_equal(a[~before, t], b[~before, t])  # later windows do see it (the test can fail)
    np.testing.assert_array_equal(a[:, [0, 2]], b[:, [0, 2]])  # and only at its own step
    assert base.shape == (n, p, 2)


def test_recalibration_restores_the_coverage_of_an_over_confident_model():
    """Ranks of an over-confident model (mass towards 1: true positions fall outside its regions too often), the
    same distribution on val and test: both estimates bring the coverage to the nominal levels."""
    rng = np.random.default_rng(1)
    levels = np.array([0.5, 0.9, 0.95])
    test, val = rng.random((3000, 2)) ** 0.4, rng.random((2000, 2)) ** 0.4
    mask = np.ones_like(test, bool)
    raw = (test[..., None] <= levels).mean(axis=(0, 1))
    assert raw[0] < 0.2 and raw[1] < 0.8  # as predicted: far from nominal
    prior = recal.prior_points(val, np.ones_like(val, bool))
    on_val = (test[..., None] <= recal.levels_on_val(prior, levels, 3000)).mean(axis=(0, 1))
    np.testing.assert_allclose(on_val, levels, atol=0.02)
    clock = np.repeat(np.arange(300.0), 10)  # 10 windows a second, outcomes known 1 and 2 s later
    online = recal.levels_online(test, mask, clock, 1.0, levels)  # no prior: it learns the scene from nothing
    late = clock >= 30
    np.testing.assert_allclose((test[late][..., None] <= online[late]).mean(axis=(0, 1)), levels, atol=0.02)


def test_areas_between_the_grid_levels_are_linear():
    grid = (0.5, 0.9)
    area = np.array([[[2.0, 10.0]]])
    got = recal.areas_at(area, grid, np.array([[[0.25, 0.5, 0.7, 0.9, 0.97]]]))
    np.testing.assert_allclose(got, [[[1.0, 2.0, 6.0, 10.0, 10.0]]])


def _spd(rng, shape):
    a = rng.normal(size=shape + (2, 2))
    return a @ np.swapaxes(a, -1, -2) + 0.1 * np.eye(2)


def test_ranks_agree_with_the_regions():
    rng = np.random.default_rng(2)
    levels = (0.5, 0.9, 0.95)
    mean, cov, fut = rng.normal(size=(40, 1, 3, 2)), _spd(rng, (40, 1, 3)), rng.normal(size=(40, 3, 2))
    one = unc.coverage_per_agent(np.ones((40, 1)), mean, cov, fut, levels=levels, ranks=True)
    np.testing.assert_array_equal(one["rank"][..., None] <= np.array(levels), one["inside"])
    m2, _ = unc.mahalanobis2(fut, mean[:, 0], cov[:, 0])
    np.testing.assert_allclose(one["rank"], 1.0 - np.exp(-m2 / 2.0))  # the chi-square cdf of 2 dof
    i = [unc.AREA_GRID.index(a) for a in levels]
    np.testing.assert_allclose(one["area_grid"][..., i], one["area"], rtol=1e-6)
    w = rng.dirichlet(np.ones(3), size=40)
    means, covs = rng.normal(size=(40, 3, 3, 2)), _spd(rng, (40, 3, 3))
    plain = unc.coverage_per_agent(w, means, covs, fut, levels=levels)
    mix = unc.coverage_per_agent(w, means, covs, fut, levels=levels, ranks=True)
    np.testing.assert_array_equal(mix["inside"], plain["inside"])  # the same draws
    np.testing.assert_allclose(mix["area"], plain["area"])
    np.testing.assert_allclose(mix["area_grid"][..., i], mix["area"], rtol=1e-5)
    assert ((mix["rank"][..., None] <= np.array(levels)) == mix["inside"]).mean() > 0.99  # up to the draws
    assert np.all(np.diff(mix["area_grid"], axis=-1) >= 0)


def _windows(n, seed, noise):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 1, 2)) * 0.5
    obs = np.cumsum(np.repeat(v, 4, axis=1), axis=1) + rng.normal(size=(n, 4, 2)) * 0.02
    fut = obs[:, -1:] + np.arange(1, 4)[None, :, None] * v + rng.normal(size=(n, 3, 2)) * noise
    return {"obs_xy": obs.astype(np.float32), "obs_mask": np.ones((n, 4), bool), "fut_xy": fut.astype(np.float32),
            "fut_mask": np.ones((n, 3), bool), "label": rng.integers(0, 2, n), "t_last": np.arange(n) * 0.4,
            "scene": np.zeros(n, int)}


class _Scene:
    dataset, name, rate_hz = "ethucy", "eth", 2.5

    def __init__(self, windows):
        self.train, self.windows = _windows(400, 0, 0.1), windows

    def test_fn(self, perturbation_of):
        assert perturbation_of(0) is None
        return self.windows


def test_command_recalibrates_a_baseline_fitted_on_calmer_windows(tmp_path, monkeypatch, capsys):
    """The Gaussian is fitted on train (future noise 0.1 m); test and val have 0.3 m: as predicted it is
    over-confident, recalibrated on val and online it covers the nominal fractions with larger regions."""
    test, val = _Scene(_windows(600, 1, 0.3)), _Scene(_windows(500, 2, 0.3))
    monkeypatch.setattr("eval.robustness.load_scenes",
                        lambda d, root, split="test", rule="thesis": [val if split == "val" else test])
    out = tmp_path / "cal"
    assert calibration.main(["--data", str(tmp_path), "--recalibrate", "--out", str(out), "--no-progress"]) == 0
    df = pd.read_csv(out / "calibration.csv")
    rows = df[df["context"] == "all"].set_index("method")
    raw = rows.loc[calibration.CV_GAUSSIAN]
    assert raw["cover@0.9"] < 0.75
    for v in (calibration.ON_VAL, calibration.ONLINE):
        r = rows.loc[f"{calibration.CV_GAUSSIAN}, {v}"]
        assert 0.86 < r["cover@0.9"] < 0.94 and 0.44 < r["cover@0.5"] < 0.56, v
        assert r["area@0.9"] > 1.5 * raw["area@0.9"] and r["ADE"] == raw["ADE"] and np.isnan(r["NLL"])
    assert f"| {calibration.CV_GAUSSIAN}, {calibration.ONLINE} | all | 600 |" in (out / "calibration.md").read_text()
    # ranks.npz: what eval.recal_select chooses on; its ranks are the ones the rows were scored with
    with np.load(out / "ranks.npz") as z:
        key = lambda f: f"{test.dataset}/{test.name}|{calibration.CV_GAUSSIAN}|{f}"  # noqa: E731
        assert sorted(z.files) == sorted(key(f) for f in calibration.RANK_FIELDS)
        assert z[key("test_rank")].shape == (600, 3) and z[key("val_rank")].shape == (500, 3)
        covered = (z[key("test_rank")] <= 0.9)[z[key("test_mask")]].mean()
        assert covered == pytest.approx(raw["cover@0.9"], abs=1e-12)
        assert (z[key("val_recording")] == 0).all() and np.all(np.diff(z[key("test_clock")]) >= 0)
    capsys.readouterr()
    assert calibration.main(["--data", str(tmp_path), "--recalibrate", "--split", "val", "--out",
                             str(tmp_path / "v"), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip().startswith("error: --recalibrate scores the test windows")
    assert not (tmp_path / "v").exists()


def test_clock_puts_recordings_one_after_the_other():
    w = {"t_last": np.array([5.0, 9.0, 4.0, 6.0]), "scene": np.array([0, 0, 1, 1])}
    c = calibration.clock(w, 2.5, 12)
    np.testing.assert_allclose(c[:2], [1.0, 5.0])
    assert c[2] > c[1] + 12 / 2.5 and c[3] - c[2] == pytest.approx(2.0)


# ------------------------------------------------------------------- the robot's online recalibration

from export.robot import recalibrate as robot  # noqa: E402
from export.robot.online import TrackPrediction  # noqa: E402


def _one_gaussian_prediction(tid, t, means, covs):
    """A TrackPrediction of a one-mode mixture: means (P, 2), covs (P, 2, 2)."""
    return TrackPrediction(tid, np.asarray(t, float), means, "model", None, covs, means[None], np.ones(1), covs[None])


@pytest.mark.parametrize("settings", [{}, {"prior_windows": 2.0, "history": 20, "gamma": 0.05},
                                      {"history": 10 ** 6, "gamma": 0.0}], ids=["shipped", "short ring, fast ACI", "pooled"])
def test_robot_levels_equal_the_evaluation_on_the_same_stream(settings):
    """Windows replayed as tracks in clock order (each window its own track, its samples at the grid times):
    the robot's levels after each update equal eval.recalibration.levels_online, prior included, with the shipped
    settings, a ring shorter than the stream and a fast ACI step, and every rank pooled without ACI."""
    rng = np.random.default_rng(3)
    rate, p, per_clock, clocks = 2.5, 4, 3, 30
    n = per_clock * clocks
    clock = np.repeat(np.arange(clocks) / rate, per_clock)
    last = rng.normal(size=(n, 2))
    mean = last[:, None] + rng.normal(size=(n, p, 2))
    cov = np.broadcast_to(np.eye(2) * 0.5, (n, p, 2, 2)).copy()
    fut = mean + rng.normal(size=(n, p, 2)) * 1.3  # over-confident: wider than predicted
    ranks = unc.coverage_per_agent(np.ones((n, 1)), mean[:, None], cov[:, None], fut, ranks=True)["rank"]
    val = unc.coverage_per_agent(np.ones((n, 1)), mean[:, None], cov[:, None],
                                 mean + rng.normal(size=(n, p, 2)), ranks=True)["rank"]
    prior = recal.prior_points(val, np.ones((n, p), bool))
    levels = (0.5, 0.9, 0.95)
    want = recal.levels_online(ranks, np.ones((n, p), bool), clock, rate, levels, prior, **settings)
    cal = robot.OnlineRecalibrator(p, rate, levels, prior=prior, record_every=1, **settings)  # every window kept
    got = np.empty_like(want)
    for k in range(clocks + p):
        now = k / rate
        rows = []
        for i in range(n):
            step = k - int(round(clock[i] * rate))  # 0: the window's last observed frame, j + 1: its step j
            if 0 <= step <= p:
                xy = last[i] if step == 0 else fut[i, step - 1]
                rows.append((i, xy[0], xy[1]))
        cal.observe(now, rows)
        at = np.flatnonzero(np.isclose(clock, now))
        for i in at:
            got[i] = cal.levels()
        cal.record({i: _one_gaussian_prediction(i, clock[i] + np.arange(1, p + 1) / rate, mean[i], cov[i]) for i in at})
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-12)
    ring = min(n, settings.get("history", robot.HISTORY))
    assert cal.outcomes().tolist() == [ring] * p and not cal._pending  # every outcome found, nothing left pending
    assert (got[-1] > np.array(levels)).all()  # it did learn the over-confidence (the test can fail)


def test_robot_outcomes_between_samples_and_across_gaps_by_hand():
    cal = robot.OnlineRecalibrator(2, 2.5, (0.5, 0.9), max_gap_s=0.5, record_every=1)
    zero, eye = np.zeros((2, 2)), np.broadcast_to(np.eye(2), (2, 2, 2))
    cal.observe(0.0, [("a", 0.0, 0.0)])
    cal.record({"a": _one_gaussian_prediction("a", [0.4, 0.8], zero, eye),
                "cv": TrackPrediction("cv", np.array([0.4, 0.8]), zero, "constant_velocity", None)})
    cal.record({"a": _one_gaussian_prediction("a", [0.5, 0.9], zero, eye)})  # less than a step later: not kept
    assert len(cal._pending["a"]) == 1 and "cv" not in cal._pending
    assert cal.observe(0.3, [("a", 0.0, 0.0)]) == 0
    assert cal.observe(0.5, [("a", 2.0, 0.0)]) == 1  # step 0 at 0.4 s: halfway, x = 1
    assert cal._ranks[0, :1].tolist() == [pytest.approx(1.0 - np.exp(-0.5))]
    assert cal.observe(1.1, [("a", 0.0, 0.0)]) == 0  # step 1 at 0.8 s lies in a 0.6 s gap: no outcome
    assert cal.outcomes().tolist() == [1, 0] and not cal._pending
    np.testing.assert_allclose(cal.levels(), [[1.0 - np.exp(-0.5)] * 2, [0.5, 0.9]])
    np.testing.assert_allclose(cal.radius2(0.9), [1.0, -2.0 * np.log(0.1)])
    with pytest.raises(ValueError, match="not one of the levels"):
        cal.radius2(0.8)
    cal.observe(5.0, [("b", 0.0, 0.0)])
    assert "a" not in cal._last  # unseen for more than stale_after_s: forgotten


def test_robot_mixture_rank_matches_the_evaluation():
    rng = np.random.default_rng(4)
    n, k = 300, 3
    w = rng.dirichlet(np.ones(k), size=n)
    means, covs, x = rng.normal(size=(n, k, 2)), _spd(rng, (n, k)), rng.normal(size=(n, 2))
    got = robot.mixture_rank(x, w, means, covs, np.random.default_rng(0), draws=2000)
    want = unc.coverage_per_agent(w, means[:, :, None], covs[:, :, None], x[:, None], samples=2000,
                                  ranks=True)["rank"][:, 0]
    assert np.abs(got - want).mean() < 0.01 and np.abs(got - want).max() < 0.06  # two independent draws
    one = robot.mixture_rank(x, np.ones((n, 1)), means[:, :1], covs[:, :1], None)
    m2, _ = unc.mahalanobis2(x, means[:, 0], covs[:, 0])
    np.testing.assert_allclose(one, 1.0 - np.exp(-m2 / 2.0))


def test_robot_recalibrator_refuses_bad_settings_in_one_line():
    with pytest.raises(ValueError, match="t_pred >= 1, rate_hz > 0 and levels in"):
        robot.OnlineRecalibrator(0, 2.5)
    with pytest.raises(ValueError, match="levels in"):
        robot.OnlineRecalibrator(12, 2.5, levels=(0.5, 1.0))
    with pytest.raises(ValueError, match=r"prior must be \(points, t_pred\), got \(256, 3\)"):
        robot.OnlineRecalibrator(12, 2.5, prior=np.zeros((256, 3)))
    for bad in (-0.01, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="gamma must be a finite number >= 0"):
            robot.OnlineRecalibrator(12, 2.5, gamma=bad)
    cal = robot.OnlineRecalibrator(2, 2.5, (0.5, 0.9))
    assert cal.observe(0.0, [("a", float("nan"), 0.0), ("b", 1.0, 1.0)]) == 0  # a non-finite row is skipped
    assert "a" not in cal._last and "b" in cal._last


def _drifting_ranks(rng, n, lo, hi):
    """(n, 2) ranks whose distribution drifts from exponent lo to hi through the stream (< 1: over-confident)."""
    return rng.random((n, 2)) ** np.linspace(lo, hi, n)[:, None]


def test_recal_select_chooses_aci_on_drifting_val_streams(tmp_path, monkeypatch):
    """Val recordings that each drift: the tool's val streams (prior from the other recordings) choose an ACI step
    over pooling, score every candidate, keep test out of the choice, and write the table and figure."""
    from eval import recal_select as sel

    monkeypatch.setattr(sel, "PRIOR_GRID", (100.0,))
    monkeypatch.setattr(sel, "HISTORY_GRID", (None,))
    monkeypatch.setattr(sel, "GAMMA_GRID", (0.0, 0.1))  # a step per clock of 10 windows
    rng = np.random.default_rng(5)
    arrays = {}
    for scene in ("ethucy/a", "ethucy/b"):
        val = np.concatenate([_drifting_ranks(rng, 600, 0.3, 3.0) for _ in range(3)])
        rec = np.repeat(np.arange(3), 600)
        clk = np.tile(np.repeat(np.arange(60.0), 10), 3) / 2.5 + rec * 1000.0
        test = _drifting_ranks(rng, 800, 3.0, 0.3)
        fields = {"test_rank": test, "test_mask": np.ones_like(test, bool),
                  "test_clock": np.repeat(np.arange(80.0), 10) / 2.5, "val_rank": val,
                  "val_mask": np.ones_like(val, bool), "val_clock": clk, "val_recording": rec}
        arrays.update({f"{scene}|m|{k}": v for k, v in fields.items()})
    np.savez(tmp_path / "ranks.npz", **arrays)
    streams = sel.val_streams(sel.load(tmp_path / "ranks.npz")[("ethucy/a", "m")])
    assert [s[0] for s in streams] == [0, 1, 2] and all(len(s[1]) == 600 for s in streams)
    assert sel.main(["--ranks", str(tmp_path / "ranks.npz"), "--out", str(tmp_path / "out"), "--no-progress"]) == 0
    df = pd.read_csv(tmp_path / "out" / "recal_select.csv")
    val = df[df["split"] == "val"].set_index("gamma")
    assert val.loc[0.1, "val score"] < val.loc[0.0, "val score"] - 0.02  # drift: ACI is nearer nominal
    md = (tmp_path / "out" / "recal_select.md").read_text()
    assert "| **100** | all | 0.1 |" in md and (tmp_path / "out" / "recal_select.png").stat().st_size > 1000
    test = df[df["split"] == "test"]
    # the shipped settings (not on this grid) and the ones before beside the choice, each scene once
    assert set(test["candidate"]) == {"chosen on val", "shipped", "before"} and len(test) == 6  # before = best w/o ACI


def test_recal_select_names_the_file_it_cannot_use(tmp_path, capsys):
    from eval import recal_select as sel

    np.savez(tmp_path / "r.npz", **{"ethucy/a|m|test_rank": np.zeros((2, 2))})
    assert sel.main(["--ranks", str(tmp_path / "r.npz"), "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert "r.npz" in err and "val_rank" in err and not (tmp_path / "o").exists()


def test_recal_select_help_names_its_grid():
    """--help (the module docstring) states the grid it searches: it must change with the grid."""
    from eval import recal_select as sel

    doc = " ".join(sel.__doc__.split())
    grid = lambda values: " / ".join(f"{v:g}" for v in values)  # noqa: E731
    assert f"prior weight {grid(sel.PRIOR_GRID)} windows" in doc
    assert f"ACI step per clock 0 (off) / {grid(sel.GAMMA_GRID[1:])}" in doc and sel.GAMMA_GRID[0] == 0
    assert f"history {sel.HISTORY_GRID[1]} ranks per step / all" in doc and sel.HISTORY_GRID[0] is None
    assert f"fewer than {sel.MIN_WINDOWS} windows" in doc
