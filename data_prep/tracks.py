"""The raw-track table every converter writes: scene, t [s], id, x [m], y [m]."""
from __future__ import annotations

import math
import os
import tempfile
from decimal import Decimal, InvalidOperation
from pathlib import Path

import numpy as np
import pandas as pd

RAW_COLUMNS = ("scene", "t", "id", "x", "y")


class TrackFileError(ValueError):
    """A raw-track file or table that cannot be used; the message names the file and the problem."""


INT64_MIN, INT64_MAX = -(2**63), 2**63 - 1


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
    non-finite t/x/y, non-integer ids, duplicated (scene, t, id) rows. Extra columns are dropped.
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
        out[col] = values
    ids, bad = integer_ids(df["id"])
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise TrackFileError(f"{source}: column 'id' must hold integers ({id_rule(df['id'].iloc[row])}; "
                             f"data row {row + 1}: {str(df['id'].iloc[row])!r})")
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
    """Read and validate a raw-track CSV (header row with at least scene,t,id,x,y)."""
    path = Path(path)
    if not path.is_file():
        raise TrackFileError(f"{path}: file not found")
    try:
        df = pd.read_csv(path, dtype={"id": str})  # ids as text: parsed exactly, never through float64
    except pd.errors.EmptyDataError:
        raise TrackFileError(f"{path}: empty file (no header, no rows)") from None
    except (pd.errors.ParserError, UnicodeDecodeError) as e:
        raise TrackFileError(f"{path}: not a readable CSV ({str(e).splitlines()[0]})") from None
    return validate_tracks(df, str(path))


def read_text(path: Path) -> str:
    """A text file's content (UTF-8, BOM allowed), or TrackFileError naming the file."""
    if not path.is_file():
        raise TrackFileError(f"{path}: file not found")
    try:
        return path.read_bytes().decode("utf-8-sig")
    except UnicodeDecodeError as e:
        raise TrackFileError(f"{path}: not a UTF-8 text file ({e.reason} at byte {e.start})") from None


def atomic_write(path: str | Path, write) -> None:
    """Call write(tmp_path) and move the result to path only if it succeeded (nothing half-written)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_tracks_csv(df: pd.DataFrame, path: str | Path) -> None:
    """Write a raw-track table as CSV, atomically."""
    df = validate_tracks(df, str(path))
    atomic_write(path, lambda tmp: df.to_csv(tmp, index=False, float_format="%.6f"))
