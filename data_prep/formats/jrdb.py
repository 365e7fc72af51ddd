"""JRDB (JackRabbot dataset) 3D labels -> raw-track table.

Input: one ``labels_3d`` JSON file per sequence (or a folder of them, each read as its own scene)::

    {"labels": {"000000.pcd": [{"label_id": "pedestrian:12",
                                "box": {"cx": .., "cy": .., "cz": .., "l": .., "w": .., "h": .., "rot_z": ..},
                                "attributes": {...}, "file_id": "000000.pcd"}, ...],
                "000001.pcd": [...], ...}}

Rules:

- frame index = the number in the frame key (``000012.pcd`` -> 12); t = frame / --label-rate seconds
  (default 15 Hz, the rate of the JRDB labels, so t is the recording time from frame 0).
- id = N of ``pedestrian:N``; every label must have that form (JRDB's 3D labels hold pedestrians
  only), so another kind or a malformed id is refused rather than silently dropped.
- x, y = box cx, cy (metres) and heading = box rot_z (rad). These are in the robot's own frame
  (x forward, y left) at that frame, *not* a fixed world frame: the robot moves in most
  sequences, and no odometry correction is applied here.
- scene = the file stem (e.g. ``bytes-cafe-2019-02-07_0``).
- a frame with an empty label list simply contributes no rows; the other box fields (cz, l, w, h)
  and the attributes are not used, so they are not checked.

Refused, with TrackFileError "<file>: <problem>": truncated or invalid JSON (with line and column),
no top-level "labels" object, a frame key without a frame number, a frame whose labels are not a
list, a label_id that is not ``pedestrian:<int>``, a missing box or a box without cx, cy or rot_z,
a non-numeric or non-finite box value, an absurd one (|cx|, |cy| above 1e8 m, |rot_z| above 1e6
rad, a frame number beyond 1e10 s), the same id twice in one frame, a file with no labels at all,
and people impossibly fast or slow for metres and --label-rate (data_prep/plausibility.py).
"""
from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep import plausibility
from data_prep.plausibility import MAX_ABS_TIME_S, check_value
from data_prep.tracks import TrackFileError, exact_int, read_text

NAME = "jrdb"
HELP = "JRDB labels_3d JSON (one file per sequence, or a folder of them): pedestrian boxes, robot-centric metres"

DEFAULT_LABEL_RATE = 15.0
BOX_FIELDS = ("cx", "cy", "rot_z")
_FRAME_KEY = re.compile(r"^(\d+)(\.[A-Za-z0-9]+)?$")
_LABEL_ID = re.compile(r"^pedestrian:(\d+)$")


def add_arguments(parser) -> None:
    parser.add_argument("--label-rate", type=float, default=DEFAULT_LABEL_RATE,
                        help="rate of the labelled frames in Hz: t = frame / rate (default: 15, JRDB's label rate)")


def _number(value, what: str, where: str) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TrackFileError(f"{where}: box field '{what}' is not a number: {value!r}")
    try:
        v = float(value)
    except OverflowError:  # a JSON integer with hundreds of digits
        raise TrackFileError(f"{where}: box field '{what}' is not finite: {str(value)[:12]}... "
                             f"({len(str(value))} digits)") from None
    if not math.isfinite(v):
        raise TrackFileError(f"{where}: box field '{what}' is not finite: {value!r}")
    return v


def read_file(path, label_rate: float = DEFAULT_LABEL_RATE) -> pd.DataFrame:
    """One labels_3d JSON -> raw-track table with heading; rows sorted by frame, then file order."""
    path = Path(path)
    if not (label_rate > 0 and math.isfinite(label_rate)):
        raise TrackFileError(f"{path}: label rate must be a positive number of Hz, got {label_rate!r}")
    text = read_text(path)
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        raise TrackFileError(f"{path}: truncated or invalid JSON at line {e.lineno} column {e.colno} ({e.msg})") from None
    if not isinstance(doc, dict) or "labels" not in doc:
        found = sorted(doc)[:10] if isinstance(doc, dict) else type(doc).__name__
        raise TrackFileError(f"{path}: no top-level 'labels' object (found {found}); is this a JRDB labels_3d file?")
    labels = doc["labels"]
    if not isinstance(labels, dict):
        raise TrackFileError(f"{path}: 'labels' must be an object keyed by frame file name, got {type(labels).__name__}")

    frames_of = []
    for key in labels:
        m = _FRAME_KEY.match(str(key))
        if m is None:
            raise TrackFileError(f"{path}: frame key {key!r} has no frame number (expected e.g. '000012.pcd')")
        frame = int(m.group(1))
        if frame > MAX_ABS_TIME_S * label_rate:  # compared as int: a huge number never goes through float
            raise TrackFileError(f"{path}: frame key {key!r}: frame {frame} / {label_rate:g} Hz is beyond "
                                 f"{MAX_ABS_TIME_S:g} s: not a frame number")
        frames_of.append((frame, key))
    frames_of.sort()
    seen_frames: dict[int, str] = {}
    frames, ids, xs, ys, headings = [], [], [], [], []
    for frame, key in frames_of:
        if frame in seen_frames:
            raise TrackFileError(f"{path}: frame keys {seen_frames[frame]!r} and {key!r} have the same frame number {frame}")
        seen_frames[frame] = key
        entries = labels[key]
        if not isinstance(entries, list):
            raise TrackFileError(f"{path}: frame {key}: labels must be a list, got {type(entries).__name__}")
        in_frame: set[int] = set()
        for entry in entries:
            if not isinstance(entry, dict):
                raise TrackFileError(f"{path}: frame {key}: a label must be an object, got {type(entry).__name__}")
            label_id = entry.get("label_id")
            m = _LABEL_ID.match(label_id) if isinstance(label_id, str) else None
            if m is None:
                shown = label_id if isinstance(label_id, str) else repr(label_id)
                raise TrackFileError(f"{path}: unknown id format '{shown}' in frame {key} (expected 'pedestrian:<int>')")
            pid = exact_int(m.group(1))
            if pid is None:
                raise TrackFileError(f"{path}: id {m.group(1)} of '{label_id}' in frame {key} is beyond the int64 range -2**63 .. 2**63-1")
            where = f"{path}: frame {key}, {label_id}"
            if pid in in_frame:
                raise TrackFileError(f"{path}: frame {key}: {label_id} appears twice")
            in_frame.add(pid)
            box = entry.get("box")
            if not isinstance(box, dict):
                raise TrackFileError(f"{where}: no 'box' object")
            missing = [f for f in BOX_FIELDS if f not in box]
            if missing:
                raise TrackFileError(f"{where}: box lacks {', '.join(repr(f) for f in missing)}")
            frames.append(frame)
            ids.append(pid)
            xs.append(check_value(_number(box["cx"], "cx", where), "x", where, "box field 'cx'"))
            ys.append(check_value(_number(box["cy"], "cy", where), "y", where, "box field 'cy'"))
            headings.append(check_value(_number(box["rot_z"], "rot_z", where), "heading", where, "box field 'rot_z'"))
    if not frames:
        raise TrackFileError(f"{path}: no labels (the file has {len(labels)} frames, none with a pedestrian)")
    out = pd.DataFrame({
        "scene": path.stem,
        "t": np.asarray(frames, np.float64) / label_rate,
        "id": np.asarray(ids, np.int64),
        "x": np.asarray(xs, np.float64),
        "y": np.asarray(ys, np.float64),
        "heading": np.asarray(headings, np.float64),
    })
    plausibility.check_speeds(out, str(path), f"JRDB boxes are in metres, t = frame / {label_rate:g} Hz (--label-rate)")
    return out


def read(path, label_rate: float = DEFAULT_LABEL_RATE, **_) -> pd.DataFrame:
    """A labels_3d JSON file, or a folder of them (one scene each) -> raw-track table with heading."""
    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix == ".json" and p.is_file())
        if not files:
            raise TrackFileError(f"{path}: no .json files in the folder")
    else:
        raise TrackFileError(f"{path}: file or folder not found")
    tables = [read_file(f, label_rate) for f in files]
    return pd.concat(tables, ignore_index=True)
