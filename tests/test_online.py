"""export/robot/online.py: the streaming predictor against the offline runtime, and its bookkeeping rules."""
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _util import import_roots

from data_prep import normalize
from ctxjax.train import Trainer
from export.robot import online, runtime
from export.writer import export_model

ROOT = Path(__file__).resolve().parents[1]
# 1 um: the network runs in float32, and OpenBLAS's sgemm rounds a row differently for another number of rows on some
# CPUs (an AMD EPYC here: A[:m] @ W differs from (A @ W)[:m] by ~1e-5 relative), so the online predictor's batch
# and predict_tracks' agree to ~1e-8 m, not bit for bit; a wrong window or feature is off by mm or more
TOL = 1e-6


@pytest.fixture(params=["context", "free"])
def exported(request, smoke_models):
    """The exported smoke model of each kind (tests/conftest.py)."""
    return smoke_models[request.param][2]


@pytest.fixture
def model(exported):
    return runtime.Model.load(exported)


@pytest.fixture(scope="module")
def context_model(tmp_path_factory, smoke_cfg, smoke_splits):
    """The context-kind smoke model only, for the bookkeeping tests (untrained weights are enough)."""
    tr_arrays, meta = smoke_splits["train"]
    trainer = Trainer(smoke_cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit(tr_arrays, smoke_cfg.model.residual_cv))
    path = export_model(tmp_path_factory.mktemp("ctx") / "ctx.npz", smoke_cfg, state["params"], state["norm"], meta)
    return runtime.Model.load(path)


def _frames(df):
    """(t, [(id, x, y), ...]) per frame of a raw-track table, in time order."""
    for t, g in df.groupby("t", sort=True):
        yield float(t), list(zip(g["id"].tolist(), g["x"].tolist(), g["y"].tolist()))


def _check_parity(pred, model, df, t_now):
    past = df[(df["t"] <= t_now + 1e-9) & (df["t"] >= t_now - 5.0)]
    ref = model.predict_tracks(past["t"].to_numpy(), past["id"].to_numpy(), past["x"].to_numpy(), past["y"].to_numpy())
    got = pred.predict()
    present = set(df.loc[np.isclose(df["t"], t_now), "id"].tolist())
    assert set(got) == present
    by_model = {k for k, p in got.items() if p.source == "model"}
    assert by_model == set(ref)
    for k in ref:
        assert np.max(np.abs(got[k].xy - ref[k]["xy"])) <= TOL
        assert np.max(np.abs(got[k].t - ref[k]["t"])) <= TOL
        assert got[k].context == ref[k]["context"]
    for k in present - by_model:
        assert got[k].source == "constant_velocity" and got[k].context is None
    return len(ref), len(present - by_model)


def test_parity_with_offline_runtime_on_grid_updates(model, smoke_tracks):
    """Updates at exactly the model grid times: predict() == Model.predict_tracks on the same rows."""
    tracks, _ = smoke_tracks
    n_model = n_cv = 0
    for scene in sorted(tracks["scene"].unique())[:2]:
        df = tracks[tracks["scene"] == scene]
        pred = online.Predictor(model)
        for t, rows in _frames(df):
            pred.update(t, rows)
            m, c = _check_parity(pred, model, df, t)
            n_model += m
            n_cv += c
    assert n_model > 200 and n_cv > 0  # covers the start of a scene (short histories) and people entering
    if model.kind == "context":
        assert all(p.context in model.context_classes for p in pred.predict().values())
    else:
        assert all(p.context is None for p in pred.predict().values())


def test_parity_with_holes_in_the_rows(model, smoke_tracks):
    """Rows missing at random (occlusions) with max_gap_s below two steps: masked as offline."""
    tracks, _ = smoke_tracks
    scene = sorted(tracks["scene"].unique())[2]
    df = tracks[tracks["scene"] == scene]
    rng = np.random.RandomState(0)
    df = df[rng.uniform(size=len(df)) > 0.2]
    pred = online.Predictor(model, max_gap_s=0.5)
    n = 0
    for t, rows in _frames(df):
        pred.update(t, rows)
        n += _check_parity(pred, model, df, t)[0]
    assert n > 50


def _linear_people(n=6, seed=1):
    """Start, end [s], position at 0 and velocity of people walking straight lines."""
    rng = np.random.RandomState(seed)
    start = np.r_[np.zeros(n - 2), 2.0, 4.4]  # two appear later (on the 2.5 Hz grid)
    end = np.r_[np.full(n - 1, 1e9), 5.2]  # one vanishes
    p0 = rng.uniform(0, 8, size=(n, 2))
    p0[1] = p0[0] + [0.5, 0.3]  # a pair walking together: a cluster for the context features
    vel = rng.uniform(-1.2, 1.2, size=(n, 2))
    vel[1] = vel[0]
    return start, end, p0, vel


def _rows_at(people, t):
    start, end, p0, vel = people
    alive = (start <= t + 1e-9) & (t <= end + 1e-9)
    return [(i, p0[i, 0] + vel[i, 0] * t, p0[i, 1] + vel[i, 1] * t) for i in np.flatnonzero(alive)]


def _assert_same(a, b, tol=TOL, cv_xy=True):
    assert set(a) == set(b)
    for k in a:
        assert a[k].source == b[k].source and a[k].context == b[k].context
        if a[k].source == "constant_velocity" and not cv_xy:
            continue
        assert np.max(np.abs(a[k].xy - b[k].xy)) <= tol
        assert np.max(np.abs(a[k].t - b[k].t)) <= tol


def test_10hz_linear_motion_equals_the_subsampled_stream(model):
    people = _linear_people()
    fast, slow = online.Predictor(model), online.Predictor(model)
    compared, sources = 0, set()
    for k in range(100):
        t = k / 10.0
        fast.update(t, _rows_at(people, t))
        if k % 4 == 0:
            slow.update(k // 4 / 2.5, _rows_at(people, k // 4 / 2.5))
            got, ref = fast.predict(), slow.predict()
            _assert_same(got, ref)
            compared += len(got)
            sources |= {p.source for p in got.values()}
    assert compared > 50 and sources == {"model", "constant_velocity"}
    assert fast.n_samples > slow.n_samples


def test_irregular_stream_interpolates_to_the_grid(model):
    """Stamps at 10-30 Hz with jitter: the grid is interpolated; equals a stream sampled at the grid times."""
    people = _linear_people(seed=2)
    rng = np.random.RandomState(3)
    stamps = np.cumsum(rng.uniform(1 / 30.0, 1 / 10.0, size=200))
    stamps = np.unique(np.r_[stamps, people[0][people[0] > 0], people[1][people[1] < 1e8]])  # enter/leave at a stamp
    fast = online.Predictor(model, stale_after_s=10.0)
    compared = 0
    for i, t in enumerate(stamps):
        fast.update(t, _rows_at(people, t))
        if i % 17 == 0 and t > 1.0:
            ref = online.Predictor(model, stale_after_s=10.0)
            for j in range(model.t_obs + 3, -1, -1):
                g = t - j / model.rate_hz
                ref.update(g, _rows_at(people, g))
            got = fast.predict()
            # CV extrapolates the last two samples: exact here, but the grid-only stream may hold one sample only
            _assert_same(got, ref.predict(), tol=1e-8, cv_xy=False)
            compared += sum(p.source == "model" for p in got.values())
            times, _, _, mask = fast.grid()
            assert np.isclose(times[-1], t) and mask.any()
    assert compared > 50


@pytest.fixture
def pred(context_model):
    return online.Predictor(context_model, stale_after_s=2.0)  # the lifecycle tests below count in 0.4 s steps against 2.0 s


def _walk(i, t):
    return (i, 1.0 * i + 0.8 * t, 2.0 - 0.3 * t)


def test_appearing_and_vanishing_tracks(pred):
    dt = 1 / pred.rate_hz
    pred.update(0.0, [_walk(0, 0.0)])
    assert pred.predict()[0].source == "constant_velocity"  # one frame < min_obs
    pred.update(dt, [_walk(0, dt), _walk(1, dt)])
    got = pred.predict()
    assert got[0].source == "model" and got[1].source == "constant_velocity"
    pred.update(2 * dt, [_walk(1, 2 * dt)])  # 0 vanishes
    got = pred.predict()
    assert list(got) == [1] and got[1].source == "model"
    assert pred.n_tracks == 2  # 0 is kept until stale
    _, ids, _, mask = pred.grid()
    assert mask[-2, ids.index(0)] and not mask[-1, ids.index(0)]


def test_occluded_track_reappearing_within_max_gap_is_interpolated(pred):
    dt = 1 / pred.rate_hz  # 0.4 s; default max_gap_s 1.0
    for k in range(6):
        if k != 3:  # occluded at one update
            pred.update(k * dt, [_walk(0, k * dt), _walk(1, k * dt)])
        else:
            pred.update(k * dt, [_walk(1, k * dt)])
            assert list(pred.predict()) == [1]
    times, ids, xy, mask = pred.grid()
    a = ids.index(0)
    assert mask[:, a].all()
    np.testing.assert_allclose(xy[-3, a], _walk(0, 3 * dt)[1:], atol=1e-12)  # linear motion: exact
    assert pred.predict()[0].source == "model"


def test_reappearing_after_a_long_gap_starts_a_fresh_segment(pred):
    dt = 1 / pred.rate_hz
    for k in range(3):
        pred.update(k * dt, [_walk(0, k * dt), _walk(1, k * dt)])
    for k in range(3, 5):  # 0 occluded: samples 0.8 s and 2.0 s, 1.2 s > max_gap_s apart
        pred.update(k * dt, [_walk(1, k * dt)])
    pred.update(5 * dt, [_walk(0, 5 * dt), _walk(1, 5 * dt)])
    times, ids, xy, mask = pred.grid()
    a = ids.index(0)
    # grid = frames 1..5: 1, 2 from the old segment, 3, 4 across the gap masked, 5 the new segment
    assert mask[:, a].tolist() == [True, True, False, False, True]
    assert not np.isnan(xy[[0, 1, 4], a]).any() and np.isnan(xy[[2, 3], a]).all()
    got = pred.predict()[0]
    assert got.source == "model"  # two observed frames in the window (old + new) >= min_obs, as offline
    # a fresh segment with fewer than min_obs frames in the window falls back to CV, at zero velocity
    p2 = online.Predictor(pred.model)
    p2.update(0.0, [(0, 0.0, 0.0)])
    p2.update(1.5, [(0, 3.0, 0.0)])
    cv = p2.predict()[0]
    assert cv.source == "constant_velocity"
    np.testing.assert_allclose(cv.xy, np.tile([3.0, 0.0], (pred.t_pred, 1)))


def test_stale_tracks_are_dropped(pred):
    dt = 1 / pred.rate_hz
    pred.update(0.0, [_walk(0, 0.0), _walk(1, 0.0)])
    for k in range(1, 5):
        pred.update(k * dt, [_walk(1, k * dt)])
    assert pred.n_tracks == 2  # 0 unseen for 1.6 s <= 2.0 s
    pred.update(6 * dt, [_walk(1, 6 * dt)])
    assert pred.n_tracks == 1  # 0 unseen for 2.4 s > 2.0 s
    pred.update(7 * dt, [_walk(0, 7 * dt), _walk(1, 7 * dt)])  # 0 re-appears: a new track
    _, ids, _, mask = pred.grid()
    assert mask[:, ids.index(0)].sum() == 1
    assert pred.predict()[0].source == "constant_velocity"


def test_max_tracks_keeps_the_most_recently_seen(context_model):
    pred = online.Predictor(context_model, max_tracks=5)
    pred.update(0.0, [(i, float(i), 0.0) for i in range(8)])
    assert pred.n_tracks == 5
    assert list(pred.predict()) == [3, 4, 5, 6, 7]  # one update over the limit keeps its later rows
    pred.update(0.4, [(10, 0.0, 5.0), (11, 1.0, 5.0)])  # 3 and 4 (seen at 0.0, earliest rows) go first
    assert pred.n_tracks == 5
    _, ids, _, _ = pred.grid()
    assert sorted(ids) == [5, 6, 7, 10, 11]


def test_constant_velocity_fallback_is_flagged(pred):
    pred.update(10.0, [(7, 1.0, 2.0)])
    p = pred.predict()[7]
    assert p.source == "constant_velocity" and p.context is None and p.track_id == 7
    np.testing.assert_allclose(p.xy, np.tile([1.0, 2.0], (pred.t_pred, 1)))  # one sample: standing
    np.testing.assert_allclose(p.t, 10.0 + np.arange(1, pred.t_pred + 1) / pred.rate_hz)
    pred.update(10.1, [(7, 1.1, 1.95)])  # 10 Hz: two samples but one grid frame
    p = pred.predict()[7]
    assert p.source == "constant_velocity"
    steps = np.arange(1, pred.t_pred + 1)[:, None] / pred.rate_hz
    np.testing.assert_allclose(p.xy, np.array([1.1, 1.95]) + steps * np.array([1.0, -0.5]), atol=1e-9)
    assert p.xy.shape == (pred.t_pred, 2) and p.t.shape == (pred.t_pred,)


def test_older_stamp_is_ignored_and_repeated_stamp_replaces(pred):
    pred.update(1.0, [(0, 0.0, 0.0), (1, 5.0, 5.0)])
    before = pred.predict()
    pred.update(0.6, [(0, 9.0, 9.0), (2, 1.0, 1.0)])
    pred.update(float("nan"), [(3, 1.0, 1.0)])
    assert pred.n_ignored == 2 and pred.latest_stamp == 1.0 and pred.n_tracks == 2
    _assert_same(pred.predict(), before, tol=0.0)
    pred.update(1.0, [(0, 0.5, 0.0), (2, 1.0, 1.0)])  # the same stamp again: replaces its data
    got = pred.predict()
    assert list(got) == [0, 2]
    np.testing.assert_allclose(got[0].xy[0], [0.5, 0.0])
    assert pred.n_tracks == 2 and pred.n_samples == 2  # 1 had only the replaced sample: gone


def test_empty_update_returns_nothing(pred):
    assert pred.predict() == {}
    pred.update(0.0, [(0, 0.0, 0.0), (1, 1.0, 0.0)])
    pred.update(0.4, [])
    assert pred.predict() == {} and pred.n_tracks == 2


def test_rows_with_heading_bad_rows_and_duplicates(pred):
    pred.update(0.0, [(0, 0.0, 0.0, 1.57), (1, float("nan"), 0.0), (2, 3.0, 3.0), (2, 4.0, 4.0)])
    got = pred.predict()
    assert list(got) == [0, 2]
    np.testing.assert_allclose(got[2].xy[0], [4.0, 4.0])
    with pytest.raises(ValueError, match=r"\(id, x, y\)"):
        pred.update(0.4, [(0, 1.0, 1.0), (5, 1.0)])
    assert pred.latest_stamp == 0.0 and pred.n_samples == 2  # unchanged
    with pytest.raises(ValueError, match="max_gap_s"):
        online.Predictor(pred.model, max_gap_s=0.0)


def test_implausible_positions_are_skipped_and_counted(pred):
    pred.update(0.0, [(0, 1e200, 0.0), (1, 0.0, float("inf")), (2, 3.0, 3.0), (3, float("nan"), 0.0)])
    got = pred.predict()
    assert list(got) == [2] and pred.fallbacks["implausible position"] == 2  # NaN: "no position", not counted
    pred.update(0.4, [(0, 2e7, 1.0), (2, 3.1, 3.0)])
    assert list(pred.predict()) == [2] and pred.fallbacks["implausible position"] == 3
    assert all(np.all(np.isfinite(p.xy)) for p in pred.predict().values())
    pred.reset()
    assert pred.fallbacks["implausible position"] == 0


def test_nan_ids_are_skipped_and_counted(pred):
    """A NaN id is never equal to itself: taken, it would start a new track at every update."""
    nans = [float("nan"), np.float64("nan"), np.float32("nan")]
    for k in range(5):
        pred.update(k * 0.4, [_walk(0, k * 0.4)] + [(i, 1.0, 1.0) for i in nans])
    assert pred.n_tracks == 1 and list(pred.predict()) == [0]
    assert pred.fallbacks["invalid id"] == 15 and pred.fallbacks["implausible position"] == 0
    pred.reset()
    assert pred.fallbacks["invalid id"] == 0


def test_rows_and_stamps_that_are_not_numbers_are_a_value_error(pred):
    pred.update(0.0, [(0, 1.0, 2.0)])
    for stamp, rows, pattern in ((0.4, None, r"tracks must be an iterable of \(id, x, y\[, heading\]\) rows"),
                                 (0.4, [5], r"a track must be \(id, x, y\)"),
                                 (0.4, [([1], 1.0, 2.0)], r"track id must be hashable"),
                                 (0.4, [(1, None, 2.0)], r"track 1: x and y must be numbers"),
                                 (0.4, [(1, "1.0m", 2.0)], r"track 1: x and y must be numbers"),
                                 (0.4, [(1, 10 ** 400, 2.0)], r"track 1: x and y must be numbers"),
                                 (None, [(1, 1.0, 2.0)], r"stamp must be a number of seconds"),
                                 ("now", [(1, 1.0, 2.0)], r"stamp must be a number of seconds"),
                                 (object(), [(1, 1.0, 2.0)], r"stamp must be a number of seconds \(a ROS time")):
        with pytest.raises(ValueError, match=pattern) as info:
            pred.update(stamp, rows)
        assert "\n" not in str(info.value) and len(str(info.value)) < 300
        assert pred.latest_stamp == 0.0 and pred.n_samples == 1  # unchanged


UNITS = [("milliseconds", 1e-3, "1e-3"), ("microseconds", 1e-6, "1e-6"), ("nanoseconds", 1e-9, "1e-9")]


@pytest.mark.parametrize("unit, scale, factor", UNITS, ids=[u[0] for u in UNITS])
@pytest.mark.parametrize("rate", [1.0, 15.0, 100.0])
@pytest.mark.parametrize("origin", [0.0, 1.7e9], ids=["simulator", "unix"])
def test_stamps_in_other_units_are_refused(context_model, unit, scale, factor, rate, origin):
    """ms / us / ns stamps: refused with the unit and the fix, from the first update (unix time) or the
    fourth (a clock from 0: the gaps); the tracks taken before are dropped, so nothing of them is predicted."""
    pred = online.Predictor(context_model)
    rng = np.random.RandomState(int(rate))
    t, taken = origin, 0
    with pytest.raises(ValueError) as info:
        for _ in range(online.UNIT_GAPS + 1):
            pred.update(t / scale, [_walk(0, t - origin), _walk(1, t - origin)])
            taken += 1
            t += rng.uniform(0.8, 1.2) / rate  # an irregular tracker
    msg = str(info.value)
    assert re.search(r"looks? like {}".format(unit), msg) and msg.endswith("pass seconds: stamp * " + factor), msg
    assert taken == (0 if origin else online.UNIT_GAPS)
    assert pred.predict() == {} and pred.n_tracks == 0
    with pytest.raises(ValueError, match=unit):  # and so it stays
        pred.update(t / scale, [_walk(0, t - origin)])
    pred.reset()  # the caller fixed: seconds from now on
    pred.update(t, [_walk(0, t - origin)])
    assert list(pred.predict()) == [0]


@pytest.mark.parametrize("rate", [1.0, 2.5, 15.0, 100.0])
@pytest.mark.parametrize("origin", [0.0, 1.7e9], ids=["simulator", "unix"])
def test_seconds_streams_are_never_refused_nor_changed(context_model, rate, origin):
    """Seconds at 1-100 Hz, jittered, with dropped messages and pauses (one of 60 s, then two of 6 s in a
    row): every update taken, at its own stamp."""
    pred = online.Predictor(context_model)
    rng = np.random.RandomState(int(rate))
    t = origin
    for k in range(120):
        gap = rng.uniform(0.8, 1.2) / rate * (3 if k % 17 == 5 else 1)  # now and then two messages lost
        gap = {40: 60.0, 80: 6.0, 81: 6.0}.get(k, gap)
        t += gap
        pred.update(t, [_walk(0, t - origin), _walk(1, t - origin)])
        assert pred.latest_stamp == t
    got = pred.predict()
    assert list(got) == [0, 1] and pred.n_ignored == 0
    np.testing.assert_allclose(got[0].t, t + np.arange(1, pred.t_pred + 1) / pred.rate_hz, rtol=0, atol=1e-6)


def test_non_finite_model_output_falls_back_to_constant_velocity(pred, monkeypatch):
    dt = 1 / pred.rate_hz
    for k in range(4):
        pred.update(k * dt, [_walk(0, k * dt), _walk(1, k * dt)])
    assert {p.source for p in pred.predict().values()} == {"model"}
    real = pred.model.predict_windows

    def broken(w):
        out, logits = real(w)
        out = np.array(out, copy=True)
        out[0, -1, 1] = np.nan  # the first window's prediction is corrupted
        return out, logits

    monkeypatch.setattr(pred.model, "predict_windows", broken)
    got = pred.predict()
    assert sorted(p.source for p in got.values()) == ["constant_velocity", "model"]
    assert pred.fallbacks["non-finite model output"] == 1
    assert all(np.all(np.isfinite(p.xy)) for p in got.values())
    cv = next(p for p in got.values() if p.source == "constant_velocity")
    np.testing.assert_allclose(cv.xy[0] - _walk(cv.track_id, 3 * dt)[1:], np.array([0.8, -0.3]) * dt, atol=1e-9)


def test_state_stays_bounded_over_a_long_run(context_model):
    """10,000 updates at 30 Hz with ids churning: tracks and samples stay bounded."""
    pred = online.Predictor(context_model, max_tracks=50)
    rng = np.random.RandomState(0)
    horizon = (pred.t_obs + 1) / pred.rate_hz + pred.history_margin_s
    max_tracks = max_samples = 0
    for k in range(10000):
        t = k / 30.0
        base = k // 45  # every 1.5 s a new set of ids; some from each set stay for a while
        # ids overlap between sets (tracks that live ~4.5 s, past the history horizon) plus one-off ids
        ids = [base * 7 + j for j in range(20)] + (10 ** 6 + rng.randint(0, 10 ** 6, size=3)).tolist()
        pred.update(t, [(i, float(i % 13), 0.1 * t) for i in ids])
        max_tracks = max(max_tracks, pred.n_tracks)
        max_samples = max(max_samples, pred.n_samples)
        if k % 1000 == 999:
            assert len(pred.predict()) == len(pred._present)
    assert max_tracks == 50  # the limit is reached and holds
    assert max_samples <= 50 * (int(horizon * 30) + 2)
    assert all(len(tr.samples) <= horizon * 30 + 2 for tr in pred._tracks.values())
    assert max(tr.samples[-1][0] for tr in pred._tracks.values()) == pytest.approx(9999 / 30.0)


def test_load_and_lone_files(exported, tmp_path):
    """Predictor.load; on the robot online.py runs next to the other files of export/robot/ without the project."""
    pred = online.Predictor.load(exported, max_gap_s=0.8)
    assert pred.max_gap_s == 0.8 and isinstance(pred.model, runtime.Model)
    for f in (ROOT / "export" / "robot").glob("*.py"):  # the robot's copy: the folder's files
        shutil.copy(f, tmp_path / f.name)
    code = ("import sys; sys.path.insert(0, ''); sys.modules['export'] = None; import numpy as np, online; "
            "assert online.runtime.__name__ == 'runtime'; p = online.Predictor.load(%r); "
            "[p.update(k / 2.5, [(0, 0.3 * k, 0.0), (1, 0.3 * k, 1.0), (2, 5.0, 0.2 * k)]) for k in range(6)]; "
            "np.save('p.npy', np.stack([v.xy for v in p.predict().values()]))") % str(exported)
    r = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for k in range(6):
        pred.update(k / 2.5, [(0, 0.3 * k, 0.0), (1, 0.3 * k, 1.0), (2, 5.0, 0.2 * k)])
    np.testing.assert_array_equal(np.load(tmp_path / "p.npy"), np.stack([v.xy for v in pred.predict().values()]))


def test_online_imports_only_numpy_and_stdlib_and_is_python38():
    roots = import_roots(ROOT / "export" / "robot" / "online.py")
    assert roots <= {"numpy", "collections", "math", "threading", "__future__", "export", "runtime"}, roots
    vermin = shutil.which("vermin", path=str(Path(sys.executable).parent)) or shutil.which("vermin")
    assert vermin, "vermin is in the dev extra: pip install -e '.[dev]'"
    r = subprocess.run([vermin, "-t=3.8-", "--no-tips", "--violations", "export/robot/online.py"],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr


def test_update_and_predict_from_two_threads(context_model):
    """A rospy subscriber and a timer call update() and predict() from different threads."""
    import threading

    pred = online.Predictor(context_model, max_tracks=30)
    errors = []

    def feed():
        try:
            for k in range(3000):
                t = k / 30.0
                pred.update(t, [(k // 40 + j, float(j), 0.5 * t) for j in range(25)])
        except Exception as e:  # noqa: BLE001 - reported below
            errors.append(e)

    th = threading.Thread(target=feed)
    th.start()
    n = 0
    while th.is_alive():
        out = pred.predict()
        assert all(p.xy.shape == (pred.t_pred, 2) for p in out.values())
        n += 1
    th.join()
    assert not errors and n > 0


# ------------------------------------------------------------------------ mixture models (issue 14, item 4)

@pytest.fixture(scope="module")
def mixture_model(tmp_path_factory, smoke_cfg, smoke_splits):
    """A smoke-size context model with 3 modes (seeded drawn weights: unequal mode weights)."""
    from _util import export_mixture_model

    return runtime.Model.load(export_mixture_model(tmp_path_factory.mktemp("mix") / "mix.npz", smoke_cfg,
                                                   smoke_splits, modes=3))


def _run_stream(pred, df, offset=(0.0, 0.0)):
    """Feed df's frames (positions + offset) on the grid; yields (t, predict()) after each."""
    for t, rows in _frames(df):
        pred.update(t, [(i, x + offset[0], y + offset[1]) for i, x, y in rows])
        yield t, pred.predict()


def test_mixture_predictions_equal_the_runtime_mixture(mixture_model, smoke_tracks):
    """Every mode of the online prediction is runtime.Model.predict_mixture's on the same windows (numpy both:
    <= 1e-9); xy is the most likely mode's mean and covs its covariance; CV fallbacks carry no mixture."""
    model, k = mixture_model, mixture_model.model_cfg["modes"]
    tracks, _ = smoke_tracks
    df = tracks[tracks["scene"] == sorted(tracks["scene"].unique())[0]]
    n_model = n_cv = 0
    for t_now, got in _run_stream(online.Predictor(model), df):
        past = df[(df["t"] <= t_now + 1e-9) & (df["t"] >= t_now - 5.0)]
        w = model.windows_from_tracks(past["t"].to_numpy(), past["id"].to_numpy(), past["x"].to_numpy(),
                                      past["y"].to_numpy())
        ref = model.predict_mixture(w["obs_xy"], w["obs_mask"], w["ctx"], w["nbr"], w["nbr_mask"]) if w["ids"].size else {}
        by_model = {a: i for i, a in enumerate(w["ids"].tolist())}
        for tid, p in got.items():
            if tid not in by_model:
                assert p.source == "constant_velocity"
                assert p.covs is None and p.modes is None and p.mode_weights is None and p.mode_covs is None
                n_cv += 1
                continue
            i = by_model[tid]
            assert p.source == "model"
            assert p.modes.shape == (k, model.t_pred, 2) and p.mode_covs.shape == (k, model.t_pred, 2, 2)
            assert p.covs.shape == (model.t_pred, 2, 2) and p.mode_weights.shape == (k,)
            assert abs(p.mode_weights.sum() - 1.0) <= 1e-12 and np.all(p.mode_weights > 0)
            assert np.max(np.abs(p.mode_weights - ref["weights"][i])) <= TOL
            assert np.max(np.abs(p.modes - ref["means"][i])) <= TOL
            assert np.max(np.abs(p.mode_covs - ref["covs"][i])) <= TOL
            best = int(np.argmax(p.mode_weights))
            np.testing.assert_array_equal(p.xy, p.modes[best])
            np.testing.assert_array_equal(p.covs, p.mode_covs[best])
            assert np.max(np.abs(p.xy - ref["pred"][i])) <= TOL  # what Model.predict (and CoHAN) gets
            assert np.max(np.abs(p.covs - ref["covs"][i, best])) <= TOL
            n_model += 1
    assert n_model > 100 and n_cv > 0
    assert np.ptp(p.mode_weights) > 0.01  # the weights are not uniform: the argmax means something


def test_mixture_in_a_far_map_frame(mixture_model, smoke_tracks):
    """A UTM-like offset: the modes shift by it (the local origin is added back to every mode's mean), the
    covariances and weights stay (a shift does not change them)."""
    tracks, _ = smoke_tracks
    df = tracks[tracks["scene"] == sorted(tracks["scene"].unique())[1]]
    offset = (512345.25, 4234567.75)
    near, far = online.Predictor(mixture_model), online.Predictor(mixture_model)
    n = 0
    for (_, a), (_, b) in zip(_run_stream(near, df), _run_stream(far, df, offset)):
        assert set(a) == set(b)
        for tid in a:
            p, q = a[tid], b[tid]
            assert p.source == q.source
            if p.source != "model":
                assert q.covs is None and q.modes is None
                continue
            # float32 network on inputs rounded at 5e6 m: ~2e-7 m, ~3e-8 of the covariances here
            np.testing.assert_allclose(q.modes - np.array(offset), p.modes, rtol=0, atol=2e-6)
            np.testing.assert_allclose(q.xy - np.array(offset), p.xy, rtol=0, atol=2e-6)
            scale = np.abs(p.mode_covs).max()
            np.testing.assert_allclose(q.mode_covs, p.mode_covs, rtol=0, atol=1e-6 * scale)
            np.testing.assert_allclose(q.covs, p.covs, rtol=0, atol=1e-6 * scale)
            np.testing.assert_allclose(q.mode_weights, p.mode_weights, rtol=0, atol=1e-7)
            n += 1
    assert far._origin != (0.0, 0.0) and near._origin == (0.0, 0.0)
    assert n > 50


def test_single_trajectory_predictions_carry_no_mixture(context_model):
    pred = online.Predictor(context_model)
    for k in range(6):
        pred.update(k / 2.5, [(0, 0.3 * k, 0.0), (1, 0.3 * k, 1.0)] + ([(2, 5.0, 0.0)] if k == 5 else []))
    got = pred.predict()
    assert {p.source for p in got.values()} == {"model", "constant_velocity"}
    assert all(p.covs is None and p.modes is None and p.mode_weights is None and p.mode_covs is None
               for p in got.values())
    old = online.TrackPrediction(3, np.zeros(2), np.zeros((2, 2)), "model", None)  # the five-field construction
    assert old.covs is None and old.mode_weights is None and old._fields[:5] == ("track_id", "t", "xy", "source",
                                                                               "context")


def test_non_finite_mixture_output_falls_back_to_constant_velocity(mixture_model, monkeypatch):
    """A NaN in any mode (not the most likely one's mean only) makes that track a constant-velocity fallback."""
    pred = online.Predictor(mixture_model)
    dt = 1 / pred.rate_hz
    for k in range(4):
        pred.update(k * dt, [_walk(0, k * dt), _walk(1, k * dt)])
    assert {p.source for p in pred.predict().values()} == {"model"}
    real = pred.model.predict_mixture

    def broken(*a):
        out = dict(real(*a))
        out["covs"] = np.array(out["covs"], copy=True)
        worst = int(np.argmin(out["weights"][0]))
        out["covs"][0, worst, -1, 0, 0] = np.nan  # the least likely mode's covariance of the first window
        return out

    monkeypatch.setattr(pred.model, "predict_mixture", broken)
    got = pred.predict()
    assert sorted(p.source for p in got.values()) == ["constant_velocity", "model"]
    assert pred.fallbacks["non-finite model output"] == 1
    cv = next(p for p in got.values() if p.source == "constant_velocity")
    assert cv.covs is None and cv.modes is None


def test_parity_with_a_model_that_reads_the_scene_jitter(tmp_path, smoke_cfg, smoke_splits, smoke_tracks):
    """model.scene_noise: the online predictor hands the scene's jitter of its own grid to the network, as
    predict_tracks does (a model that did not get it would refuse the windows); the jitter changes the output."""
    import dataclasses

    tr_arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, scene_noise=True))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit_for(tr_arrays, cfg.model, meta["rate_hz"]))
    model = runtime.Model.load(export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta))
    tracks, _ = smoke_tracks
    df = tracks[tracks["scene"] == sorted(tracks["scene"].unique())[0]]
    pred = online.Predictor(model)
    n = 0
    for t, rows in _frames(df):
        pred.update(t, rows)
        n += _check_parity(pred, model, df, t)[0]
    assert n > 100
    past = df[df["t"] <= float(df["t"].max()) + 1e-9]
    w = model.windows_from_tracks(past["t"].to_numpy(), past["id"].to_numpy(), past["x"].to_numpy(),
                                  past["y"].to_numpy())
    assert w["scene_noise"].shape == (w["ids"].size, 2) and np.all(w["scene_noise"][:, 1] > 0)
    moved = dict(w, scene_noise=w["scene_noise"] + np.float32([2.0, 0.0]))
    assert np.max(np.abs(model.predict_windows(moved)[0] - model.predict_windows(w)[0])) > 1e-6
