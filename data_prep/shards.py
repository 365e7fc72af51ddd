"""Prepared data in shards read lazily: a split as directories of uncompressed .npy files + index.json.

Layout of one split (written by data_prep/parallel.py):

    <root>/<split>/index.json
    <root>/<split>/shard-00000/<name>.npy    one file per array of data_prep.tensors.ARRAYS, same dtype
    <root>/<split>/shard-00001/<name>.npy    and row shape as in the .npz format, N = the shard's rows
    ...

Why not one .npz per shard: the arrays of an .npz are zip members (compressed by tensors.save), and
np.load cannot memory-map those; a plain .npy can be (np.load(path, mmap_mode="r")), so a reader
takes only the rows it asks for from disk.

index.json: {"format": "ctxjax-shards", "format_version": 1, "n_windows": N,
"shards": [{"name": "shard-00000", "rows": n, "scenes": [first, last]}, ...] (scene indices into
meta["scenes"]), "meta": the split's metadata exactly as tensors.save writes it into an .npz
(format "ctxjax-windows", its format_version, n_windows, ...)}. The rows of the split are those of
the shards in index order; no pickle anywhere.

ShardedSplit(path) is the split as a read-only mapping name -> ShardedArray. A ShardedArray has
.shape, .dtype, .ndim, len() and a[key] -> numpy array for an integer, a slice, a boolean mask or an
integer array (any order, repeats allowed, negative from the end), optionally followed by indices of
the further axes (a[idx, -1]). Each access opens the shard files it needs and reads exactly the rows
asked for, one positioned read (os.preadv) per run of consecutive rows, straight into the result,
at the data offset np.load(mmap_mode="r") finds. Nothing stays mapped or open, so the process holds
the rows it asked for and nothing else -- not even page-cache pages in its resident set -- whatever
the size of the split. (Mapping each shard per access instead costs a mapping per shard, slower for
random batches; keeping the mappings would let the resident set grow to the whole split.) That is
what ctxjax.train needs from the training split (arrays[k][idx] in batch_slice, .shape), so a split
larger than memory can be trained on; np.asarray(a) reads it whole.

data_prep.normalize.fit_streaming gives the statistics of data_prep.normalize.fit_for in chunks of rows.
"""
from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from data_prep import tensors
from export.files import atomic_write

FORMAT = "ctxjax-shards"
FORMAT_VERSION = 1
INDEX = "index.json"
SHARD = "shard-{:05d}"
CHUNK_ROWS = 8192  # rows per chunk in ShardedSplit.chunks (~10 MB of float64 temporaries)


def write_shard(path: str | Path, arrays: dict, meta: dict) -> int:
    """Write one shard directory (one .npy per array) after checking it against tensors.ARRAYS and meta.

    The arrays are written as given: padded entries must already be zero, as prepare.scene_windows
    makes them (tensors.save zeroes them again; the parity test of tests/test_parallel_prep.py shows
    both give the same arrays). The directory is written under a temporary name next to `path` and
    renamed at the end; returns the number of rows. Raises TensorFileError for arrays that do not
    match the format, or no rows.
    """
    path = Path(path)
    arrays = {k: np.ascontiguousarray(v) for k, v in arrays.items()}
    tensors.check_arrays(arrays, meta, str(path))
    rows = int(arrays["label"].shape[0])
    if rows == 0:
        raise tensors.TensorFileError(f"{path}: a shard needs at least one row")
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        for name in tensors.ARRAYS:
            np.save(tmp / f"{name}.npy", arrays[name], allow_pickle=False)
        os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return rows


def write_index(split_dir: str | Path, entries: list, meta: dict) -> dict:
    """Write split_dir/index.json (atomically) for the shards entries [{"name", "rows", "scenes"}] in row order."""
    n = int(sum(e["rows"] for e in entries))
    index = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "n_windows": n, "shards": list(entries),
        "meta": dict(meta, format=tensors.FORMAT, format_version=tensors.FORMAT_VERSION, n_windows=n),
    }
    text = json.dumps(index, indent=1, sort_keys=True)
    atomic_write(Path(split_dir) / INDEX, lambda tmp: Path(tmp).write_text(text))
    return index


def _runs(rows: list) -> list:
    """[(first, count)] of the runs of consecutive values in a sorted list of row numbers."""
    runs = []
    for r in rows:
        if runs and r == runs[-1][0] + runs[-1][1]:
            runs[-1][1] += 1
        else:
            runs.append([r, 1])
    return runs


class ShardedArray:
    """One array of a sharded split; rows are read from the shards' .npy files on each access."""

    def __init__(self, name: str, files: list, offsets: list, rows: np.ndarray, dtype, row_shape: tuple):
        self.name = name
        self._files = files  # one .npy per shard
        self._offsets = offsets  # byte offset of the data in each file
        self._rows = rows  # (S,) rows per shard
        self._start = np.concatenate([[0], np.cumsum(rows)]).astype(np.int64)  # (S + 1,) first row of each shard
        self.dtype = np.dtype(dtype)
        self.shape = (int(self._start[-1]),) + tuple(row_shape)
        self.ndim = len(self.shape)
        self._row_bytes = self.dtype.itemsize * int(np.prod(self.shape[1:], dtype=np.int64))

    def __len__(self) -> int:
        return self.shape[0]

    def __repr__(self) -> str:
        return f"ShardedArray({self.name!r}, shape={self.shape}, dtype={self.dtype}, shards={len(self._files)})"

    def __array__(self, dtype=None, copy=None):
        out = self[:]
        return out if dtype is None else out.astype(dtype)

    def _read_runs(self, s: int, runs, out: np.ndarray) -> None:
        """Rows of shard s into out, in order: runs = [(first row in the shard, rows)], one positioned read
        each, straight into out; the file is open for the call only."""
        if self._row_bytes == 0:
            return
        view = memoryview(out.reshape(-1).view(np.uint8))
        pos = 0
        fd = os.open(self._files[s], os.O_RDONLY)
        try:
            for first, rows in runs:
                want = rows * self._row_bytes
                got = os.preadv(fd, [view[pos:pos + want]], self._offsets[s] + first * self._row_bytes)
                if got != want:
                    raise tensors.TensorFileError(f"{self._files[s]}: truncated ({got} of {want} bytes at row {first})")
                pos += want
        finally:
            os.close(fd)

    def _range(self, lo: int, hi: int) -> np.ndarray:
        """Rows lo .. hi-1 (0 <= lo <= hi <= N), one read per shard."""
        out = np.empty((hi - lo,) + self.shape[1:], self.dtype)
        first = int(np.searchsorted(self._start, lo, side="right")) - 1
        for s in range(max(first, 0), len(self._files)):
            a, b = max(lo, int(self._start[s])), min(hi, int(self._start[s + 1]))
            if a >= b:
                break
            self._read_runs(s, [(a - int(self._start[s]), b - a)], out[a - lo:b - lo])
        return out

    def _take(self, idx: np.ndarray) -> np.ndarray:
        """Rows idx (1-D int64, already within 0 .. N-1), in the order given."""
        order = np.argsort(idx, kind="stable")
        rows = idx[order]  # sorted: grouped by shard, runs of consecutive rows
        buf = np.empty((idx.shape[0],) + self.shape[1:], self.dtype)
        bounds = np.searchsorted(rows, self._start)  # (S + 1,) where each shard's rows begin in `rows`
        for s in range(len(self._files)):
            a, b = int(bounds[s]), int(bounds[s + 1])
            if a < b:
                self._read_runs(s, _runs((rows[a:b] - self._start[s]).tolist()), buf[a:b])
        out = np.empty_like(buf)
        out[order] = buf
        return out

    def __getitem__(self, key):
        if isinstance(key, tuple):
            if not key or key[0] is Ellipsis:
                return self[:][key]
            rows = self[key[0]]
            rest = key[1:]
            return rows[rest] if np.ndim(key[0]) == 0 and not isinstance(key[0], slice) else rows[(slice(None),) + rest]
        n = self.shape[0]
        if isinstance(key, slice):
            lo, hi, step = key.indices(n)
            if step == 1:
                return self._range(lo, max(lo, hi))
            return self._take(np.arange(lo, hi, step, dtype=np.int64))
        if isinstance(key, (int, np.integer)):
            i = int(key) + n if key < 0 else int(key)
            if not 0 <= i < n:
                raise IndexError(f"index {int(key)} is out of bounds for {self.name!r} with {n} rows")
            return self._range(i, i + 1)[0]
        idx = np.asarray(key)
        if idx.dtype == np.bool_:
            if idx.shape != (n,):
                raise IndexError(f"boolean index of shape {idx.shape} for {self.name!r} with {n} rows")
            idx = np.flatnonzero(idx)
        if not np.issubdtype(idx.dtype, np.integer):
            raise IndexError(f"{self.name!r}: rows are indexed by int, slice, bool mask or integer array, not {idx.dtype}")
        shape = idx.shape
        flat = idx.reshape(-1).astype(np.int64)
        flat = np.where(flat < 0, flat + n, flat)
        if flat.size and (flat.min() < 0 or flat.max() >= n):
            raise IndexError(f"index out of bounds for {self.name!r} with {n} rows")
        return self._take(flat).reshape(shape + self.shape[1:])


class ShardedSplit(Mapping):
    """A sharded split (its directory with index.json) as a read-only mapping name -> ShardedArray.

    .meta is the split's metadata (as tensors.load returns it), .n_windows its rows, .shards the
    index entries. Opening checks every shard file against the format (tensors.check_arrays on the
    memory-mapped arrays, then unmapped): TensorFileError names the file and the problem.
    """

    def __init__(self, path: str | Path):
        self.path = Path(path)
        index_path = self.path / INDEX
        if not index_path.is_file():
            raise tensors.TensorFileError(f"{index_path}: not found; not a sharded split (python -m data_prep shard)")
        try:
            index = json.loads(index_path.read_text(encoding="utf-8"))
        except (ValueError, UnicodeDecodeError) as e:
            raise tensors.TensorFileError(f"{index_path}: not valid JSON ({e})") from None
        if index.get("format") != FORMAT or index.get("format_version") != FORMAT_VERSION:
            raise tensors.TensorFileError(f"{index_path}: format {index.get('format')!r} version "
                                          f"{index.get('format_version')!r}, expected {FORMAT!r} {FORMAT_VERSION}")
        meta = index["meta"]
        if meta.get("format") != tensors.FORMAT or meta.get("format_version") != tensors.FORMAT_VERSION:
            raise tensors.TensorFileError(
                f"{index_path}: windows format {meta.get('format')!r} version {meta.get('format_version')!r} is not "
                f"supported (this code reads {tensors.FORMAT!r} {tensors.FORMAT_VERSION}; prepare the data again)")
        self.meta, self.shards = meta, index["shards"]
        rows = np.array([int(s["rows"]) for s in self.shards], np.int64)
        if rows.sum() != index["n_windows"] or index["n_windows"] != meta["n_windows"] or (rows <= 0).any():
            raise tensors.TensorFileError(f"{index_path}: shard rows {rows.tolist()} do not add up to n_windows "
                                          f"{index['n_windows']}")
        if not self.shards:
            raise tensors.TensorFileError(f"{index_path}: no shards")
        files = {name: [] for name in tensors.ARRAYS}
        offsets = {name: [] for name in tensors.ARRAYS}
        row_shapes = {}
        for s in self.shards:
            shard_dir = self.path / s["name"]
            found = {p.stem: p for p in shard_dir.glob("*.npy")} if shard_dir.is_dir() else {}
            if not found:
                raise tensors.TensorFileError(f"{shard_dir}: shard directory missing or empty")
            try:
                mapped = {k: np.load(p, mmap_mode="r", allow_pickle=False) for k, p in found.items()}
            except (OSError, ValueError) as e:
                raise tensors.TensorFileError(f"{shard_dir}: unreadable .npy ({type(e).__name__}: {e})") from None
            tensors.check_arrays(mapped, meta, str(shard_dir))
            if mapped["label"].shape[0] != s["rows"]:
                raise tensors.TensorFileError(f"{shard_dir}: {mapped['label'].shape[0]} rows, index.json says {s['rows']}")
            for name in tensors.ARRAYS:
                if not mapped[name].flags.c_contiguous:
                    raise tensors.TensorFileError(f"{found[name]}: stored in Fortran order; rows must be contiguous")
                files[name].append(found[name])
                offsets[name].append(int(mapped[name].offset))
                row_shapes.setdefault(name, mapped[name].shape[1:])  # the same in every shard (checked above)
            del mapped
        self.n_windows = int(rows.sum())
        self._arrays = {name: ShardedArray(name, files[name], offsets[name], rows, dtype, row_shapes[name])
                        for name, (dtype, _) in tensors.ARRAYS.items()}

    def __getitem__(self, name: str) -> ShardedArray:
        return self._arrays[name]

    def __iter__(self):
        return iter(self._arrays)

    def __len__(self) -> int:
        return len(self._arrays)

    def __repr__(self) -> str:
        return f"ShardedSplit({str(self.path)!r}, {self.n_windows} windows in {len(self.shards)} shards)"

    def load(self) -> dict:
        """The whole split in memory: {name: np.ndarray}, as tensors.load returns it."""
        return {name: a[:] for name, a in self._arrays.items()}

    def chunks(self, rows: int = CHUNK_ROWS, names=None):
        """(lo, hi, {name: rows lo .. hi-1}) over the split in order, `rows` rows at a time."""
        names = list(self._arrays) if names is None else list(names)
        for lo in range(0, self.n_windows, rows):
            hi = min(lo + rows, self.n_windows)
            yield lo, hi, {k: self._arrays[k][lo:hi] for k in names}


def is_split(path: str | Path) -> bool:
    """True if path is a sharded split directory (it has an index.json)."""
    return (Path(path) / INDEX).is_file()


def load_sharded(root: str | Path, lazy=("train",)) -> dict:
    """{split: (arrays, meta)} of a shard root: ShardedSplit for the splits in `lazy`, the others read into
    memory (dicts of arrays); all splits must agree on rate, horizons and features (as load_prepared)."""
    from data_prep.prepare import SPLITS

    root = Path(root)
    out = {}
    for split in SPLITS:
        s = ShardedSplit(root / split)
        out[split] = (s if split in lazy else s.load(), s.meta)
    ref = out["train"][1]
    for split, (_, meta) in out.items():
        for key in ("rate_hz", "t_obs", "t_pred", "feature_names"):
            if meta[key] != ref[key]:
                raise tensors.TensorFileError(f"{root / split / INDEX}: {key}={meta[key]} differs from train's {ref[key]}")
    return out
