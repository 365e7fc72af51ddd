"""Physical plausibility of converted tracks: refuse values that cannot be people in metres and seconds.

Every converter (data_prep/formats) and the raw-track CSV reader (data_prep/tracks.read_tracks_csv)
applies these checks to what it read, so a unit error or an absurd value stops with one line
(data_prep.tracks.TrackFileError naming the file, and the line, message or frame where there is one)
instead of reaching resampling, the float32 arrays of a prepared .npz or the robot. The rules hold
for any pedestrian data (walking, standing and running people, cyclists, robots) and are generous:
only what no such data can be is refused.

1. Magnitudes (check_magnitudes / check_value, per value, naming its line): |x| or |y| above
   MAX_ABS_POSITION_M = 1e8 m (UTM eastings and northings stay below 1e7 m and are accepted; beyond
   1e8 a float32 position is off by more than 4 m, and 1e300 would become inf), |t| above
   MAX_ABS_TIME_S = 1e10 s (317 years: unix seconds are 1.7e9; unix milliseconds, microseconds or
   nanoseconds taken for seconds are 1.7e12 and more), |heading| above MAX_ABS_HEADING_RAD = 1e6 rad.
   data_prep.tracks.validate_tracks applies the x, y and t bounds to every table that is prepared.
2. Speeds (check_speeds, per file, over all its tracks): a *step* is two consecutive samples of one
   track (scene, id) in time order, a *moving step* one with dt > 0 and a displacement > 0 (exact
   repeats of a standing person say nothing about units and are left out); its speed is
   displacement / dt.
   - too fast: the median speed of the moving steps above MAX_MEDIAN_SPEED = 20 m/s (72 km/h; the
     fastest sprinters reach 12 m/s, cyclists 5-8 m/s, and standing jitter only lowers the median).
     Millimetres read as metres give walkers at ~1300 m/s (and the jitter of standing people
     tracked at 100 Hz ~100 m/s), centimetres ~130 m/s; seconds read as milliseconds make everyone
     1000x faster as well. "median walking speed 1000 m/s ...: positions look like millimetres,
     not metres, or times are not in seconds".
   - too slow: the 95th percentile of the moving steps' speeds below MIN_P95_SPEED = 0.02 m/s
     (nobody in the file reaches a fiftieth of walking pace) AND either every scene is less than
     MIN_EXTENT_M = 2 m across (the larger of the x and y ranges of its positions) -- positions
     1000x too small, e.g. metres read with --unit mm: a 15 m scene becomes 15 mm and walkers move
     ~1 mm/s -- or the median dt of the steps is above MAX_MEDIAN_DT_S = 2 s -- milliseconds read as
     seconds. People who really stand still are accepted unless the file is that small or that
     sparse in time as well.
   The likely unit named is the one (km, m, cm, mm, µm) that brings the median speed nearest to
   1.3 m/s. Files without a moving step (a single row, only standing people) are not judged. For
   the readers of very large files (atc) the speed rule looks at the first MAX_SPEED_ROWS rows.
   Measured on ../shared/data (every ETH/UCY file, both THÖR runs, THÖR-MAGNI Scenario 5) and the
   simulated default data: medians 0.5-2.5 m/s, 95th percentiles 1.2-3.3 m/s, scenes 13-22 m
   across, 0.4 s steps -- an order of magnitude inside every bound, with the unit errors above
   three orders outside.
3. The final line of a text file (check_final_field): a file cut inside its last line either loses
   fields -- refused by every text reader's field count, the message then ends "(the last line has
   no newline: file cut short?)" -- or ends inside its last field, which then reads as a shorter
   number ("1.2" for "1.2345", "120" for "12001"). That cannot be told from a complete value in
   general. It is refused when the file does not end with a newline and that last field has fewer
   decimal places (digits, in a column written without a decimal point) than the same column in
   every other row of the sample (the file's first FINAL_FIELD_SAMPLE rows): files written with a
   fixed precision, such as the raw-track CSV (%.6f), are covered. A file without a final newline
   whose last value is as long as some other row's (the THÖR CSVs end so, with trailing zeros
   trimmed) is read as written. A cut inside a JSON, ndjson or MCAP record breaks its syntax and is
   refused by those readers.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from data_prep.tracks import LIMITS as RAW_LIMITS
from data_prep.tracks import MAX_ABS_POSITION_M, MAX_ABS_TIME_S, TrackFileError  # noqa: F401 (re-exported)
from data_prep.tracks import WHY as RAW_WHY

MAX_ABS_HEADING_RAD = 1e6
MAX_MEDIAN_SPEED = 20.0      # m/s
MIN_P95_SPEED = 0.02         # m/s
MIN_EXTENT_M = 2.0           # m
MAX_MEDIAN_DT_S = 2.0        # s
MAX_SPEED_ROWS = 1_000_000   # rows the speed rule reads at most (atc)
FINAL_FIELD_SAMPLE = 10_000  # rows the final-field rule compares with
TYPICAL_SPEED = 1.3          # m/s, to name the likely unit of a too-fast file

LIMITS = {**RAW_LIMITS, "heading": (MAX_ABS_HEADING_RAD, "rad")}
WHY = {**RAW_WHY, "heading": "not an angle in radians"}


def magnitude_problem(value: float, kind: str, label: str | None = None) -> str | None:
    """Why one value of kind x, y, t or heading is absurd, or None."""
    limit, unit = LIMITS[kind]
    if abs(value) <= limit:
        return None
    return f"{label or kind} value {value:.6g} is beyond ±{limit:g} {unit}: {WHY[kind]}"


def check_value(value: float, kind: str, where: str, label: str | None = None) -> float:
    """value, or TrackFileError "<where>: <label> value ... is beyond ..." (for readers that parse value by value)."""
    problem = magnitude_problem(value, kind, label)
    if problem:
        raise TrackFileError(f"{where}: {problem}")
    return value


def check_magnitudes(where: Callable[[int], str], columns: dict) -> None:
    """columns: {kind: array} or {kind: (array, label)} with kind x, y, t or heading; where(row) -> "<file>:<line>".

    Refuses the first value (in row order, over all columns) beyond its limit.
    """
    first = None
    for kind, arr in columns.items():
        arr, label = arr if isinstance(arr, tuple) else (arr, kind)
        arr = np.asarray(arr, np.float64)
        if arr.size == 0:
            continue
        with np.errstate(invalid="ignore"):
            bad = np.flatnonzero(np.abs(arr) > LIMITS[kind][0])
        if bad.size and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), kind, label, float(arr[bad[0]]), int(bad.size))
    if first is not None:
        row, kind, label, value, n = first
        more = f" ({n} such rows)" if n > 1 else ""
        raise TrackFileError(f"{where(row)}: {magnitude_problem(value, kind, label)}{more}")


def step_stats(tracks: pd.DataFrame) -> dict:
    """Moving-step speeds, step dts and the largest scene extent of a raw-track table (see the module docstring)."""
    scene = pd.factorize(tracks["scene"])[0] if "scene" in tracks else np.zeros(len(tracks), np.int64)
    ids = tracks["id"].to_numpy(np.int64)
    t = tracks["t"].to_numpy(np.float64)
    x = tracks["x"].to_numpy(np.float64)
    y = tracks["y"].to_numpy(np.float64)
    order = np.lexsort((t, ids, scene))
    scene, ids, t, x, y = scene[order], ids[order], t[order], x[order], y[order]
    same = (scene[1:] == scene[:-1]) & (ids[1:] == ids[:-1])
    dt = np.diff(t)[same]
    dist = np.hypot(np.diff(x)[same], np.diff(y)[same])
    moving = (dt > 0) & (dist > 0)
    extent = 0.0
    if len(t):
        starts = np.flatnonzero(np.r_[True, scene[1:] != scene[:-1]])
        span = np.maximum(np.maximum.reduceat(x, starts) - np.minimum.reduceat(x, starts),
                          np.maximum.reduceat(y, starts) - np.minimum.reduceat(y, starts))
        extent = float(span.max())
    return {"speed": dist[moving] / dt[moving], "dt": dt[dt > 0], "extent": extent}


UNITS = {"kilometres": 1e3, "metres": 1.0, "centimetres": 1e-2, "millimetres": 1e-3, "micrometres": 1e-6}
UNIT_NAMES = {"km": "kilometres", "m": "metres", "cm": "centimetres", "mm": "millimetres", "um": "micrometres"}


def likely_unit(median_speed: float, assumed: str = "m") -> str:
    """The length unit (of UNITS, other than the assumed one) that brings median_speed nearest to walking pace."""
    scale = UNITS[UNIT_NAMES[assumed]]
    want = scale * TYPICAL_SPEED / median_speed  # the unit [m] in which the file's numbers would be walking pace
    faster = median_speed > TYPICAL_SPEED
    pick = [u for u, s in UNITS.items() if (s < scale if faster else s > scale)]
    return min(pick, key=lambda u: abs(math.log(UNITS[u] / want))) if pick else "another unit"


def check_speeds(tracks: pd.DataFrame, source: str, hint: str = "", max_rows: int | None = None,
                 unit: str = "m") -> None:
    """Refuse a table whose people move impossibly fast or slow for metres and seconds (module docstring, rule 2).

    source names the file in the message; hint is appended after "; ", e.g. "pass the right --unit"; unit is the
    length unit the reader took the file's numbers to be in (m, cm or mm), to name the likely one.
    """
    if max_rows is not None and len(tracks) > max_rows:
        tracks = tracks.iloc[:max_rows]
    stats = step_stats(tracks)
    speed = stats["speed"]
    if speed.size == 0:
        return
    tail = f"; {hint}" if hint else ""
    median = float(np.median(speed))
    n = f"{speed.size} moving step{'s' if speed.size != 1 else ''}"
    assumed = UNIT_NAMES[unit]
    if median > MAX_MEDIAN_SPEED:
        raise TrackFileError(f"{source}: median walking speed {median:.4g} m/s over {n} (a person: at most "
                             f"{MAX_MEDIAN_SPEED:g} m/s): positions look like {likely_unit(median, unit)}, not "
                             f"{assumed}, or times are not in seconds{tail}")
    p95 = float(np.percentile(speed, 95))
    if p95 < MIN_P95_SPEED:
        extent = stats["extent"]
        dt = float(np.median(stats["dt"]))
        small, sparse = extent < MIN_EXTENT_M, dt > MAX_MEDIAN_DT_S
        if small or sparse:
            seen = []
            if small:
                seen.append(f"in scenes at most {extent:.3g} m across")
            if sparse:
                seen.append(f"with samples a median {dt:.4g} s apart")
            guess = " or ".join(([f"positions look like {likely_unit(median, unit)}, not {assumed}"] if small else [])
                                + (["times look like milliseconds, not seconds"] if sparse else []))
            raise TrackFileError(f"{source}: people move at most {p95:.3g} m/s (95th percentile of {n}) "
                                 f"{' and '.join(seen)}: {guess}{tail}")


# ------------------------------------------------------------------------------- the final line

def _decimals(field: str) -> int | None:
    """Digits after the decimal point of a plain number, or None for text or exponent notation."""
    s = field.strip()
    body = s[1:] if s[:1] in "+-" else s
    if not body or "e" in body.lower():
        return None
    head, _, frac = body.partition(".")
    if not (head + frac).isdigit() or body.count(".") > 1:
        return None
    return len(frac)


def _digits(field: str) -> int | None:
    s = field.strip()
    body = s[1:] if s[:1] in "+-" else s
    return len(body) if body.isdigit() else None


def final_field_problem(last: str, others: Sequence[str]) -> str | None:
    """Why `last` (the final field of a file without a final newline) looks cut, given the same column's other
    fields (a sample), or None (rule 3 of the module docstring)."""
    if len(others) == 0:
        return None
    if any("." in o for o in others):
        n_last, measure, what = _decimals(last), _decimals, "decimal places"
    else:
        n_last, measure, what = _digits(last), _digits, "digits"
    if n_last is None:
        return None
    counts = [measure(o) for o in others]
    if any(c is None for c in counts):
        return None
    least = min(counts)
    if n_last < least:
        return (f"the file ends without a newline inside the value {last.strip()!r}, which has {n_last} {what} where "
                f"every other row has at least {least}: file cut short?")
    return None


def check_final_field(where: str, last: str, others: Sequence[str]) -> None:
    """TrackFileError "<where>: <final_field_problem>" when the last field looks cut."""
    problem = final_field_problem(last, others)
    if problem:
        raise TrackFileError(f"{where}: {problem}")


def ends_with_newline(path) -> bool:
    """Whether a (non-empty) file's last byte is a line break."""
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        if size == 0:
            return True
        f.seek(size - 1)
        return f.read(1) in (b"\n", b"\r")


CUT_HINT = " (the last line has no newline: file cut short?)"
