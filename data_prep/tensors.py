"""The on-disk format of prepared data: one .npz of fixed-shape arrays + masks + JSON metadata.

A file holds the agent-windows of one split. Arrays (N windows, T_obs observed and T_pred future
steps, F context features); every padded entry is 0 and masked:

    obs_xy     float32 (N, T_obs, 2)  observed positions [m]; step T_obs-1 is the present
    obs_mask   bool    (N, T_obs)     True where the agent was observed (always True at T_obs-1)
    ctx        float32 (N, T_obs, F)  context features (meta["feature_names"]), masked by obs_mask
    fut_xy     float32 (N, T_pred, 2) future positions [m]
    fut_mask   bool    (N, T_pred)    True where the future position is known
    nbr        float32 (N, K, 4)      the K nearest other people at the present step (export.runtime.neighbours):
                                      position and displacement relative to the agent's [m, m/step], world frame
    nbr_mask   bool    (N, K)         True where that neighbour exists (nearest first)
    label      int32   (N,)           context class (meta["context_classes"]), -1 if undefined
    label_score float32 (N,)          the structure score the label thresholds
    kind       int32   (N,)           true scene kind (simulated data), -1 if unknown
    scene      int32   (N,)           index into meta["scenes"]
    agent_id   int64   (N,)           track id within the scene
    t_last     float64 (N,)           time of the present step [s]
    meta       uint8   (bytes,)       UTF-8 JSON metadata (below)

meta: format ("ctxjax-windows"), format_version (2; 1 had no neighbours), rate_hz, t_obs, t_pred, k_neighbours, feature_names,
context_classes, kinds, scenes, source, split, n_windows, prep (the data config used).
Loaded with allow_pickle=False; no pickle anywhere.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from data_prep.tracks import atomic_write

FORMAT = "ctxjax-windows"
FORMAT_VERSION = 2

# name -> (dtype, shape with symbols N, O = T_obs, P = T_pred, F = features, K = neighbours)
ARRAYS = {
    "obs_xy": (np.float32, ("N", "O", 2)),
    "obs_mask": (np.bool_, ("N", "O")),
    "ctx": (np.float32, ("N", "O", "F")),
    "fut_xy": (np.float32, ("N", "P", 2)),
    "fut_mask": (np.bool_, ("N", "P")),
    "nbr": (np.float32, ("N", "K", 4)),
    "nbr_mask": (np.bool_, ("N", "K")),
    "label": (np.int32, ("N",)),
    "label_score": (np.float32, ("N",)),
    "kind": (np.int32, ("N",)),
    "scene": (np.int32, ("N",)),
    "agent_id": (np.int64, ("N",)),
    "t_last": (np.float64, ("N",)),
}
META_KEYS = ("rate_hz", "t_obs", "t_pred", "k_neighbours", "feature_names", "context_classes", "kinds", "scenes", "source",
             "split")


class TensorFileError(ValueError):
    """A prepared-data file that is not in this format; the message names the file and the problem."""


def _expected_shape(shape, dims):
    return tuple(dims[s] if isinstance(s, str) else s for s in shape)


def check_arrays(arrays: dict, meta: dict, source: str) -> None:
    """Raise TensorFileError unless arrays match ARRAYS and meta exactly (names, dtypes, shapes)."""
    missing = [k for k in ARRAYS if k not in arrays]
    extra = [k for k in arrays if k not in ARRAYS]
    if missing or extra:
        raise TensorFileError(f"{source}: arrays missing {missing}, unexpected {extra}")
    dims = {
        "N": arrays["label"].shape[0] if arrays["label"].ndim == 1 else -1,
        "O": meta["t_obs"],
        "P": meta["t_pred"],
        "F": len(meta["feature_names"]),
        "K": meta["k_neighbours"],
    }
    for name, (dtype, shape) in ARRAYS.items():
        a = arrays[name]
        want = _expected_shape(shape, dims)
        if a.dtype != dtype or a.shape != want:
            raise TensorFileError(f"{source}: array '{name}' is {a.dtype}{a.shape}, expected {np.dtype(dtype)}{want}")
    if dims["N"] and not arrays["obs_mask"][:, -1].all():
        raise TensorFileError(f"{source}: obs_mask must be True at the present step (T_obs-1) of every window")


def save(path: str | Path, arrays: dict, meta: dict) -> None:
    """Write one split atomically, after checking it; padded entries are zeroed here."""
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise TensorFileError(f"{path}: metadata missing {missing}")
    meta = dict(meta, format=FORMAT, format_version=FORMAT_VERSION, n_windows=int(arrays["label"].shape[0]))
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    check_arrays(arrays, meta, str(path))
    arrays["obs_xy"] = np.where(arrays["obs_mask"][..., None], arrays["obs_xy"], 0).astype(np.float32)
    arrays["ctx"] = np.where(arrays["obs_mask"][..., None], arrays["ctx"], 0).astype(np.float32)
    arrays["fut_xy"] = np.where(arrays["fut_mask"][..., None], arrays["fut_xy"], 0).astype(np.float32)
    arrays["nbr"] = np.where(arrays["nbr_mask"][..., None], arrays["nbr"], 0).astype(np.float32)
    blob = np.frombuffer(json.dumps(meta, sort_keys=True).encode("utf-8"), dtype=np.uint8)

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez_compressed(f, meta=blob, **arrays)

    atomic_write(path, write)


def load(path: str | Path) -> tuple[dict, dict]:
    """Read one split: (arrays, meta). Raises TensorFileError on anything unexpected."""
    path = Path(path)
    if not path.is_file():
        raise TensorFileError(f"{path}: file not found")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile/npy errors differ by numpy version; all mean "not this format"
        raise TensorFileError(f"{path}: not a readable .npz ({type(e).__name__}: {e})") from None
    if "meta" not in data:
        raise TensorFileError(f"{path}: no 'meta' entry; not a ctxjax prepared-data file")
    try:
        meta = json.loads(bytes(data.pop("meta")).decode("utf-8"))
    except ValueError as e:
        raise TensorFileError(f"{path}: metadata is not valid JSON ({e})") from None
    if meta.get("format") != FORMAT:
        raise TensorFileError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise TensorFileError(
            f"{path}: format version {meta.get('format_version')!r} is not supported (this code reads {FORMAT_VERSION}; "
            f"prepare the data again)"
        )
    check_arrays(data, meta, str(path))
    return data, meta
