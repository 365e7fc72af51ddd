"""Issue 15, item 5: UTM-sized coordinates keep their precision (float32 is 0.5 m coarse at 5e6 m).

Prepared windows are stored relative to a per-scene origin (meta["scene_origins"]); the online
predictor subtracts one in float64 before the runtime. A scene shifted by a UTM offset gives the
windows and predictions of the unshifted one; scenes near (0, 0) keep origin (0, 0) and their values.
"""
import dataclasses

import numpy as np
import pytest

from data_prep import normalize
from ctxjax.train import Trainer
from data_prep import prepare as prep
from data_prep.standard import standard_windows
from export.robot import online, runtime
from export.writer import export_model

SHIFT = np.array([500000.0, 5000000.0])  # a UTM easting and northing [m]
REL_TOL = 1e-4  # [m] relative quantities, shifted vs unshifted
ABS_TOL = 1e-3  # [m] origin + stored position vs the absolute one


def _shifted(tracks, d=SHIFT):
    return tracks.assign(x=tracks["x"] + d[0], y=tracks["y"] + d[1])


def _assert_relative_equal(a, b):
    """Windows a (unshifted) and b (shifted): the same windows, the same inputs relative to the present position."""
    for k in ("obs_mask", "fut_mask", "nbr_mask", "label", "agent_id", "t_last", "scene", "kind"):
        assert np.array_equal(a[k], b[k]), k
    om, fm = a["obs_mask"][..., None], a["fut_mask"][..., None]
    for w in (a, b):
        w["_obs"] = np.where(om, w["obs_xy"].astype(np.float64) - w["obs_xy"][:, -1:].astype(np.float64), 0.0)
        w["_fut"] = np.where(fm, w["fut_xy"].astype(np.float64) - w["obs_xy"][:, -1:].astype(np.float64), 0.0)
    for k in ("_obs", "_fut", "ctx", "nbr", "label_score"):
        assert np.max(np.abs(a[k].astype(np.float64) - b[k].astype(np.float64))) <= REL_TOL, k


def test_prepared_windows_of_a_utm_scene(smoke_cfg, smoke_tracks):
    tracks, kinds = smoke_tracks
    ref = prep.prepare(tracks, smoke_cfg.data, "sim", kinds)
    got = prep.prepare(_shifted(tracks), smoke_cfg.data, "sim", kinds)
    for split in prep.SPLITS:
        a, meta_a = ref[split]
        b, meta_b = got[split]
        assert meta_a["scene_origins"] == [[0.0, 0.0]] * len(meta_a["scenes"])
        origins = np.array(meta_b["scene_origins"])
        assert np.all(np.abs(origins - SHIFT) < 100.0)  # the scenes' centres, in whole metres
        assert np.array_equal(origins, np.round(origins))
        _assert_relative_equal(a, b)
        # stored + origin = absolute, where float32 of the absolute value would be off by up to 0.25 m
        o = origins[b["scene"]][:, None, :]
        for key, mask in (("obs_xy", "obs_mask"), ("fut_xy", "fut_mask")):
            m = b[mask]
            absolute = a[key].astype(np.float64) + SHIFT  # the unshifted scene's positions are small: float32-exact to ~1e-6
            assert np.max(np.abs((b[key] + o)[m] - absolute[m])) <= ABS_TOL
        assert np.max(np.abs(a["obs_xy"].astype(np.float32).astype(np.float64)[a["obs_mask"]]
                             + SHIFT[1] - np.float32(a["obs_xy"][a["obs_mask"]] + SHIFT[1]))) > 0.1


def test_small_coordinates_keep_origin_zero_and_their_values(smoke_cfg, smoke_tracks):
    """Within 1 km of (0, 0) nothing is subtracted: obs_xy are the float32 of the tracks' own positions."""
    tracks, kinds = smoke_tracks
    near = _shifted(tracks, np.array([960.0, -960.0]))
    assert near["x"].abs().max() <= 1000 and near["y"].abs().max() <= 1000
    got = prep.prepare(near, smoke_cfg.data, "sim", kinds)
    for a, meta in got.values():
        assert meta["scene_origins"] == [[0.0, 0.0]] * len(meta["scenes"])
        scenes = np.array(meta["scenes"])[a["scene"]]
        idx = near.set_index(["scene", "id", "t"])
        rows = idx.loc[list(zip(scenes[:50], a["agent_id"][:50], a["t_last"][:50]))]
        assert np.array_equal(a["obs_xy"][:50, -1], rows[["x", "y"]].to_numpy().astype(np.float32))


def test_standard_windows_of_a_utm_file(smoke_cfg, smoke_tracks):
    tracks, _ = smoke_tracks
    one = tracks[tracks["scene"] == tracks["scene"].iloc[0]]
    a = standard_windows(one, 4, 3, 2.5, smoke_cfg.data, decimals=None)
    b = standard_windows(_shifted(one), 4, 3, 2.5, smoke_cfg.data, decimals=None)
    assert a["label"].shape[0] > 50
    _assert_relative_equal(a, b)


@pytest.fixture(scope="module")
def adaptive_model(tmp_path_factory, smoke_cfg, smoke_splits):
    """A context model with the adaptive Kalman base (it runs a float32 filter on the observed positions)."""
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, cv_base="adaptive", neighbours=2))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit_for(arrays, cfg.model))
    return runtime.Model.load(export_model(tmp_path_factory.mktemp("utm") / "m.npz", cfg, state["params"],
                                           state["norm"], meta))


def test_online_predictions_of_a_utm_stream(adaptive_model, smoke_tracks):
    """The same stream shifted by a UTM offset: the same predictions plus the offset (to 1e-3 m)."""
    tracks, _ = smoke_tracks
    df = tracks[tracks["scene"] == sorted(tracks["scene"].unique())[1]]
    near, far = online.Predictor(adaptive_model), online.Predictor(adaptive_model)
    n_model = 0
    for t, g in df.groupby("t", sort=True):
        ids, x, y = g["id"].tolist(), g["x"].to_numpy(), g["y"].to_numpy()
        near.update(float(t), list(zip(ids, x, y)))
        far.update(float(t), list(zip(ids, x + SHIFT[0], y + SHIFT[1])))
        p, q = near.predict(), far.predict()
        assert p.keys() == q.keys()
        for k in p:
            assert p[k].source == q[k].source and p[k].context == q[k].context
            assert np.max(np.abs(q[k].xy - SHIFT - p[k].xy)) <= ABS_TOL
            n_model += p[k].source == "model"
    assert n_model > 50
    assert near._origin == (0.0, 0.0) and np.all(np.abs(np.array(far._origin) - SHIFT) < 100.0)


@pytest.mark.parametrize("shift", [SHIFT, SHIFT + np.array([123.456, -987.654])])
def test_predict_tracks_of_utm_tracks(adaptive_model, smoke_tracks, shift):
    """runtime.Model.predict_tracks (the robot's offline call) on tracks shifted by a UTM offset: the predictions of the
    unshifted tracks plus the offset, to 1e-4 m (a per-call float64 origin before the float32 filter bank and network;
    without it 0.5 m apart), for an offset on the origin's 100 m grid and one off it."""
    tracks, _ = smoke_tracks
    df = tracks[tracks["scene"] == sorted(tracks["scene"].unique())[1]]
    model = adaptive_model
    times = np.sort(df["t"].unique())
    n = 0
    for t_now in times[model.t_obs::6]:
        past = df[df["t"] <= t_now]
        t, ids, x, y = (past[c].to_numpy() for c in ("t", "id", "x", "y"))
        near = model.predict_tracks(t, ids, x, y)
        far = model.predict_tracks(t, ids, x + shift[0], y + shift[1])
        w = model.windows_from_tracks(t, ids, x + shift[0], y + shift[1])
        assert np.all(np.abs(w["origin"] - shift) <= 50.0 + 20.0) and np.array_equal(w["origin"] % 100.0, [0.0, 0.0])
        assert model.windows_from_tracks(t, ids, x, y)["origin"].tolist() == [0.0, 0.0]
        assert near.keys() == far.keys()
        for k in near:
            assert near[k]["context"] == far[k]["context"]
            assert np.max(np.abs(far[k]["xy"] - shift - near[k]["xy"])) <= REL_TOL
            n += 1
    assert n > 40
    # what the origin prevents: the float32 cast of the absolute positions before the filter bank
    w = model.windows_from_tracks(t, ids, x, y)
    moved = dict(w, obs_xy=w["obs_xy"] + shift)
    lost = np.max(np.abs(model.predict_windows(moved)[0] - shift - model.predict_windows(w)[0]))
    assert lost > 0.01


def test_tracks_rows_are_checked(adaptive_model):
    """predict_tracks / windows_from_tracks / grid_from_tracks refuse a row that is not finite, beyond 1e8 m or 1e10 s
    (other units or garbage: at 1e200 m float64 holds no walk), or a NaN id, naming the row; no rows: no predictions."""
    m = adaptive_model
    t = np.arange(10) / m.rate_hz
    ids, x, y = np.ones(10, np.int64), np.linspace(0, 5, 10), np.zeros(10)
    cases = [(dict(t=np.where(t > 1, np.nan, t)), r"row 3: t = nan is not finite"),
             (dict(x=np.where(x > 3, np.inf, x)), r"row 6: x = inf is not finite"),
             (dict(y=np.full(10, np.nan)), r"row 0: y = nan is not finite"),
             (dict(x=np.where(x > 4, 1e200, x)), r"row 8: x = 1e\+200 is beyond \+-1e\+08 m: not a position in metres"),
             (dict(t=t * 1000 + 1.7e12), r"row 0: t = 1.7e\+12 is beyond \+-1e\+10 s: not a time in seconds"),
             (dict(ids=np.where(t > 2, np.nan, 1.0)), r"row 6: id = nan is not a track id")]
    for bad, pattern in cases:
        a = dict(dict(t=t, ids=ids, x=x, y=y), **bad)
        for fn in (m.predict_tracks, m.windows_from_tracks):
            with pytest.raises(ValueError, match=r"^tracks: " + pattern):
                fn(a["t"], a["ids"], a["x"], a["y"])
        with pytest.raises(ValueError, match=pattern):
            runtime.grid_from_tracks(a["t"], a["ids"], a["x"], a["y"], m.rate_hz)
    # two rows of one id on one grid step (a tracker that published twice within one step): refused; two ids on
    # one step are two people
    two = np.concatenate([t, t[4:5]]), np.concatenate([ids, [1]])
    with pytest.raises(ValueError, match=r"^tracks: two rows of one id fall on the same 2.5 Hz step$"):
        runtime.grid_from_tracks(two[0], two[1], np.append(x, 1.0), np.append(y, 0.0), m.rate_hz)
    xy, mask, uid, _ = runtime.grid_from_tracks(two[0], np.append(ids, 2), np.append(x, 1.0), np.append(y, 0.0),
                                                m.rate_hz)
    assert list(uid) == [1, 2] and mask.sum() == 11 and mask[4, 1] and xy[4, 1, 0] == 1.0
    assert m.predict_tracks(t[:0], ids[:0], x[:0], y[:0]) == {}
    with pytest.raises(ValueError, match=r"^tracks: no rows"):
        m.windows_from_tracks(t[:0], ids[:0], x[:0], y[:0])
    assert set(m.predict_tracks(t, ids.astype(np.float64), x + 9.9e7, y - 9.9e7)) == {1.0}  # within the limits


def test_multi_source_keeps_the_scene_origins(tmp_path, smoke_cfg, smoke_tracks):
    """data.source "multi" concatenates its sources' splits with their scene origins (one per scene, same order):
    a source near (0, 0) and the same tracks shifted by a UTM offset give the same relative windows, and stored +
    origin is the absolute position for both; the metadata passes tensors.check_meta and saves."""
    from data_prep import tensors
    from data_prep.load import prepare_raw
    from data_prep.tracks import write_tracks_csv

    tracks, _ = smoke_tracks
    write_tracks_csv(tracks, tmp_path / "near.csv")
    write_tracks_csv(_shifted(tracks), tmp_path / "far.csv")
    sources = [{"source": "tracks_csv", "path": str(tmp_path / f"{n}.csv")} for n in ("near", "far")]
    cfg = dataclasses.replace(smoke_cfg.data, source="multi", path="", options={"sources": sources})
    got = prepare_raw(cfg, log=lambda m: None)
    for split in prep.SPLITS:
        a, meta = got[split]
        n_scenes = len(meta["scenes"]) // 2
        origins = np.array(meta["scene_origins"])
        assert origins.shape == (2 * n_scenes, 2)
        assert np.all(origins[:n_scenes] == 0.0) and np.all(np.abs(origins[n_scenes:] - SHIFT) < 100.0)
        first = a["scene"] < n_scenes
        near = {k: v[first] for k, v in a.items()}
        far = {k: v[~first] for k, v in a.items()}
        far["scene"] = far["scene"] - n_scenes
        _assert_relative_equal(near, far)
        o = origins[a["scene"]][:, None, :]
        m = a["obs_mask"][~first]
        absolute = near["obs_xy"].astype(np.float64) + SHIFT
        assert np.max(np.abs((a["obs_xy"][~first] + o[~first])[m] - absolute[m])) <= ABS_TOL
        tensors.check_meta(meta, split)
    tensors.save(tmp_path / "train.npz", *got["train"])
