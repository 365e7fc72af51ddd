"""ETH/UCY (Social-GAN / Trajectron++ preprocessing) -> raw-track table.

Input files are plain text, one row per person and annotated frame, four whitespace- (normally
tab-) separated numbers and no header: ``frame ped_id x y`` (frame and id written as floats,
e.g. ``780.0  1.0  8.46  3.59``; x, y in metres). The frame step is 10 video frames, so with the
default --fps 25 a row's time is t = frame / 25 s and consecutive annotations are 0.4 s apart
(2.5 Hz).

PATH is either one such .txt file or the leave-one-out root ``<root>/<fold>/{train,val,test}/*.txt``
(fold: eth, hotel, univ, zara1, zara2), from which --fold and --split pick the files; a folder that
holds .txt files itself is read whole. Every file is one scene named after its stem
(``biwi_eth``, ``students001_train``, ...).

Refused, with TrackFileError "<file>:<line>: <problem>": a row without exactly 4 columns (for the
last line of a file without a final newline: "... (the last line has no newline: file cut
short?)"), a non-numeric or non-finite value, an absurd one (|x|, |y| above 1e8 m, frame / fps
above 1e10 s, e.g. 1e300), a frame or id that is not an integer, a (frame, id) pair that occurs
twice, a last y value cut short in a file without a final newline (fewer decimal places than every
other row's); "<file>: empty file" when there is no data row; "<file>: median walking speed ...
m/s: positions look like millimetres, not metres" and "<file>: people move at most ... m/s ...:
positions look like kilometres, not metres" for people impossibly fast or slow
(data_prep/plausibility.py). Blank lines are ignored.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep import plausibility
from data_prep.plausibility import CUT_HINT, FINAL_FIELD_SAMPLE, check_final_field, check_value
from data_prep.tracks import TrackFileError, exact_int, read_text

NAME = "eth_ucy"
HELP = "ETH/UCY text files (frame ped_id x y, tab-separated) or the leave-one-out root <root>/<fold>/<split>/*.txt"

FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")
SPLITS = ("train", "val", "test")
DEFAULT_FPS = 25.0
COLUMNS = ("frame", "ped_id", "x", "y")


def add_arguments(parser) -> None:
    parser.add_argument("--fold", choices=FOLDS, default=None,
                        help="leave-one-out fold when PATH is the root <root>/<fold>/<split>/*.txt (default: none; "
                             "required for a root)")
    parser.add_argument("--split", choices=SPLITS, default="test",
                        help="which split of the fold to read when PATH is the root (default: test)")
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS,
                        help="video frame rate: t = frame / fps seconds (default: 25, so the frame step 10 is 0.4 s)")


def list_files(root, fold: str, split: str) -> list[Path]:
    """The .txt files of one fold and split of the leave-one-out root, sorted by name."""
    root = Path(root)
    if fold not in FOLDS:
        raise TrackFileError(f"{root}: unknown fold {fold!r} (one of {', '.join(FOLDS)})")
    if split not in SPLITS:
        raise TrackFileError(f"{root}: unknown split {split!r} (one of {', '.join(SPLITS)})")
    folder = root / fold / split
    if not folder.is_dir():
        raise TrackFileError(f"{folder}: folder not found (expected the leave-one-out root <root>/<fold>/<split>/)")
    files = sorted(p for p in folder.iterdir() if p.suffix == ".txt" and p.is_file())
    if not files:
        raise TrackFileError(f"{folder}: no .txt files")
    return files


def _integer(value: float, what: str, where: str) -> int:
    if value != math.floor(value):
        raise TrackFileError(f"{where}: {what} {value!r} is not an integer")
    return int(value)


def read_file(path, fps: float = DEFAULT_FPS) -> pd.DataFrame:
    """One ETH/UCY file -> raw-track table (scene = file stem, t = frame / fps), rows in file order."""
    path = Path(path)
    if not fps > 0 or not math.isfinite(fps):
        raise TrackFileError(f"{path}: fps must be a positive number, got {fps!r}")
    text = read_text(path)
    frames, ids, xs, ys, lines, last_fields = [], [], [], [], [], []
    first_line = {}
    all_lines = text.splitlines()
    cut = not text.endswith(("\n", "\r"))  # the last line has no newline
    for lineno, line in enumerate(all_lines, start=1):
        fields = line.split()
        if not fields:
            continue
        where = f"{path}:{lineno}"
        if len(fields) != 4:
            hint = CUT_HINT if cut and lineno == len(all_lines) and len(fields) < 4 else ""
            raise TrackFileError(f"{where}: expected 4 columns (frame ped_id x y), found {len(fields)}{hint}")
        values = []
        for name, field in zip(COLUMNS, fields):
            try:
                v = float(field)
            except ValueError:
                raise TrackFileError(f"{where}: column '{name}' is not a number: {field!r}") from None
            if not math.isfinite(v):
                raise TrackFileError(f"{where}: column '{name}' is not finite: {field!r}")
            values.append(v)
        frame = _integer(values[0], "frame", where)
        _integer(values[1], "ped_id", where)
        ped = exact_int(fields[1])  # from the text, exactly: float64 would merge ids above 2**53
        if ped is None:
            raise TrackFileError(f"{where}: ped_id {fields[1]} is beyond the int64 range -2**63 .. 2**63-1")
        key = (frame, ped)
        if key in first_line:
            raise TrackFileError(f"{where}: duplicated (frame {frame}, ped_id {ped}), first at line {first_line[key]}")
        first_line[key] = lineno
        check_value(values[2], "x", where)
        check_value(values[3], "y", where)
        frames.append(frame)
        ids.append(ped)
        xs.append(values[2])
        ys.append(values[3])
        lines.append(lineno)
        if len(last_fields) < FINAL_FIELD_SAMPLE:
            last_fields.append(fields[3])
    if not frames:
        raise TrackFileError(f"{path}: empty file (no data rows)")
    if cut and lines[-1] == len(all_lines) and len(lines) > 1:
        others = last_fields if len(lines) > len(last_fields) else last_fields[:-1]  # not the last line itself
        check_final_field(f"{path}:{lines[-1]}", all_lines[-1].split()[3], others)
    out = pd.DataFrame({
        "scene": path.stem,
        "t": np.asarray(frames, np.float64) / fps,
        "id": np.asarray(ids, np.int64),
        "x": np.asarray(xs, np.float64),
        "y": np.asarray(ys, np.float64),
    })
    plausibility.check_magnitudes(lambda i: f"{path}:{lines[i]}", {"t": (out["t"].to_numpy(), "frame / fps")})
    plausibility.check_speeds(out, str(path), f"ETH/UCY files are in metres, t = frame / {fps:g} s (--fps)")
    return out


def read(path, fold: str | None = None, split: str = "test", fps: float = DEFAULT_FPS, **_) -> pd.DataFrame:
    """A file, a folder of .txt files, or the leave-one-out root (with fold, split) -> raw-track table."""
    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        direct = sorted(p for p in path.iterdir() if p.suffix == ".txt" and p.is_file())
        if direct:
            files = direct
        elif fold is None:
            raise TrackFileError(f"{path}: a leave-one-out root needs --fold ({', '.join(FOLDS)}) and --split")
        else:
            files = list_files(path, fold, split)
    else:
        raise TrackFileError(f"{path}: file or folder not found")
    return read_files(files, fps, where=path)


def read_files(files, fps: float = DEFAULT_FPS, where="files") -> pd.DataFrame:
    """Several ETH/UCY text files -> one raw-track table, one scene per file (their stems must differ)."""
    tables = [read_file(f, fps) for f in files]
    scenes = [t["scene"].iloc[0] for t in tables]
    if len(set(scenes)) != len(scenes):
        raise TrackFileError(f"{where}: two files share a scene name (file stem): {sorted(scenes)}")
    return pd.concat(tables, ignore_index=True)
