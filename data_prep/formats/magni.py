"""THÖR-MAGNI tracklet CSV (LHMP THÖR-MAGNI challenge release) -> raw-track table.

Input: comma-separated with a header row, at least the columns

    Time [s], x [m], y [m], ag_id (e.g. Helmet_3), tracklet_id

(the release also has frame_id, z, data_label, map_name, deltas and speeds, which are not used).
Each tracklet is 20 samples 0.4 s apart (8 s at 2.5 Hz). x, y are metres in the motion-capture
world frame. Times are returned as recorded; in Scenario_5.csv they are 0.01 s + 0.4 s k, off the
grid t = k / 2.5, so resampling keeps 19 grid points of each 20-sample tracklet (--ids agent avoids
that loss where an agent's tracklets follow each other 0.4 s apart).

Tracks: by default every tracklet is one track with id = tracklet_id (unique in the file).
--ids agent instead joins the tracklets of one agent within a run into one track with
id = the helmet number (Helmet_3 -> 3); resampling then splits it wherever its samples are further
apart than the gap limit.

Scenes (runs): the file has no run column and Time restarts at 0 for every recording run, so
agents must not be joined across runs by Time. The file is ordered run by run and, inside a run,
agent by agent, each agent's tracklets in time order. Runs are inferred from that order: tracklets
are taken in the order of their first row; a tracklet starts a new run when its agent already had
a block of tracklets in the current run — that is, its agent differs from the previous tracklet's
and already appeared in this run, or it is the previous tracklet's agent but its first Time is
earlier than that tracklet's last Time (the clock restarted). Run r (from 1) becomes the scene
``<file stem>_run<r:02d>`` (``Scenario_5_run01`` ...), so all people of one run share a scene and
its time axis. (Scenario_5.csv gives 4 runs with the agent blocks [3, 9, 8, 10], [10, 8, 1, 3, 6],
[10, 1, 6, 3, 8], [3, 8, 9, 10].) A run that starts with agents that did not appear in the run
before it cannot be told apart and would be merged with it; use one file per run then.

Refused with TrackFileError "<file>[:<line>]: <problem>": a missing or empty file, a header without
one of the needed columns, a line whose number of columns differs from the header's, a non-numeric
or non-finite Time, x or y, a tracklet_id that is not an integer or an ag_id without a number
("unknown id format"), a tracklet whose rows are not contiguous, belong to two agents or go back in
time, coordinates above 1000 in magnitude ("... look like millimetres; this format is in
metres"), and the rules of data_prep/plausibility.py: absurd values (1e300), people impossibly
fast or slow for metres and seconds, a last line cut short.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pandas as pd

from data_prep import plausibility
from data_prep.formats.generic import check_metres, float_column, id_column, read_text_table
from data_prep.tracks import TrackFileError

NAME = "magni"
HELP = "THÖR-MAGNI tracklet CSV (header Time,frame_id,x,y,z,ag_id,...,tracklet_id; metres); scenes = inferred runs"

NEEDED = ("Time", "x", "y", "ag_id", "tracklet_id")
ID_MODES = ("tracklet", "agent")


def add_arguments(parser) -> None:
    parser.add_argument("--ids", choices=ID_MODES, default="tracklet",
                        help="tracklet: one track per tracklet, id = tracklet_id (default); agent: the tracklets of "
                             "one agent in a run joined into one track, id = the number in ag_id")


def _agent_numbers(table, col: int) -> np.ndarray:
    """ag_id strings such as 'Helmet_3' -> 3 (the last integer in the name)."""
    names = table.data[col].str.strip()
    uniq, inv = np.unique(names.to_numpy(dtype=str), return_inverse=True)
    nums = np.empty(len(uniq), np.int64)
    for i, name in enumerate(uniq.tolist()):
        m = re.search(r"(\d+)\D*$", name)
        if m is None:
            row = int(np.flatnonzero(inv == i)[0])
            raise TrackFileError(f"{table.where(row)}: unknown id format {name!r} in column 'ag_id' (expected e.g. Helmet_3)")
        nums[i] = int(m.group(1))
    bad = [n for n in np.unique(nums) if len(set(uniq[nums == n])) > 1]
    if bad:
        raise TrackFileError(f"{table.path}: two ag_id names share the number {bad[0]}: {sorted(set(uniq[nums == bad[0]]))}")
    return nums[inv.reshape(-1)]


def infer_runs(tracklet: np.ndarray, agent: np.ndarray, t: np.ndarray, where) -> np.ndarray:
    """Run number (0-based) of every row, from the file order (see the module docstring).

    tracklet, agent, t: per row in file order; where(row) -> "<file>:<line>".
    """
    n = tracklet.size
    starts = np.flatnonzero(np.r_[True, tracklet[1:] != tracklet[:-1]])  # first row of every block
    block_tracklet = tracklet[starts]
    _, first_block = np.unique(block_tracklet, return_index=True)
    if first_block.size != starts.size:  # a tracklet occurs in two separate blocks
        seen = set()
        for b, tid in enumerate(block_tracklet):
            if tid in seen:
                raise TrackFileError(f"{where(int(starts[b]))}: tracklet {tid} continues here after other rows "
                                     "(the rows of a tracklet must be contiguous)")
            seen.add(tid)
    ends = np.r_[starts[1:], n] - 1  # last row of every block
    for b in range(starts.size):
        lo, hi = starts[b], ends[b] + 1
        if (agent[lo:hi] != agent[lo]).any():
            row = lo + int(np.flatnonzero(agent[lo:hi] != agent[lo])[0])
            raise TrackFileError(f"{where(row)}: tracklet {tracklet[lo]} mixes two agents")
        if (np.diff(t[lo:hi]) <= 0).any():
            row = lo + 1 + int(np.flatnonzero(np.diff(t[lo:hi]) <= 0)[0])
            raise TrackFileError(f"{where(row)}: Time {t[row]} of tracklet {tracklet[lo]} does not increase")
    run_of_block = np.zeros(starts.size, np.int64)
    run = 0
    in_run = set()
    prev_agent, prev_end = None, None
    for b in range(starts.size):
        a, t0 = agent[starts[b]], t[starts[b]]
        if a == prev_agent:
            new_run = t0 < prev_end
        else:
            new_run = a in in_run
        if new_run:
            run += 1
            in_run = set()
        in_run.add(a)
        run_of_block[b] = run
        prev_agent, prev_end = a, t[ends[b]]
    return np.repeat(run_of_block, ends - starts + 1)


def read(path, ids: str = "tracklet", **_) -> pd.DataFrame:
    """A THÖR-MAGNI CSV -> raw-track table, one scene per inferred run."""
    path = Path(path)
    if ids not in ID_MODES:
        raise TrackFileError(f"{path}: --ids must be one of {', '.join(ID_MODES)}, got {ids!r}")
    table = read_text_table(path, delimiter=",", header=True)
    missing = [c for c in NEEDED if c not in table.header]
    if missing:
        raise TrackFileError(f"{path}: missing columns {missing} (need {', '.join(NEEDED)}; the header has {len(table.header)} "
                             f"columns: {', '.join(table.header)})")
    col = {c: table.header.index(c) for c in NEEDED}
    t = float_column(table, col["Time"], "Time")
    x = float_column(table, col["x"], "x")
    y = float_column(table, col["y"], "y")
    plausibility.check_magnitudes(table.where, {"t": (t, "Time"), "x": x, "y": y})
    check_metres(table.where, x, y)
    tracklet = id_column(table, col["tracklet_id"], "tracklet_id")
    agent = _agent_numbers(table, col["ag_id"])
    run = infer_runs(tracklet, agent, t, table.where)
    n_digits = max(2, len(str(int(run.max()) + 1)))
    scene = np.array([f"{path.stem}_run{r + 1:0{n_digits}d}" for r in range(int(run.max()) + 1)], dtype=object)[run]
    out = pd.DataFrame({"scene": scene, "t": t, "id": tracklet if ids == "tracklet" else agent, "x": x, "y": y})
    plausibility.check_speeds(out, str(path), "THÖR-MAGNI is in metres and seconds")
    return out
