"""data.label_rule (data_prep/label_rule.py): the "robust" window label on hand-made scenes, its stability under
jitter, its plumbing through prepare (whole grid and chunks, the standard ETH/UCY windows) and the config option."""
from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from sklearn.cluster import DBSCAN

from configs import schema as config_lib
from configs.schema import Config, ConfigError, DataConfig, apply_overrides
from data_prep import label_rule as lr
from data_prep import prepare as prep
from eval.label_stability import jittered

RATE = 2.5
CHAOTIC, MIXED, STRUCTURED = 0, 1, 2


def _walkers(starts, vels, n_frames=30, scene="s"):
    """Straight walkers at RATE from positions starts with velocities vels [m/s], all present n_frames frames."""
    t = np.arange(n_frames) / RATE
    rows = []
    for i, (p, v) in enumerate(zip(starts, vels)):
        xy = np.asarray(p, float) + np.asarray(v, float)[None] * t[:, None]
        rows.append(pd.DataFrame({"scene": scene, "t": t, "id": i, "x": xy[:, 0], "y": xy[:, 1]}))
    return pd.concat(rows, ignore_index=True)


def _group(n, p0, v, gap=0.7):
    """n people side by side, gap [m] apart, around p0, all at velocity v."""
    v = np.asarray(v, float)
    side = np.array([-v[1], v[0]]) / np.linalg.norm(v)
    return [np.asarray(p0, float) + side * gap * (k - (n - 1) / 2) for k in range(n)], [v] * n


def _loners(n):
    """n people 8 m apart walking at 1.1 m/s in directions 60 degrees or more apart: nobody moves with anybody."""
    ang = np.deg2rad([10, 75, 140, 200, 260, 320][:n])
    return [(8.0 * (k % 3), 8.0 * (k // 3) + 20.0) for k in range(n)], [1.1 * np.array([np.cos(a), np.sin(a)]) for a in ang]


def _scenes():
    g, gv = _group(4, (0, 0), (1.2, 0.1))
    back, bv = _group(3, (14, 6), (-1.3, 0.0))  # an opposite stream in its own lane
    lone, lv = _loners(6)
    g3, gv3 = _group(3, (0, 0), (1.2, 0.1))
    l3, lv3 = _loners(3)
    return {STRUCTURED: _walkers(g + back, gv + bv), CHAOTIC: _walkers(lone, lv), MIXED: _walkers(g3 + l3, gv3 + lv3)}


def _labels(tracks, rule="robust", **kw):
    a = prep.prepare_presplit({"test": tracks}, DataConfig(label_rule=rule, **kw), "hand")["test"][0]
    return a["label"], a["label_score"]


# ----------------------------------------------------------------------------- the rule on hand-made scenes


@pytest.mark.parametrize("want", [STRUCTURED, CHAOTIC, MIXED], ids=["groups", "loners", "mix"])
def test_hand_made_scenes(want):
    """Groups walking together (two opposite streams) -> structured (score 1: everyone moves with someone);
    people walking alone in different directions -> chaotic (-1); 3 in a group + 3 alone -> mixed (0)."""
    label, score = _labels(_scenes()[want])
    assert label.shape[0] > 0 and np.all(label == want)
    assert np.all(score == {STRUCTURED: 1.0, CHAOTIC: -1.0, MIXED: 0.0}[want])


def test_stable_under_jitter_where_the_thesis_rule_flips():
    """0.1 m white noise on every position (5 seeds): no robust label moves on any scene; the thesis rule loses
    the structured scene in most windows (its one-step velocities)."""
    for want, tracks in _scenes().items():
        for seed in range(5):
            label, score = _labels(jittered(tracks, 0.1, seed))
            assert np.all(label == want), (want, seed)
    clean = _labels(_scenes()[STRUCTURED], "thesis")[0]
    noisy = _labels(jittered(_scenes()[STRUCTURED], 0.1, 0), "thesis")[0]
    assert np.all(clean == STRUCTURED) and np.mean(noisy != clean) > 0.5


def test_score_is_the_frame_weighted_share_moving_with_someone():
    """A pair together 12 future frames + one loner there 8 of them: (2*12 - 8) / 32 = 0.5, mixed (0.5 itself is
    mixed); a person with fewer than MIN_FIT_FRAMES frames does not count, and a window where nobody counts has
    no label."""
    T = 12
    xy = np.zeros((T, 4, 2))
    t = np.arange(T) / RATE
    xy[:, 0] = np.stack([1.2 * t, 0 * t], 1)
    xy[:, 1] = np.stack([1.2 * t, 0 * t + 0.6], 1)
    xy[:, 2] = np.stack([20 - t, 10 + 0 * t], 1)
    xy[:, 3] = np.stack([-20 + 0 * t, t], 1)
    mask = np.ones((T, 4), bool)
    mask[8:, 2] = False                        # the loner: 8 frames
    mask[3:, 3] = False                        # 3 frames: left out
    frames = np.arange(T)[None]
    score, total = lr.window_scores(xy, mask, frames, 1 / RATE)
    assert total.tolist() == [32] and score[0] == 0.5
    assert lr.window_labels(xy, mask, frames, 1 / RATE)[1].tolist() == [MIXED]
    only_short = mask & (np.arange(4) == 3)[None]
    assert lr.window_labels(xy, only_short, frames, 1 / RATE)[1].tolist() == [-1]
    empty = lr.window_labels(xy, mask, np.zeros((0, T), np.int64), 1 / RATE)
    assert empty[0].shape == (0,) and empty[1].shape == (0,)


def test_thresholds():
    """chaotic below -0.4 (under 30 % of people-frames moving with someone), structured above 0.5 (over 75 %);
    both thresholds themselves are mixed."""
    got = lr.classify(np.array([-1.0, -0.4000001, -0.4, 0.0, 0.5, 0.5000001, 1.0]))
    assert got.tolist() == [CHAOTIC, CHAOTIC, MIXED, MIXED, MIXED, STRUCTURED, STRUCTURED] and got.dtype == np.int64
    assert (lr.CHAOTIC_BELOW, lr.STRUCTURED_ABOVE) == (-0.4, 0.5)


def test_future_lines_recover_straight_walks_with_gaps():
    rng = np.random.default_rng(0)
    F, A = 15, 5
    p0, v = rng.uniform(-5, 5, (A, 2)), rng.uniform(-2, 2, (A, 2))
    t = np.arange(F) / RATE
    xy = p0[None] + v[None] * t[:, None, None]
    mask = rng.random((F, A)) < 0.7
    mask[:, 0] = True
    xy[~mask] = np.nan
    frames = np.array([np.arange(12), np.arange(3, 15)])
    p, vel, n = lr.future_lines(xy, mask, frames, 1 / RATE)
    assert n.tolist() == mask[frames].sum(axis=1).tolist()
    fit = n >= 2
    assert np.allclose(vel[fit], np.broadcast_to(v, vel.shape)[fit], atol=1e-9)
    mid = 0.5 * (t[frames[:, 0]] + t[frames[:, -1]])  # the middle of each window's future
    assert np.allclose(p[fit], (p0[None] + v[None] * mid[:, None, None])[fit], atol=1e-9)


@pytest.mark.parametrize("min_samples", [1, 2, 3])
def test_members_are_sklearn_dbscan_non_noise(min_samples):
    rng = np.random.default_rng(min_samples)
    for _ in range(40):
        k = int(rng.integers(1, 14))
        pts = rng.uniform(0, 4, (1, k, 4))
        got = lr.members(pts, np.ones((1, k), bool), 1.0, min_samples)[0]
        want = DBSCAN(eps=1.0, min_samples=min_samples).fit(pts[0]).labels_ != -1
        assert np.array_equal(got, want)
    pts = rng.uniform(0, 4, (2, 9, 4))  # padding (valid False) is neither a member nor a neighbour
    valid = np.ones((2, 9), bool)
    valid[1, 5:] = False
    got = lr.members(pts, valid, 1.0, 2)
    assert np.array_equal(got[1, :5], DBSCAN(eps=1.0, min_samples=2).fit(pts[1, :5]).labels_ != -1)
    assert not got[1, 5:].any()


# ----------------------------------------------------------------------------- prepare, chunks, standard windows


def test_robust_changes_only_labels_and_chunks_give_the_whole_grid(monkeypatch, smoke_cfg, smoke_tracks):
    tracks, kinds = smoke_tracks
    robust = dataclasses.replace(smoke_cfg.data, label_rule="robust")
    thesis = prep.prepare(tracks, smoke_cfg.data, "sim", kinds)
    ref = prep.prepare(tracks, robust, "sim", kinds)
    with monkeypatch.context() as m:
        m.setattr(prep, "GRID_CELLS", 30)
        got = prep.prepare(tracks, robust, "sim", kinds)
    for split in ref:
        a, b, c = ref[split][0], got[split][0], thesis[split][0]
        for k in a:
            assert a[k].tobytes() == b[k].tobytes(), (split, k)
            if k not in ("label", "label_score"):
                assert a[k].tobytes() == c[k].tobytes(), (split, k)
        assert ref[split][1]["prep"]["label_rule"] == "robust" and thesis[split][1]["prep"]["label_rule"] == "thesis"
    test = ref["test"][0]
    assert (test["label"] >= 0).all() and np.mean(test["label"] == test["kind"]) > 0.9


def test_standard_windows_use_the_rule():
    from data_prep.standard import standard_windows

    tracks = _scenes()[MIXED].assign(t=lambda d: d["t"] * 25.0)  # annotated frames at 25 fps video
    w = standard_windows(tracks, data_cfg=DataConfig(label_rule="robust"), decimals=None)
    assert w["label"].shape[0] > 0 and np.all(w["label"] == MIXED) and np.all(w["label_score"] == 0.0)
    tracks = _scenes()[STRUCTURED].assign(t=lambda d: d["t"] * 25.0)
    assert np.all(standard_windows(tracks, data_cfg=DataConfig(label_rule="robust"), decimals=None)["label"] == STRUCTURED)


# ----------------------------------------------------------------------------- the config option


def test_config_option():
    assert DataConfig().label_rule == "thesis" and Config().data.label_rule == "thesis"
    assert tuple(config_lib.CHOICES["data.label_rule"]) == lr.RULES
    assert apply_overrides(Config(), ["data.label_rule=robust"]).data.label_rule == "robust"
    with pytest.raises(ConfigError, match=r"^config data.label_rule must be one of \['thesis', 'robust'\], got 'bogus'"):
        apply_overrides(Config(), ["data.label_rule=bogus"])
    with pytest.raises(ConfigError, match="data.label_rule must be one of"):
        config_lib.validate_section(DataConfig(label_rule="dbscan"))
    with pytest.raises(ValueError, match="unknown label rule 'x'"):
        prep.scene_windows(np.zeros((20, 1, 2)), np.ones((20, 1), bool), np.arange(1), np.arange(20) / RATE,
                           dataclasses.replace(DataConfig(), label_rule="x"))


def test_default_is_the_thesis_rule(smoke_cfg, smoke_tracks):
    """The default config's labels are the thesis rule's (golden tests and README tables unchanged): per window
    the people-frame mean of export.robot.features.structure_scores over its future frames, thresholded."""
    from export.robot import clustering, features

    tracks, kinds = smoke_tracks
    d = smoke_cfg.data
    assert d.label_rule == "thesis"
    a, meta = prep.prepare(tracks, d, "sim", kinds)["test"]
    for si in np.unique(a["scene"]):
        xy, mask, _, times = prep.scene_grid(tracks[tracks["scene"] == meta["scenes"][si]], d.rate_hz, "sim")
        sums, counts = features.structure_scores(xy, mask, 1 / d.rate_hz, d.dbscan_eps, d.dbscan_min_samples,
                                                 d.cluster_vel_weight_s)
        sel = a["scene"] == si
        present = np.searchsorted(times, a["t_last"][sel])
        fut = present[:, None] + 1 + np.arange(d.t_pred)
        score = sums[fut].sum(axis=1) / counts[fut].sum(axis=1)
        assert np.array_equal(a["label_score"][sel], score.astype(np.float32))
        assert np.array_equal(a["label"][sel], clustering.context_class(score))
