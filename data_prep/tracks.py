"""The raw-track table every converter writes: scene, t [s], id, x [m], y [m]."""
from __future__ import annotations

import math
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np
import pandas as pd

from export.files import atomic_write_all
from export.robot.runtime import MAX_ABS_POSITION_M, MAX_ABS_TIME_S, ROW_LIMITS  # noqa: F401 (re-exported)

RAW_COLUMNS = ("scene", "t", "id", "x", "y")


class TrackFileError(ValueError):
    """A raw-track file or table that cannot be used; the message names the file and the problem."""


INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1

# absurd magnitudes (data_prep/plausibility.py documents them): the robot runtime's limits, one definition
LIMITS = {name: (limit, unit) for name, limit, unit, _ in ROW_LIMITS}
WHY = {name: why for name, _, _, why in ROW_LIMITS}


def id_rule(value) -> str:
    """Why value is not a usable id: 'ids must be integers', or the int64 range for an integer beyond it."""
    try:
        d = Decimal(str(value).strip())
        integral = d.is_finite() and d == d.to_integral_value()
    except (InvalidOperation, ValueError):
        integral = False
    if integral and not isinstance(value, (bool, np.bool_)):
        return "ids must be integers within the int64 range -2**63 .. 2**63-1"
    return "ids must be integers"


def exact_int(value) -> int | None:
    """value (int, integral float, or text such as '12', '12.0', '1.2e1') as an exact int64-range int, else None.

    Text is parsed exactly (Decimal), never through float64, so ids above 2**53 keep every digit.
    """
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (int, np.integer)):
        i = int(value)
    elif isinstance(value, (float, np.floating)):
        if not math.isfinite(value) or value != math.floor(value):
            return None
        i = int(value)
    else:
        try:
            d = Decimal(str(value).strip())
        except (InvalidOperation, ValueError):
            return None
        if not d.is_finite() or d.adjusted() > 19 or d != d.to_integral_value():
            return None
        i = int(d)
    return i if INT64_MIN <= i <= INT64_MAX else None


def integer_ids(values) -> tuple[np.ndarray, np.ndarray]:
    """Ids as exact int64 and a mask of the entries that are not integers in the int64 range (those hold 0).

    Integer columns are taken as they are; floats and text only go through float64 where that is exact
    (|v| < 2**53), everything else is parsed element by element with exact_int.
    """
    s = values.reset_index(drop=True) if isinstance(values, pd.Series) else pd.Series(values)
    dtype = s.dtype
    if pd.api.types.is_bool_dtype(dtype) or pd.api.types.is_signed_integer_dtype(dtype):
        return s.to_numpy(dtype=np.int64), np.zeros(len(s), bool)
    if pd.api.types.is_unsigned_integer_dtype(dtype):
        v = s.to_numpy(dtype=np.uint64)
        bad = v > np.uint64(INT64_MAX)
        return np.where(bad, 0, v).astype(np.int64), bad
    if pd.api.types.is_float_dtype(dtype):
        v = s.to_numpy(dtype=np.float64)
        with np.errstate(invalid="ignore"):
            ok = np.isfinite(v) & (v == np.round(v)) & (v >= -(2.0**63)) & (v < 2.0**63)
        return np.where(ok, v, 0).astype(np.int64), ~ok
    num = pd.to_numeric(s, errors="coerce")
    if pd.api.types.is_integer_dtype(num.dtype):
        return integer_ids(num)
    v = num.to_numpy(dtype=np.float64)
    with np.errstate(invalid="ignore"):
        fast = np.isfinite(v) & (v == np.round(v)) & (np.abs(v) < 2.0**53)
    ids = np.where(fast, v, 0).astype(np.int64)
    bad = np.zeros(len(s), bool)
    for i in np.flatnonzero(~fast):
        exact = exact_int(s.iloc[i])
        if exact is None:
            bad[i] = True
        else:
            ids[i] = exact
    return ids, bad


def validate_tracks(df: pd.DataFrame, source: str) -> pd.DataFrame:
    """Check a raw-track table and return it typed and sorted by (scene, t, id).

    Rejected (TrackFileError naming `source`): missing columns, no rows, non-numeric or
    non-finite t/x/y, absurd magnitudes (|x| or |y| above 1e8 m, |t| above 1e10 s:
    data_prep/plausibility.py), non-integer ids, duplicated (scene, t, id) rows. Extra columns are
    dropped. (The speed rules of data_prep/plausibility.py are the readers' job: read_tracks_csv and
    every converter apply them to what they read.)
    """
    missing = [c for c in RAW_COLUMNS if c not in df.columns]
    if missing:
        raise TrackFileError(f"{source}: missing columns {missing} (need {list(RAW_COLUMNS)}, found {list(df.columns)})")
    if len(df) == 0:
        raise TrackFileError(f"{source}: no rows")
    out = pd.DataFrame({"scene": df["scene"].astype(str)})
    for col in ("t", "x", "y"):
        values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=np.float64)
        bad = ~np.isfinite(values)
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise TrackFileError(
                f"{source}: {int(bad.sum())} non-finite or non-numeric values in column '{col}' "
                f"(first at data row {row + 1}: {str(df[col].iloc[row])!r})"
            )
        limit, unit = LIMITS[col]
        bad = np.abs(values) > limit
        if bad.any():
            row = int(np.flatnonzero(bad)[0])
            raise TrackFileError(
                f"{source}: {int(bad.sum())} values beyond ±{limit:g} {unit} in column '{col}' "
                f"(first at data row {row + 1}: {str(df[col].iloc[row])!r}): {WHY[col]}"
            )
        out[col] = values
    ids, bad = integer_ids(df["id"])
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        value = df["id"].iloc[row]
        shown = "empty or NaN" if pd.isna(value) else repr(str(value))  # pandas reads '' and 'nan' alike
        raise TrackFileError(f"{source}: column 'id' must hold integers ({id_rule(value)}; data row {row + 1}: {shown})")
    out["id"] = ids
    out = out[list(RAW_COLUMNS)]
    dup = out.duplicated(["scene", "t", "id"], keep=False)
    if dup.any():
        first = out[dup].iloc[0]
        raise TrackFileError(
            f"{source}: {int(dup.sum())} rows share a (scene, t, id) with another row "
            f"(first: scene={first['scene']}, t={first['t']}, id={first['id']})"
        )
    return out.sort_values(["scene", "t", "id"], kind="stable").reset_index(drop=True)


def read_tracks_csv(path: str | Path) -> pd.DataFrame:
    """Read and validate a raw-track CSV (header row with at least scene,t,id,x,y).

    Besides validate_tracks' rules: a row with fewer fields than the header (a file cut inside its
    last line, say) is refused naming its line, and the rules of data_prep/plausibility.py apply --
    absurd magnitudes, people impossibly fast or slow for metres and seconds, and a file without a
    final newline whose last field is shorter than that column in every other row (cut short).
    """
    from data_prep import plausibility

    path = Path(path)
    if not path.is_file():
        raise TrackFileError(f"{path}: file not found")
    try:
        df = pd.read_csv(path, dtype={"id": str})  # ids as text: parsed exactly, never through float64
    except pd.errors.EmptyDataError:
        raise TrackFileError(f"{path}: empty file (no header, no rows)") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as e:
        raise TrackFileError(f"{path}: not a readable CSV ({str(e).splitlines()[0]})") from None
    needed = [c for c in RAW_COLUMNS if c in df.columns]
    if len(df) and df[needed].isna().to_numpy().any():
        _refuse_short_rows(path, len(df.columns))
    if len(df) > 1 and not plausibility.ends_with_newline(path):
        _check_final_field(path)
    numeric = {c: pd.to_numeric(df[c], errors="coerce").to_numpy(np.float64) for c in ("t", "x", "y") if c in df}
    plausibility.check_magnitudes(lambda row: f"{path}:{_line_of(path, row)}", numeric)
    out = validate_tracks(df, str(path))
    plausibility.check_speeds(out, str(path), "the raw-track table is in metres and seconds")
    return out


def _csv_rows(path: Path):
    """(line number, fields) of every non-blank row of a CSV, the header included (csv module rules)."""
    import csv

    with open(path, encoding="utf-8-sig", newline="") as f:
        reader = csv.reader(f)
        start = 1
        for fields in reader:
            if fields and any(v.strip() for v in fields):
                yield start, fields
            start = reader.line_num + 1


def _line_of(path: Path, row: int) -> int:
    """The file line of data row `row` (0-based; blank lines skipped, as pandas does)."""
    rows = _csv_rows(path)
    next(rows, None)  # the header
    for i, (lineno, _) in enumerate(rows):
        if i == row:
            return lineno
    return row + 2


def _refuse_short_rows(path: Path, n_header: int) -> None:
    """TrackFileError naming the first data row with fewer fields than the header, if there is one."""
    from data_prep.plausibility import CUT_HINT, ends_with_newline

    rows = _csv_rows(path)
    next(rows, None)  # the header
    last = None
    for lineno, fields in rows:
        if len(fields) < n_header:
            last = (lineno, len(fields))
            break
    if last is None:
        return
    lineno, n = last
    cut = CUT_HINT if not ends_with_newline(path) and next(rows, None) is None else ""
    raise TrackFileError(f"{path}:{lineno}: expected {n_header} fields like the header, found {n}{cut}")


def _check_final_field(path: Path) -> None:
    """The final-field rule of data_prep/plausibility.py on a CSV that does not end with a newline: its last
    line's last field against the first FINAL_FIELD_SAMPLE rows (the file is not parsed whole)."""
    import csv

    from data_prep.plausibility import FINAL_FIELD_SAMPLE, check_final_field

    newlines = 0
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            newlines += block.count(b"\n")
        size = f.tell()
        f.seek(max(0, size - 65536))
        tail = f.read().decode("utf-8", errors="replace").splitlines()
    if not tail or not tail[-1].strip():
        return
    last_line = newlines + 1
    last = next(csv.reader([tail[-1]]))
    col = len(last) - 1
    others = []
    for i, (lineno, fields) in enumerate(_csv_rows(path)):
        if lineno >= last_line or len(others) >= FINAL_FIELD_SAMPLE:
            break
        if i > 0 and len(fields) > col:  # i == 0: the header
            others.append(fields[col])
    if others:
        check_final_field(f"{path}:{last_line}", last[col], others)


def read_text(path: Path) -> str:
    """A text file's content (UTF-8, BOM allowed), or TrackFileError naming the file."""
    if not path.is_file():
        raise TrackFileError(f"{path}: file not found")
    try:
        return path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise TrackFileError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start})") from None


def write_tracks_csv(df: pd.DataFrame, path: str | Path, extra: dict | None = None) -> None:
    """Write a raw-track table as CSV, atomically (atomic_write); `extra` {path: write(tmp_path)} are written in
    the same commit (atomic_write_all: the kinds JSON of a simulation never lands without its tracks)."""
    df = validate_tracks(df, str(path))
    atomic_write_all({path: lambda tmp: df.to_csv(tmp, index=False, float_format="%.6f"), **(extra or {})})
