"""Sharded splits read lazily: indexing like numpy, the format checks, streaming normalisation, training on them."""
import dataclasses
import json

import numpy as np
import pytest

from data_prep import normalize
from eval.pipeline import load_data
from ctxjax.train import batch_slice, train
from data_prep import shards, tensors


def _arrays(n, seed=0):
    """n rows of every array of the format, random values (padded entries zero), with its metadata."""
    rng = np.random.default_rng(seed)
    meta = {"rate_hz": 2.5, "t_obs": 4, "t_pred": 3, "k_neighbours": 2, "feature_names": [f"f{i}" for i in range(10)],
            "context_classes": ["chaotic", "mixed", "structured"], "kinds": ["chaotic", "mixed", "structured"],
            "scenes": ["a", "b"], "source": "test", "split": "train"}
    dims = {"N": n, "O": 4, "P": 3, "F": 10, "K": 2}
    out = {}
    for name, (dtype, shape) in tensors.ARRAYS.items():
        shape = tuple(dims[s] if isinstance(s, str) else s for s in shape)
        out[name] = (rng.random(shape) < 0.8) if dtype == np.bool_ else (rng.normal(size=shape) * 10).astype(dtype)
    out["obs_mask"][:, -1] = True
    return out, {k: v for k, v in meta.items() if k in tensors.META_KEYS or k == "split"}


def _split(tmp_path, rows_per_shard, seed=0):
    arrays, meta = _arrays(sum(rows_per_shard), seed)
    entries, lo = [], 0
    for i, r in enumerate(rows_per_shard):
        name = shards.SHARD.format(i)
        shards.write_shard(tmp_path / "train" / name, {k: v[lo:lo + r] for k, v in arrays.items()}, meta)
        entries.append({"name": name, "rows": r, "scenes": [0, 1]})
        lo += r
    shards.write_index(tmp_path / "train", entries, meta)
    return shards.ShardedSplit(tmp_path / "train"), arrays


def test_lazy_arrays_index_like_numpy(tmp_path):
    split, ref = _split(tmp_path, [5, 1, 7, 3])
    assert split.n_windows == 16 and len(split.shards) == 4 and set(split) == set(tensors.ARRAYS)
    rng = np.random.default_rng(1)
    keys = [3, -1, np.int64(12), slice(None), slice(2, 14), slice(None, None, 3), slice(15, 1, -2), slice(9, 4),
            np.array([15, 0, 7, 7, 5, 6, -16]), np.sort(rng.choice(16, 9, replace=False)), rng.permutation(16)[:11],
            np.array([], np.int64), rng.random(16) < 0.5, np.array([[1, 2], [13, 0]]), (slice(None), -1),
            (np.array([4, 2]), 0), (6, slice(1, None)), (Ellipsis, 0), [2, 3, 2]]
    for name, a in split.items():
        want = ref[name]
        assert a.shape == want.shape and a.dtype == want.dtype and a.ndim == want.ndim and len(a) == 16
        for key in keys:
            if name in ("label", "scene", "kind", "agent_id", "t_last", "label_score") and isinstance(key, tuple) \
                    and key[0] is not Ellipsis:
                continue  # 1-D arrays have no second axis
            got = a[key]
            np.testing.assert_array_equal(got, want[key], err_msg=f"{name}[{key!r}]")
            assert isinstance(got, (np.ndarray, np.generic)) and not isinstance(got, np.memmap)
        np.testing.assert_array_equal(np.asarray(a), want)
    for bad in (16, -17, np.array([0, 16]), np.array([0.5]), np.ones(3, bool)):
        with pytest.raises(IndexError):
            split["obs_xy"][bad]
    whole = split.load()
    for name in tensors.ARRAYS:
        np.testing.assert_array_equal(whole[name], ref[name])
    seen = [(lo, hi) for lo, hi, c in split.chunks(6, names=["label"]) if np.array_equal(c["label"], ref["label"][lo:hi])]
    assert seen == [(0, 6), (6, 12), (12, 16)]
    # what training reads: padded batches of any rows
    idx = np.array([14, 2, 9, 0, 5])
    got, want = batch_slice(split, idx, 8), batch_slice(ref, idx, 8)
    assert set(got) == set(want)
    for k in want:
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)


def test_format_is_checked_and_files_are_named(tmp_path):
    split, ref = _split(tmp_path, [4, 4])
    root = tmp_path / "train"
    # the .npy files are plain arrays that numpy memory-maps
    mm = np.load(root / "shard-00001" / "ctx.npy", mmap_mode="r")
    assert isinstance(mm, np.memmap)
    np.testing.assert_array_equal(mm, ref["ctx"][4:])
    del mm
    np.save(root / "shard-00001" / "label.npy", np.zeros(4, np.int64))
    with pytest.raises(tensors.TensorFileError, match=r"shard-00001: array 'label' is int64\(4,\), expected int32"):
        shards.ShardedSplit(root)
    np.save(root / "shard-00001" / "label.npy", ref["label"][4:])
    (root / "shard-00001" / "fut_mask.npy").unlink()
    with pytest.raises(tensors.TensorFileError, match=r"shard-00001: arrays missing \['fut_mask'\]"):
        shards.ShardedSplit(root)
    index = json.loads((root / "index.json").read_text())
    index["shards"][0]["rows"] = 5
    (root / "index.json").write_text(json.dumps(index))
    with pytest.raises(tensors.TensorFileError, match=r"index\.json: shard rows \[5, 4\] do not add up"):
        shards.ShardedSplit(root)
    index["meta"]["format_version"] = 99
    (root / "index.json").write_text(json.dumps(index))
    with pytest.raises(tensors.TensorFileError, match=r"index\.json: windows format 'ctxjax-windows' version 99"):
        shards.ShardedSplit(root)
    with pytest.raises(tensors.TensorFileError, match=r"nowhere.index\.json: not found"):
        shards.ShardedSplit(tmp_path / "nowhere")
    with pytest.raises(tensors.TensorFileError, match=r"x: a shard needs at least one row"):
        shards.write_shard(tmp_path / "x", {k: v[:0] for k, v in ref.items()}, index["meta"])


@pytest.mark.parametrize("frame,neighbours,residual_cv", [("world", 0, True), ("heading", 2, True), ("world", 1, False)])
def test_streaming_norm_equals_fit(tmp_path, smoke_cfg, smoke_splits, frame, neighbours, residual_cv):
    arrays, meta = smoke_splits["train"]
    model_cfg = dataclasses.replace(smoke_cfg.model, frame=frame, neighbours=neighbours, residual_cv=residual_cv)
    want = normalize.fit_for(arrays, model_cfg)
    n = arrays["label"].shape[0]
    rows = [n // 3, n // 3, n - 2 * (n // 3)]
    entries, lo = [], 0
    for i, r in enumerate(rows):
        shards.write_shard(tmp_path / "train" / shards.SHARD.format(i), {k: v[lo:lo + r] for k, v in arrays.items()}, meta)
        entries.append({"name": shards.SHARD.format(i), "rows": r, "scenes": [0, 0]})
        lo += r
    shards.write_index(tmp_path / "train", entries, meta)
    for source in (arrays, shards.ShardedSplit(tmp_path / "train")):
        got = normalize.fit_streaming(source, model_cfg, chunk_rows=37)  # chunks across the shard borders
        assert set(got) == set(want)
        for k in want:
            assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape
            np.testing.assert_allclose(got[k], want[k], rtol=1e-5, atol=1e-6, err_msg=k)


def test_training_reads_a_sharded_split(tmp_path, smoke_cfg, smoke_splits):
    """The main job's "shards" source: train lazily (streaming norm), val and test in memory."""
    root = tmp_path / "data"
    for split, (arrays, meta) in smoke_splits.items():
        shards.write_shard(root / split / shards.SHARD.format(0), arrays, meta)
        shards.write_index(root / split, [{"name": shards.SHARD.format(0), "rows": arrays["label"].shape[0],
                                           "scenes": [0, 0]}], meta)
    cfg = dataclasses.replace(smoke_cfg, data=dataclasses.replace(smoke_cfg.data, source="shards", path=str(root)))
    splits, source = load_data(cfg, tmp_path / "work", log=lambda m: None)
    assert source == str(root.resolve())
    (tr, meta), (va, _), (te, _) = splits["train"], splits["val"], splits["test"]
    assert isinstance(tr, shards.ShardedSplit) and isinstance(va, dict) and isinstance(te, dict)
    np.testing.assert_array_equal(va["fut_xy"], smoke_splits["val"][0]["fut_xy"])
    state = train(cfg, tr, va, tmp_path / "model", stop_at_step=2, progress=False)
    assert int(state["step"]) == 2
    want = normalize.fit_for(smoke_splits["train"][0], cfg.model)
    for k, v in want.items():
        np.testing.assert_allclose(np.asarray(state["norm"][k]), v, rtol=1e-5, atol=1e-6, err_msg=k)
