"""export/robot/online.py on a tracker-like stream (data_prep/noise_stream.py): the fitted grid against the
two-sample rule, the fit rule against a direct implementation of its docstring, and the stream itself."""
import numpy as np
import pandas as pd
import pytest

from data_prep.noise_stream import tracker_stream
from export.robot import online, runtime

RATE = 15.0  # the tracker's rate [Hz]


@pytest.fixture(scope="module")
def model(smoke_models):
    """The context smoke model (tests/conftest.py: shared with tests/test_online.py, trained once)."""
    return runtime.Model.load(smoke_models["context"][2])


def _walkers(n=8, duration=20.0, seed=0, curves=True, t0=0.0):
    """Ground truth of people walking straight lines (even i) and gentle arcs (odd i, radius 5-10 m),
    0.8-1.5 m/s, staggered in and out: the table (rows every 10 ms) and {id: f(t) -> (..., 2)}."""
    rng = np.random.default_rng(seed)
    rows, fns = [], {}
    for i in range(n):
        p0, v, h0 = rng.uniform(0, 10, 2), rng.uniform(0.8, 1.5), rng.uniform(0, 2 * np.pi)
        w = rng.choice([-1.0, 1.0]) * v / rng.uniform(5.0, 10.0) if curves and i % 2 else 0.0
        start, end = (0.0, duration) if i < n - 2 else ((3.0, duration) if i == n - 2 else (0.0, duration - 4.0))

        def f(t, p0=p0, v=v, h0=h0, w=w):
            t = np.asarray(t, np.float64) - t0
            if w == 0.0:
                return p0 + v * t[..., None] * np.array([np.cos(h0), np.sin(h0)])
            return p0 + (v / w) * np.stack([np.sin(h0 + w * t) - np.sin(h0), np.cos(h0) - np.cos(h0 + w * t)], -1)

        t = t0 + np.arange(int(round(start * 100)), int(round(end * 100)) + 1) / 100.0
        xy = f(t)
        rows.append(pd.DataFrame({"t": t, "id": i, "x": xy[:, 0], "y": xy[:, 1]}))
        fns[i] = f
    return pd.concat(rows, ignore_index=True), fns


def _grid_errors(model, stream, fns, warmup_s, **kw):
    """Per-axis squared errors of the grid against the truth, over every message after warmup_s:
    (all frames, frames before the latest)."""
    pred = online.Predictor(model, **kw)
    t_first = stream.messages[0][0]
    every, inner = [], []
    for stamp, rows in stream.messages:
        pred.update(stamp, rows)
        if stamp - t_first < warmup_s:
            continue
        times, ids, xy, mask = pred.grid()
        for a, i in enumerate(ids):
            e = (xy[:, a] - fns[stream.id_map[i]](times)) ** 2  # (G, 2)
            every.append(e[mask[:, a]])
            inner.append(e[:-1][mask[:-1, a]])
    return np.concatenate(every), np.concatenate(inner)


@pytest.mark.parametrize("sigma", [0.05, 0.10])
def test_fit_grid_beats_two_sample_interpolation_on_a_noisy_15hz_stream(model, sigma):
    df, fns = _walkers()
    stream = tracker_stream(df, rate_hz=RATE, jitter_sigma_m=sigma, dropout_p=0.1, seed=1)
    warm = (model.t_obs + 1) / model.rate_hz + 1.0
    old_all, old_inner = _grid_errors(model, stream, fns, warm, resample="interpolate")
    new_all, new_inner = _grid_errors(model, stream, fns, warm)  # resample="fit", the default
    rms = {k: float(np.sqrt(v.mean())) / sigma for k, v in
           {"old": old_all, "new": new_all, "old_inner": old_inner, "new_inner": new_inner}.items()}
    assert new_all.shape == old_all.shape and new_all.shape[0] > 5000  # the same masks, many frames
    # two-sample rule at 15 Hz: grid times fall on samples, so the jitter passes as is (~0.97 sigma
    # with dropouts interpolated); the fit: ~0.42 sigma in the centred windows (<= 7 samples),
    # ~0.75 sigma at the one-sided latest frame (<= 6), ~0.50 sigma over a smoke grid (t_obs = 4)
    assert 0.9 < rms["old"] < 1.05, rms
    assert rms["new"] < 0.55 and rms["new"] < 0.55 * rms["old"], rms
    assert rms["new_inner"] < 0.46 and rms["new_inner"] < 0.46 * rms["old_inner"], rms


def test_noiseless_straight_lines_are_reproduced(model):
    """Straight lines, no jitter, dropouts and an irregular clock, at ROS-sized stamps: the grid is the line."""
    df, fns = _walkers(curves=False, t0=1.7e9)
    stream = tracker_stream(df, rate_hz=RATE, jitter_sigma_m=0.0, dropout_p=0.2, seed=2)
    rng = np.random.default_rng(3)
    messages = [(t + rng.uniform(-0.02, 0.02), rows) for t, rows in stream.messages]  # irregular stamps
    pred = online.Predictor(model)
    n = 0
    for stamp, rows in messages:
        rows = [(i, *fns[i](stamp)) for i, _, _ in rows]  # the truth at the jittered stamp
        pred.update(stamp, rows)
        times, ids, xy, mask = pred.grid()
        for a, i in enumerate(ids):
            err = np.abs(xy[mask[:, a], a] - fns[i](times[mask[:, a]]))
            assert err.size == 0 or err.max() <= 1e-9
            n += err.shape[0]
    assert n > 5000


def test_one_sample_per_window_gives_the_samples_exactly(model):
    """Updates at the grid times with random positions: the fitted grid holds the samples bit for bit."""
    rng = np.random.default_rng(4)
    pred = online.Predictor(model)
    hist, n = {}, 0
    for k in range(30):
        rows = [(i, float(rng.normal()), float(rng.normal())) for i in range(6) if rng.uniform() > 0.2]
        pred.update(1.7e9 + k / model.rate_hz, rows)
        hist[k] = {i: (x, y) for i, x, y in rows}
        times, ids, xy, mask = pred.grid()
        for f, g in enumerate(times):
            row = hist.get(int(round((g - 1.7e9) * model.rate_hz)), {})  # g and the stamp: within an ulp
            for a, i in enumerate(ids):
                if i in row:
                    assert mask[f, a] and tuple(xy[f, a]) == row[i]
                    n += 1
    assert n > 500


def _reference(ts, pos, g, rate, max_gap, snap=online.SNAP_S):
    """The fit rule of the module docstring for one track at one grid time, point by point."""
    n = len(ts)
    after = [j for j in range(n) if ts[j] >= g - snap]
    if after and ts[after[0]] <= g + snap:
        anchor, value, present = after[0], pos[after[0]], True
    elif after and after[0] > 0 and ts[after[0]] - ts[after[0] - 1] <= max_gap:
        lo, hi = after[0] - 1, after[0]
        w = (g - ts[lo]) / (ts[hi] - ts[lo])
        anchor, value, present = lo, pos[lo] + w * (pos[hi] - pos[lo]), True
    else:
        return np.full(2, np.nan), False
    a = b = anchor  # g's segment: no step > max_gap
    while a > 0 and ts[a] - ts[a - 1] <= max_gap:
        a -= 1
    while b < n - 1 and ts[b + 1] - ts[b] <= max_gap:
        b += 1
    is_snap = abs(ts[anchor] - g) <= snap
    lo_off = -1 / rate + 2 * snap if is_snap and anchor == b else -0.5 / rate - snap
    hi_off = 1 / rate - 2 * snap if is_snap and anchor == a else 0.5 / rate + snap
    win = [j for j in range(a, b + 1) if lo_off <= ts[j] - g <= hi_off]
    if len(win) >= 2 and ts[win[0]] <= g + snap and ts[win[-1]] >= g - snap:
        coef = [np.polyfit(np.asarray(ts)[win] - g, np.asarray(pos)[win, c], 1) for c in range(2)]
        value = np.array([coef[0][1], coef[1][1]])
    return value, present


def test_fit_equals_a_direct_implementation_of_the_rule(model):
    """An irregular 5-40 Hz stream with occlusions (some longer than max_gap_s), tracks entering and leaving."""
    rng = np.random.default_rng(5)
    pred = online.Predictor(model, max_gap_s=0.3, history_margin_s=0.5)
    hist = {}
    t, n_fit = 100.0, 0
    for k in range(300):
        t += rng.uniform(1 / 40.0, 1 / 5.0)
        rows = [(i, float(np.sin(t + i) + 0.05 * rng.normal()), float(0.3 * t + 0.05 * rng.normal()))
                for i in range(6) if rng.uniform() > (0.6 if (k // 20 + i) % 4 == 0 else 0.1)]
        pred.update(t, rows)
        for i, x, y in rows:
            hist.setdefault(i, []).append((t, x, y))
        times, ids, xy, mask = pred.grid()
        for a, i in enumerate(ids):
            s = np.array([r for r in hist[i] if r[0] > t - pred.history_s])
            for f, g in enumerate(times):
                want, present = _reference(s[:, 0].tolist(), s[:, 1:], g, model.rate_hz, pred.max_gap_s)
                assert mask[f, a] == present, (k, i, f)
                if present:
                    np.testing.assert_allclose(xy[f, a], want, rtol=0, atol=1e-9)
                    n_fit += 1
    assert n_fit > 2000


def test_history_margin_zero_still_covers_the_first_window(model):
    df, _ = _walkers(seed=6)
    stream = tracker_stream(df, rate_hz=RATE, jitter_sigma_m=0.05, dropout_p=0.1, seed=6)
    short, long_ = online.Predictor(model, history_margin_s=0.0), online.Predictor(model, history_margin_s=5.0)
    for stamp, rows in stream.messages:
        short.update(stamp, rows)
        long_.update(stamp, rows)
        (_, ids_a, xy_a, mask_a), (_, ids_b, xy_b, mask_b) = short.grid(), long_.grid()
        common = [ids_b.index(i) for i in ids_a]  # long_ also holds tracks gone longer than the short history
        assert ids_a == [ids_b[j] for j in common] and not np.delete(mask_b, common, axis=1).any()
        np.testing.assert_array_equal(mask_a, mask_b[:, common])
        np.testing.assert_array_equal(xy_a, xy_b[:, common])
    assert short.n_samples < long_.n_samples


def test_resample_option_is_checked(model):
    with pytest.raises(ValueError, match="resample"):
        online.Predictor(model, resample="mean")
    assert online.Predictor(model).resample == "fit"


# ---------------------------------------------------------------------------------------- the stream


def test_stream_rate_dropouts_and_jitter():
    df, fns = _walkers(duration=60.0, seed=7)
    st = tracker_stream(df, rate_hz=RATE, jitter_sigma_m=0.08, dropout_p=0.15, seed=7)
    stamps = np.array([m[0] for m in st.messages])
    assert len(stamps) == 60 * 15 + 1 and stamps[0] == 0.0
    np.testing.assert_array_equal(stamps, np.arange(len(stamps)) / RATE)  # t0 + k / rate, not accumulated
    tr = st.truth
    assert len(tr) == sum(((stamps >= g["t"].min() - 1e-9) & (stamps <= g["t"].max() + 1e-9)).sum()
                          for _, g in df.groupby("id"))
    # the clean truth is the ground truth interpolated at the ticks
    for i, g in tr.groupby("true_id"):
        np.testing.assert_allclose(g[["x", "y"]].to_numpy(), fns[i](g["t"].to_numpy()), atol=1e-4)  # 10 ms chords
    frac = 1.0 - tr["published"].mean()
    assert abs(frac - 0.15) < 4 * np.sqrt(0.15 * 0.85 / len(tr)), frac
    pub = tr[tr["published"]]
    e = np.r_[pub["x_pub"] - pub["x"], pub["y_pub"] - pub["y"]]
    assert abs(e.std() / 0.08 - 1.0) < 0.03 and abs(e.mean()) < 0.005
    assert tr.loc[~tr["published"], "x_pub"].isna().all()
    # the messages are exactly the published rows
    msg_rows = sorted((t, i, x, y) for t, rows in st.messages for i, x, y in rows)
    assert msg_rows == sorted(zip(pub["t"], pub["id"], pub["x_pub"], pub["y_pub"]))
    assert all(type(i) is int and type(x) is float for _, rows in st.messages for i, x, _ in rows)
    assert st.id_map == {i: i for i in df["id"].unique()}  # no switches: published under the true ids


def test_stream_id_switches_make_fresh_fragments():
    df, _ = _walkers(duration=60.0, seed=8)
    st = tracker_stream(df, rate_hz=RATE, jitter_sigma_m=0.05, dropout_p=0.1, id_switch_rate_hz=0.1, seed=8)
    tr = st.truth
    true_ids = set(df["id"].unique().tolist())
    published = {i for _, rows in st.messages for i, _, _ in rows}
    assert set(st.id_map) == published
    fresh = published - true_ids
    assert min(fresh) > max(true_ids)
    person_s = sum(g["t"].max() - g["t"].min() for _, g in df.groupby("id"))  # ~430 s: ~43 switches expected
    assert 0.1 * person_s - 4 * np.sqrt(0.1 * person_s) < tr.groupby("true_id")["id"].nunique().sum() - len(true_ids)
    for i, g in tr.groupby("true_id"):
        ids = g["id"].to_numpy()
        assert ids[0] == i  # starts under its true id
        assert (np.diff(ids) != 0).sum() == len(np.unique(ids)) - 1  # each id one contiguous fragment
        assert (np.diff(ids[ids != i]) >= 0).all()  # fresh ids handed out in time order
    for pid, true in st.id_map.items():  # the map: every published row of pid is the person true
        assert set(tr.loc[tr["published"] & (tr["id"] == pid), "true_id"]) == {true}
    # deterministic under a seed; another seed gives another stream
    again = tracker_stream(df, rate_hz=RATE, jitter_sigma_m=0.05, dropout_p=0.1, id_switch_rate_hz=0.1, seed=8)
    assert again.messages == st.messages and again.id_map == st.id_map
    pd.testing.assert_frame_equal(again.truth, st.truth)
    other = tracker_stream(df, rate_hz=RATE, jitter_sigma_m=0.05, dropout_p=0.1, id_switch_rate_hz=0.1, seed=9)
    assert other.messages != st.messages


def test_stream_refuses_bad_input():
    df, _ = _walkers(n=4, duration=10.0)
    with pytest.raises(ValueError, match="missing columns"):
        tracker_stream(df.drop(columns="y"))
    with pytest.raises(ValueError, match="one scene"):
        tracker_stream(df.assign(scene=np.where(df["id"] == 0, "a", "b")))
    with pytest.raises(ValueError, match="dropout_p"):
        tracker_stream(df, dropout_p=1.0)
    with pytest.raises(ValueError, match="two rows"):
        tracker_stream(pd.concat([df, df.iloc[:1]]))


# ---------------------------------------------------------------------------------------- predictions


def test_predictions_on_an_id_switching_stream(model, smoke_tracks):
    """A simulated crowd through a 15 Hz tracker with id switches: fresh ids go constant velocity until
    they have min_obs grid frames, then the model; every prediction finite."""
    tracks, _ = smoke_tracks
    scene = tracks[tracks["scene"] == sorted(tracks["scene"].unique())[0]]
    st = tracker_stream(scene, rate_hz=RATE, jitter_sigma_m=0.05, dropout_p=0.1, id_switch_rate_hz=0.15, seed=10)
    true_ids = set(scene["id"].unique().tolist())
    pred = online.Predictor(model)
    seen, sources = set(), {"model": 0, "constant_velocity": 0}
    fresh_to_model = set()
    for stamp, rows in st.messages:
        pred.update(stamp, rows)
        out = pred.predict()
        times, ids, xy, mask = pred.grid()
        assert list(out) == [i for i, _, _ in rows]
        for i, p in out.items():
            assert np.isfinite(p.xy).all() and np.isfinite(p.t).all() and p.xy.shape == (model.t_pred, 2)
            a = ids.index(i)
            enough = mask[-1, a] and mask[-model.t_obs:, a].sum() >= pred.min_obs
            assert p.source == ("model" if enough else "constant_velocity"), (stamp, i)
            if i not in seen:
                assert p.source == "constant_velocity"  # a fresh id: one grid frame at most
            if p.source == "model" and i not in true_ids:
                fresh_to_model.add(i)
            sources[p.source] += 1
            seen.add(i)
    assert len(seen - true_ids) >= 10 and len(fresh_to_model) >= 5, (len(seen - true_ids), len(fresh_to_model))
    assert sources["model"] > 1000 and sources["constant_velocity"] > 50, sources


def test_constant_velocity_fallback_fits_the_young_tracks_samples(model):
    """A fresh track (fewer grid frames than min_obs): the velocity is the least-squares slope of its
    latest samples, not the last two; exact on a line, ~10x less velocity error at 15 Hz, 0.05 m jitter."""
    rng = np.random.default_rng(4)
    errs_fit, errs_two = [], []
    for k in range(200):
        pred = online.Predictor(model)
        v = rng.normal(0, 1.0, 2)
        p0 = rng.uniform(-5, 5, 2)
        stamps = 100.0 + np.arange(6) / RATE  # 0.33 s: one grid frame
        noisy = p0 + v * (stamps - 100.0)[:, None] + (rng.normal(0, 0.05, (6, 2)) if k else 0.0)
        for t, (x, y) in zip(stamps, noisy):
            pred.update(t, [(1, x, y)])
        p = pred.predict()[1]
        assert p.source == "constant_velocity"
        got = (p.xy[1] - p.xy[0]) * pred.rate_hz
        np.testing.assert_allclose(p.xy[0], noisy[-1] + got / pred.rate_hz, atol=1e-9)  # from the latest sample
        if k == 0:
            np.testing.assert_allclose(got, v, atol=1e-6)  # noiseless: exact
            continue
        errs_fit.append(np.linalg.norm(got - v))
        errs_two.append(np.linalg.norm((noisy[-1] - noisy[-2]) * RATE - v))
    assert np.mean(errs_fit) < 0.25 * np.mean(errs_two), (np.mean(errs_fit), np.mean(errs_two))
