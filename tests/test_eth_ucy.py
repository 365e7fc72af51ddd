"""ETH/UCY: the converter (data_prep/formats/eth_ucy.py) and the standard Social-GAN windows (data_prep/standard.py).

(a) hand-made files: converted values, every bad-input message (file and line);
(b) the Social-GAN window rule on a hand-made file with a known count, and against a literal
    transcription of sgan's loop;
(c) the shared leave-one-out data when present ($CTXJAX_SHARED_DATA or <repo>/../shared/data): the
    exact agent-window counts and the training-free baselines of REFERENCE.md §3.
"""
from __future__ import annotations

import argparse
import math
import os
from pathlib import Path

import numpy as np
import pytest

from configs.schema import DataConfig
from data_prep import tensors
from data_prep.formats import eth_ucy
from data_prep.prepare import scene_grid, scene_windows
from data_prep.standard import standard_split, standard_windows
from data_prep.tracks import TrackFileError
from eval import cv_eth_ucy
from eval.baselines import constant_velocity

ROOT = Path(__file__).resolve().parents[1]
FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")


def _write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def _rows(rows) -> str:
    return "".join(f"{f:.1f}\t{i:.1f}\t{x}\t{y}\n" for f, i, x, y in rows)


# ----------------------------------------------------------------------------- (a) converter


def test_read_file_values(tmp_path):
    p = _write(tmp_path / "biwi_eth.txt", "780\t1.0\t8.46\t3.59\n790.0\t1.0\t9.57\t3.79\n790.0\t2.0\t-13.64\t5.8\n\n")
    df = eth_ucy.read_file(p)
    assert list(df.columns) == ["scene", "t", "id", "x", "y"]
    assert df["scene"].tolist() == ["biwi_eth"] * 3
    assert df["t"].tolist() == [780 / 25, 790 / 25, 790 / 25]
    assert df["t"].tolist() == pytest.approx([31.2, 31.6, 31.6], abs=1e-12)
    assert df["id"].dtype == np.int64 and df["id"].tolist() == [1, 1, 2]
    assert df["x"].tolist() == [8.46, 9.57, -13.64]
    assert df["y"].tolist() == [3.59, 3.79, 5.8]
    assert eth_ucy.read_file(p, fps=10)["t"].tolist() == [78.0, 79.0, 79.0]


def test_read_root_fold_split_and_options(tmp_path):
    root = tmp_path / "eth_ucy"
    _write(root / "eth" / "test" / "b_scene.txt", _rows([(0, 1, 1.0, 2.0)]))
    _write(root / "eth" / "test" / "a_scene.txt", _rows([(10, 5, 3.0, 4.0), (20, 5, 3.5, 4.0)]))
    _write(root / "eth" / "train" / "c_train.txt", _rows([(0, 1, 0.0, 0.0)]))
    _write(root / "eth" / "test" / "notes.md", "not data\n")
    assert [p.name for p in eth_ucy.list_files(root, "eth", "test")] == ["a_scene.txt", "b_scene.txt"]
    # through the command-line options, as data_prep's CLI would pass them
    parser = argparse.ArgumentParser()
    eth_ucy.add_arguments(parser)
    opts = vars(parser.parse_args(["--fold", "eth"]))
    assert opts == {"fold": "eth", "split": "test", "fps": 25.0}
    df = eth_ucy.read(root, **opts)
    assert df["scene"].tolist() == ["a_scene", "a_scene", "b_scene"]
    assert df["t"].tolist() == [0.4, 0.8, 0.0] and df["id"].tolist() == [5, 5, 1]
    assert eth_ucy.read(root, fold="eth", split="train")["scene"].tolist() == ["c_train"]
    assert eth_ucy.read(root / "eth" / "test")["scene"].nunique() == 2  # a folder of .txt files
    assert eth_ucy.read(root / "eth" / "test" / "b_scene.txt", fps=10.0)["t"].tolist() == [0.0]
    with pytest.raises(TrackFileError, match="needs --fold"):
        eth_ucy.read(root)
    with pytest.raises(TrackFileError, match=r"hotel/test: folder not found"):
        eth_ucy.read(root, fold="hotel", split="test")
    with pytest.raises(TrackFileError, match="unknown fold"):
        eth_ucy.list_files(root, "eth2", "test")
    with pytest.raises(TrackFileError, match="file or folder not found"):
        eth_ucy.read(tmp_path / "missing.txt")


@pytest.mark.parametrize(
    "text, line, problem",
    [
        ("0\t1\t1.0\n", 1, r"expected 4 columns \(frame ped_id x y\), found 3"),
        ("0\t1\t1.0\t2.0\n10\t1\t1.0\t2.0\t7\n", 2, r"expected 4 columns \(frame ped_id x y\), found 5"),
        ("0\t1\t1.0\t2.0\n10\t1\tabc\t2.0\n", 2, r"column 'x' is not a number: 'abc'"),
        ("0\t1\t1.0\tnan\n", 1, r"column 'y' is not finite: 'nan'"),
        ("0\t1\t1.0\t2.0\n\n10\t1\t-inf\t2.0\n", 3, r"column 'x' is not finite: '-inf'"),
        ("0\tone\t1.0\t2.0\n", 1, r"column 'ped_id' is not a number: 'one'"),
        ("0.5\t1\t1.0\t2.0\n", 1, r"frame 0.5 is not an integer"),
        ("0\t1\t1.0\t2.0\n10\t1.5\t1.0\t2.0\n", 2, r"ped_id 1.5 is not an integer"),
        ("0\t1\t1.0\t2.0\n0\t2\t1.0\t2.0\n0.0\t1.0\t3.0\t2.0\n", 3, r"duplicated \(frame 0, ped_id 1\), first at line 1"),
        ("", None, r"empty file \(no data rows\)"),
        ("\n \n", None, r"empty file \(no data rows\)"),
    ],
)
def test_bad_input_names_file_line_and_problem(tmp_path, text, line, problem):
    p = _write(tmp_path / "bad.txt", text)
    where = f"{p}:{line}: " if line else f"{p}: "
    for reader in (eth_ucy.read_file, eth_ucy.read):
        with pytest.raises(TrackFileError, match=problem) as e:
            reader(p)
        msg = str(e.value)
        assert msg.startswith(where), msg
        assert "\n" not in msg


def test_bad_fps(tmp_path):
    p = _write(tmp_path / "a.txt", _rows([(0, 1, 0.0, 0.0)]))
    with pytest.raises(TrackFileError, match=r"a.txt: fps must be a positive number"):
        eth_ucy.read_file(p, fps=0.0)


# ----------------------------------------------------------------------------- (b) Social-GAN rule


def _sgan_reference(path, obs_len=8, pred_len=12, skip=1, min_ped=1):
    """Literal transcription of sgan/data/trajectories.py TrajectoryDataset's window loop for one file:
    [(idx, ped_id, (20, 2) positions)] of every kept agent-window, in its order."""
    data = []
    with open(path) as f:
        for line in f:
            line = line.strip().split("\t")
            data.append([float(i) for i in line])
    data = np.asarray(data)
    seq_len = obs_len + pred_len
    frames = np.unique(data[:, 0]).tolist()
    frame_data = [data[frame == data[:, 0], :] for frame in frames]
    num_sequences = int(math.ceil((len(frames) - seq_len + 1) / skip))
    out = []
    for idx in range(0, num_sequences * skip + 1, skip):
        curr_seq_data = np.concatenate(frame_data[idx:idx + seq_len], axis=0)
        peds_in_curr_seq = np.unique(curr_seq_data[:, 1])
        kept = []
        for ped_id in peds_in_curr_seq:
            curr_ped_seq = curr_seq_data[curr_seq_data[:, 1] == ped_id, :]
            curr_ped_seq = np.around(curr_ped_seq, decimals=4)
            pad_front = frames.index(curr_ped_seq[0, 0]) - idx
            pad_end = frames.index(curr_ped_seq[-1, 0]) - idx + 1
            if pad_end - pad_front != seq_len:
                continue
            kept.append((idx, int(ped_id), curr_ped_seq[:, 2:]))
        if len(kept) > min_ped:
            out.extend(kept)
    return out


def _gap_file(tmp_path, internal_gap=True):
    """Unique frames 0..200 (21), 1000..1090, 2000..2090: a gap in the frame list at 200 -> 1000 -> 2000.

    ped 1 at 0..200: alone in window 0 (dropped), with ped 3 in window 1 (kept)
    ped 2 at 20..200: never in all 20 frames of a window
    ped 3 at 10..200: window 1
    ped 6 at 0..200 without 100 (internal_gap): misses one frame of windows 0 and 1 -> never kept
    peds 4, 5 at 1000..1090 and 2000..2090: the 20 unique frames of window 21, which spans the gap
    """
    rows = []
    for f in range(0, 201, 10):
        rows.append((f, 1, round(0.1 * f, 4), 1.0))
        if f >= 20:
            rows.append((f, 2, 2.0, round(0.05 * f, 4)))
        if f >= 10:
            rows.append((f, 3, round(-0.1 * f, 4), 3.0))
        if internal_gap and f != 100:
            rows.append((f, 6, 6.0, 6.0))
    for f in [*range(1000, 1091, 10), *range(2000, 2091, 10)]:
        rows.append((f, 4, round(0.01 * f, 4), 0.0))
        rows.append((f, 5, round(0.01 * f, 4), 0.5))
    rows.sort()
    return _write(tmp_path / "gaps.txt", _rows(rows))


def test_sgan_rule_on_hand_made_file(tmp_path):
    p = _gap_file(tmp_path)
    w = standard_windows(eth_ucy.read_file(p), features=False)
    assert w["agent_id"].tolist() == [1, 3, 4, 5]
    # present step = 8th unique frame of the window: frames[8] = 80, frames[28] = 1070
    assert w["t_last"].tolist() == [80 / 25, 80 / 25, 1070 / 25, 1070 / 25]
    assert w["obs_xy"].shape == (4, 8, 2) and w["fut_xy"].shape == (4, 12, 2)
    np.testing.assert_allclose(w["obs_xy"][0, :, 0], 0.1 * np.arange(10, 81, 10), atol=1e-6)
    np.testing.assert_allclose(w["fut_xy"][0, :, 0], 0.1 * np.arange(90, 201, 10), atol=1e-6)
    np.testing.assert_allclose(w["obs_xy"][1, :, 0], -0.1 * np.arange(10, 81, 10), atol=1e-6)
    gap_frames = np.array([*range(1000, 1091, 10), *range(2000, 2091, 10)])
    np.testing.assert_allclose(w["obs_xy"][2, :, 0], 0.01 * gap_frames[:8], atol=1e-6)
    np.testing.assert_allclose(w["fut_xy"][3, :, 0], 0.01 * gap_frames[8:], atol=1e-6)
    np.testing.assert_allclose(w["fut_xy"][3, :, 1], 0.5)
    assert w["obs_mask"].all() and w["fut_mask"].all()
    assert (w["kind"] == -1).all() and (w["scene"] == 0).all()
    assert (w["label"] == -1).all() and not w["ctx"].any()
    # one agent fewer per window -> nothing left
    assert standard_windows(eth_ucy.read_file(p), features=False, min_agents=3)["label"].shape == (0,)


def test_sgan_rule_matches_literal_loop(tmp_path):
    p = _gap_file(tmp_path, internal_gap=False)  # sgan's own loop crashes on a track with an internal gap
    ref = _sgan_reference(p)
    w = standard_windows(eth_ucy.read_file(p), features=False)
    assert [r[1] for r in ref] == w["agent_id"].tolist()
    np.testing.assert_allclose(np.stack([r[2] for r in ref]), np.concatenate([w["obs_xy"], w["fut_xy"]], 1), atol=1e-6)
    # random crowd: tracks of random length starting at random frames, a few empty frames
    rng = np.random.default_rng(0)
    rows = []
    for ped in range(60):
        start, length = int(rng.integers(0, 200)), int(rng.integers(1, 40))
        pos = rng.normal(size=2) * 5
        for f in range(start, start + length):
            if f % 37 != 5:  # frames nobody is annotated at
                rows.append((10 * f, ped, *np.round(pos + 0.3 * (f - start), 4)))
    rows.sort()
    p2 = _write(tmp_path / "random.txt", _rows(rows))
    ref = _sgan_reference(p2)
    w = standard_windows(eth_ucy.read_file(p2), features=False)
    assert len(ref) == w["label"].shape[0] > 20
    assert [r[1] for r in ref] == w["agent_id"].tolist()
    np.testing.assert_allclose(np.stack([r[2] for r in ref]), np.concatenate([w["obs_xy"], w["fut_xy"]], 1), atol=1e-5)


def _assert_features_like_scene_windows(tracks, w, cfg):
    """Every standard window on consecutive grid frames has scene_windows' ctx, label and positions."""
    xy, mask, ids, times = scene_grid(tracks, cfg.rate_hz, "test")
    ref = scene_windows(xy, mask, ids, times, cfg)
    key = {(int(a), round(float(t), 6)): i for i, (a, t) in enumerate(zip(ref["agent_id"], ref["t_last"]))}
    matched = 0
    for i, (a, t) in enumerate(zip(w["agent_id"], w["t_last"])):
        j = key.get((int(a), round(float(t), 6)))
        if j is None or not ref["obs_mask"][j].all() or not ref["fut_mask"][j].all():
            continue
        matched += 1
        np.testing.assert_array_equal(w["ctx"][i], ref["ctx"][j])
        np.testing.assert_array_equal(w["obs_xy"][i], ref["obs_xy"][j])
        np.testing.assert_array_equal(w["fut_xy"][i], ref["fut_xy"][j])
        assert w["label"][i] == ref["label"][j]
        assert w["label_score"][i] == pytest.approx(float(ref["label_score"][j]), abs=1e-6)
    return matched


def test_features_on_hand_made_file(tmp_path):
    p = _gap_file(tmp_path)
    tracks = eth_ucy.read_file(p)
    cfg = DataConfig()
    w = standard_windows(tracks, data_cfg=cfg)
    assert w["agent_id"].tolist() == [1, 3, 4, 5]
    assert w["ctx"].shape == (4, 8, 10) and np.isfinite(w["ctx"]).all()
    assert set(w["label"].tolist()) <= {0, 1, 2}
    # ped 1, window 1: dx = 1 m per 0.4 s step at every observed step (its track starts at frame 0)
    np.testing.assert_allclose(w["ctx"][0, :, 0], 1.0, atol=1e-6)
    np.testing.assert_allclose(w["ctx"][0, :, 2], 2.5, atol=1e-5)
    # gap window: ped 4 has no previous grid frame at 1000 / 25 s -> zero displacement there
    assert w["ctx"][2, 0, :5].tolist() == [0.0] * 5
    np.testing.assert_allclose(w["ctx"][2, 1:, 0], 0.1, atol=1e-6)
    assert _assert_features_like_scene_windows(tracks, w, cfg) == 2  # windows 1 (peds 1, 3); the gap window has none
    # the same windows with features=False
    w0 = standard_windows(tracks, data_cfg=cfg, features=False)
    for k in ("obs_xy", "fut_xy", "agent_id", "t_last", "obs_mask", "fut_mask"):
        np.testing.assert_array_equal(w[k], w0[k])


def test_standard_split_saves(tmp_path):
    root = tmp_path / "eth_ucy"
    _gap_file(root / "zara1" / "test")
    arrays, meta = standard_split(root, "zara1", "test")
    assert meta["window_mode"] == "standard" and meta["scenes"] == ["gaps"] and meta["split"] == "test"
    assert meta["fold"] == "zara1" and meta["t_obs"] == 8 and meta["t_pred"] == 12 and meta["rate_hz"] == 2.5
    tensors.save(tmp_path / "test.npz", arrays, meta)
    back, meta2 = tensors.load(tmp_path / "test.npz")
    assert meta2["n_windows"] == 4 and meta2["window_mode"] == "standard"
    for k, v in arrays.items():
        np.testing.assert_array_equal(back[k], v)
    with pytest.raises(TrackFileError, match="no standard agent-window"):
        _write(root / "eth" / "test" / "short.txt", _rows([(10 * f, 1, 0.0, 0.0) for f in range(19)]))
        standard_split(root, "eth", "test")


# ----------------------------------------------------------------------------- (c) shared data


def _shared_eth_ucy() -> Path:
    env = os.environ.get("CTXJAX_SHARED_DATA")
    return (Path(env) if env else ROOT.parent / "shared" / "data") / "eth_ucy"


@pytest.fixture(scope="module")
def shared_root():
    root = _shared_eth_ucy()
    if not all((root / f / "test").is_dir() for f in FOLDS):
        pytest.skip(f"shared ETH/UCY data not found at {root}")
    return root


@pytest.fixture(scope="module")
def shared_test_windows(shared_root):
    return {fold: standard_split(shared_root, fold, "test") for fold in FOLDS}


def test_shared_counts(shared_test_windows):
    counts = {fold: int(a["label"].shape[0]) for fold, (a, _) in shared_test_windows.items()}
    assert counts == cv_eth_ucy.REFERENCE_COUNTS == {"eth": 181, "hotel": 1053, "univ": 24334, "zara1": 2253, "zara2": 5833}
    a, meta = shared_test_windows["univ"]
    assert meta["scenes"] == ["students001", "students003"]
    assert set(np.unique(a["scene"]).tolist()) == {0, 1}


def test_shared_constant_velocity(shared_test_windows):
    ref = cv_eth_ucy.REFERENCE["cv_last"]
    got = {}
    for fold, (a, meta) in shared_test_windows.items():
        pred = constant_velocity(a["obs_xy"], a["obs_mask"], meta["t_pred"])
        e = np.linalg.norm(pred.astype(np.float64) - a["fut_xy"], axis=-1)  # (N, 12)
        got[fold] = (float(e.mean()), float(e[:, -1].mean()))
    got["AVG"] = tuple(float(np.mean([got[f][i] for f in FOLDS])) for i in range(2))
    assert got["AVG"] == pytest.approx((0.520, 1.141), abs=0.002)
    for scene, value in got.items():
        assert value == pytest.approx(ref[scene], abs=0.002), scene


def test_shared_all_baselines(shared_root):
    counts, table = cv_eth_ucy.evaluate(shared_root)
    assert counts == cv_eth_ucy.REFERENCE_COUNTS
    for name, row in cv_eth_ucy.REFERENCE.items():
        for scene, value in row.items():
            assert table[name][scene] == pytest.approx(value, abs=0.002), (name, scene)


def test_shared_features_eth(shared_root, shared_test_windows):
    a, _ = shared_test_windows["eth"]
    assert np.isfinite(a["ctx"]).all() and a["ctx"].any()
    assert set(np.unique(a["label"]).tolist()) <= {0, 1, 2}
    tracks = eth_ucy.read_file(shared_root / "eth" / "test" / "biwi_eth.txt")
    # every eth window lies on consecutive grid frames (no track has a gap): all of them match scene_windows
    assert _assert_features_like_scene_windows(tracks, a, DataConfig()) == 181


def test_shared_matches_literal_sgan_loop(shared_root, shared_test_windows):
    """The same agent-windows, in the same order, as the literal Social-GAN loop on every test file (~4 s)."""
    for fold, (a, meta) in shared_test_windows.items():
        for i, path in enumerate(eth_ucy.list_files(shared_root, fold, "test")):
            sel = a["scene"] == i
            ref = _sgan_reference(path)
            assert meta["scenes"][i] == path.stem
            assert [r[1] for r in ref] == a["agent_id"][sel].tolist(), path
            np.testing.assert_allclose(np.stack([r[2] for r in ref]),
                                       np.concatenate([a["obs_xy"][sel], a["fut_xy"][sel]], 1), atol=1e-5)
