"""Resampling onto the common grid t = k / rate_hz: hand-computed values, gaps, cleaning rules, headings."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _util import shared_data

from data_prep.resample import resample, summary
from data_prep.tracks import TrackFileError

ROOT = Path(__file__).resolve().parents[1]




def table(rows, heading=False):
    cols = ["scene", "t", "id", "x", "y"] + (["heading"] if heading else [])
    return pd.DataFrame(rows, columns=cols)


def rows_of(df):
    return [tuple(r) for r in df.itertuples(index=False)]


def assert_rows(df, want):
    """(scene, t, id) exactly, x and y (and heading) to 1e-12."""
    got = rows_of(df)
    assert len(got) == len(want), (got, want)
    for g, w in zip(got, want):
        assert g[:3] == tuple(w[:3]), (got, want)
        assert g[3:] == pytest.approx(tuple(w[3:]), abs=1e-12), (got, want)


def test_interpolated_values_at_grid_points_and_sync():
    df = table([
        ("s", 0.1, 1, 0.0, 1.0),
        ("s", 0.5, 1, 4.0, 1.0),
        ("s", 0.9, 1, 8.0, 3.0),
        ("s", 0.0, 2, 10.0, 0.0),
        ("s", 0.4, 2, 11.0, 0.5),
        ("s", 0.8, 2, 12.0, 1.0),
    ])
    out = resample(df, 2.5, 1.0, "hand")
    assert list(out.columns) == ["scene", "t", "id", "x", "y"]
    # id 1 at 0.4: 0.75 of the way 0.1 -> 0.5 ; at 0.8: 0.75 of the way 0.5 -> 0.9
    assert_rows(out, [("s", 0.0, 2, 10.0, 0.0), ("s", 0.4, 1, 3.0, 1.0), ("s", 0.4, 2, 11.0, 0.5),
                      ("s", 0.8, 1, 7.0, 2.5), ("s", 0.8, 2, 12.0, 1.0)])
    assert out["id"].dtype == np.int64 and out["t"].dtype == np.float64


def test_times_are_exactly_k_over_rate():
    t = np.arange(0, 2501) * 0.4 + 0.013  # 1000 s, off-grid phase
    df = pd.DataFrame({"scene": "a", "t": t, "id": 7, "x": t * 0.5, "y": -t})
    out = resample(df, 2.5, 1.0, "long")
    k = np.arange(1, 2501)  # 0.4 .. 1000.0 lie inside [0.013, 1000.013]
    assert np.array_equal(out["t"].to_numpy(), k / 2.5)
    np.testing.assert_allclose(out["x"].to_numpy(), k / 2.5 * 0.5, atol=1e-9)
    np.testing.assert_allclose(out["y"].to_numpy(), -k / 2.5, atol=1e-9)


def test_split_at_gap_with_new_ids():
    df = table([
        ("s", 0.0, 5, 0.0, 0.0), ("s", 0.4, 5, 1.0, 0.0), ("s", 0.8, 5, 2.0, 0.0),
        # gap of 2.2 s > 1.0: new part, resampled on its own (no points 1.2 .. 2.8)
        ("s", 3.0, 5, 10.0, 0.0), ("s", 3.4, 5, 14.0, 0.0),
        ("s", 0.0, 7, 0.0, 5.0), ("s", 0.4, 7, 0.0, 6.0),
        ("s", 2.0, 7, 0.0, 9.0), ("s", 2.4, 7, 0.0, 10.0),
        ("other", 0.0, 5, 1.0, 1.0), ("other", 0.4, 5, 1.0, 1.0),
    ])
    out = resample(df, 2.5, 1.0, "gaps")
    s = out[out.scene == "s"]
    # fresh ids start above the scene's largest id (7): id 5's 2nd part -> 8, id 7's 2nd part -> 9
    assert_rows(s[s.id == 5], [("s", 0.0, 5, 0.0, 0.0), ("s", 0.4, 5, 1.0, 0.0), ("s", 0.8, 5, 2.0, 0.0)])
    p2 = s[s.id == 8]
    assert list(p2.t) == [3.2] and p2.x.iloc[0] == pytest.approx(12.0)  # only k = 8 lies in [3.0, 3.4]
    assert_rows(s[s.id == 7], [("s", 0.0, 7, 0.0, 5.0), ("s", 0.4, 7, 0.0, 6.0)])
    assert list(s[s.id == 9].t) == [2.0, 2.4]
    assert not ((s.t > 0.8) & (s.t < 2.0)).any()  # nothing interpolated across the gaps
    assert_rows(out[out.scene == "other"], [("other", 0.0, 5, 1.0, 1.0), ("other", 0.4, 5, 1.0, 1.0)])
    assert out.attrs["split_ids"] == {"s": {8: 5, 9: 7}}
    # gaps up to max_gap_s are not split (id 5: 2.2 s, id 7: 1.6 s)
    assert set(resample(df, 2.5, 2.2, "gaps").query("scene == 's'").id) == {5, 7}


def test_new_ids_from():
    df = table([("s", 0.0, 5, 0.0, 0.0), ("s", 2.0, 5, 1.0, 0.0), ("s", 4.0, 5, 2.0, 0.0), ("s", 0.0, 6, 0.0, 0.0)])
    assert sorted(set(resample(df, 2.5, 1.0, "n").id)) == [5, 6, 7, 8]
    out = resample(df, 2.5, 1.0, "n", new_ids_from=100)
    assert sorted(set(out.id)) == [5, 6, 100, 101] and out.attrs["split_ids"] == {"s": {100: 5, 101: 5}}
    assert list(out[out.id == 101].t) == [4.0]
    with pytest.raises(ValueError, match="new_ids_from=6 does not exceed the ids of scene s"):
        resample(df, 2.5, 1.0, "n", new_ids_from=6)


def test_split_first_part_dropped_keeps_id():
    df = table([
        ("s", 0.1, 3, 9.0, 9.0),  # a lone sample between grid points: covers no grid point
        ("s", 2.0, 3, 0.0, 0.0), ("s", 2.4, 3, 1.0, 0.0),
        ("s", 0.8, 4, 5.0, 5.0),  # a lone sample on the grid: kept
    ])
    out = resample(df, 2.5, 1.0, "drop")
    assert_rows(out, [("s", 0.8, 4, 5.0, 5.0), ("s", 2.0, 3, 0.0, 0.0), ("s", 2.4, 3, 1.0, 0.0)])
    assert out.attrs["split_ids"] == {}


def test_unsorted_input_and_exact_duplicates():
    df = table([
        ("b", 0.2, 1, 0.0, 0.0), ("b", 1.0, 1, 8.0, 4.0),
        ("a", 0.0, 2, 1.0, 1.0), ("a", 0.4, 2, 2.0, 2.0), ("a", 0.8, 2, 3.0, 3.0),
    ])
    ref = resample(df, 2.5, 1.0, "ref")
    assert_rows(ref, [("a", 0.0, 2, 1.0, 1.0), ("a", 0.4, 2, 2.0, 2.0), ("a", 0.8, 2, 3.0, 3.0),
                      ("b", 0.4, 1, 2.0, 1.0), ("b", 0.8, 1, 6.0, 3.0)])
    shuffled = df.sample(frac=1.0, random_state=3).reset_index(drop=True)
    assert rows_of(resample(shuffled, 2.5, 1.0, "shuffled")) == rows_of(ref)
    dup = pd.concat([df, df.iloc[[0, 3, 3]]], ignore_index=True).sample(frac=1.0, random_state=1)
    assert rows_of(resample(dup, 2.5, 1.0, "dup")) == rows_of(ref)


def test_conflicting_duplicate_rejected():
    df = table([("sc", 0.0, 4, 0.0, 0.0), ("sc", 0.4, 4, 1.0, 0.0), ("sc", 0.4, 4, 1.5, 0.0)])
    with pytest.raises(TrackFileError) as e:
        resample(df, 2.5, 1.0, "my.csv")
    msg = str(e.value)
    assert msg.startswith("my.csv: conflicting positions") and "scene sc" in msg and "id 4" in msg and "t=0.4" in msg
    assert "\n" not in msg


def test_heading_interpolates_the_short_way_round():
    df = table([("s", 0.0, 1, 0.0, 0.0, 3.0), ("s", 0.8, 1, 0.8, 0.0, -3.0)], heading=True)
    out = resample(df, 5.0, 1.0, "wrap")
    assert list(out.columns) == ["scene", "t", "id", "x", "y", "heading"]
    d = 2 * math.pi - 6.0  # the short way from 3.0 up to -3.0 + 2 pi
    want = [3.0, 3.0 + d / 4, 3.0 + d / 2, 3.0 + 3 * d / 4 - 2 * math.pi, -3.0]
    np.testing.assert_allclose(out["heading"].to_numpy(), want, atol=1e-12)
    assert out["heading"].iloc[2] == pytest.approx(math.pi, abs=1e-12)  # through pi, not 0
    # 3.1 -> -3.1 at the midpoint: +-pi, never near 0
    mid = resample(table([("s", 0.0, 1, 0, 0, 3.1), ("s", 0.8, 1, 0, 0, -3.1)], heading=True), 2.5, 1.0, "w")
    assert abs(abs(mid["heading"].iloc[1]) - math.pi) < 1e-12
    # range (-pi, pi]: -pi comes back as pi; several turns unwrap correctly
    lone = resample(table([("s", 0.4, 1, 0, 0, -math.pi)], heading=True), 2.5, 1.0, "w")
    assert lone["heading"].iloc[0] == pytest.approx(math.pi)
    spin = table([("s", 0.4 * i, 1, 0, 0, (0.5 * i + math.pi) % (2 * math.pi) - math.pi) for i in range(30)], heading=True)
    h = resample(spin, 5.0, 1.0, "spin")["heading"].to_numpy()
    assert np.all(h > -math.pi) and np.all(h <= math.pi)
    np.testing.assert_allclose(np.angle(np.exp(1j * (np.arange(h.size) * 0.25 - h))), 0, atol=1e-9)


def test_heading_not_unwrapped_across_tracks_or_gaps():
    df = table([("s", 0.0, 1, 0, 0, 3.0), ("s", 0.4, 1, 0, 0, 3.0),
                ("s", 0.0, 2, 0, 0, -3.0), ("s", 0.8, 2, 0, 0, -3.0),
                ("s", 5.0, 2, 0, 0, 1.0), ("s", 5.2, 2, 0, 0, 1.0)], heading=True)
    out = resample(df, 5.0, 1.0, "hw")
    np.testing.assert_allclose(out[out.id == 2]["heading"], -3.0)
    np.testing.assert_allclose(out[out.id == 3]["heading"], 1.0)


@pytest.mark.parametrize("change, message", [
    (lambda d: d.drop(columns=["y"]), "src.csv: missing columns ['y']"),
    (lambda d: d.assign(t=[0.0, np.nan, 0.8]), "src.csv: 1 non-finite or non-numeric values in column 't'"),
    (lambda d: d.assign(x=[0.0, np.inf, 1.0]), "src.csv: 1 non-finite or non-numeric values in column 'x'"),
    (lambda d: d.assign(y=["0", "a", "1"]), "src.csv: 1 non-finite or non-numeric values in column 'y'"),
    (lambda d: d.assign(id=[1, 1.5, 1]), "src.csv: column 'id' must hold integers"),
    (lambda d: d.assign(heading=[0.0, np.nan, 1.0]), "column 'heading'"),
    (lambda d: d.iloc[:0], "src.csv: no rows"),
])
def test_bad_tables(change, message):
    df = table([("s", 0.0, 1, 0.0, 0.0), ("s", 0.4, 1, 1.0, 0.0), ("s", 0.8, 1, 2.0, 0.0)])
    with pytest.raises(TrackFileError) as e:
        resample(change(df), 2.5, 1.0, "src.csv")
    assert str(e.value).startswith("src.csv: ") and message in str(e.value)


def test_bad_parameters():
    df = table([("s", 0.0, 1, 0.0, 0.0)])
    with pytest.raises(ValueError, match="rate_hz"):
        resample(df, 0.0, 1.0, "p")
    with pytest.raises(ValueError, match="max_gap_s"):
        resample(df, 2.5, -1.0, "p")


def _reference(df, rate, gap):
    """Per-track loop with np.interp: the obvious implementation, for comparison."""
    out = []
    for (scene, tid), d in df.sort_values(["scene", "id", "t"]).groupby(["scene", "id"]):
        t, x, y = d.t.to_numpy(), d.x.to_numpy(), d.y.to_numpy()
        cuts = np.flatnonzero(np.diff(t) > gap) + 1
        for part, (a, b) in enumerate(zip(np.r_[0, cuts], np.r_[cuts, t.size])):
            k = np.arange(math.ceil(t[a] * rate - 1e-9), math.floor(t[b - 1] * rate + 1e-9) + 1)
            q = k / rate
            out += [(scene, kk, tid, part, xx, yy) for kk, xx, yy in
                    zip(k, np.interp(q, t[a:b], x[a:b]), np.interp(q, t[a:b], y[a:b]))]
    return out


def test_matches_per_track_np_interp():
    rng = np.random.default_rng(0)
    parts = []
    for scene in ("a", "b"):
        for tid in range(40):
            n = int(rng.integers(1, 40))
            t = np.cumsum(rng.choice([0.37, 0.41, 0.45, 1.7], size=n, p=[0.3, 0.3, 0.3, 0.1])) + rng.uniform(0, 5)
            parts.append(pd.DataFrame({"scene": scene, "t": t, "id": tid, "x": rng.normal(size=n), "y": rng.normal(size=n)}))
    df = pd.concat(parts, ignore_index=True).sample(frac=1.0, random_state=0)
    out = resample(df, 2.5, 1.0, "random")
    ref = _reference(df, 2.5, 1.0)
    assert len(out) == len(ref)
    split = out.attrs["split_ids"]
    orig = np.array([split.get(s, {}).get(i, i) for s, i in zip(out.scene, out.id)])
    got = sorted(zip(out.scene, np.round(out.t * 2.5).astype(int), orig, out.x, out.y))
    want = sorted((s, k, i, x, y) for s, k, i, _, x, y in ref)
    for g, w in zip(got, want):
        assert g[:3] == w[:3]
        assert g[3] == pytest.approx(w[3], abs=1e-12) and g[4] == pytest.approx(w[4], abs=1e-12)
    assert not out.duplicated(["scene", "t", "id"]).any()


def test_summary_by_hand():
    df = table([("a", 0.0, 1, 0, 0), ("a", 0.4, 1, 0, 0), ("a", 1.2, 1, 0, 0), ("a", 0.5, 2, 0, 0),
                ("b", 10.0, 1, 0, 0), ("b", 10.4, 1, 0, 0)])
    s = summary(df)
    assert s["n_tracks"] == 3 and s["n_scenes"] == 2 and s["n_rows"] == 6
    assert s["duration_s"] == pytest.approx(1.2 + 0.4)
    assert s["t_min"] == 0.0 and s["t_max"] == 10.4
    assert s["median_dt_s"] == pytest.approx(0.4) and s["rate_hz"] == pytest.approx(2.5)


def test_shared_thor_on_grid_after_resampling():
    from data_prep.formats import thor

    root = shared_data() / "thor_cliff"
    for path in sorted(root.rglob("*.csv")):
        raw = thor.read(path)
        out = resample(raw, 2.5, 1.0, str(path))
        k = out["t"].to_numpy() * 2.5
        assert np.abs(k - np.round(k)).max() < 1e-9
        assert not out.duplicated(["scene", "t", "id"]).any()
        s = summary(out)
        assert s["median_dt_s"] == pytest.approx(0.4) and s["rate_hz"] == pytest.approx(2.5)
        assert s["t_min"] >= raw["t"].min() and s["t_max"] <= raw["t"].max()
        # within a track every step is exactly one grid step (gaps above 1 s became new ids)
        d = out.sort_values(["id", "t"])
        steps = np.diff(np.round(d.t.to_numpy() * 2.5))[d.id.to_numpy()[1:] == d.id.to_numpy()[:-1]]
        assert np.all(steps == 1)
