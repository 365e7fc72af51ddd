"""Converted tracks (times as recorded) -> tracks on the common grid t = k / rate_hz.

resample(tracks, rate_hz, max_gap_s, source) takes a raw-track table as the converters return it
(data_prep/formats: scene, t [s], id, x, y [m], optionally heading [rad]; any row order) and returns
the raw-track table on the grid, sorted by (scene, t, id), so that everyone of a scene is sampled at
the same instants. The grid is the same for every scene and track: t = k / rate_hz for integer k,
computed as k / rate_hz (never by accumulation), so k = round(t * rate_hz) recovers it exactly.

Cleaning, in this order (every refusal is a TrackFileError naming `source`):

1. Missing columns (scene, t, id, x, y) are refused; so are an empty table, non-numeric or
   non-finite t, x, y (or heading, when that column exists) and ids that are not integers. Other
   columns are dropped; scene is taken as a string.
2. Rows are sorted by (scene, id, t), stably, so unsorted input is fine.
3. Exact duplicates -- rows of one track (scene, id) with the same t, x and y -- are dropped, the
   first in input order kept (its heading wins if the headings differ). Two rows of one track with
   the same t but different x or y are refused ("conflicting positions", naming scene, id and t).
4. Gaps: where two consecutive samples of a track are more than max_gap_s apart (strictly), the
   track is split into parts and each part is resampled on its own, so nothing is ever interpolated
   across a gap.
5. Each part gets the grid points inside its recorded span [t_first, t_last] (a point within 1e-9
   grid steps of the span's ends counts as inside, against rounding of t * rate_hz): x and y are linearly
   interpolated between the two samples around each point (np.interp semantics). heading, if
   present, is unwrapped along the part (steps taken the short way round, so 3.1 -> -3.1 passes
   through pi, not 0), interpolated, and wrapped back to (-pi, pi]. A part that covers no grid
   point (e.g. a single sample between two grid points) is dropped.
6. Bounded output: if the grid points of all parts would exceed MAX_UPSAMPLING (1000) per input
   row plus 1e7, the table is refused before they are allocated, naming the scene and id of the
   longest part (two samples a stray stamp apart with a max_gap_s as large as that, say).

Ids of split tracks: within a scene, the first surviving part of a track keeps the track's id;
every further surviving part gets a fresh id max_id + 1, max_id + 2, ... where max_id is the largest
id of that scene in the input, handed out in order of (original id, time). Fresh ids are larger
than every input id of the scene, so they never collide, and the result is deterministic (it only
depends on the set of input rows). `resampled.attrs["split_ids"]` maps {scene: {new id: original
id}} for the parts that were renumbered. A caller that resamples one scene in several pieces
(e.g. a streaming reader) must pass new_ids_from to keep fresh ids apart between the pieces:
max_id + 1 of one piece can be a real id of another.

summary(tracks) gives the numbers the command line prints (tracks, scenes, rows, duration, median
within-track step and the rate it implies) for a table before or after resampling.
"""
from __future__ import annotations

import math

import numpy as np
import pandas as pd

from data_prep.tracks import RAW_COLUMNS, TrackFileError, id_rule, integer_ids

EDGE_TOL = 1e-9  # grid points this close (in units of k) outside a part's span count as inside
MAX_UPSAMPLING = 1000  # resampling refuses to make more than this many rows per input row (+ the floor below)
MAX_UPSAMPLING_FLOOR = 10_000_000


def _wrap(a: np.ndarray) -> np.ndarray:
    """Angles -> (-pi, pi]."""
    return np.pi - np.mod(np.pi - a, 2.0 * np.pi)


def _float_col(df: pd.DataFrame, col: str, source: str) -> np.ndarray:
    values = pd.to_numeric(df[col], errors="coerce").to_numpy(dtype=np.float64)
    bad = ~np.isfinite(values)
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise TrackFileError(f"{source}: {int(bad.sum())} non-finite or non-numeric values in column '{col}' "
                             f"(first at data row {row + 1}: {str(df[col].iloc[row])!r})")
    return values


def _columns(tracks: pd.DataFrame, source: str):
    missing = [c for c in RAW_COLUMNS if c not in tracks.columns]
    if missing:
        raise TrackFileError(f"{source}: missing columns {missing} (need {list(RAW_COLUMNS)}, found {list(tracks.columns)})")
    if len(tracks) == 0:
        raise TrackFileError(f"{source}: no rows")
    scene = tracks["scene"].astype(str).to_numpy()
    t = _float_col(tracks, "t", source)
    x = _float_col(tracks, "x", source)
    y = _float_col(tracks, "y", source)
    ids, bad = integer_ids(tracks["id"])  # exact int64, even above 2**53
    if bad.any():
        row = int(np.flatnonzero(bad)[0])
        raise TrackFileError(f"{source}: column 'id' must hold integers ({id_rule(tracks['id'].iloc[row])}; "
                             f"data row {row + 1}: {str(tracks['id'].iloc[row])!r})")
    heading = _float_col(tracks, "heading", source) if "heading" in tracks.columns else None
    return scene, t, ids, x, y, heading


def _segment_ends(new_segment: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    starts = np.flatnonzero(new_segment)
    ends = np.r_[starts[1:], new_segment.size] - 1
    return starts, ends


def resample(tracks: pd.DataFrame, rate_hz: float, max_gap_s: float, source: str, *,
             new_ids_from: int | None = None) -> pd.DataFrame:
    """Every track on the grid t = k / rate_hz, split at gaps > max_gap_s (see the module docstring).

    new_ids_from: first fresh id for split parts in every scene, instead of the scene's max id + 1
    (for callers that resample a table in pieces and keep their own counter); it must exceed every
    id of a scene that has split parts (ValueError otherwise).
    """
    if not (isinstance(rate_hz, (int, float)) and math.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be a positive number, got {rate_hz!r}")
    if not (isinstance(max_gap_s, (int, float)) and max_gap_s > 0):
        raise ValueError(f"max_gap_s must be a positive number, got {max_gap_s!r}")
    scene, t, ids, x, y, heading = _columns(tracks, source)
    scene_code, scene_names = pd.factorize(scene, sort=True)  # codes follow the sorted names
    scene_names = np.asarray(scene_names, dtype=object)

    # 2. sort by (scene, id, t), stable
    order = np.lexsort((t, ids, scene_code))
    scene_code, ids, t, x, y = scene_code[order], ids[order], t[order], x[order], y[order]
    if heading is not None:
        heading = heading[order]
    same_track = np.r_[False, (scene_code[1:] == scene_code[:-1]) & (ids[1:] == ids[:-1])]

    # 3. duplicates
    same_t = same_track & np.r_[False, t[1:] == t[:-1]]
    if same_t.any():
        # compare each same-t row with the first row of its run of equal t (the one kept)
        run_start = np.maximum.accumulate(np.where(same_t, 0, np.arange(t.size)))
        conflict = same_t & ((x != x[run_start]) | (y != y[run_start]))
        if conflict.any():
            i = int(np.flatnonzero(conflict)[0])
            j = int(run_start[i])
            raise TrackFileError(
                f"{source}: conflicting positions for scene {scene_names[scene_code[i]]}, id {int(ids[i])} at "
                f"t={float(t[i])!r}: ({float(x[j])!r}, {float(y[j])!r}) and ({float(x[i])!r}, {float(y[i])!r}); "
                f"{int(conflict.sum())} such rows")
        keep = ~same_t
        scene_code, ids, t, x, y, same_track = (a[keep] for a in (scene_code, ids, t, x, y, same_track))
        if heading is not None:
            heading = heading[keep]

    # 4. split at gaps -> parts (contiguous in the sorted arrays)
    gap = same_track & np.r_[False, np.diff(t) > max_gap_s]
    new_part = ~same_track | gap
    p_start, p_end = _segment_ends(new_part)
    n_parts = p_start.size
    part_of_row = np.repeat(np.arange(n_parts), p_end - p_start + 1)

    # 5. grid points inside every part
    k_lo = np.ceil(t[p_start] * rate_hz - EDGE_TOL).astype(np.int64)
    k_hi = np.floor(t[p_end] * rate_hz + EDGE_TOL).astype(np.int64)
    n_k = np.maximum(k_hi - k_lo + 1, 0)
    alive = n_k > 0
    total = int(n_k.sum())
    if total > MAX_UPSAMPLING * t.size + MAX_UPSAMPLING_FLOOR:  # before anything of that size is allocated
        j = int(np.argmax(n_k))
        raise TrackFileError(
            f"{source}: resampling to {rate_hz:g} Hz would make {total:,} rows out of {t.size:,}: scene "
            f"{scene_names[scene_code[p_start[j]]]}, id {int(ids[p_start[j]])} alone spans t={float(t[p_start[j]])!r} .. "
            f"{float(t[p_end[j]])!r} ({int(n_k[j]):,} grid points from {int(p_end[j] - p_start[j] + 1)} samples, no gap "
            f"over max_gap_s={max_gap_s:g} s between them): a stray stamp, or a max_gap_s too large?")
    q_part = np.repeat(np.arange(n_parts), n_k)
    first_q = np.cumsum(n_k) - n_k
    k = k_lo[q_part] + (np.arange(total) - first_q[q_part])
    q = k / rate_hz

    # segment index of every query: number of samples of its part at or before q (exact, by sorting)
    key_part = np.r_[part_of_row, q_part]
    key_time = np.r_[t, q]
    is_query = np.r_[np.zeros(t.size, bool), np.ones(total, bool)]
    merged = np.lexsort((is_query, key_time, key_part))  # samples before queries at equal (part, time)
    samples_before = np.cumsum(~is_query[merged])
    pos = np.empty(merged.size, np.int64)
    pos[merged] = samples_before
    i0 = pos[t.size:] - 1  # last sample with time <= q (global row index)
    i0 = np.clip(i0, p_start[q_part], np.maximum(p_end[q_part] - 1, p_start[q_part]))
    i1 = np.minimum(i0 + 1, p_end[q_part])
    dt = t[i1] - t[i0]
    w = np.where(dt > 0, (q - t[i0]) / np.where(dt > 0, dt, 1.0), 0.0)
    w = np.clip(w, 0.0, 1.0)
    out_x = x[i0] + w * (x[i1] - x[i0])
    out_y = y[i0] + w * (y[i1] - y[i0])
    out_h = None
    if heading is not None:
        step = np.r_[0.0, np.diff(heading)]
        corr = _wrap(step) - step
        corr[new_part] = 0.0  # never unwrap across tracks or gaps
        csum = np.cumsum(corr)
        hu = heading + csum - np.repeat(csum[p_start], p_end - p_start + 1)
        out_h = _wrap(hu[i0] + w * (hu[i1] - hu[i0]))

    # ids: first surviving part of a track keeps its id, further ones get max_id(scene) + 1, + 2, ...
    part_scene = scene_code[p_start]
    part_id = ids[p_start]
    track_start = ~same_track[p_start]  # part begins a new (scene, id) track
    track_of_part = np.cumsum(track_start) - 1
    alive_before = np.cumsum(alive) - alive  # surviving parts before this one (global)
    track_first_part = np.flatnonzero(track_start)
    survivors_before_in_track = alive_before - alive_before[track_first_part[track_of_part]]
    renumber = alive & (survivors_before_in_track > 0)
    new_id = part_id.copy()
    split_ids = {}
    if renumber.any():
        max_id = np.full(scene_names.size, np.iinfo(np.int64).min)
        np.maximum.at(max_id, scene_code, ids)
        # rank of each renumbered part within its scene (parts are ordered by scene, id, time)
        r_scene = part_scene[renumber]
        rank = np.arange(r_scene.size) - np.searchsorted(r_scene, r_scene, side="left")
        if new_ids_from is None:
            fresh = max_id[r_scene] + 1 + rank
        else:
            if (max_id[r_scene] >= new_ids_from).any():
                s_bad = int(r_scene[np.argmax(max_id[r_scene] >= new_ids_from)])
                raise ValueError(f"new_ids_from={new_ids_from} does not exceed the ids of scene {scene_names[s_bad]} "
                                 f"(max {int(max_id[s_bad])})")
            fresh = int(new_ids_from) + rank
        new_id[renumber] = fresh
        for s, nid, oid in zip(r_scene, fresh, part_id[renumber]):
            split_ids.setdefault(str(scene_names[s]), {})[int(nid)] = int(oid)

    q_scene = part_scene[q_part]
    q_id = new_id[q_part]
    out_order = np.lexsort((q_id, k, q_scene))
    out = pd.DataFrame({
        "scene": scene_names[q_scene[out_order]],
        "t": k[out_order] / rate_hz,
        "id": q_id[out_order].astype(np.int64),
        "x": out_x[out_order],
        "y": out_y[out_order],
    })
    if out_h is not None:
        out["heading"] = out_h[out_order]
    out["scene"] = out["scene"].astype(str)
    out.attrs["split_ids"] = split_ids
    return out


def summary(tracks: pd.DataFrame) -> dict:
    """Counts and timing of a raw-track table (before or after resampling).

    n_tracks: distinct (scene, id); n_scenes; n_rows; duration_s: sum over scenes of (last t - first t);
    t_min, t_max: over the whole table; median_dt_s: median of the positive steps between consecutive
    samples of a track (None without any); rate_hz: 1 / median_dt_s (None without any).
    """
    scene = tracks["scene"].astype(str).to_numpy()
    t = pd.to_numeric(tracks["t"]).to_numpy(dtype=np.float64)
    ids = pd.to_numeric(tracks["id"]).to_numpy()
    if t.size == 0:
        return {"n_tracks": 0, "n_scenes": 0, "n_rows": 0, "duration_s": 0.0, "t_min": None, "t_max": None,
                "median_dt_s": None, "rate_hz": None}
    code, _ = pd.factorize(scene, sort=True)
    order = np.lexsort((t, ids, code))
    c, i, tt = code[order], ids[order], t[order]
    same = (c[1:] == c[:-1]) & (i[1:] == i[:-1])
    dt = np.diff(tt)[same]
    dt = dt[dt > 0]
    n_scenes = int(code.max()) + 1
    lo = np.full(n_scenes, np.inf)
    hi = np.full(n_scenes, -np.inf)
    np.minimum.at(lo, code, t)
    np.maximum.at(hi, code, t)
    median_dt = float(np.median(dt)) if dt.size else None
    return {
        "n_tracks": int(np.sum(np.r_[True, ~same])),
        "n_scenes": n_scenes,
        "n_rows": int(t.size),
        "duration_s": float(np.sum(hi - lo)),
        "t_min": float(t.min()),
        "t_max": float(t.max()),
        "median_dt_s": median_dt,
        "rate_hz": (1.0 / median_dt) if median_dt else None,
    }
