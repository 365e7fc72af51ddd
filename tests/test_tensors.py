"""Prepared-data format: round trip, masking of padding, refusal of bad files."""
import json
import zipfile

import numpy as np
import pytest

from configs.schema import DataConfig
from data_prep import tensors
from data_prep.prepare import load_prepared, scene_windows, write_prepared


def test_round_trip_is_exact(tmp_path, smoke_splits):
    arrays, meta = smoke_splits["train"]
    path = tmp_path / "train.npz"
    tensors.save(path, arrays, meta)
    back, meta2 = tensors.load(path)
    assert set(back) == set(tensors.ARRAYS)
    for k in tensors.ARRAYS:
        assert back[k].dtype == arrays[k].dtype and back[k].shape == arrays[k].shape
        np.testing.assert_array_equal(back[k], arrays[k])
    assert meta2["format_version"] == tensors.FORMAT_VERSION
    assert meta2["n_windows"] == arrays["label"].shape[0]
    assert meta2["feature_names"] == meta["feature_names"] and meta2["split"] == "train"
    # no pickle: the file loads with allow_pickle=False and every member is a plain .npy
    with zipfile.ZipFile(path) as z:
        assert sorted(n[:-4] for n in z.namelist()) == sorted(list(tensors.ARRAYS) + ["meta"])


def test_padding_is_zero_and_masked(smoke_splits):
    arrays, _ = smoke_splits["train"]
    assert arrays["obs_mask"][:, -1].all()
    assert (~arrays["obs_mask"]).any(), "the smoke data should contain short histories"
    assert np.all(arrays["obs_xy"][~arrays["obs_mask"]] == 0)
    assert np.all(arrays["ctx"][~arrays["obs_mask"]] == 0)
    assert np.all(arrays["fut_xy"][~arrays["fut_mask"]] == 0)
    assert arrays["fut_mask"].any(1).all()
    assert (arrays["obs_mask"].sum(1) >= 2).all()


def test_load_refuses_unknown_version_and_garbage(tmp_path, smoke_splits):
    arrays, meta = smoke_splits["val"]
    path = tmp_path / "v.npz"
    tensors.save(path, arrays, meta)
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    m = json.loads(bytes(data["meta"]).decode())
    m["format_version"] = 99
    data["meta"] = np.frombuffer(json.dumps(m).encode(), np.uint8)
    np.savez(tmp_path / "v99.npz", **data)
    with pytest.raises(tensors.TensorFileError, match=r"v99\.npz: format version 99"):
        tensors.load(tmp_path / "v99.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(tensors.TensorFileError, match=r"junk\.npz: not a readable"):
        tensors.load(tmp_path / "junk.npz")
    truncated = path.read_bytes()[: path.stat().st_size // 2]
    (tmp_path / "trunc.npz").write_bytes(truncated)
    with pytest.raises(tensors.TensorFileError, match=r"trunc\.npz"):
        tensors.load(tmp_path / "trunc.npz")


def test_save_refuses_wrong_shape_and_writes_nothing(tmp_path, smoke_splits):
    arrays, meta = smoke_splits["val"]
    bad = dict(arrays, ctx=arrays["ctx"][:, :, :3])
    with pytest.raises(tensors.TensorFileError, match="ctx"):
        tensors.save(tmp_path / "bad.npz", bad, meta)
    assert list(tmp_path.iterdir()) == []


def test_prepared_dir_round_trip(tmp_path, smoke_splits):
    write_prepared(tmp_path, smoke_splits)
    back = load_prepared(tmp_path)
    assert set(back) == {"train", "val", "test"}
    assert back["test"][1]["split"] == "test"


def test_windows_by_hand():
    # 1 agent walking +1 m per step for 5 frames, one agent appearing at frame 2
    cfg = DataConfig(rate_hz=1.0, t_obs=3, t_pred=2, min_obs=2)
    xy = np.full((5, 2, 2), np.nan)
    mask = np.zeros((5, 2), bool)
    xy[:, 0, 0] = np.arange(5.0)
    xy[:, 0, 1] = 0.0
    mask[:, 0] = True
    xy[1:, 1] = [[10, 10], [10, 11], [10, 12], [10, 13]]
    mask[1:, 1] = True
    w = scene_windows(xy, mask, np.array([7, 8]), np.arange(5.0), cfg)
    # only start 0 fits 3+2 in 5 frames; agent 7 has 3 steps, agent 8 has 2 (frames 1, 2) -> both kept
    np.testing.assert_array_equal(w["agent_id"], [7, 8])
    np.testing.assert_array_equal(w["obs_mask"], [[True, True, True], [False, True, True]])
    np.testing.assert_allclose(w["fut_xy"][0], [[3, 0], [4, 0]])
    np.testing.assert_allclose(w["obs_xy"][1], [[0, 0], [10, 10], [10, 11]])
    np.testing.assert_allclose(w["ctx"][0, :, 0], [0, 1, 1])  # dx: no previous frame at frame 0
    assert w["t_last"].tolist() == [2.0, 2.0]


def test_scene_origins_are_checked(tmp_path, smoke_splits):
    """meta scene_origins (optional): one finite [x, y] per scene; anything else is one line naming the file and the
    key, on save (nothing written) and on load."""
    arrays, meta = smoke_splits["val"]
    n = len(meta["scenes"])
    assert meta["scene_origins"] == [[0.0, 0.0]] * n
    good = dict(meta, scene_origins=[[500000.0, 5000000.0]] * n)
    tensors.save(tmp_path / "ok.npz", arrays, good)
    assert tensors.load(tmp_path / "ok.npz")[1]["scene_origins"] == good["scene_origins"]
    no_key = {k: v for k, v in meta.items() if k != "scene_origins"}
    tensors.save(tmp_path / "old.npz", arrays, no_key)  # absent: stored as they are (origin (0, 0))
    bad = {"nan": [[float("nan"), 0.0]] * n, "short list": [[0.0, 0.0]] * (n - 1), "triple": [[0.0, 0.0, 0.0]] * n,
           "text": [["1", "2"]] * n, "bool": [[True, 0.0]] * n, "dict": {"a": [0, 0]}, "none": None,
           "huge int": [[10 ** 400, 0]] * n}
    for what, origins in bad.items():
        path = tmp_path / f"{what}.npz"
        with pytest.raises(tensors.TensorFileError, match=rf"^{path}: metadata scene_origins must be a list of {n} "
                                                          r"finite \[x, y\] pairs") as e:
            tensors.save(path, arrays, dict(meta, scene_origins=origins))
        assert "\n" not in str(e.value) and not path.exists(), what
    # a file written with a bad key (by hand) is refused on load
    with np.load(tmp_path / "ok.npz") as z:
        data = {k: z[k] for k in z.files}
    m = json.loads(bytes(data["meta"]).decode())
    m["scene_origins"] = [[0.0, None]] * n
    data["meta"] = np.frombuffer(json.dumps(m).encode(), np.uint8)
    np.savez(tmp_path / "hand.npz", **data)
    with pytest.raises(tensors.TensorFileError, match=r"hand.npz: metadata scene_origins must be .*; entry 0 is"):
        tensors.load(tmp_path / "hand.npz")
