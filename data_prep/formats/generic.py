"""Any delimited text file (CSV, TSV, whitespace) -> raw-track table, columns and units from the command line.

    python -m data_prep generic FILE --columns "t=time,id=person,x=px,y=py[,scene=seq][,heading=yaw]"
        [--no-header] [--delimiter auto|comma|tab|semicolon|whitespace|<char>] [--unit m|cm|mm]
        [--time-unit s|ms|frame] [--frame-rate HZ] [--scene NAME] [--allow-large-coordinates]

--columns maps each model field to a file column: by header name, or by 0-based index with
--no-header. t, id, x and y are required; scene and heading (radians) are optional. Without a scene
column every row gets the scene --scene (default: the file stem). Times become seconds (ms / 1000,
frame / --frame-rate), coordinates metres (cm / 100, mm / 1000). --delimiter auto looks at the
first non-blank line: a comma if it has one, else a tab if it has one, else runs of whitespace.
Blank lines are skipped; double-quoted fields are understood.

Refused with TrackFileError "<file>[:<line>]: <problem>" (line numbers count every line of the file,
header included, from 1): a missing file, an empty file or one with a header and no data, a line
whose number of columns differs from the header's (or, without a header, from the first line's):
"expected 6 columns, found 5"; a mapped column that the header lacks or an index past the last
column; a non-numeric value (empty fields included) or a non-finite one in t, x, y or heading; an id
that is not an integer ("unknown id format"); coordinates that cannot be metres (|x| or |y| above
1000 m after the unit conversion: "coordinates up to 45210 look like millimetres", unless
--allow-large-coordinates, e.g. for UTM coordinates); and the plausibility rules of
data_prep/plausibility.py, whatever the options: absurd values (|x|, |y| above 1e8 m, |t| above
1e10 s, |heading| above 1e6 rad, e.g. 1e300: "<file>:<line>: x value 1e+300 is beyond ..."), people
impossibly fast or slow for the given --unit and --time-unit ("median walking speed 1000 m/s ...:
positions look like millimetres, not metres"; --unit mm on a metre file: "... positions look like
metres, not millimetres"), and a last line cut short: too few columns ("... found 3 (the last line
has no newline: file cut short?)"), or, in a file without a final newline, a last value with fewer
decimal places than that column has in every other row. A last value cut inside a column written
with varying precision cannot be detected and is read as written.

The helpers below (read_text_table, float_column, id_column, check_metres) are shared by the other
text converters (thor, magni), so all of them word their errors the same way.
"""
from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep import plausibility
from data_prep.plausibility import CUT_HINT, FINAL_FIELD_SAMPLE, check_final_field
from data_prep.tracks import TrackFileError, id_rule, integer_ids, read_text

NAME = "generic"
HELP = "any CSV/TSV/whitespace table; column mapping, units and rate given with --columns, --unit, --time-unit"

FIELDS = ("t", "id", "x", "y", "scene", "heading")
REQUIRED = ("t", "id", "x", "y")
LENGTH_UNITS = {"m": 1.0, "cm": 0.01, "mm": 0.001}
TIME_UNITS = ("s", "ms", "frame")
DELIMITERS = {"comma": ",", "tab": "\t", "semicolon": ";", "whitespace": None}
MAX_METRES = 1000.0  # |x| or |y| above this cannot be a pedestrian scene in metres
NAN_WORDS = {"nan", "+nan", "-nan", "na", "n/a", "null", "none"}


# ----------------------------------------------------------------------------------------------
# shared text-table helpers


@dataclass
class TextTable:
    """A parsed text file: every field as a string, with the file line of every data row."""

    path: Path
    header: list | None  # column names (stripped) or None for a header-less file
    data: pd.DataFrame  # string cells, columns 0..n-1
    lines: np.ndarray  # (n_rows,) 1-based line number in the file of each data row
    delimiter: str | None  # the single-character delimiter, or None for whitespace

    def where(self, row: int) -> str:
        return f"{self.path}:{int(self.lines[row])}"

    def column_index(self, name) -> int:
        """Position of a column given by header name (str) or 0-based index (int)."""
        if isinstance(name, int):
            if not 0 <= name < self.data.shape[1]:
                raise TrackFileError(f"{self.path}: column index {name} out of range: the file has {self.data.shape[1]} columns")
            return name
        assert self.header is not None
        return self.header.index(name)


def resolve_delimiter(spec: str, first_line: str, path) -> str | None:
    """--delimiter value -> one character, or None for runs of whitespace."""
    if spec in (None, "auto"):
        if "," in first_line:
            return ","
        if "\t" in first_line:
            return "\t"
        return None
    if spec in DELIMITERS:
        return DELIMITERS[spec]
    if spec in ("\\t", "t"):
        return "\t"
    if len(spec) == 1 and spec not in "\"\r\n":
        return None if spec == " " else spec
    raise TrackFileError(f"{path}: --delimiter must be auto, comma, tab, semicolon, whitespace or one character, got {spec!r}")


def read_text_table(path, delimiter: str | None = "auto", header: bool = True, n_columns: int | None = None,
                    describe: str = "") -> TextTable:
    """Read a delimited text file into string cells, checking that every line has the same number of columns.

    n_columns: the required number of columns (header-less formats with a fixed layout); describe is
    appended to the count error, e.g. "(time, person_id, x, y, velocity, motion_angle)".
    """
    path = Path(path)
    text = read_text(path)
    lines = text.splitlines()
    keep = [i for i, line in enumerate(lines) if line.strip()]
    if not keep:
        raise TrackFileError(f"{path}: empty file (no header, no rows)")
    delim = resolve_delimiter(delimiter, lines[keep[0]], path)
    body = [lines[i] for i in keep]
    if delim is None:
        counts = [len(line.split()) for line in body]
    elif '"' in text:
        counts = [len(r) for r in csv.reader(body, delimiter=delim)]
    else:
        counts = [line.count(delim) + 1 for line in body]
    counts = np.asarray(counts)
    if n_columns is None:
        n_columns = int(counts[0])
        ref = "the header's" if header else "the first line's"
    else:
        ref = ""
    bad = np.flatnonzero(counts != n_columns)
    newline = text.endswith(("\n", "\r"))
    if bad.size:
        row = int(bad[0])
        more = f"; {bad.size} such lines" if bad.size > 1 else ""
        ref_txt = f" like {ref} line {keep[0] + 1}" if ref and row > 0 else ""
        extra = f" {describe}" if describe else ""
        cut = CUT_HINT if not newline and keep[row] == len(lines) - 1 and counts[row] < n_columns else ""
        raise TrackFileError(f"{path}:{keep[row] + 1}: expected {n_columns} columns{extra}{ref_txt}, found "
                             f"{counts[row]}{more}{cut}")
    names = None
    if header:
        first = body[0]
        if delim is None:
            names = first.split()
        else:
            names = next(csv.reader([first], delimiter=delim))
        names = [n.strip() for n in names]
        body, keep = body[1:], keep[1:]
        if not body:
            raise TrackFileError(f"{path}: no data rows (only a header)")
    data = pd.read_csv(io.StringIO("\n".join(body)), header=None, dtype=str, keep_default_na=False, na_filter=False,
                       sep=r"\s+" if delim is None else delim, engine="c", skip_blank_lines=False,
                       names=list(range(n_columns)))
    if len(data) != len(body):  # cannot happen after the count check; guard against silent loss
        raise TrackFileError(f"{path}: read {len(data)} rows from {len(body)} data lines")
    if not newline and keep[-1] == len(lines) - 1 and len(data) > 1:  # a value cut at the end of the file?
        last = data[n_columns - 1]
        check_final_field(f"{path}:{keep[-1] + 1}", last.iloc[-1], last.iloc[:-1].iloc[:FINAL_FIELD_SAMPLE].tolist())
    return TextTable(path, names, data, np.asarray(keep, np.int64) + 1, delim)


def float_column(table: TextTable, col, label: str) -> np.ndarray:
    """One column as float64; a non-numeric or non-finite value raises TrackFileError naming its line."""
    idx = table.column_index(col)
    strings = table.data[idx]
    values = pd.to_numeric(strings.str.strip(), errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        rows = np.flatnonzero(bad)
        row = int(rows[0])
        raw = strings.iloc[row]
        more = f" ({rows.size} such rows)" if rows.size > 1 else ""
        if np.isnan(values[row]) and raw.strip().lower() not in NAN_WORDS:
            what = "empty value" if not raw.strip() else f"non-numeric value {raw.strip()!r}"
        else:
            what = f"non-finite value {raw.strip()!r}"
        raise TrackFileError(f"{table.where(row)}: {what} in column '{label}'{more}")
    return values


def id_column(table: TextTable, col, label: str) -> np.ndarray:
    """One column of integer ids (written as 12, 12.0 or 1.2e1) as int64; anything else raises 'unknown id format'."""
    idx = table.column_index(col)
    strings = table.data[idx].str.strip()
    values, bad = integer_ids(strings)  # exact int64 (text never goes through float64 above 2**53)
    if bad.any():
        rows = np.flatnonzero(bad)
        row = int(rows[0])
        more = f" ({rows.size} such rows)" if rows.size > 1 else ""
        raise TrackFileError(f"{table.where(row)}: unknown id format {strings.iloc[row]!r} in column '{label}' "
                             f"({id_rule(strings.iloc[row])}){more}")
    return values


def check_metres(where_fn, x: np.ndarray, y: np.ndarray, hint: str = "this format is in metres") -> None:
    """Refuse coordinates whose magnitude says they are not metres (|x| or |y| > 1000 m).

    where_fn(row) -> "<file>:<line>" of a data row.
    """
    if x.size == 0:
        return
    mag = np.maximum(np.abs(x), np.abs(y))
    row = int(np.argmax(mag))
    top = float(mag[row])
    if top > MAX_METRES:
        guess = "millimetres" if top <= 1e6 else "not metres"
        raise TrackFileError(f"{where_fn(row)}: coordinates up to {top:.6g} look like {guess}; {hint}")


# ----------------------------------------------------------------------------------------------
# the generic converter


def add_arguments(parser) -> None:
    parser.add_argument("--columns", default="t=t,id=id,x=x,y=y",
                        help="model field = file column, comma-separated: t, id, x, y required, scene and heading "
                             "[rad] optional; header names, or 0-based indices with --no-header "
                             "(default: t=t,id=id,x=x,y=y)")
    parser.add_argument("--no-header", dest="no_header", action="store_true", default=False,
                        help="the file has no header row; --columns then gives 0-based column indices")
    parser.add_argument("--delimiter", default="auto",
                        help="auto (default: comma, else tab, else whitespace, from the first line), comma, tab, "
                             "semicolon, whitespace, or one character")
    parser.add_argument("--unit", choices=tuple(LENGTH_UNITS), default="m", help="unit of x and y (default: m)")
    parser.add_argument("--time-unit", dest="time_unit", choices=TIME_UNITS, default="s",
                        help="unit of t: s, ms, or frame (frame numbers; needs --frame-rate) (default: s)")
    parser.add_argument("--frame-rate", dest="frame_rate", type=float, default=None,
                        help="frames per second of the t column with --time-unit frame (default: none)")
    parser.add_argument("--scene", default=None,
                        help="scene name of every row when there is no scene column (default: the file stem)")
    parser.add_argument("--allow-large-coordinates", dest="allow_large_coordinates", action="store_true", default=False,
                        help="accept |x| or |y| above 1000 m (e.g. UTM); by default such values are taken as a unit error")


def parse_columns(spec: str, header: bool, path) -> dict:
    """'t=time,id=person,...' -> {field: column name or index}."""
    mapping = {}
    for item in (spec or "").split(","):
        item = item.strip()
        if not item:
            continue
        if "=" not in item:
            raise TrackFileError(f"{path}: --columns item {item!r} is not field=column")
        field, col = (s.strip() for s in item.split("=", 1))
        if field not in FIELDS:
            raise TrackFileError(f"{path}: --columns: unknown field {field!r} (fields: {', '.join(FIELDS)})")
        if field in mapping:
            raise TrackFileError(f"{path}: --columns: field {field!r} given twice")
        if not col:
            raise TrackFileError(f"{path}: --columns: no column for field {field!r}")
        if not header:
            try:
                col = int(col)
            except ValueError:
                raise TrackFileError(f"{path}: --columns: with --no-header columns are 0-based indices, got {col!r}") from None
            if col < 0:
                raise TrackFileError(f"{path}: --columns: negative column index {col}")
        mapping[field] = col
    missing = [f for f in REQUIRED if f not in mapping]
    if missing:
        raise TrackFileError(f"{path}: --columns lacks the required fields {missing} (need {', '.join(REQUIRED)})")
    return mapping


def read(path, columns: str = "t=t,id=id,x=x,y=y", no_header: bool = False, delimiter: str = "auto", unit: str = "m",
         time_unit: str = "s", frame_rate: float | None = None, scene: str | None = None,
         allow_large_coordinates: bool = False, **_) -> pd.DataFrame:
    """One delimited text file -> raw-track table (t in s, x/y in m, heading in rad if mapped)."""
    path = Path(path)
    if unit not in LENGTH_UNITS:
        raise TrackFileError(f"{path}: --unit must be one of {', '.join(LENGTH_UNITS)}, got {unit!r}")
    if time_unit not in TIME_UNITS:
        raise TrackFileError(f"{path}: --time-unit must be one of {', '.join(TIME_UNITS)}, got {time_unit!r}")
    if time_unit == "frame":
        if frame_rate is None:
            raise TrackFileError(f"{path}: --time-unit frame needs --frame-rate (frames per second)")
        if not (math.isfinite(frame_rate) and frame_rate > 0):
            raise TrackFileError(f"{path}: --frame-rate must be a positive number, got {frame_rate!r}")
    mapping = parse_columns(columns, not no_header, path)
    if "scene" in mapping and scene is not None:
        raise TrackFileError(f"{path}: give either a scene column in --columns or --scene, not both")
    table = read_text_table(path, delimiter, header=not no_header)
    if table.header is not None:
        missing = [c for c in mapping.values() if c not in table.header]
        if missing:
            raise TrackFileError(f"{path}: missing columns {missing} (the header has {table.header})")
        dup = sorted({c for c in mapping.values() if table.header.count(c) > 1})
        if dup:
            raise TrackFileError(f"{path}: the header names the columns {dup} more than once")
    t = float_column(table, mapping["t"], str(mapping["t"]))
    t = t / 1000.0 if time_unit == "ms" else (t / frame_rate if time_unit == "frame" else t)
    ids = id_column(table, mapping["id"], str(mapping["id"]))
    scale = LENGTH_UNITS[unit]
    x = float_column(table, mapping["x"], str(mapping["x"])) * scale
    y = float_column(table, mapping["y"], str(mapping["y"])) * scale
    columns = {"t": (t, str(mapping["t"])), "x": (x, str(mapping["x"])), "y": (y, str(mapping["y"]))}
    heading = float_column(table, mapping["heading"], str(mapping["heading"])) if "heading" in mapping else None
    if heading is not None:
        columns["heading"] = (heading, str(mapping["heading"]))
    plausibility.check_magnitudes(table.where, columns)
    if not allow_large_coordinates:
        hint = (f"--unit {unit} gives metres above {MAX_METRES:g}; pass the right --unit "
                f"(or --allow-large-coordinates for e.g. UTM)")
        if unit == "m":
            check_metres(table.where, x, y, hint)
        else:
            mag = np.maximum(np.abs(x), np.abs(y))
            if mag.max() > MAX_METRES:
                row = int(np.argmax(mag))
                raise TrackFileError(f"{table.where(row)}: coordinates up to {mag[row] / scale:.6g} {unit} = "
                                     f"{mag[row]:.6g} m cannot be a pedestrian scene; {hint}")
    if "scene" in mapping:
        scenes = table.data[table.column_index(mapping["scene"])].str.strip()
        empty = np.flatnonzero((scenes == "").to_numpy())
        if empty.size:
            raise TrackFileError(f"{table.where(int(empty[0]))}: empty value in column '{mapping['scene']}' (scene)")
        scenes = scenes.to_numpy(dtype=object)
    else:
        scenes = scene if scene is not None else path.stem
    out = pd.DataFrame({"scene": scenes, "t": t, "id": ids, "x": x, "y": y})
    if heading is not None:
        out["heading"] = heading
    out["scene"] = out["scene"].astype(str)
    plausibility.check_speeds(out, str(path), f"pass the right --unit (now {unit}) and --time-unit (now {time_unit}"
                              + (f", --frame-rate {frame_rate:g}" if time_unit == "frame" else "") + ")", unit=unit)
    return out
