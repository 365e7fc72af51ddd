"""The seeded social-force crowd simulator (data_prep.simulate)."""
from __future__ import annotations

import dataclasses

import numpy as np
import pandas as pd
import pytest
from sklearn.cluster import DBSCAN
from sklearn.metrics import silhouette_samples

from configs.schema import SimConfig
from data_prep.simulate import KINDS, simulate, simulate_scene

SMALL = dataclasses.replace(SimConfig(), n_scenes=6, duration_s=20.0)


@pytest.fixture(scope="module")
def small():
    return simulate(SMALL)


def _track_frames(df: pd.DataFrame, rate_hz: float) -> pd.DataFrame:
    """Per-row frame index k and backward-difference velocity (0 where the previous frame is missing)."""
    out = df.sort_values(["scene", "id", "t"]).copy()
    out["k"] = np.round(out["t"].to_numpy() * rate_hz).astype(np.int64)
    g = out.groupby(["scene", "id"])
    dk = g["k"].diff()
    has_prev = (dk == 1).to_numpy()
    out["vx"] = np.where(has_prev, g["x"].diff().to_numpy() * rate_hz, 0.0)
    out["vy"] = np.where(has_prev, g["y"].diff().to_numpy() * rate_hz, 0.0)
    out["dk"] = dk
    return out.sort_values(["scene", "k", "id"]).reset_index(drop=True)


def _rule_block_scores(df: pd.DataFrame, rate_hz: float, block: int = 12) -> list[tuple[str, float]]:
    """The downstream context rule (sklearn version): (scene, score) per 12-frame block."""
    fr = _track_frames(df, rate_hz)
    scores = []
    for scene, g in fr.groupby("scene", sort=True):
        per_frame = {}
        for k, f in g.groupby("k", sort=True):
            pts = f[["x", "y", "vx", "vy"]].to_numpy()  # velocity weight 1.0 s
            lab = DBSCAN(eps=1.0, min_samples=2).fit_predict(pts)
            val = -np.ones(len(pts))
            n_clusters = len(set(lab.tolist()) - {-1})
            if n_clusters >= 2:
                member = lab >= 0
                val[member] = silhouette_samples(pts[member], lab[member])
            elif n_clusters == 1:
                val[lab >= 0] = 1.0
            per_frame[k] = (val.sum(), len(val))
        ks = sorted(per_frame)
        for b in range(len(ks) // block):
            chunk = ks[b * block:(b + 1) * block]
            total = sum(per_frame[k][0] for k in chunk)
            count = sum(per_frame[k][1] for k in chunk)
            scores.append((scene, total / max(count, 1)))
    return scores


def _rule_class(score: float) -> str:
    return "chaotic" if score < -0.5 else ("structured" if score > 0.5 else "mixed")


# ---------------------------------------------------------------- determinism


def test_same_config_same_tracks(small):
    tracks, kinds = small
    again, kinds_again = simulate(SMALL)
    pd.testing.assert_frame_equal(tracks, again)
    assert kinds == kinds_again


def test_different_seed_differs(small):
    tracks, _ = small
    other, _ = simulate(dataclasses.replace(SMALL, seed=SMALL.seed + 1))
    s0 = tracks[tracks.scene == "sim_000"]
    s1 = other[other.scene == "sim_000"]
    assert len(s0) != len(s1) or not np.allclose(s0[["x", "y"]].to_numpy(), s1[["x", "y"]].to_numpy())


def test_scenes_independent_of_each_other(small):
    tracks, _ = small
    fewer, _ = simulate(dataclasses.replace(SMALL, n_scenes=2))
    for scene in ("sim_000", "sim_001"):
        a = tracks[tracks.scene == scene].reset_index(drop=True)
        b = fewer[fewer.scene == scene].reset_index(drop=True)
        pd.testing.assert_frame_equal(a, b)


def test_simulate_scene_matches_simulate(small):
    tracks, _ = small
    one = simulate_scene("structured", SMALL, np.random.default_rng([SMALL.seed, 2]), "sim_002")
    pd.testing.assert_frame_equal(one, tracks[tracks.scene == "sim_002"].reset_index(drop=True))
    with pytest.raises(ValueError, match="unknown scene kind"):
        simulate_scene("calm", SMALL, np.random.default_rng(0), "x")


# ---------------------------------------------------------------- schema


def test_schema(small):
    tracks, kinds = small
    assert list(tracks.columns) == ["scene", "t", "id", "x", "y"]
    assert pd.api.types.is_string_dtype(tracks["scene"])
    assert all(isinstance(s, str) for s in tracks["scene"].unique())
    assert tracks["t"].dtype == np.float64
    assert tracks["id"].dtype == np.int64
    assert tracks["x"].dtype == np.float64 and tracks["y"].dtype == np.float64
    assert not tracks.isna().any().any()
    assert not tracks.duplicated(["scene", "t", "id"]).any()
    keys = list(zip(tracks["scene"], tracks["t"], tracks["id"]))
    assert keys == sorted(keys)
    # t on the grid k / rate_hz, k = 0 .. duration * rate - 1
    k = tracks["t"].to_numpy() * SMALL.rate_hz
    assert np.allclose(k, np.round(k), atol=1e-9)
    assert np.array_equal(tracks["t"].to_numpy(), np.round(k) / SMALL.rate_hz)
    n_frames = int(round(SMALL.duration_s * SMALL.rate_hz))
    for _, g in tracks.groupby("scene"):
        assert g["t"].min() == 0.0
        assert g["t"].nunique() == n_frames
        assert np.isclose(g["t"].max(), (n_frames - 1) / SMALL.rate_hz)


def test_kinds_cover_scenes_balanced(small):
    tracks, kinds = small
    assert set(kinds) == set(tracks["scene"].unique())
    assert len(kinds) == SMALL.n_scenes
    for i in range(SMALL.n_scenes):
        assert kinds[f"sim_{i:03d}"] == KINDS[i % 3]
    counts = pd.Series(kinds).value_counts()
    assert set(counts.index) == set(KINDS)
    assert counts.max() - counts.min() == 0


# ---------------------------------------------------------------- plausibility


def test_speeds_below_limit_and_tracks_contiguous(small):
    tracks, _ = small
    fr = _track_frames(tracks, SMALL.rate_hz)
    # each track is one contiguous run of frames (an id is never reused after its person left)
    assert fr["dk"].dropna().eq(1).all()
    speed = np.hypot(fr["vx"], fr["vy"])[fr["dk"] == 1]
    assert speed.max() < 2.5
    assert 0.7 < speed.mean() < 1.5  # walking pace
    assert (speed > 0.2).mean() > 0.9  # people walk, they do not stand around


def test_people_stay_in_area(small):
    tracks, _ = small
    assert tracks["x"].between(0.0, SMALL.area_m).all()
    assert tracks["y"].between(0.0, SMALL.area_m).all()
    # they use the area, not one corner of it
    assert tracks["x"].std() > 0.15 * SMALL.area_m and tracks["y"].std() > 0.15 * SMALL.area_m


def test_number_present_near_n_people(small):
    tracks, _ = small
    n = tracks.groupby(["scene", "t"]).size()
    assert n.min() >= SMALL.n_people // 2
    assert n.max() <= SMALL.n_people + 5
    assert abs(n.mean() - SMALL.n_people) < 1.0
    assert (n.sub(SMALL.n_people).abs() <= 2).mean() > 0.8


def test_tracks_start_and_end_during_scenes(small):
    tracks, _ = small
    last_t = tracks["t"].max()
    n_late, n_early = [], []
    for scene, g in tracks.groupby("scene"):
        span = g.groupby("id")["t"].agg(["min", "max"])
        n_late.append(int((span["min"] > 0).sum()))  # replacements entering during the scene
        n_early.append(int((span["max"] < last_t).sum()))  # people leaving during the scene
        assert n_late[-1] >= 1 and n_early[-1] >= 1, scene
        # ids are numbered 0.. in order of first appearance
        assert sorted(span.index) == list(range(len(span)))
        assert span["min"].is_monotonic_increasing
    assert np.mean(n_late) >= 3 and np.mean(n_early) >= 3


# ---------------------------------------------------------------- kinds differ


def _nn_alignment(fr: pd.DataFrame) -> float:
    """Mean cosine between each moving person's velocity and their nearest neighbour's."""
    cos = []
    for _, f in fr[fr["dk"] == 1].groupby(["scene", "k"]):
        if len(f) < 2:
            continue
        p = f[["x", "y"]].to_numpy()
        v = f[["vx", "vy"]].to_numpy()
        d = np.linalg.norm(p[:, None] - p[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        nn = d.argmin(axis=1)
        u = v / np.maximum(np.linalg.norm(v, axis=1, keepdims=True), 1e-9)
        cos.append(np.sum(u * u[nn], axis=1))
    return float(np.mean(np.concatenate(cos)))


def test_kinds_differ_measurably(small):
    tracks, kinds = small
    fr = _track_frames(tracks, SMALL.rate_hz)
    fr["kind"] = fr["scene"].map(kinds)
    align = {k: _nn_alignment(fr[fr.kind == k]) for k in KINDS}
    assert align["structured"] > 0.8
    assert align["chaotic"] < 0.4
    assert align["structured"] > align["mixed"] + 0.1 > align["chaotic"] + 0.2
    # individuals' desired speeds spread much more than the groups'
    moving = fr[fr["dk"] == 1]
    spd = np.hypot(moving["vx"], moving["vy"]).groupby(moving["kind"]).std()
    assert spd["chaotic"] > 2.0 * spd["structured"]


def test_context_rule_agrees_with_kind(small):
    tracks, kinds = small
    scores = _rule_block_scores(tracks, SMALL.rate_hz)
    table = pd.crosstab(
        pd.Series([kinds[s] for s, _ in scores], name="true"),
        pd.Series([_rule_class(v) for _, v in scores], name="rule"),
    ).reindex(index=list(KINDS), columns=list(KINDS), fill_value=0)
    per_kind = np.diag(table.to_numpy()) / table.sum(axis=1).to_numpy()
    assert table.sum().sum() == SMALL.n_scenes * (int(SMALL.duration_s * SMALL.rate_hz) // 12)
    assert (per_kind >= 0.7).all(), table
    mean_score = pd.Series({s: v for s, v in scores}).groupby(lambda s: kinds[s]).mean()
    assert mean_score["chaotic"] < -0.5 and mean_score["structured"] > 0.5
    assert -0.4 < mean_score["mixed"] < 0.3
