"""Parallel data preparation: raw-track CSV files -> sharded splits (data_prep/shards.py), a process per file.

prepare_shards(files, out_dir, cfg) writes out_dir/{train,val,test}/ (index.json + shard-NNNNN/):

1. scan: the scene names of every file (its 'scene' column only), in the pool. A scene in two
   files is refused: a worker must see a scene's tracks whole.
2. split: scenes -> train / val / test exactly as prepare.prepare assigns them
   (prepare.split_scenes over all scenes, stratified by kind; if that leaves a split empty, every
   scene is cut in time into three blocks by the same fractions).
3. windows: a pool of `workers` processes (spawned), one task per file. A worker reads its file
   (tracks.read_tracks_csv: validated as the serial path does), and for each of its scenes in
   sorted order runs prepare.scene_rows and prepare.scene_block_windows -- the serial code: the
   scene's grid whole or in time chunks of at most prepare.GRID_CELLS cells; the context features
   are computed there in batches of frames (export.robot.features.grid_features).
   Its windows go to shards of at most `shard_rows` rows, written as they fill.
4. index: the parent orders the shards, names them shard-00000, ... and writes index.json.

Row order: that of prepare.prepare, so the arrays equal those of its train/val/test.npz: scenes in
sorted name order, and within a scene the order of scene_windows (window start, then agent). A
shard never holds the scenes of two files and holds only scenes that are consecutive in that order
within its split, so the shards sorted by their first scene (then by their place in the file)
give exactly this order, however the scenes are spread over the files.

Memory: the parent holds scene names, origins and shard sizes only. A worker holds one file's
tracks, one grid chunk (at most prepare.GRID_CELLS frames x tracks, however long the scene or
however many its tracks) and one scene's windows, and per split at most `shard_rows` rows plus one
scene's windows before it writes them. So peak memory is about workers x (one file + one chunk +
one scene's windows + shard_rows rows), not the data set.

Nothing half-written: everything goes to a temporary directory in out_dir, and each split replaces
out_dir/<split> only when all files are done (an existing out_dir/<split> must be a sharded split).
An error in any worker (TrackFileError naming the file, and the scene where it is one scene's
problem) stops the pool and removes the temporary directory.
"""
from __future__ import annotations

import dataclasses
import multiprocessing
import os
import resource
import shutil
import tempfile
from concurrent.futures import ProcessPoolExecutor, as_completed
from concurrent.futures.process import BrokenProcessPool
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from configs.schema import DataConfig
from data_prep import prepare as prep
from data_prep import shards
from data_prep.tracks import RAW_COLUMNS, TrackFileError, read_tracks_csv
from export.files import output_error

SHARD_ROWS = 65536  # rows per shard (about 40 MB at the default shapes)
SCAN_ROWS = 1_000_000  # CSV rows read at a time by scan_scenes


def input_files(paths) -> list:
    """The raw-track CSV files of `paths` (files, or folders whose *.csv are taken in name order)."""
    out = []
    for p in map(Path, paths):
        if p.is_dir():
            found = sorted(p.glob("*.csv"))
            if not found:
                raise TrackFileError(f"{p}: no .csv files in this folder")
            out.extend(found)
        elif p.is_file():
            out.append(p)
        else:
            raise TrackFileError(f"{p}: not found")
    if len(set(map(str, out))) != len(out):
        raise TrackFileError(f"a file is given twice: {[str(p) for p in out]}")
    return out


def peak_rss_kib() -> int:
    """This process's peak resident set [KiB]: VmHWM (its own, unlike ru_maxrss after fork + exec), else ru_maxrss."""
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmHWM:"))
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


def scan_scenes(path: str | Path) -> list:
    """Sorted scene names of a raw-track CSV, as validate_tracks will read them (the 'scene' column only)."""
    path = Path(path)
    try:
        columns = pd.read_csv(path, nrows=0).columns
        missing = [c for c in RAW_COLUMNS if c not in columns]
        if missing:
            raise TrackFileError(f"{path}: missing columns {missing} (need {list(RAW_COLUMNS)}, found {list(columns)})")
        names, rows = set(), 0
        for chunk in pd.read_csv(path, usecols=["scene"], chunksize=SCAN_ROWS):
            names.update(chunk["scene"].astype(str).unique())
            rows += len(chunk)
    except FileNotFoundError:
        raise TrackFileError(f"{path}: file not found") from None
    except pd.errors.EmptyDataError:
        raise TrackFileError(f"{path}: empty file (no header, no rows)") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as e:
        raise TrackFileError(f"{path}: not a readable CSV ({str(e).splitlines()[0]})") from None
    if rows == 0:
        raise TrackFileError(f"{path}: no rows")
    return sorted(names)


@dataclasses.dataclass(frozen=True)
class FileTask:
    """What one worker prepares: a file's scenes with their place in the splits."""

    number: int  # the file's position in the input (names its temporary shards)
    path: str
    scenes: tuple  # per scene in sorted order: (name, scene index, kind index, {split: rank in that split's scenes})
    cfg: DataConfig
    by_time: bool  # True: every scene is cut in time into the three splits
    check_meta: dict  # {split: metadata without the scene list} for tensors.check_arrays
    tmp_dir: str
    shard_rows: int


class _SplitShards:
    """One worker's windows of one split, written as shards of at most shard_rows rows."""

    def __init__(self, task: FileTask, split: str):
        self.task, self.split = task, split
        self.parts = []  # [(rank (n,), scene index (n,), windows)] not yet written
        self.rows = 0
        self.last_rank = None
        self.written = []  # index entries of the shards written (with "first_rank" and "seq" for ordering)

    def add(self, rank: int, scene_index: int, windows: dict) -> None:
        if self.last_rank is not None and rank != self.last_rank + 1:
            self.flush()  # not consecutive in the split's scene order: another file's scenes lie between
        self.last_rank = rank
        n = int(windows["label"].shape[0])
        if n:
            self.parts.append((np.full(n, rank), np.full(n, scene_index), windows))
            self.rows += n
        if self.rows >= self.task.shard_rows:
            self._write(full_only=True)

    def flush(self) -> None:
        if self.rows:
            self._write(full_only=False)

    def _write(self, full_only: bool) -> None:
        """Write the buffered rows as shards of shard_rows rows (and the remainder too unless full_only)."""
        ranks = np.concatenate([r for r, _, _ in self.parts])
        scenes = np.concatenate([si for _, si, _ in self.parts])
        arrays = {k: np.concatenate([w[k] for _, _, w in self.parts]) for k in self.parts[0][2]}
        size = self.task.shard_rows
        lo = 0
        while self.rows - lo >= size or (not full_only and lo < self.rows):
            hi = min(lo + size, self.rows)
            seq = len(self.written)
            name = f"part-{self.task.number:06d}-{seq:06d}"
            shards.write_shard(Path(self.task.tmp_dir) / self.split / name, {k: v[lo:hi] for k, v in arrays.items()},
                               self.task.check_meta[self.split])
            self.written.append({"name": name, "rows": hi - lo, "scenes": [int(scenes[lo]), int(scenes[hi - 1])],
                                 "first_rank": int(ranks[lo]), "file": self.task.number, "seq": seq})
            lo = hi
        self.parts = [(ranks[lo:], scenes[lo:], {k: v[lo:] for k, v in arrays.items()})] if lo < self.rows else []
        self.rows -= lo


def _blocks(split: str | None, by_time: bool, n_frames: int, fractions) -> list:
    """[(split, frame_lo, frame_hi)] of one scene, as prepare.prepare cuts it."""
    if not by_time:
        return [(split, 0, n_frames)]
    edges = np.round(np.cumsum([0.0, *fractions]) / sum(fractions) * n_frames).astype(int)
    return [(s, int(edges[i]), int(edges[i + 1])) for i, s in enumerate(prep.SPLITS)]


def prepare_file(task: FileTask) -> dict:
    """Worker: one file's windows written as shards; {"shards": {split: [entries]}, "peak_rss_kib": int}."""
    path = Path(task.path)
    try:
        tracks = read_tracks_csv(path)
        found = sorted(tracks["scene"].unique())
        if found != [s[0] for s in task.scenes]:
            raise TrackFileError(f"{path}: scenes {found[:5]}... differ from the scan's; was the file changed?")
        out = {split: _SplitShards(task, split) for split in prep.SPLITS}
        origins = {}
        for (name, df), (_, si, kind, ranks) in zip(tracks.groupby("scene", sort=True), task.scenes):
            rows = prep.scene_rows(df, task.cfg.rate_hz, str(path), task.cfg.t_obs + task.cfg.t_pred)
            origins[name] = list(rows.origin)
            split_of = None if task.by_time else next(iter(ranks))
            blocks = _blocks(split_of, task.by_time, rows.n_frames, task.cfg.split)
            for split, w in prep.scene_block_windows(rows, task.cfg, blocks):  # bounded memory (prepare.GRID_CELLS)
                n = w["label"].shape[0]
                w["scene"] = np.full(n, si, np.int32)
                w["kind"] = np.full(n, kind, np.int32)
                out[split].add(ranks[split], si, w)
            del rows
        for s in out.values():
            s.flush()
    except TrackFileError:
        raise
    except OSError as e:  # writing the shards (a full disk): the parent names out_dir (export.files.output_error)
        if e.filename is not None and not str(e.filename).startswith(str(task.tmp_dir)):
            raise TrackFileError(f"{path}: {type(e).__name__}: {e}") from None
        raise
    except Exception as e:  # anything else still names the file
        raise TrackFileError(f"{path}: {type(e).__name__}: {e}") from None
    return {"shards": {split: s.written for split, s in out.items()}, "peak_rss_kib": peak_rss_kib(),
            "origins": origins}


def _pool_map(fn, tasks, workers: int, progress: bool, desc: str):
    """[fn(task)] in task order, over `workers` spawned processes (in this process when workers == 1)."""
    names = [str(getattr(t, "path", t)) for t in tasks]
    bar = tqdm(total=len(tasks), desc=desc, unit="file", disable=not progress, leave=False)
    results = [None] * len(tasks)
    try:
        if workers <= 1:
            for i, t in enumerate(tasks):
                results[i] = fn(t)
                bar.update(1)
            return results
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
        try:
            futures = {pool.submit(fn, t): i for i, t in enumerate(tasks)}
            for fut in as_completed(futures):
                i = futures[fut]
                try:
                    results[i] = fut.result()
                except BrokenProcessPool:
                    raise TrackFileError(f"{names[i]}: the worker process on this file died (killed? out of memory? "
                                         f"a calling script without `if __name__ == '__main__':`?)") from None
                bar.update(1)
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
        return results
    finally:
        bar.close()


def prepare_shards(files, out_dir: str | Path, cfg: DataConfig, kinds: dict | None = None, workers: int | None = None,
                   shard_rows: int = SHARD_ROWS, source: str | None = None, progress: bool = False) -> dict:
    """Prepare raw-track CSV files in parallel into out_dir/{train,val,test}/ shards.

    Returns {"splits": {split: index dict}, "worker_peak_rss_kib": [the peak RSS of the worker process that
    prepared each file, up to then]}. `source` goes into the
    metadata (default: the files' resolved paths, comma-separated); workers default to os.cpu_count().
    """
    files = [Path(f) for f in files]
    if not files:
        raise TrackFileError("no input files")
    if shard_rows < 1:
        raise ValueError(f"shard_rows must be >= 1, got {shard_rows}")
    workers = max(1, min(workers or os.cpu_count() or 1, len(files)))
    out_dir = Path(out_dir)
    for split in prep.SPLITS:
        dst = out_dir / split
        if dst.exists() and not shards.is_split(dst):
            raise TrackFileError(f"{dst}: exists and is not a sharded split; refusing to replace it")
    source = source or ", ".join(str(f.resolve()) for f in files)
    kinds = kinds or {}

    # 1. scan, 2. split
    found = _pool_map(scan_scenes, files, workers, progress, "scan")
    owner = {}
    for f, names in zip(files, found):
        for name in names:
            if name in owner:
                raise TrackFileError(f"scene {name!r} is in both {owner[name]} and {f}; a scene must lie in one file")
            owner[name] = f
    scenes = sorted(owner)
    assign = prep.split_scenes(scenes, kinds, cfg.split, cfg.seed)
    by_time = len(set(assign.values())) < 3
    split_by = "time" if by_time else "scene"
    rank = {}
    for split in prep.SPLITS:
        members = scenes if by_time else [s for s in scenes if assign[s] == split]
        rank[split] = {s: r for r, s in enumerate(members)}
    scene_index = {s: i for i, s in enumerate(scenes)}

    def kind_of(s):
        return prep.KINDS.index(kinds[s]) if s in kinds else -1

    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(dir=out_dir, prefix=".shards-"))
    except OSError as e:  # out_dir a file, no permission: one line naming out_dir
        raise output_error(out_dir, e) from None
    try:
        check_meta = {split: prep.split_meta(cfg, source, split, [], split_by) for split in prep.SPLITS}
        tasks = []
        for i, (f, names) in enumerate(zip(files, found)):
            per_scene = tuple(
                (s, scene_index[s], kind_of(s),
                 {split: rank[split][s] for split in prep.SPLITS} if by_time else {assign[s]: rank[assign[s]][s]})
                for s in names)
            tasks.append(FileTask(i, str(f), per_scene, cfg, by_time, check_meta, str(tmp), shard_rows))

        # 3. windows
        results = _pool_map(prepare_file, tasks, workers, progress, "prepare")
        origins = {name: o for r in results for name, o in r["origins"].items()}  # every scene's (prepare.scene_origin)

        # 4. index
        indexes = {}
        for split in prep.SPLITS:
            parts = sorted((p for r in results for p in r["shards"][split]),
                           key=lambda p: (p["first_rank"], p["file"], p["seq"]))
            if not parts:
                raise TrackFileError(f"{source}: split '{split}' has no agent-window of {cfg.t_obs}+{cfg.t_pred} steps "
                                     f"at {cfg.rate_hz} Hz")
            entries = []
            for j, p in enumerate(parts):
                name = shards.SHARD.format(j)
                os.replace(tmp / split / p["name"], tmp / split / name)
                entries.append({"name": name, "rows": p["rows"], "scenes": p["scenes"]})
            indexes[split] = shards.write_index(tmp / split, entries,
                                                prep.split_meta(cfg, source, split, scenes, split_by, origins))
        old = tmp / "replaced"
        old.mkdir()
        for split in prep.SPLITS:
            if (out_dir / split).exists():
                os.replace(out_dir / split, old / split)
            os.replace(tmp / split, out_dir / split)
    except OSError as e:  # a full disk, in a worker or here: OutputError naming out_dir (an unreadable input stays itself)
        raise output_error(out_dir, e, [tmp]) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return {"splits": indexes, "worker_peak_rss_kib": [r["peak_rss_kib"] for r in results]}


def summary(root: str | Path) -> str:
    """prepare.summary of a shard root (reads only the label, scene and agent_id columns) + shards per split."""
    lines = []
    for split in prep.SPLITS:
        s = shards.ShardedSplit(Path(root) / split)
        cols = {k: s[k][:] for k in ("label", "scene", "agent_id")}
        lines.append(f"{prep.summary({split: (cols, s.meta)})}; {len(s.shards)} shards")
    return "\n".join(lines)
