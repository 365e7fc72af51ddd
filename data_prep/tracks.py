"""The raw-track table every converter writes: scene, t [s], id, x [m], y [m]."""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np
import pandas as pd

RAW_COLUMNS = ("scene", "t", "id", "x", "y")


class TrackFileError(ValueError):
    """A raw-track file or table that cannot be used; the message names the file and the problem."""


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
    ids = pd.to_numeric(df["id"], errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(ids) | (ids != np.round(ids))
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise TrackFileError(f"{source}: column 'id' must hold integers (data row {row + 1}: {str(df['id'].iloc[row])!r})")
    out["id"] = ids.astype(np.int64)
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
        df = pd.read_csv(path)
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
