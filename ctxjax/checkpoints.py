"""A training work dir: its checkpoints, metrics log and lock (ctxjax.train.train uses them).

    ckpt/<step>/             orbax checkpoints of the state, the last two kept, written synchronously, packed:
                             one 1-D array per dtype and the state's layout (PACKED)
    ckpt-unreadable/<step>/  checkpoints that failed to restore, set aside (never deleted) when an older one was used
    metrics.jsonl            one JSON record per epoch (step, epoch, val_ade, ...), appended as the run goes
    config.json              the config of the latest run in it
    .lock                    held (fcntl.flock) by the training running in it; holds that process's id

Restore (Checkpoints.restore): the latest step that restores. A step fails when a metadata file is missing or not
JSON, its arrays do not read back (tensorstore checks their checksums: a flipped bit is DATA_LOSS), its state has
another structure or shape than this config's, or it holds another step than its folder's name; the training then
warns in one line naming the step(s) it could not use and the one it uses, and moves the unusable ones to
ckpt-unreadable/ (so the run can write those steps again). When no step restores, the training is refused
(CheckpointError naming every step and why, and the config fields that differ from the work dir's config.json):
a run is never restarted from scratch over checkpoints it could not read.

metrics.jsonl: a last line cut short (a run killed while appending it: no final newline) is dropped with a
warning; any other line that is not a JSON record with an integer "step" is a CheckpointError naming the file
and the line.

Lock: a second training in the same work dir is refused ("work dir W is in use by another training (pid N)").
The kernel releases a flock when its process dies, however it dies, so a killed run never blocks the next one;
the file stays and is reused.
"""
from __future__ import annotations

import dataclasses
import errno
import fcntl
import gc
import json
import logging
import math
import os
import re
import sys
import warnings
from pathlib import Path

import jax
import numpy as np
import orbax.checkpoint as ocp

from ctxjax import parallel
from export.files import atomic_write

ITEM = "default"  # the item name orbax's CheckpointManager gives a single StandardSave
# A checkpoint holds {PACKED: {"layout": uint8 JSON of [key path, shape, dtype] per leaf, <dtype>: the leaves of that
# dtype raveled and concatenated in tree order}}: orbax writes each array as its own tensorstore array at about 3 ms
# apiece, so the state's ~150 small leaves took 0.45 s a save (most of a short training); packed, a few arrays.
# The layout is compared exactly on restore: another structure, shape or dtype is refused, not reinterpreted.
# Checkpoints written before packing (one orbax array per leaf) still restore.
PACKED = "ctxjax_packed"
UNREADABLE = "ckpt-unreadable"
LOCK = ".lock"
# config fields that may differ between the processes (or runs) of one training without changing it
RUN_FIELDS = ("train.epochs", "train.process_id", "train.num_processes", "train.coordinator_address")


class CheckpointError(ValueError):
    """A work dir whose checkpoints, metrics or lock forbid the training; the message names the file."""


class WorkDirInUseError(CheckpointError):
    """Another training holds the work dir's lock."""


def warn(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# ---------------------------------------------------------------- lock


class WorkDirLock:
    """fcntl.flock on workdir/.lock for the life of a training: `lock = WorkDirLock(w).acquire()` ... `lock.release()`."""

    def __init__(self, workdir: str | Path):
        self.workdir = Path(workdir)
        self.path = self.workdir / LOCK
        self.fd = None

    def acquire(self) -> WorkDirLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o666)  # the umask applies
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as e:
            holder = os.pread(fd, 64, 0).decode("ascii", "replace").strip() or "unknown"
            os.close(fd)
            if e.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise WorkDirInUseError(f"work dir {self.workdir} is in use by another training (pid {holder})") from None
            raise
        os.ftruncate(fd, 0)
        os.pwrite(fd, f"{os.getpid()}\n".encode(), 0)
        self.fd = fd
        return self

    def release(self) -> None:
        if self.fd is not None:
            fcntl.flock(self.fd, fcntl.LOCK_UN)
            os.close(self.fd)
            self.fd = None


# ---------------------------------------------------------------- metrics.jsonl


def read_metrics(path: str | Path, log=warn) -> list:
    """The records of metrics.jsonl ([] if there is none); see the module docstring for what is refused."""
    path = Path(path)
    if not path.exists():
        return []
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        text = path.read_bytes()[: e.start].decode("utf-8")
        if "\n" in path.read_bytes()[e.start:].decode("utf-8", "replace"):
            raise CheckpointError(f"{path}: line {text.count(chr(10)) + 1}: not UTF-8 text (byte {e.start})") from None
        text += "\x00"  # a cut (or zero-filled) last line: dropped below
    lines = text.split("\n")
    numbered = [(i + 1, ln) for i, ln in enumerate(lines) if ln.strip()]
    records = []
    for k, (lineno, ln) in enumerate(numbered):
        try:
            rec = json.loads(ln)
            if not isinstance(rec, dict):
                raise ValueError(f"a JSON {type(rec).__name__}, not an object")
        except ValueError as e:
            if k == len(numbered) - 1 and lineno == len(lines):  # the last line, and no newline after it
                log(f"warning: {path}: line {lineno} is cut short (a training killed while writing it?); dropped")
                break
            raise CheckpointError(f"{path}: line {lineno}: not a JSON record ({e})") from None
        step = rec.get("step")
        if not isinstance(step, int) or isinstance(step, bool):
            raise CheckpointError(f"{path}: line {lineno}: field 'step' must be an integer, got {step!r}")
        records.append(rec)
    return records


def trim_metrics(path: str | Path, max_step: int, log=warn) -> None:
    """Keep the records up to max_step (those after the checkpoint resumed from are written again), atomically."""
    path = Path(path)
    if not path.exists():
        return
    keep = [r for r in read_metrics(path, log) if r["step"] <= max_step]
    text = "".join(json.dumps(r) + "\n" for r in keep)
    atomic_write(path, lambda tmp: Path(tmp).write_text(text))


# ---------------------------------------------------------------- checkpoints


def _one_line(text: str, limit: int = 300) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[: limit - 3] + "..."


def reason(e: BaseException) -> str:
    """Why a checkpoint did not restore, in one line: the file and the cause of a tensorstore error (not its
    specs), else the exception's first 300 characters."""
    if isinstance(e, CheckpointError):
        return str(e)
    text = str(e).split(" [tensorstore_spec")[0].split(" Truncating/padding is disabled.")[0]  # not orbax's advice
    files = re.findall(r'local file "([^"]+)"', text)
    if files:
        code = re.match(r"([A-Z_]+): ", text)
        cause = text.rsplit(f'"{files[-1]}"', 1)[1].lstrip(": ") or "unreadable"
        return _one_line(f"{files[-1]}: {cause}" + (f" ({code.group(1)})" if code else ""))
    return _one_line(f"{type(e).__name__}: {text}")


def check_step_files(step_dir: Path) -> None:
    """CheckpointError naming the file unless the step's metadata files are there and are JSON objects
    (orbax reads them before the arrays; a broken one gave a JSON error naming no file)."""
    item = step_dir / ITEM
    files = [(step_dir / "_CHECKPOINT_METADATA", True), (item / "_METADATA", True), (item / "_sharding", False)]
    files += [(p, False) for p in sorted((item / "array_metadatas").glob("*"))] if (item / "array_metadatas").is_dir() else []
    for path, required in files:
        if not path.is_file():
            if required:
                raise CheckpointError(f"{path}: missing")
            continue
        try:
            obj = json.loads(path.read_bytes())
        except (ValueError, UnicodeDecodeError) as e:
            raise CheckpointError(f"{path}: not valid JSON ({_one_line(e, 120)})") from None
        if not isinstance(obj, dict):
            raise CheckpointError(f"{path}: a JSON {type(obj).__name__}, not an object")


def _flat(tree, prefix="") -> dict:
    if isinstance(tree, dict):
        out = {}
        for k, v in tree.items():
            out.update(_flat(v, f"{prefix}{k}."))
        return out
    return {prefix[:-1]: tree}


def config_changes(workdir: Path, cfg) -> tuple[dict | None, list]:
    """(the work dir's config.json as a dict or None, ["field (old -> new)"] of the fields that differ other than
    RUN_FIELDS); config.json written by the run that made the checkpoints."""
    path = Path(workdir) / "config.json"
    try:
        old = json.loads(path.read_text())
    except (OSError, ValueError):
        return None, []
    if not isinstance(old, dict):
        return None, []
    a, b = _flat(old), _flat(json.loads(json.dumps(dataclasses.asdict(cfg))))
    diff = [f"{k} ({a.get(k, 'unset')!r} -> {b.get(k, 'unset')!r})" for k in sorted(set(a) | set(b))
            if a.get(k) != b.get(k) and k not in RUN_FIELDS]
    return old, diff


class _Quiet:
    """While orbax probes checkpoints: its absl errors (a broken metadata file, logged with the file's whole
    content) are held back; the outcome is reported by Checkpoints in one line."""

    def __enter__(self):
        self.logger = logging.getLogger("absl")
        self.level = self.logger.level
        self.logger.setLevel(logging.CRITICAL)
        return self

    def __exit__(self, *exc):
        self.logger.setLevel(self.level)


def _orbax_leftover(unraisable) -> bool:
    """An "exception ignored" report left by a failed restore: tensorstore reads finishing after orbax closed
    its event loop ("Event loop is closed"), or orbax read coroutines abandoned by the failure and collected
    later (at any time, or at exit). Checkpoints.restore has reported the failure in one line already."""
    e, obj = unraisable.exc_value, unraisable.object
    if isinstance(e, RuntimeError) and str(e) == "Event loop is closed":
        return True
    code = getattr(obj, "cr_code", None)
    return code is not None and f"{os.sep}orbax{os.sep}" in code.co_filename


ORBAX_READS = r"coroutine '(_read_shard|_read_array_index_and_device_put|_read_and_create_array|async_deserialize)'"


def _drop_orbax_leftovers() -> None:
    """Filter _orbax_leftover reports out of sys.unraisablehook for the rest of the process (they may come
    long after the restore), and the "never awaited" warnings of orbax's abandoned read coroutines; every other
    report goes to the hook as before. Installed once."""
    hook = sys.unraisablehook
    if getattr(hook, "ctxjax_filter", False):
        return
    warnings.filterwarnings("ignore", ORBAX_READS + " was never awaited", RuntimeWarning)

    def filtered(unraisable):
        if not _orbax_leftover(unraisable):
            hook(unraisable)

    filtered.ctxjax_filter = True
    sys.unraisablehook = filtered


def _sync(name: str) -> None:
    if jax.process_count() > 1:
        from jax.experimental import multihost_utils

        multihost_utils.sync_global_devices(name)


class Checkpoints:
    """The orbax CheckpointManager of workdir/ckpt with the restore rules of the module docstring."""

    def __init__(self, workdir: str | Path, primary: bool = True, log=warn):
        self.workdir = Path(workdir)
        self.dir = (self.workdir / "ckpt").absolute()
        self.primary = primary
        self.log = log
        with _Quiet():
            self.mngr = ocp.CheckpointManager(self.dir, options=ocp.CheckpointManagerOptions(
                max_to_keep=2, create=True,
                # synchronous: a checkpoint is on disk before the next step, so a killed run loses at most
                # checkpoint_every steps (async saves were lost by a SIGKILL right after them)
                enable_async_checkpointing=False))

    def latest_step(self):
        return self.mngr.latest_step()

    def step_dir(self, step: int) -> Path:
        return self.dir / str(step)

    def restore(self, abstract, cfg=None):
        """The state of the latest step that restores onto `abstract` (None when there is no checkpoint)."""
        failed = []
        state = None
        with _Quiet():
            for step in sorted(self.mngr.all_steps(), reverse=True):
                try:
                    check_step_files(self.step_dir(step))
                    restored = self._restore_step(step, abstract)
                    held = int(restored["step"])
                    if held != step:
                        raise CheckpointError(f"{self.step_dir(step)}: holds step {held}, not {step}")
                except Exception as e:  # noqa: BLE001 -- any failure: this step is not usable
                    failed.append((step, reason(e)))
                    _drop_orbax_leftovers()
                else:
                    state = restored
                    break
                gc.collect()  # the read coroutines the failure abandoned: collected now, under the filters
        if not failed:
            return state
        why = "; ".join(f"{self.step_dir(s)}: {r}" if not r.startswith(str(self.dir)) else r for s, r in failed)
        if state is None:
            _, diff = config_changes(self.workdir, cfg) if cfg is not None else (None, [])
            hint = f"; this config differs from {self.workdir / 'config.json'} in {', '.join(diff)}" if diff else ""
            raise CheckpointError(f"{self.dir}: no checkpoint restores ({why}){hint}; train in another work dir, or "
                                  f"move {self.dir} away to train from scratch")
        moved = self._set_aside([s for s, _ in failed])
        bad = ", ".join(str(self.step_dir(s)) for s, _ in failed)
        self.log(f"warning: checkpoint {bad} unreadable ({why}); using {self.step_dir(int(state['step']))} instead "
                 f"(step {int(state['step'])}); set aside in {moved}")
        return state

    def _restore_step(self, step: int, abstract):
        if PACKED not in (self.step_dir(step) / ITEM / "_METADATA").read_text():  # written before packing
            return self.mngr.restore(step, args=ocp.args.StandardRestore(abstract))
        entries, layout, sizes = _layout(abstract)
        sharding = _sharding(abstract)
        target = {PACKED: {"layout": jax.ShapeDtypeStruct((len(layout),), "uint8", sharding=sharding),
                           **{dt: jax.ShapeDtypeStruct((n,), dt, sharding=sharding) for dt, n in sizes.items()}}}
        restored = self.mngr.restore(step, args=ocp.args.StandardRestore(target))[PACKED]
        packed = jax.tree.map(np.asarray, parallel.local_copy(restored))
        if packed["layout"].tobytes() != layout:
            raise CheckpointError(f"{self.step_dir(step)}: holds another state than this config's "
                                  f"({_layout_difference(packed['layout'].tobytes(), entries)})")
        return _unpack(packed, abstract)

    def _set_aside(self, steps) -> Path:
        """Move the unusable steps to workdir/ckpt-unreadable/ (process 0; every process then rereads the steps)."""
        dest = self.workdir / UNREADABLE
        if self.primary:
            dest.mkdir(exist_ok=True)
            for step in steps:
                target, i = dest / str(step), 1
                while target.exists():
                    target, i = dest / f"{step}.{i}", i + 1
                os.replace(self.step_dir(step), target)
        _sync("ctxjax_checkpoints_set_aside")
        with _Quiet():
            self.mngr.reload()
        return dest

    def save(self, step: int, state) -> None:
        try:
            self.mngr.save(step, args=ocp.args.StandardSave(_pack(state)), force=True)
        except Exception as e:  # a full disk, say: one line naming the checkpoint
            raise CheckpointError(f"{self.step_dir(step)}: cannot write the checkpoint ({reason(e)})") from None

    def close(self) -> None:
        self.mngr.wait_until_finished()
        self.mngr.close()


def _layout(tree) -> tuple[list, bytes, dict]:
    """([[key path, shape, dtype] per leaf], that list as JSON bytes, {dtype: total size}) in tree order."""
    entries, sizes = [], {}
    for path, x in jax.tree_util.tree_flatten_with_path(tree)[0]:
        dt = np.dtype(x.dtype).name
        entries.append([jax.tree_util.keystr(path), [int(d) for d in np.shape(x)], dt])
        sizes[dt] = sizes.get(dt, 0) + int(np.prod(np.shape(x), dtype=np.int64))
    return entries, json.dumps(entries).encode(), sizes


def _layout_difference(saved: bytes, entries: list) -> str:
    try:
        old = {e[0]: e[1:] for e in json.loads(saved)}
    except ValueError:
        return "its layout is not JSON"
    new = {e[0]: e[1:] for e in entries}
    diff = [f"{k}: {old.get(k, 'absent')} -> {new.get(k, 'absent')}" for k in list(old) + [k for k in new if k not in old]
            if old.get(k) != new.get(k)]
    return f"{len(diff)} leaves differ, " + "; ".join(diff[:3])


def _sharding(tree):
    """The sharding of the tree's first leaf (the training state is replicated: every leaf has the same one), or
    None for host arrays."""
    return getattr(jax.tree.leaves(tree)[0], "sharding", None)


def _placed(a: np.ndarray, sharding):
    """The host array on `sharding` (replicated: every process holds the same value), or as is without one."""
    if sharding is None:
        return a
    return jax.make_array_from_callback(a.shape, sharding, lambda index: a[index])


def _pack(state) -> dict:
    """The state as PACKED (see above), on the state's sharding."""
    _, layout, _ = _layout(state)
    groups = {}
    for x in jax.tree.leaves(parallel.local_copy(state)):
        a = np.asarray(x)
        groups.setdefault(a.dtype.name, []).append(a.ravel())
    sharding = _sharding(state)
    packed = {"layout": np.frombuffer(layout, np.uint8).copy(), **{dt: np.concatenate(v) for dt, v in groups.items()}}
    return {PACKED: {k: _placed(a, sharding) for k, a in packed.items()}}


def _unpack(packed: dict, abstract):
    """The state of `abstract`'s structure from its PACKED arrays (host numpy), each leaf on its sharding."""
    offsets = dict.fromkeys(packed, 0)
    leaves, treedef = jax.tree.flatten(abstract)
    out = []
    for x in leaves:
        dt, n = np.dtype(x.dtype).name, int(np.prod(x.shape, dtype=np.int64))
        a = packed[dt][offsets[dt]:offsets[dt] + n].reshape(x.shape)
        offsets[dt] += n
        out.append(_placed(a, getattr(x, "sharding", None)))
    return jax.tree.unflatten(treedef, out)


# ---------------------------------------------------------------- what a resumed run does


def _position(step: int, steps_per_epoch: int) -> str:
    epochs, rest = divmod(step, steps_per_epoch)
    return f"epoch {epochs}" + (f" + {rest} steps" if rest else "")


def _lr(cfg, step: int, total: int) -> float:
    t = cfg.train
    if t.lr_schedule != "cosine":
        return t.lr
    frac = min(step, max(total, 1)) / max(total, 1)
    return t.lr * ((1 - t.lr_final) * 0.5 * (1 + math.cos(math.pi * frac)) + t.lr_final)


def resume_plan(workdir: Path, cfg, start: int, steps_per_epoch: int, total: int) -> list:
    """The lines a training resumed at `start` logs (what it does), from the work dir's config.json (the run that
    wrote the checkpoints) and this config. CheckpointError when the checkpoint is past this config's end."""
    workdir = Path(workdir)
    old, diff = config_changes(workdir, cfg)
    epochs = cfg.train.epochs
    where = f"step {start} ({_position(start, steps_per_epoch)})"
    if start > total:
        raise CheckpointError(f"{workdir}: its checkpoint is at {where}, past this config's {epochs} epochs "
                              f"(step {total}); train in another work dir, or move {workdir / 'ckpt'} away to "
                              f"train {epochs} epochs from scratch")
    old_epochs = old.get("train", {}).get("epochs") if old else None
    lines = []
    if isinstance(old_epochs, int) and old_epochs != epochs:
        old_total = old_epochs * steps_per_epoch
        done = "ended" if start >= old_total else "stopped"
        line = (f"{workdir}: resuming from {where}, where the earlier run of {old_epochs} epochs {done}, and "
                f"training to {epochs} epochs (step {total})")
        if cfg.train.lr_schedule == "cosine":
            line += (f"; the cosine learning rate now decays over {total} steps instead of {old_total}: "
                     f"{_lr(cfg, start, total):.3g} at step {start} (the earlier schedule was at "
                     f"{_lr(cfg, start, old_total):.3g}), so the result is not that of a {epochs}-epoch run from scratch")
        lines.append(line)
    elif start == total:
        lines.append(f"{workdir}: already trained to step {start} ({epochs} epochs); restored, nothing to train")
    else:
        lines.append(f"{workdir}: resuming from {where}, training to {epochs} epochs (step {total})")
    if diff:
        lines.append(f"note: this config differs from the one in {workdir / 'config.json'} (the run that wrote the "
                     f"checkpoint) in {', '.join(diff)}")
    return lines
