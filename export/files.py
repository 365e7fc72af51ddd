"""Output files written all or nothing: atomic_write(_all) of files, output_folder of a folder, and the
one-line OutputError when an output cannot be written. Every writer of the project uses these (the model
writer here, data_prep's tensors and tracks, the trainer's metrics, the eval commands), so they sit on the
bottom floor; the robot's runtime does not need them."""
from __future__ import annotations

import contextlib
import errno
import os
import tempfile
from pathlib import Path


class OutputError(OSError):
    """An output that cannot be written (a file where a folder should be, no permission, a full disk, ...): the
    message names the output and the cause, in one line; `errno` is the cause's, `oserror` the OSError met."""

    oserror = None


def file_mode(folder: bool = False) -> int:
    """The mode a newly created file (0o666) or folder (0o777) gets under the process umask.

    mkstemp and mkdtemp create 0600 and 0700 whatever the umask; the atomic writers below set this mode
    instead, so that an exported model is readable by the user the robot's ROS node runs as when the umask
    allows it (022: 0644) and by nobody else when it does not (077: 0600). The umask is read from
    /proc/self/status (Linux), else by setting it and at once back."""
    mask = None
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith("Umask:"):
                    mask = int(line.split()[1], 8)
                    break
    except (OSError, ValueError):
        mask = None
    if mask is None:
        mask = os.umask(0o077)
        os.umask(mask)
    return (0o777 if folder else 0o666) & ~mask


def output_error(out: str | Path, e: OSError, within=()) -> OSError:
    """OutputError '<out>: cannot write (<cause>)' for an OSError met while writing out: one that names no file,
    out, a folder above it, a temporary beside it or anything in one of the folders `within`. An OSError about
    another file (an input that cannot be read) is returned as it is."""
    out = Path(out)
    e = getattr(e, "oserror", e)
    names = [Path(n) for n in (e.filename, getattr(e, "filename2", None)) if n]
    ours = [out, *out.parents]

    def output_side(p: Path) -> bool:
        return (p in ours or p.parent == out.parent or any(p == w or w in p.parents for w in map(Path, within))
                or out in p.parents)

    if names and not any(output_side(p) for p in names):
        return e
    cause = e.strerror or str(e)
    above = next((p for p in out.parents if p.exists() and not p.is_dir()), None)
    if above is not None:
        cause = f"{above} is a file, not a folder"
    elif e.errno in (errno.EEXIST, errno.ENOTDIR) and out.exists() and not out.is_dir():
        cause = "it is a file, not a folder"
    elif e.errno in (errno.EACCES, errno.EPERM, errno.EROFS) and names and names[0] in ours[1:]:
        cause = f"{cause}: {names[0]}"
    err = OutputError(f"{out}: cannot write ({cause})")
    err.errno, err.oserror = e.errno, e
    return err


def _make_folders(folder: Path) -> list:
    """Create folder and its missing parents; returns those created, deepest first (to undo on failure)."""
    created = [p for p in (folder, *folder.parents) if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    return created


def _remove_folders(created: list) -> None:
    for p in created:
        try:
            p.rmdir()
        except OSError:
            break


def _fsync(path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write(path: str | Path, write) -> None:
    """Call write(tmp_path) and move the result to path only if it succeeded (nothing half-written).

    The file is written beside path (mkstemp), given file_mode() (the umask's, not mkstemp's 0600), synced to
    disk and renamed over path. An OSError on the way (path a folder, a file where a folder should be, no
    permission, a full disk) is an OutputError naming path and the cause; nothing of it is left, not even the
    folders this call created."""
    atomic_write_all({path: write})


def atomic_write_all(writes: dict) -> None:
    """atomic_write of several files {path: write(tmp_path)}: all are written before any replaces its path, so a
    failure in any leaves none of them (each os.replace is atomic; the set is replaced one file after another)."""
    tmps, created, done = {}, [], False
    path = None
    try:
        for path in map(Path, writes):
            if path.is_dir():
                raise OutputError(f"{path}: cannot write (it is a folder)")
        for path, write in ((Path(p), w) for p, w in writes.items()):
            created += _make_folders(path.parent)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            os.close(fd)
            tmps[path] = tmp
            write(tmp)
            os.chmod(tmp, file_mode())
            _fsync(tmp)
        for path, tmp in tmps.items():
            os.replace(tmp, path)
        done = True
    except OutputError:
        raise
    except OSError as e:
        raise output_error(path, e) from None
    finally:
        for tmp in tmps.values():
            if os.path.exists(tmp):
                os.unlink(tmp)
        if not done:
            _remove_folders(created)


@contextlib.contextmanager
def output_folder(out_dir: str | Path):
    """Write the files of a folder all or nothing: `with output_folder(out) as tmp:` yields an empty temporary
    folder beside out (same file system) to write into. When the block ends without an error, its entries move
    into out: the folder itself is renamed to out when out does not exist yet; into an existing out each entry
    is renamed over out/<name> (atomic per entry; an existing folder of that name is replaced whole, other
    files of out stay). On an error nothing is left: no temporary folder, no out or parents this call created.
    Folders get file_mode(folder=True). out being a file, no permission or a full disk: OutputError naming out."""
    import shutil

    out_dir = Path(out_dir)
    tmp, created = None, []
    try:
        if out_dir.exists() and not out_dir.is_dir():
            raise OutputError(f"{out_dir}: cannot write (it is a file, not a folder)")
        created = _make_folders(out_dir.parent)
        tmp = Path(tempfile.mkdtemp(dir=out_dir.parent, prefix=f".{out_dir.name}.tmp-"))
        yield tmp
        os.chmod(tmp, file_mode(folder=True))
        if not out_dir.exists():
            try:
                os.rename(tmp, out_dir)
                tmp = None
            except OSError as e:  # another process (a multi-host run) made out meanwhile: move in entry by entry
                if e.errno not in (errno.EEXIST, errno.ENOTEMPTY):
                    raise
        if tmp is not None:
            if not out_dir.is_dir():
                raise OutputError(f"{out_dir}: cannot write (it is a file, not a folder)")
            entries = sorted(tmp.iterdir())
            for entry in entries:  # before anything moves: an entry whose name is taken by the other kind
                dst = out_dir / entry.name
                if dst.exists() and dst.is_dir() != entry.is_dir():
                    raise OutputError(f"{dst}: cannot write (it is a {'folder' if dst.is_dir() else 'file'})")
            old = Path(tempfile.mkdtemp(dir=tmp, prefix=".replaced-"))
            for entry in entries:
                dst = out_dir / entry.name
                if entry.is_dir() and dst.is_dir():
                    os.replace(dst, old / entry.name)
                os.replace(entry, dst)
        created = []
    except OutputError as e:
        if e.oserror is None:
            raise
        raise output_error(out_dir, e.oserror, [tmp] if tmp else []) from None
    except OSError as e:
        raise output_error(out_dir, e, [tmp] if tmp else []) from None
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
        _remove_folders(created)
