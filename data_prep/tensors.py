"""The on-disk format of prepared data: one .npz of fixed-shape arrays + masks + JSON metadata.

A file holds the agent-windows of one split. Arrays (N windows, T_obs observed and T_pred future
steps, F context features); every padded entry is 0 and masked:

    obs_xy     float32 (N, T_obs, 2)  observed positions [m]; step T_obs-1 is the present
    obs_mask   bool    (N, T_obs)     True where the agent was observed (always True at T_obs-1)
    ctx        float32 (N, T_obs, F)  context features (meta["feature_names"]), masked by obs_mask
    fut_xy     float32 (N, T_pred, 2) future positions [m]
    fut_mask   bool    (N, T_pred)    True where the future position is known
    nbr        float32 (N, K, 4)      the K nearest other people at the present step (export.robot.runtime.neighbours):
                                      position and displacement relative to the agent's [m, m/step], world frame
    nbr_mask   bool    (N, K)         True where that neighbour exists (nearest first)
    scene_noise float32 (N, 2)        the jitter of everyone's observed tracks in the scene at the present step
                                      (export.robot.features.scene_noise: log median second difference, log1p count)
    label      int32   (N,)           context class (meta["context_classes"]), -1 if undefined
    label_score float32 (N,)          the structure score the label thresholds
    kind       int32   (N,)           true scene kind (simulated data), -1 if unknown
    scene      int32   (N,)           index into meta["scenes"]
    agent_id   int64   (N,)           track id within the scene
    t_last     float64 (N,)           time of the present step [s]
    meta       uint8   (bytes,)       UTF-8 JSON metadata (below)

meta: format ("ctxjax-windows"), format_version (3; 2 had no scene_noise, 1 no neighbours), rate_hz, t_obs, t_pred, k_neighbours, feature_names,
context_classes, kinds, scenes, source, split, n_windows, prep (the data config used); optional scene_origins
([[x, y], ...] [m], finite, one per entry of scenes): obs_xy and fut_xy of a window of scene s are relative to
scene_origins[s] (absolute = stored + origin; data_prep/prepare.py: (0, 0) for scenes within 1 km of (0, 0),
else the rounded centre of the scene, so that float32 keeps mm precision at UTM magnitudes); absent: (0, 0).
Loaded with allow_pickle=False; no pickle anywhere.
"""
from __future__ import annotations

import json
import numbers
import zipfile
from pathlib import Path

import numpy as np

from export.files import atomic_write

FORMAT = "ctxjax-windows"
FORMAT_VERSION = 3

# name -> (dtype, shape with symbols N, O = T_obs, P = T_pred, F = features, K = neighbours)
ARRAYS = {
    "obs_xy": (np.float32, ("N", "O", 2)),
    "obs_mask": (np.bool_, ("N", "O")),
    "ctx": (np.float32, ("N", "O", "F")),
    "fut_xy": (np.float32, ("N", "P", 2)),
    "fut_mask": (np.bool_, ("N", "P")),
    "nbr": (np.float32, ("N", "K", 4)),
    "nbr_mask": (np.bool_, ("N", "K")),
    "scene_noise": (np.float32, ("N", 2)),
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


def check_meta(meta, source: str) -> None:
    """Raise TensorFileError unless meta has every META_KEYS entry with a usable type, and scene_origins, when
    present, is a list of finite [x, y] pairs as long as scenes (check_scene_origins)."""
    if not isinstance(meta, dict):
        raise TensorFileError(f"{source}: metadata must be a JSON object, got {type(meta).__name__}")
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise TensorFileError(f"{source}: metadata missing {missing}")
    for key in ("t_obs", "t_pred", "k_neighbours"):
        v = meta[key]
        if not isinstance(v, numbers.Integral) or isinstance(v, bool) or v < (0 if key == "k_neighbours" else 1):
            raise TensorFileError(f"{source}: metadata {key} must be an integer >= {0 if key == 'k_neighbours' else 1}, "
                                  f"got {v!r}")
    rate = meta["rate_hz"]
    if not isinstance(rate, numbers.Real) or isinstance(rate, bool) or not np.isfinite(rate) or rate <= 0:
        raise TensorFileError(f"{source}: metadata rate_hz must be a number > 0, got {rate!r}")
    for key in ("feature_names", "context_classes", "kinds", "scenes"):
        if not isinstance(meta[key], (list, tuple)):
            raise TensorFileError(f"{source}: metadata {key} must be a list, got {type(meta[key]).__name__}")
    if "scene_origins" in meta:
        check_scene_origins(meta["scene_origins"], len(meta["scenes"]), source)


def _finite_number(v) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool) and bool(np.isfinite(float(v)))


def check_scene_origins(origins, n_scenes: int, source: str) -> None:
    """Raise TensorFileError unless origins (meta["scene_origins"]) is a list of n_scenes finite [x, y] pairs."""
    want = f"a list of {n_scenes} finite [x, y] pairs (one per scene)"
    if not isinstance(origins, (list, tuple)):
        raise TensorFileError(f"{source}: metadata scene_origins must be {want}, got {type(origins).__name__}")
    if len(origins) != n_scenes:
        raise TensorFileError(f"{source}: metadata scene_origins must be {want}, got {len(origins)} entries")
    for i, o in enumerate(origins):
        try:
            ok = isinstance(o, (list, tuple)) and len(o) == 2 and all(_finite_number(v) for v in o)
        except OverflowError:  # a JSON integer beyond float range
            ok = False
        if not ok:
            raise TensorFileError(f"{source}: metadata scene_origins must be {want}; entry {i} is {_short(o)}")


def _short(v, limit: int = 60) -> str:
    text = repr(v)
    return text if len(text) <= limit else text[:limit] + "..."


def check_arrays(arrays: dict, meta: dict, source: str) -> None:
    """Raise TensorFileError unless arrays match ARRAYS and meta exactly (names, dtypes, shapes)."""
    check_meta(meta, source)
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


# float arrays the model reads -> the mask of their valid entries (None: all valid), and what indexes their second axis
VALUE_MASKS = {"obs_xy": ("obs_mask", "step"), "ctx": ("obs_mask", "step"), "fut_xy": ("fut_mask", "step"),
               "nbr": ("nbr_mask", "neighbour"), "scene_noise": (None, "column")}
CHECK_ROWS = 65536  # rows per chunk of check_values (a sharded split is checked without reading it whole)


def check_values(arrays, meta: dict, source: str, chunk_rows: int = CHECK_ROWS) -> None:
    """Raise TensorFileError (naming source and the array) unless the values are usable for training and
    evaluation: obs_xy, ctx, fut_xy, nbr and scene_noise finite everywhere (valid entries are data, padded ones
    must be 0), label and kind within their classes (meta), and, in a split with windows, at least one known
    future position (fut_mask). `arrays` is a dict of arrays or any mapping whose arrays take row slices
    (data_prep.shards.ShardedSplit): it is read `chunk_rows` rows at a time."""
    n = int(arrays["label"].shape[0])
    limits = {"label": len(meta["context_classes"]), "kind": len(meta["kinds"])}
    any_future = False
    for lo in range(0, n, chunk_rows):
        hi = min(n, lo + chunk_rows)
        for name, (mask_name, axis) in VALUE_MASKS.items():
            a = np.asarray(arrays[name][lo:hi])
            bad = ~np.isfinite(a).all(axis=-1)  # (rows, T or K)
            if not bad.any():
                continue
            if mask_name is None:  # no padding: every entry is data
                w = int(np.argwhere(bad)[0][0])
                raise TensorFileError(f"{source}: array '{name}' has non-finite values, first at window {lo + w}")
            valid = np.asarray(arrays[mask_name][lo:hi], bool)
            where = bad & valid
            kind = f"where {mask_name} is True"
            if not where.any():
                where, kind = bad, f"in padded entries ({mask_name} False; padding must be 0)"
            w, t = (int(i) for i in np.argwhere(where)[0])
            raise TensorFileError(f"{source}: array '{name}' has non-finite values {kind}, "
                                  f"first at window {lo + w}, {axis} {t}")
        for name, k in limits.items():
            v = np.asarray(arrays[name][lo:hi])
            out = (v < -1) | (v >= k)
            if out.any():
                i = int(np.flatnonzero(out)[0])
                raise TensorFileError(f"{source}: array '{name}' has value {int(v[i])} at window {lo + i}, "
                                      f"outside -1 .. {k - 1} (meta has {k} classes)")
        any_future = any_future or bool(np.asarray(arrays["fut_mask"][lo:hi]).any())
    if n and not any_future:
        raise TensorFileError(f"{source}: array 'fut_mask' is False everywhere: none of the {n} windows has a "
                              f"known future position")


def save(path: str | Path, arrays: dict, meta: dict, name: str | Path | None = None) -> None:
    """Write one split atomically (export.files.atomic_write: mode of the umask, OutputError naming the path when it
    cannot be written), after checking it; padded entries are zeroed here. `name` is the file the messages name
    (the final path when `path` is in a temporary folder: prepare.write_prepared)."""
    name = str(name or path)
    missing = [k for k in META_KEYS if k not in meta]
    if missing:
        raise TensorFileError(f"{name}: metadata missing {missing}")
    meta = dict(meta, format=FORMAT, format_version=FORMAT_VERSION, n_windows=int(arrays["label"].shape[0]))
    arrays = {k: np.asarray(v) for k, v in arrays.items()}
    check_arrays(arrays, meta, name)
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
    """Read one split: (arrays, meta). Raises TensorFileError on anything unexpected (check_arrays: names,
    dtypes, shapes; check_values: non-finite values, labels out of range, no known future position)."""
    path = Path(path)
    if not path.is_file():
        raise TensorFileError(f"{path}: file not found")
    if not zipfile.is_zipfile(path):  # else np.load reads it as a lone .npy, or offers to unpickle it
        with open(path, "rb") as f:
            lone = f.read(6) == b"\x93NUMPY"
        what = "a single .npy array" if lone else "not a zip archive, or one cut short"
        raise TensorFileError(f"{path}: not a readable .npz ({what}; prepared data are .npz archives written by "
                              "python -m data_prep)")
    try:
        with np.load(path, allow_pickle=False) as z:
            data = {k: z[k] for k in z.files}
    except Exception as e:  # zipfile/npy errors differ by numpy version; all mean "not this format"
        raise TensorFileError(f"{path}: not a readable .npz ({type(e).__name__}: {' '.join(str(e).split())})") from None
    if "meta" not in data:
        raise TensorFileError(f"{path}: no 'meta' entry; not a ctxjax prepared-data file")
    try:
        meta = json.loads(bytes(data.pop("meta")).decode("utf-8"))
    except ValueError as e:
        raise TensorFileError(f"{path}: metadata is not valid JSON ({e})") from None
    if not isinstance(meta, dict):
        raise TensorFileError(f"{path}: metadata must be a JSON object, got {type(meta).__name__}")
    if meta.get("format") != FORMAT:
        raise TensorFileError(f"{path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("format_version") != FORMAT_VERSION:
        raise TensorFileError(
            f"{path}: format version {meta.get('format_version')!r} is not supported (this code reads {FORMAT_VERSION}; "
            f"prepare the data again)"
        )
    check_arrays(data, meta, str(path))
    check_values(data, meta, str(path))
    return data, meta
