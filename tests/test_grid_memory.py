"""Issue 15, item 8: the frames x tracks grid of a scene in bounded memory (data_prep/prepare.py).

A scene whose grid exceeds prepare.GRID_CELLS is built in time chunks holding only the tracks alive
there; the windows are bitwise those of the whole grid (clean, perturbed and with the standing replica, by scene and by time,
serial and sharded). Impossible spans, rates and crowds are refused with one line before anything
of their size is allocated.
"""
import dataclasses
import tracemalloc

import numpy as np
import pandas as pd
import pytest
from _util import refused

from configs.schema import DataConfig, NoiseConfig
from data_prep import parallel
from data_prep import prepare as prep
from data_prep.resample import resample
from data_prep.shards import ShardedSplit
from data_prep.tracks import read_tracks_csv, write_tracks_csv
from export.robot import runtime

NOISE = NoiseConfig(copies=2, white_sigma_m=0.25, ar_sigma_m=0.15, ar_tau_s=1.0, p_missing=0.5, short_history=0.35,
                    clean_short_history=0.35)
STANDING = dataclasses.replace(NOISE, standing=0.3)  # the replicas and the standing replica (noise.standing)
MIB = 2**20


def _walkers(n_tracks, rows, n_frames, seed=0, scene="s0", rate=2.5):
    """n_tracks people of `rows` grid steps each, starting at random frames of n_frames, walking straight."""
    rng = np.random.default_rng(seed)
    start = rng.integers(0, max(n_frames - rows, 1), n_tracks)
    k = (start[:, None] + np.arange(rows)[None]).ravel()
    head = rng.uniform(-np.pi, np.pi, n_tracks)
    p0 = rng.uniform(0, 30, (n_tracks, 2))
    xy = (p0[:, None, :] + np.arange(rows)[None, :, None] * 0.5 * np.stack([np.cos(head), np.sin(head)], 1)[:, None]
          ).reshape(-1, 2)
    return pd.DataFrame({"scene": scene, "t": k / rate, "id": np.repeat(np.arange(n_tracks), rows),
                         "x": xy[:, 0], "y": xy[:, 1]})


def _assert_same(ref, got):
    assert ref.keys() == got.keys()
    for split in ref:
        a, b = ref[split][0], got[split][0]
        assert a.keys() == b.keys()
        for k in a:
            assert a[k].dtype == b[k].dtype and a[k].shape == b[k].shape, (split, k)
            assert a[k].tobytes() == b[k].tobytes(), (split, k)
        assert ref[split][1] == got[split][1]


def _chunked(monkeypatch, cells, fn, *args, **kwargs):
    """fn(...) with prepare.GRID_CELLS = cells, and the number of grid chunks it built."""
    calls = []
    orig = prep._chunks

    def counted(*a, **k):
        out = orig(*a, **k)
        calls.append(len(out))
        return out

    with monkeypatch.context() as m:
        m.setattr(prep, "GRID_CELLS", cells)
        m.setattr(prep, "_chunks", counted)
        return fn(*args, **kwargs), sum(calls)


@pytest.mark.parametrize("noise_cfg", [None, NOISE, STANDING], ids=["clean", "perturbed", "standing"])
@pytest.mark.parametrize("cells", [30, 200])
def test_chunks_give_the_windows_of_the_whole_grid(monkeypatch, smoke_cfg, smoke_tracks, noise_cfg, cells):
    """By scene (the smoke data): every window, label and perturbed replica bitwise as from the whole grid."""
    tracks, kinds = smoke_tracks
    ref = prep.prepare(tracks, smoke_cfg.data, "sim", kinds, noise_cfg=noise_cfg)
    got, n_chunks = _chunked(monkeypatch, cells, prep.prepare, tracks, smoke_cfg.data, "sim", kinds, noise_cfg=noise_cfg)
    assert n_chunks > 3 * tracks["scene"].nunique()  # several chunks per scene
    _assert_same(ref, got)


def test_chunks_by_time_with_stride_one_and_a_gap(monkeypatch, smoke_cfg, smoke_tracks):
    """One long scene cut in time into train / val / test (block edges inside chunks), stride 1, an empty
    stretch longer than a window in the middle, and a perturbed split as eval.robustness asks for it."""
    tracks, _ = smoke_tracks
    names = sorted(tracks["scene"].unique())[:2]
    a = tracks[tracks["scene"] == names[0]]
    b = tracks[tracks["scene"] == names[1]].assign(scene=names[0], t=lambda d: d["t"] + a["t"].max() + 30.0,
                                                   id=lambda d: d["id"] + 1000)
    one = pd.concat([a, b], ignore_index=True)
    cfg = dataclasses.replace(smoke_cfg.data, stride=1)
    ref = prep.prepare(one, cfg, "one", noise_cfg=STANDING)
    assert ref["train"][1]["split_by"] == "time"
    assert ref["train"][0]["label"].shape[0] > 3 * prep.prepare(one, cfg, "one")["train"][0]["label"].shape[0]  # + standing
    got, n_chunks = _chunked(monkeypatch, 60, prep.prepare, one, cfg, "one", noise_cfg=STANDING)
    assert n_chunks > 10
    _assert_same(ref, got)
    from data_prep import noise

    def level(si):
        return noise.Perturbation.for_scene(noise.Level(white_sigma_m=0.1, ar_sigma_m=0.05, p_missing=0.3), 7, si)

    ref = prep.perturbed_split(one, cfg, "val", level)
    got, _ = _chunked(monkeypatch, 60, prep.perturbed_split, one, cfg, "val", level)
    assert ref.keys() == got.keys() and all(ref[k].tobytes() == got[k].tobytes() for k in ref)


def test_sharded_preparation_chunks_the_same(monkeypatch, tmp_path, smoke_cfg, smoke_tracks):
    """python -m data_prep shard's worker builds its scenes the same way (one worker: in this process)."""
    tracks, kinds = smoke_tracks
    write_tracks_csv(tracks, tmp_path / "t.csv")
    ref = prep.prepare(read_tracks_csv(tmp_path / "t.csv"), smoke_cfg.data, "x", kinds)
    _chunked(monkeypatch, 50, parallel.prepare_shards, [tmp_path / "t.csv"], tmp_path / "out", smoke_cfg.data, kinds,
             workers=1, shard_rows=100)
    for split in prep.SPLITS:
        s = ShardedSplit(tmp_path / "out" / split)
        for k, v in ref[split][0].items():
            assert s[k][:].tobytes() == v.tobytes(), (split, k)
        assert s.meta["scene_origins"] == ref[split][1]["scene_origins"]


def test_rows_grid_is_the_runtime_grid(smoke_tracks):
    tracks, _ = smoke_tracks
    df = tracks[tracks["scene"] == tracks["scene"].iloc[0]]
    want = runtime.grid_from_tracks(df["t"].to_numpy(), df["id"].to_numpy(), df["x"].to_numpy(), df["y"].to_numpy(), 2.5)
    for got in (prep.scene_grid(df, 2.5, "s"), prep.scene_rows(df, 2.5, "s").grid()):
        for w, g in zip(want, got):
            assert w.dtype == g.dtype and w.tobytes() == g.tobytes()
    rows = prep.scene_rows(df, 2.5, "s")
    xy, mask, ids, times = rows.grid(10, 20)  # a chunk: those frames, only the tracks present there
    assert np.array_equal(times, want[3][10:20]) and set(ids) == set(want[2][want[1][10:20].any(0)])
    assert np.array_equal(xy, want[0][10:20][:, np.isin(want[2], ids)], equal_nan=True)


def test_10000_tracks_in_bounded_memory():
    """10 000 tracks one after the other (~4 people at a time) over 10 000 frames: a whole grid would be
    10 000 x 10 000 (1.7 GB for positions and mask alone, and grows with the square of the tracks; 5.7 GB was
    measured for a 14 MB file before); in chunks the preparation of the scene peaks far below, whatever the
    number of tracks."""
    df = _walkers(10000, 4, 10000)
    cfg = DataConfig(t_obs=3, t_pred=2, k_neighbours=2)
    rows = prep.scene_rows(df, cfg.rate_hz, "many.csv", cfg.t_obs + cfg.t_pred)
    assert rows.n_frames * rows.n_agents > 0.9e8
    tracemalloc.start()
    try:
        out = prep.scene_block_windows(rows, cfg, [("train", 0, rows.n_frames)])
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    n = out[0][1]["label"].shape[0]
    assert n > 10000  # every track gives windows
    assert peak < 150 * MIB, f"peak {peak / MIB:.0f} MiB"


def test_stray_stamp_is_refused_not_allocated():
    """One unix stamp in a scene of relative times: a 1.7e9 s span (a 443 GiB grid before) is refused in one
    line naming the source, the scene, the field, the value and the id, allocating next to nothing."""
    df = _walkers(6, 200, 250)
    df = pd.concat([df, pd.DataFrame({"scene": ["s0"], "t": [1.7e9], "id": [2], "x": [1.0], "y": [2.0]})])
    tracemalloc.start()
    try:
        msg = refused(prep.prepare, df, DataConfig(), "stray.csv")
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert peak < 20 * MIB
    assert msg.startswith("stray.csv: scene s0: column 't' spans 1.7e+09 s") and "t=1700000000.0 (id 2)" in msg
    assert "stray stamp" in msg
    # within the span limit, a few rows hours from the rest are refused too (they would skew the time split)
    df.loc[df["t"] > 1e8, "t"] = 7200.0
    msg = refused(prep.prepare, df, DataConfig(), "stray.csv")
    assert msg.startswith("stray.csv: scene s0: column 't': the row at t=7200.0 (id 2) lies 7.1e+03 s") and "stray" in msg


def test_millisecond_stamps_are_refused():
    """Stamps in ms on the grid: short recordings are refused by their steps, long ones by their span."""
    df = _walkers(20, 150, 150).assign(t=lambda d: d["t"] * 1000)
    msg = refused(prep.prepare, df, DataConfig(), "ms.csv")
    assert msg.startswith("ms.csv: scene s0: no track has two rows within 20 grid steps (median step 1000 steps")
    assert "milliseconds" in msg
    long = _walkers(3, 30, 30).assign(t=lambda d: d["t"] * 4e6)  # 11.6 h in ms, read as seconds
    msg = refused(prep.prepare, long, DataConfig(), "ms.csv")
    assert msg.startswith("ms.csv: scene s0: column 't' spans") and "milliseconds" in msg


def test_too_many_people_in_one_frame_is_refused():
    df = _walkers(prep.MAX_PEOPLE_PER_FRAME + 1, 3, 3)
    msg = refused(prep.prepare, df, DataConfig(), "crowd.csv")
    assert msg.startswith(f"crowd.csv: scene s0: {prep.MAX_PEOPLE_PER_FRAME + 1} people at t=0.0, more than")


def test_resampling_refuses_an_exploding_table():
    df = pd.DataFrame({"scene": "a", "t": [0.0, 1.0, 1.7e9], "id": 1, "x": [0.0, 1.0, 2.0], "y": 0.0})
    assert len(resample(df, 2.5, 1.0, "f.csv")) == 4  # the stray sample is a part of its own (prepare refuses it)
    msg = refused(resample, df, 2.5, 1e10, "f.csv")
    assert msg.startswith("f.csv: resampling to 2.5 Hz would make 4,250,000,001 rows out of 3: scene a, id 1")
