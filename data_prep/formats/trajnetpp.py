"""TrajNet++ ndjson -> raw-track table.

Input: one JSON object per line (blank lines are skipped), either a scene or a track row:

    {"scene": {"id": 266, "p": 254, "s": 10238, "e": 10358, "fps": 2.5, "tag": [1, []]}}
    {"track": {"f": 10238, "p": 248, "x": 13.2, "y": 5.85}}

f is a frame number, p a pedestrian id, x and y metres; scene lines name a primary pedestrian p and
its start / end frames s, e (older files have no fps and tag).

Time. TrajNet++ does not recompute frame numbers: the rows are subsampled to about 2.5 per second
(the scene's fps is the rate of the ROWS), while f keeps counting the original video frames. The
ETH/UCY-derived files therefore step f by 10 between consecutive rows of a person (25 fps video,
every 10th frame = 2.5 Hz), the synthetic (ORCA) files by 1, and t = f / fps would be 10x too
slow for the former. So the frame rate of the f numbers is

    frame_rate = fps x frame_step,   t = f / frame_rate   [s]

where fps comes from the scene lines (all scene lines carrying an fps must agree; --fps, default
2.5, when none has one) and frame_step is the most common difference between consecutive frames of
one pedestrian in the file (the smallest such difference on a tie). biwi_hotel.ndjson: fps 2.5,
step 10 -> 25 frames/s, frame 10238 -> t = 409.52 s. --frame-rate HZ overrides the inference
(t = f / HZ); it is needed when no pedestrian has two rows.

Scenes: a TrajNet++ "scene" is a 21-frame window around a primary pedestrian and windows overlap;
they are not recordings. One file is one scene of the table, named after the file stem; the scene
lines are only validated (keys present, numbers, s <= e, fps > 0). Every track row appears once in a
file, so no row is duplicated by the overlapping windows.

Refused with TrackFileError "<file>:<line>: <problem>": invalid or truncated JSON, a line that is
not a {"scene": {...}} or {"track": {...}} object, a missing key, a non-numeric or non-finite f, x,
y (or s, e, fps), a pedestrian id that is not an integer ("unknown id format"), a track row of a
prediction file (with prediction_number), coordinates above 1000 in magnitude ("... look like
millimetres; this format is in metres"), an absurd t or coordinate (data_prep/plausibility.py); "<file>:
..." for an empty file, a file without track rows, scene lines that disagree on fps, a frame step
that cannot be inferred, and people impossibly fast or slow for metres and the frame rate
(data_prep/plausibility.py: "median walking speed 1000 m/s ...: positions look like millimetres").
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep import plausibility
from data_prep.formats.generic import check_metres
from data_prep.tracks import TrackFileError, exact_int, id_rule, read_text

NAME = "trajnetpp"
HELP = "TrajNet++ ndjson ({'scene': ...} / {'track': {f, p, x, y}} lines); t = f / (fps x frame step)"

DEFAULT_FPS = 2.5
TRACK_KEYS = ("f", "p", "x", "y")
SCENE_KEYS = ("id", "p", "s", "e")


def add_arguments(parser) -> None:
    parser.add_argument("--fps", type=float, default=DEFAULT_FPS,
                        help="rate of the rows [Hz] when no scene line has an fps (default: 2.5)")
    parser.add_argument("--frame-rate", dest="frame_rate", type=float, default=None,
                        help="frames per second of the f numbers, t = f / FRAME_RATE (default: inferred as "
                             "fps x the most common frame step of a pedestrian, e.g. 2.5 x 10 = 25 for ETH/UCY)")


def _number(obj: dict, key: str, where: str, what: str) -> float:
    v = obj[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise TrackFileError(f"{where}: non-numeric value {v!r} for {what} '{key}'")
    try:
        finite = math.isfinite(v)
    except OverflowError:  # a JSON integer with hundreds of digits
        finite = False
    if not finite:
        shown = v if isinstance(v, float) else f"{str(v)[:12]}... ({len(str(v))} digits)"
        raise TrackFileError(f"{where}: non-finite value {shown} for {what} '{key}'")
    return float(v)


def _integer_id(obj: dict, key: str, where: str, what: str) -> int:
    v = obj[key]
    i = None if isinstance(v, bool) or not isinstance(v, (int, float)) else exact_int(v)
    if i is None:
        raise TrackFileError(f"{where}: unknown id format {v!r} for {what} '{key}' ({id_rule(v)})")
    return i


def _need(obj, keys, where: str, what: str) -> None:
    if not isinstance(obj, dict):
        raise TrackFileError(f"{where}: the {what} value must be an object, found {type(obj).__name__}")
    missing = [k for k in keys if k not in obj]
    if missing:
        raise TrackFileError(f"{where}: {what} line lacks the keys {missing} (needs {', '.join(keys)})")


def parse(path) -> tuple[pd.DataFrame, list]:
    """The track rows (f, p, x, y, line) and the fps values of the scene lines of one file."""
    path = Path(path)
    text = read_text(path)
    f, p, x, y, lines, fps_values = [], [], [], [], [], []
    n_lines = 0
    for lineno, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        n_lines += 1
        where = f"{path}:{lineno}"
        try:
            obj = json.loads(line)
        except json.JSONDecodeError as e:
            raise TrackFileError(f"{where}: invalid JSON ({e.msg} at column {e.colno}); truncated file?") from None
        if not isinstance(obj, dict) or len(obj) != 1 or next(iter(obj)) not in ("scene", "track"):
            keys = list(obj) if isinstance(obj, dict) else type(obj).__name__
            raise TrackFileError(f'{where}: expected {{"scene": {{...}}}} or {{"track": {{...}}}}, found {keys}')
        kind, row = next(iter(obj.items()))
        if kind == "track":
            _need(row, TRACK_KEYS, where, "track")
            if "prediction_number" in row:
                raise TrackFileError(f"{where}: track row with 'prediction_number': a prediction file, not data")
            f.append(_number(row, "f", where, "track"))
            p.append(_integer_id(row, "p", where, "track"))
            x.append(_number(row, "x", where, "track"))
            y.append(_number(row, "y", where, "track"))
            lines.append(lineno)
        else:
            _need(row, SCENE_KEYS, where, "scene")
            _integer_id(row, "id", where, "scene")
            _integer_id(row, "p", where, "scene")
            s = _number(row, "s", where, "scene")
            e = _number(row, "e", where, "scene")
            if s > e:
                raise TrackFileError(f"{where}: scene start frame s={row['s']} is after its end e={row['e']}")
            if row.get("fps") is not None:
                fps = _number(row, "fps", where, "scene")
                if fps <= 0:
                    raise TrackFileError(f"{where}: scene fps must be positive, got {row['fps']!r}")
                fps_values.append((fps, lineno))
    if n_lines == 0:
        raise TrackFileError(f"{path}: empty file (no JSON lines)")
    if not f:
        raise TrackFileError(f"{path}: no track rows ({n_lines} scene lines only)")
    rows = pd.DataFrame({"f": np.asarray(f), "p": np.asarray(p, np.int64), "x": np.asarray(x), "y": np.asarray(y),
                         "line": np.asarray(lines, np.int64)})
    return rows, fps_values


def frame_step(rows: pd.DataFrame) -> float | None:
    """The most common positive difference between consecutive frames of one pedestrian (smallest on a tie)."""
    order = np.lexsort((rows["f"].to_numpy(), rows["p"].to_numpy()))
    f = rows["f"].to_numpy()[order]
    p = rows["p"].to_numpy()[order]
    d = np.diff(f)[p[1:] == p[:-1]]
    d = d[d > 0]
    if d.size == 0:
        return None
    values, counts = np.unique(d, return_counts=True)
    return float(values[np.argmax(counts)])  # argmax takes the first (smallest) maximum


def read(path, fps: float = DEFAULT_FPS, frame_rate: float | None = None, **_) -> pd.DataFrame:
    """One TrajNet++ ndjson file -> raw-track table (scene = file stem, t = f / frame rate, see the docstring)."""
    path = Path(path)
    rows, fps_values = parse(path)
    if frame_rate is not None:
        if not (math.isfinite(frame_rate) and frame_rate > 0):
            raise TrackFileError(f"{path}: --frame-rate must be a positive number, got {frame_rate!r}")
        rate = float(frame_rate)
    else:
        distinct = sorted({v for v, _ in fps_values})
        if len(distinct) > 1:
            first = {v: ln for v, ln in reversed(fps_values)}
            shown = ", ".join(f"{v:g} (line {first[v]})" for v in distinct)
            raise TrackFileError(f"{path}: scene lines disagree on fps: {shown}; pass --frame-rate")
        row_fps = distinct[0] if distinct else fps
        if not (math.isfinite(row_fps) and row_fps > 0):
            raise TrackFileError(f"{path}: --fps must be a positive number, got {row_fps!r}")
        step = frame_step(rows)
        if step is None:
            raise TrackFileError(f"{path}: cannot infer the frame step (no pedestrian has two rows); pass --frame-rate")
        rate = row_fps * step
    line = rows["line"].to_numpy()
    x, y = rows["x"].to_numpy(), rows["y"].to_numpy()
    t = rows["f"].to_numpy() / rate
    plausibility.check_magnitudes(lambda i: f"{path}:{line[i]}", {"t": (t, "t = f / frame rate"), "x": x, "y": y})
    check_metres(lambda i: f"{path}:{line[i]}", x, y)
    out = pd.DataFrame({"scene": path.stem, "t": t, "id": rows["p"].to_numpy(), "x": x, "y": y})
    plausibility.check_speeds(out, str(path), f"TrajNet++ is in metres; t = f / {rate:g} (pass --frame-rate if "
                              f"that rate is wrong)")
    return out
