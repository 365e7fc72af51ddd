"""ATC shopping-centre tracks (Brščić et al., Osaka ATC) -> raw-track table, read in bounded memory.

Input: CSV without a header, one file per day (``atc-20121024.csv``; a folder of them gives one
scene per file), about 30 rows per person and second at irregular times, millions of rows::

    time [s, unix, ms resolution], person_id, x [mm], y [mm], z [mm], velocity [mm/s],
    angle_of_motion [rad], facing_angle [rad]

Rules:

- t = time minus the time of the file's first data row, in seconds (float64 keeps the 1 ms
  resolution of the unix times either way; relative times keep the numbers small and the table
  comparable with the other converters). scene = the file stem; id = person_id.
- x, y = x / 1000, y / 1000 (millimetres -> metres); heading = angle_of_motion. z, velocity and
  facing_angle are parsed (so a malformed row is caught) but not used.
- The file is read in chunks of --chunksize rows with explicit float64 dtypes, so memory does
  not grow with the file size beyond the returned table itself.
- With --rate-hz R the tracks are resampled on the fly with data_prep.resample.resample (linear
  interpolation onto the grid t = k / R, tracks split into parts at gaps > --max-gap seconds):
  after each chunk, every track segment that can no longer grow (followed by a gap > max gap, or
  whose last row is more than max gap before the chunk's last time) is resampled and dropped; the
  open segments are carried into the next chunk, and at the end the ids of split tracks are
  renumbered over the whole file as resample does (first part keeps the id, further parts get
  max id + 1, + 2, ... in order of (id, time); ``attrs["split_ids"]`` maps them back). The result
  is that of resampling the whole file, sorted by (scene, t, id), whatever the chunk size (tested
  with tiny chunks), except that heading can differ in the last bits (~1e-15 rad: resample unwraps
  it with one cumulative sum over the whole table it is given). Memory is bounded by the
  open segments, i.e. by the people in view. This mode needs the rows in time order (as ATC
  writes them); a repeated row of a person is dropped, a second row at the same time elsewhere
  is refused. Without --rate-hz the rows come back as recorded, in file order.
- Blank lines are skipped.

Refused, with TrackFileError "<file>[:<line>]: <problem>": a row without exactly 8 fields,
a non-numeric or non-finite value (a header row included), a person_id that is not an integer
or not below 2**53 in magnitude (the rows are parsed as float64, exact below that),
an empty file; "coordinates look like metres; ATC is in millimetres" when every |x| and |y| of
the first 10,000 rows is below 100; an absurd value (|x|, |y| above 1e11 mm, time - first time
above 1e10 s, |angle_of_motion| above 1e6 rad); people impossibly fast or slow for millimetres and
seconds over the first 1,000,000 rows of the table (data_prep/plausibility.py: "median walking
speed ...: positions look like micrometres, not millimetres", "... positions look like metres, not
millimetres"); a last line cut short (too few fields, "(the last line has no newline: file cut
short?)", or a last value with fewer decimal places than every one of the first 10,000 rows in
that column); with --rate-hz also a row earlier than the one before it and a person with two rows
at the same time but different positions.
"""
from __future__ import annotations

import itertools
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep import plausibility
from data_prep.plausibility import CUT_HINT, FINAL_FIELD_SAMPLE, check_final_field, ends_with_newline
from data_prep.tracks import TrackFileError

NAME = "atc"
HELP = "ATC shopping-centre CSV (time, person_id, x, y, z [mm], velocity, angle_of_motion, facing_angle), no header"

COLUMNS = ("time", "person_id", "x", "y", "z", "velocity", "angle_of_motion", "facing_angle")
DEFAULT_CHUNKSIZE = 500_000
DEFAULT_MAX_GAP_S = 1.0
UNITS_CHECK_ROWS = 10_000  # the wrong-units check looks at this many first rows, whatever the chunk size
METRE_LIKE_MM = 100.0      # all |x|, |y| below this many "millimetres" means the file is in metres
_MAX_EXACT_ID = 2.0**53
_FIELDS_ERROR = re.compile(r"Expected (\d+) fields in line (\d+), saw (\d+)")


def add_arguments(parser) -> None:
    parser.add_argument("--rate-hz", type=float, default=None,
                        help="resample each track on the fly onto t = k / RATE_HZ (e.g. 2.5); "
                             "default: none, rows as recorded (~30 Hz)")
    parser.add_argument("--max-gap", dest="max_gap_s", type=float, default=DEFAULT_MAX_GAP_S,
                        help=f"with --rate-hz: split a track where two rows are more than this many seconds apart "
                             f"(default: {DEFAULT_MAX_GAP_S:g})")
    parser.add_argument("--chunksize", type=int, default=DEFAULT_CHUNKSIZE,
                        help=f"rows read at a time; bounds the memory (default: {DEFAULT_CHUNKSIZE})")


# ----------------------------------------------------------------------------------------- parsing

def _raw_lines(path: Path, first: int):
    """(line number, text) from line `first` (1-based) on; for error messages only."""
    with open(path, encoding="utf-8", errors="replace", newline=None) as f:
        for lineno, text in enumerate(itertools.islice(f, first - 1, None), start=first):
            yield lineno, text.rstrip("\r\n")


def _field_problem(text: str) -> str | None:
    """What is wrong with one raw line, or None if it is 8 finite numbers."""
    fields = text.split(",")
    if len(fields) != len(COLUMNS):
        return f"expected {len(COLUMNS)} fields ({', '.join(COLUMNS)}), found {len(fields)}"
    for name, field in zip(COLUMNS, fields):
        try:
            v = float(field)
        except ValueError:
            return f"column '{name}' is not a number: {field.strip()!r}" if field.strip() else f"column '{name}' is empty"
        if not math.isfinite(v):
            return f"column '{name}' is not finite: {field.strip()!r}"
    return None


def _bad_line_error(path: Path, first: int, fallback: str, count: int) -> TrackFileError:
    """Find the first malformed line among `count` lines from `first` on and describe it."""
    lines = _raw_lines(path, first)
    for lineno, text in itertools.islice(lines, count):
        if not text.strip():
            continue
        problem = _field_problem(text)
        if problem is not None:
            hint = " (ATC files have no header row)" if lineno == 1 and "not a number" in problem else ""
            if len(text.split(",")) < len(COLUMNS) and not ends_with_newline(path) and next(lines, None) is None:
                hint = CUT_HINT
            return TrackFileError(f"{path}:{lineno}: {problem}{hint}")
    return TrackFileError(f"{path}:{first}: {fallback}")


def _leading_blank_lines(path: Path) -> int:
    n = 0
    with open(path, "rb") as f:
        for raw in f:
            if raw.strip():
                break
            n += 1
    return n


def _blocks(path: Path, chunksize: int):
    """Yield (line numbers, float64 array (n, 8)) per chunk of data rows, blank lines dropped."""
    leading = _leading_blank_lines(path)  # pandas would take a blank first line for a one-column file
    try:
        reader = pd.read_csv(path, header=None, dtype=np.float64, chunksize=chunksize, skip_blank_lines=False,
                             skiprows=leading, engine="c", encoding="utf-8")
    except pd.errors.EmptyDataError:
        raise TrackFileError(f"{path}: empty file (no data rows)") from None
    except UnicodeDecodeError as e:
        raise TrackFileError(f"{path}: not a text file ({e.reason} at byte {e.start})") from None
    line = leading + 1  # file line of the chunk's first row (blank lines are rows here, so the count is exact)
    with reader:
        while True:
            try:
                chunk = next(reader)
            except StopIteration:
                return
            except pd.errors.ParserError as e:
                m = _FIELDS_ERROR.search(str(e))
                if m and int(m.group(1)) != len(COLUMNS):  # the first line set the column count
                    why = f"the first line has {m.group(1)} fields, expected {len(COLUMNS)}"
                    raise _bad_line_error(path, leading + 1, why, 1) from None
                if m:
                    raise TrackFileError(f"{path}:{m.group(2)}: expected {m.group(1)} fields "
                                         f"({', '.join(COLUMNS)}), found {m.group(3)}") from None
                raise TrackFileError(f"{path}:{line}: not a readable CSV ({str(e).strip().splitlines()[0]})") from None
            except UnicodeDecodeError as e:
                raise TrackFileError(f"{path}: not a text file ({e.reason} at byte {e.start})") from None
            except ValueError as e:  # a value that is not a number; pandas does not say where
                raise _bad_line_error(path, line, f"non-numeric value ({e})", chunksize) from None
            if chunk.shape[1] != len(COLUMNS):
                raise TrackFileError(f"{path}:{line}: expected {len(COLUMNS)} fields ({', '.join(COLUMNS)}), "
                                     f"found {chunk.shape[1]}")
            block = chunk.to_numpy(np.float64)
            lines = np.arange(line, line + len(block), dtype=np.int64)
            line += len(block)
            finite = np.isfinite(block).all(axis=1)
            if not finite.all():
                blank = np.isnan(block).all(axis=1)
                bad = np.flatnonzero(~finite & ~blank)
                if bad.size:
                    first = int(lines[bad[0]])
                    raise _bad_line_error(path, first, "non-finite value", 1)
                block, lines = block[~blank], lines[~blank]
            if len(block):
                yield lines, block


# -------------------------------------------------------------------------------------- resampling

class _Resampler:
    """Carries each track's open segment across chunks and resamples the segments that are complete.

    data_prep.resample.resample treats the parts of a track (split at gaps > max_gap_s) on their own,
    except for their ids: the first surviving part keeps the track's id and every further one gets
    max_id + 1, + 2, ... (max_id: the scene's largest input id), in order of (original id, time). That
    depends on the whole file, so finish() redoes exactly that renumbering over all the batches.
    """

    def __init__(self, path: Path, scene: str, rate_hz: float, max_gap_s: float):
        from data_prep.resample import resample

        self.resample = resample
        self.path, self.scene, self.rate_hz, self.max_gap_s = path, scene, rate_hz, max_gap_s
        self.open = None            # dict of arrays: line, t, id, x, y, heading (rows of open segments)
        self.last_t = -math.inf     # time of the last row read so far
        self.last_line = 0
        self.max_id = None          # largest person id of the file
        self.parts: list[pd.DataFrame] = []

    def add(self, cols: dict) -> None:
        t, lines = cols["t"], cols["line"]
        back = np.flatnonzero(np.diff(np.concatenate(([self.last_t], t))) < 0)
        if back.size:
            i = int(back[0])
            prev_line = self.last_line if i == 0 else int(lines[i - 1])
            raise TrackFileError(f"{self.path}:{int(lines[i])}: time goes backwards (earlier than line {prev_line}); "
                                 f"--rate-hz needs the rows in time order, as ATC records them")
        self.last_t, self.last_line = float(t[-1]), int(lines[-1])
        chunk_max = int(cols["id"].max())
        self.max_id = chunk_max if self.max_id is None else max(self.max_id, chunk_max)
        if self.open is not None:
            cols = {k: np.concatenate((self.open[k], v)) for k, v in cols.items()}
        # the rows are in time order, so a stable sort by id gives every track in time order
        order = np.argsort(cols["id"], kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
        ids, t = cols["id"], cols["t"]
        n = len(t)
        same = ids[1:] == ids[:-1]
        dt = np.diff(t)
        clash = np.flatnonzero(same & (dt == 0) & ((cols["x"][1:] != cols["x"][:-1]) | (cols["y"][1:] != cols["y"][:-1])))
        if clash.size:  # (exact repeats are dropped by resample)
            i = int(clash[0])
            raise TrackFileError(f"{self.path}:{int(cols['line'][i + 1])}: person {int(ids[i])} has a second row, at "
                                 f"another position, at the time of line {int(cols['line'][i])}")
        new_seg = np.ones(n, bool)
        new_seg[1:] = ~same | (dt > self.max_gap_s)
        seg = np.cumsum(new_seg) - 1
        seg_last = np.append(np.flatnonzero(new_seg)[1:] - 1, n - 1)   # last row of each segment
        track_last = np.ones(n, bool)
        track_last[:-1] = ~same                                        # last row of each track
        # a segment is complete when the track goes on after a gap, or when its next row (at a time
        # >= last_t, the file being in time order) would come after a gap anyway
        done = ~track_last[seg_last] | (self.last_t - t[seg_last] > self.max_gap_s)
        complete = done[seg]
        self._emit({k: v[complete] for k, v in cols.items()})
        self.open = {k: v[~complete] for k, v in cols.items()}

    def _emit(self, cols: dict) -> None:
        if len(cols["t"]) == 0:
            return
        df = pd.DataFrame({"scene": self.scene, "t": cols["t"], "id": cols["id"], "x": cols["x"], "y": cols["y"],
                           "heading": cols["heading"]})
        out = self.resample(df, self.rate_hz, self.max_gap_s, str(self.path))
        if len(out) == 0:
            return
        # back to the original ids; every (batch, output id) is one part of a track
        split = out.attrs.get("split_ids", {}).get(self.scene, {})
        out_id = out["id"].to_numpy(np.int64)
        orig = out_id.copy()
        if split:
            renamed = pd.Series(list(split.values()), index=list(split.keys()), dtype=np.int64)
            hit = np.isin(out_id, renamed.index.to_numpy())
            orig[hit] = renamed.loc[out_id[hit]].to_numpy()
        out["id"] = orig
        out["_part"] = out_id
        out["_batch"] = len(self.parts)
        self.parts.append(out)

    def finish(self) -> pd.DataFrame:
        if self.open is not None:
            self._emit(self.open)
            self.open = None
        if not self.parts:
            raise TrackFileError(f"{self.path}: no track spans a grid point of {self.rate_hz:g} Hz after resampling")
        out = pd.concat(self.parts, ignore_index=True)
        self.parts = []
        # the renumbering resample does on a whole table: per track, parts after the first get fresh ids
        parts = (out.groupby(["_batch", "_part"], sort=False)
                 .agg(orig=("id", "first"), start=("t", "min")).reset_index()
                 .sort_values(["orig", "start"], kind="stable"))
        further = parts["orig"].duplicated(keep="first").to_numpy()
        parts["new"] = parts["orig"].to_numpy()
        fresh = self.max_id + 1 + np.arange(int(further.sum()), dtype=np.int64)
        parts.loc[further, "new"] = fresh
        out = out.merge(parts[["_batch", "_part", "new"]], on=["_batch", "_part"], how="left", validate="many_to_one")
        out["id"] = out.pop("new").astype(np.int64)
        out = out.drop(columns=["_batch", "_part"])
        out = out.sort_values(["scene", "t", "id"], kind="stable").reset_index(drop=True)
        out.attrs["split_ids"] = ({self.scene: {int(n): int(o) for n, o in zip(fresh, parts["orig"].to_numpy()[further])}}
                                  if further.any() else {})
        return out


# ------------------------------------------------------------------------------------------- reading

def read_file(path, rate_hz: float | None = None, max_gap_s: float = DEFAULT_MAX_GAP_S,
              chunksize: int = DEFAULT_CHUNKSIZE) -> pd.DataFrame:
    """One ATC day file -> raw-track table with heading (as recorded, or resampled with rate_hz)."""
    path = Path(path)
    if not path.is_file():
        raise TrackFileError(f"{path}: file not found")
    if rate_hz is not None and not (rate_hz > 0 and math.isfinite(rate_hz)):
        raise TrackFileError(f"{path}: rate_hz must be a positive number, got {rate_hz!r}")
    if not (max_gap_s > 0 and math.isfinite(max_gap_s)):
        raise TrackFileError(f"{path}: max_gap_s must be a positive number of seconds, got {max_gap_s!r}")
    if int(chunksize) < 1:
        raise TrackFileError(f"{path}: chunksize must be at least 1, got {chunksize!r}")
    scene = path.stem
    resampler = _Resampler(path, scene, rate_hz, max_gap_s) if rate_hz is not None else None
    parts: dict[str, list] = {"t": [], "id": [], "x": [], "y": [], "heading": []}
    t0 = None
    units_rows, units_max = 0, 0.0
    last_line = 0
    for lines, block in _blocks(path, int(chunksize)):
        last_line = int(lines[-1])
        pid = block[:, 1]
        bad = np.flatnonzero((pid != np.round(pid)) | (np.abs(pid) >= _MAX_EXACT_ID))
        if bad.size:
            i = int(bad[0])
            if pid[i] == np.round(pid[i]):  # integral, but not exact in the float64 the rows are read as
                raise TrackFileError(f"{path}:{int(lines[i])}: person_id {_raw_field(path, int(lines[i]), 1)} is not an id "
                                     f"this reader keeps exact (it parses the rows as float64: |id| < 2**53; ATC's are "
                                     f"below 10**10)")
            raise TrackFileError(f"{path}:{int(lines[i])}: person_id {float(pid[i])!r} is not an integer")
        if units_rows < UNITS_CHECK_ROWS:
            head = block[: UNITS_CHECK_ROWS - units_rows]
            units_max = max(units_max, float(np.abs(head[:, 2:4]).max()))
            units_rows += len(head)
            if units_rows >= UNITS_CHECK_ROWS:
                _check_units(path, units_rows, units_max)
        if t0 is None:
            t0 = float(block[0, 0])
        cols = {"t": block[:, 0] - t0, "id": pid.astype(np.int64), "x": block[:, 2] / 1000.0,
                "y": block[:, 3] / 1000.0, "heading": block[:, 6].copy()}
        plausibility.check_magnitudes(lambda i, lines=lines: f"{path}:{int(lines[i])}", {
            "t": (cols["t"], "time - first time"), "x": (cols["x"], "x / 1000"), "y": (cols["y"], "y / 1000"),
            "heading": (cols["heading"], "angle_of_motion")})
        if resampler is not None:
            resampler.add({"line": lines, **cols})
        else:
            for k, v in cols.items():
                parts[k].append(v)
    if t0 is None:
        raise TrackFileError(f"{path}: empty file (no data rows)")
    if units_rows < UNITS_CHECK_ROWS:
        _check_units(path, units_rows, units_max)
    if not ends_with_newline(path):
        _check_final_field(path, last_line)
    if resampler is not None:
        out = resampler.finish()
    else:
        data = {"scene": scene}
        for k in ("t", "id", "x", "y", "heading"):
            data[k] = np.concatenate(parts[k]) if len(parts[k]) > 1 else parts[k][0]
            parts[k] = None  # free the chunk arrays column by column
        out = pd.DataFrame(data, copy=False)
    plausibility.check_speeds(out, str(path), "ATC is in millimetres and seconds", max_rows=plausibility.MAX_SPEED_ROWS,
                              unit="mm")
    return out


def _raw_field(path: Path, line: int, column: int) -> str:
    """Field `column` of line `line` as written (for messages; the rows are parsed as float64)."""
    for lineno, text in _raw_lines(path, line):
        if lineno == line:
            fields = text.split(",")
            return fields[column].strip() if column < len(fields) else "?"
    return "?"


def _check_final_field(path: Path, last_line: int) -> None:
    """The final-field rule of data_prep/plausibility.py: the last line's last field against the first rows'
    (the file is not read whole: its first FINAL_FIELD_SAMPLE lines and its tail)."""
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        f.seek(max(0, size - 4096))
        tail = f.read().decode("utf-8", errors="replace").splitlines()
    if not tail or not tail[-1].strip():
        return
    others = []
    for lineno, text in _raw_lines(path, 1):
        if lineno >= last_line or len(others) >= FINAL_FIELD_SAMPLE:
            break
        if text.strip():
            others.append(text.split(",")[-1])
    if others:
        check_final_field(f"{path}:{last_line}", tail[-1].split(",")[-1], others)


def _check_units(path: Path, rows: int, max_abs_mm: float) -> None:
    if max_abs_mm < METRE_LIKE_MM:
        raise TrackFileError(f"{path}: coordinates look like metres; ATC is in millimetres "
                             f"(all |x|, |y| of the first {rows} rows are below {METRE_LIKE_MM:g}, largest {max_abs_mm:g})")


def read(path, rate_hz: float | None = None, max_gap_s: float = DEFAULT_MAX_GAP_S,
         chunksize: int = DEFAULT_CHUNKSIZE, **_) -> pd.DataFrame:
    """An ATC CSV file, or a folder of them (one scene each) -> raw-track table with heading."""
    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix == ".csv" and p.is_file())
        if not files:
            raise TrackFileError(f"{path}: no .csv files in the folder")
    else:
        raise TrackFileError(f"{path}: file or folder not found")
    tables = [read_file(f, rate_hz, max_gap_s, chunksize) for f in files]
    return tables[0] if len(tables) == 1 else pd.concat(tables, ignore_index=True)
