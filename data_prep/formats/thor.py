"""THÖR (CLiFF-LHMP preprocessing) CSV -> raw-track table.

Input: comma-separated, no header, six columns per row

    time [s], person_id, x [m], y [m], velocity [m/s], motion_angle [rad]

e.g. ``0.43,12001,-0.077,-3.491,0.1,-1.571``. About 2.5 Hz within a track (0.40 / 0.41 s), but the
timestamps are NOT synchronised across people (every track has its own phase), so the table must go
through data_prep/resample.py before people are put side by side. The velocity column is ignored
(it has outliers of up to hundreds of m/s at track starts; velocities are recomputed from the
positions downstream); motion_angle becomes the `heading` column, as written (pi appears as 3.142;
resampling wraps headings into (-pi, pi]). Rows are returned in file order, times as recorded.

PATH is one .csv file or a folder, from which every .csv below it (recursively, sorted by path) is
read. Every file is one scene named after its stem (``exp-1-run-2``); two files with the same stem
are refused.

Refused with TrackFileError "<file>[:<line>]: <problem>": a missing or empty file, a line without
exactly 6 columns ("expected 6 columns (...), found 5"), a non-numeric or non-finite time, x, y or
motion_angle, a person_id that is not an integer ("unknown id format"), coordinates above
1000 in magnitude ("... look like millimetres; this format is in metres"), and the rules of
data_prep/plausibility.py: absurd values (1e300), people impossibly fast or slow for metres and
seconds, a last line cut short. The THÖR CSVs end without a newline; their last value is read as
written (their precision varies, so a value cut short there cannot be detected).
"""
from __future__ import annotations

from pathlib import Path

import pandas as pd

from data_prep import plausibility
from data_prep.formats.generic import check_metres, float_column, id_column, read_text_table
from data_prep.tracks import TrackFileError

NAME = "thor"
HELP = "THÖR CLiFF-LHMP CSV (time, person_id, x, y, velocity, motion_angle; no header, metres), a file or a folder"

COLUMNS = ("time", "person_id", "x", "y", "velocity", "motion_angle")


def add_arguments(parser) -> None:
    parser.add_argument("--no-heading", dest="no_heading", action="store_true", default=False,
                        help="drop motion_angle instead of returning it as the heading column (default: keep it)")


def read_file(path, no_heading: bool = False) -> pd.DataFrame:
    """One THÖR CSV -> raw-track table (scene = file stem) with heading = motion_angle."""
    path = Path(path)
    table = read_text_table(path, delimiter=",", header=False, n_columns=len(COLUMNS),
                            describe="(" + ", ".join(COLUMNS) + ")")
    t = float_column(table, 0, "time")
    ids = id_column(table, 1, "person_id")
    x = float_column(table, 2, "x")
    y = float_column(table, 3, "y")
    columns = {"t": (t, "time"), "x": x, "y": y}
    if not no_heading:
        columns["heading"] = (float_column(table, 5, "motion_angle"), "motion_angle")
    plausibility.check_magnitudes(table.where, columns)
    check_metres(table.where, x, y)
    out = pd.DataFrame({"scene": path.stem, "t": t, "id": ids, "x": x, "y": y})
    if not no_heading:
        out["heading"] = columns["heading"][0]
    plausibility.check_speeds(out, str(path), "THÖR is in metres and seconds")
    return out


def list_files(path) -> list[Path]:
    path = Path(path)
    if path.is_file():
        return [path]
    if path.is_dir():
        files = sorted(p for p in path.rglob("*.csv") if p.is_file())
        if not files:
            raise TrackFileError(f"{path}: no .csv files in this folder")
        return files
    raise TrackFileError(f"{path}: file or folder not found")


def read(path, no_heading: bool = False, **_) -> pd.DataFrame:
    """A THÖR CSV or a folder of them -> raw-track table, one scene per file."""
    files = list_files(path)
    stems = [f.stem for f in files]
    if len(set(stems)) != len(stems):
        raise TrackFileError(f"{path}: two files share a scene name (file stem): {sorted(stems)}")
    return pd.concat([read_file(f, no_heading) for f in files], ignore_index=True)
