"""Raw-track table -> per-scene time grid -> context features -> agent-windows -> splits on disk.

Positions: a scene whose positions all lie within LOCAL_EXTENT_M (1 km) of (0, 0) is stored as it
is. Any other scene (UTM eastings and northings, say, where float32 is 0.5 m coarse) gets an origin,
the centre of its positions' bounding box rounded to whole metres, subtracted in float64 before
anything else (features, neighbours, noise, windows); the stored obs_xy and fut_xy are relative to
it, and meta["scene_origins"] holds it per scene ([x, y] [m], the order of meta["scenes"]): absolute
= stored + origin. Everything the network sees is relative to the present position, so it does not
change beyond float64 rounding; windows of scenes within 1 km of (0, 0) are bitwise those of before.

Memory: the frames x tracks grid of a scene is built whole only when it has at most GRID_CELLS
cells; otherwise in time chunks of at most GRID_CELLS cells (or one window's frames, if more),
each holding only the tracks present in its frames, consecutive chunks overlapping by the
t_obs + t_pred frames of one window (and one frame before it for the displacements). Frames where
nobody is present cost nothing, so a scene's memory is bounded by GRID_CELLS and its rows, not by
its time span or its number of tracks. The chunks give bitwise the windows of the whole grid --
clean and perturbed alike (context features per frame over the people present there, in id order;
labels from the scene's running sum of structure scores; perturbation noise drawn from the random
stream exactly as for the whole grid) -- in the same order (tests/test_grid_memory.py). With data.label_rule
"robust" (data_prep/label_rule.py) a window's label comes from its own future frames of the clean grid, which
every chunk holds whole.

Refused before anything is allocated (TrackFileError naming the source, the scene and the cause,
scene_rows): a scene spanning more than MAX_SCENE_SPAN_S (1e7 s: a stray stamp, named when a few
rows lie beyond the largest empty stretch, or stamps not in seconds); at most 10 rows (and 1 % of
the scene's) more than STRAY_GAP_S (1 h) from all the others (a stray stamp: it would also move the
edges of a time split); a scene whose tracks never have two rows within one window (stamps in
milliseconds, or tracks not resampled to the rate); more than MAX_PEOPLE_PER_FRAME (2000) people
in one frame (the context features compare every pair of them); besides rows off the rate grid and
two rows of one id on one step.
"""
from __future__ import annotations

import copy
import json
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from configs.schema import DataConfig
from data_prep import label_rule, noise, tensors
from data_prep.tracks import TrackFileError, validate_tracks
from export.robot import clustering, features, runtime

SPLITS = ("train", "val", "test")
KINDS = clustering.CONTEXT_CLASSES  # true scene kinds of simulated data: the context classes, in their order


GRID_CELLS = 1 << 19  # frames x tracks of one grid chunk (~200 B a cell at its peak, default config: ~100 MiB)
MAX_SCENE_SPAN_S = 1e7  # [s] a scene longer than this (116 days) is refused: a stray stamp, or not seconds
MAX_PEOPLE_PER_FRAME = 2000  # people present in one frame; the context features hold every pair (~200 MiB at 2000)
LOCAL_EXTENT_M = 1000.0  # [m] scenes within this of (0, 0) keep origin (0, 0) (float32: <= 61 um)
NOISE_BLOCK = 1 << 20  # random values drawn at a time by the chunked perturbation noise
MAX_WHOLE_CELLS = 1 << 23  # scene_grid (a whole grid, data_prep/standard.py) refuses more cells (~1.6 GiB with features)
STRAY_GAP_S = 3600.0  # [s] a few rows this far from all the others of their scene are refused as stray stamps


def scene_origin(x, y) -> tuple:
    """(ox, oy) [m] float64 subtracted from a scene's positions: (0.0, 0.0) when every |x|, |y| <=
    LOCAL_EXTENT_M, else the centre of the bounding box of the positions rounded to whole metres."""
    x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
    if x.size == 0 or max(np.abs(x).max(), np.abs(y).max()) <= LOCAL_EXTENT_M:
        return 0.0, 0.0
    return float(np.round(0.5 * (x.min() + x.max()))), float(np.round(0.5 * (y.min() + y.max())))


@dataclass
class SceneRows:
    """One scene's rows on the rate grid, sorted by (frame, agent): what its grid (whole or in chunks) is built from."""

    name: str
    frame: np.ndarray  # (R,) int64 grid frame, 0 = the scene's first
    agent: np.ndarray  # (R,) int64 index into ids
    x: np.ndarray  # (R,) float64 [m], relative to origin
    y: np.ndarray
    ids: np.ndarray  # (A,) sorted unique ids
    k0: int  # grid step of frame 0 (t = (k0 + frame) / rate_hz)
    n_frames: int
    rate_hz: float
    origin: tuple  # (ox, oy) [m]
    first: np.ndarray  # (A,) sorted first frames of the agents (not by agent)
    last: np.ndarray  # (A,) sorted last frames

    @property
    def n_agents(self) -> int:
        return int(self.ids.shape[0])

    def alive(self, lo: int, hi: int) -> int:
        """Agents with a row in frames lo .. hi-1 at most (those whose lifetime meets them)."""
        return int(np.searchsorted(self.first, hi, side="left") - np.searchsorted(self.last, lo, side="left"))

    def grid(self, lo: int = 0, hi: int | None = None, noise=None):
        """(xy (F, A, 2) NaN where absent, mask (F, A), ids (A,), times (F,)) of frames lo .. hi-1 over the
        agents with a row there (in id order); noise (R, 2): added to the positions (a perturbed grid).
        The whole range gives export.robot.runtime.grid_from_tracks' arrays of the rows."""
        hi = self.n_frames if hi is None else hi
        r0, r1 = np.searchsorted(self.frame, [lo, hi], side="left")
        f = self.frame[r0:r1] - lo
        a = self.agent[r0:r1]
        agents = np.unique(a)
        la = np.searchsorted(agents, a)
        xy = np.full((hi - lo, agents.shape[0], 2), np.nan)
        mask = np.zeros((hi - lo, agents.shape[0]), dtype=bool)
        if noise is None:
            xy[f, la, 0] = self.x[r0:r1]
            xy[f, la, 1] = self.y[r0:r1]
        else:  # perturb_positions: xy + noise where present
            xy[f, la, 0] = self.x[r0:r1] + noise[r0:r1, 0]
            xy[f, la, 1] = self.y[r0:r1] + noise[r0:r1, 1]
        mask[f, la] = True
        return xy, mask, self.ids[agents], (self.k0 + lo + np.arange(hi - lo)) / self.rate_hz


def standing_rows(rows: SceneRows, fraction: float, rng: np.random.Generator):
    """(rows', ids (S,)): the scene with round(fraction * agents) of its people, chosen by rng, standing still --
    every row of such a person at one of its own positions (drawn by rng), the same frames present -- and the
    ids of those people. The others keep their tracks."""
    n = rows.n_agents
    pick = np.sort(rng.choice(n, size=int(round(fraction * n)), replace=False)) if n else np.zeros(0, np.int64)
    x, y = rows.x.copy(), rows.y.copy()
    for a in pick:
        r = np.flatnonzero(rows.agent == a)
        at = r[rng.integers(r.shape[0])]
        x[r], y[r] = rows.x[at], rows.y[at]
    return replace(rows, x=x, y=y), rows.ids[pick]


def _stray(frame, t, ids, rate_hz):
    """(message, gap [s]) about the rows beyond the largest empty stretch of a scene's frames (sorted), when
    they are few (at most 10 and 1 % of the rows: a stray stamp); else (None, gap)."""
    u = np.unique(frame)
    if u.shape[0] < 2:
        return None, 0.0
    gaps = np.diff(u)
    i = int(np.argmax(gaps))
    before = int(np.searchsorted(frame, u[i], side="right"))  # rows up to the gap
    n = frame.shape[0]
    if min(before, n - before) > max(1, min(10, n // 100)):
        return None, gaps[i] / rate_hz
    row, few = (before - 1, before) if before <= n - before else (before, n - before)
    what = f"the row at t={float(t[row])!r} (id {int(ids[row])})" if few == 1 else \
        f"{few} rows from t={float(t[row])!r} (id {int(ids[row])})"
    return (f"{what} {'lies' if few == 1 else 'lie'} {gaps[i] / rate_hz:.3g} s from the scene's {n - few} other rows: "
            f"a stray stamp?"), gaps[i] / rate_hz


def scene_rows(df: pd.DataFrame, rate_hz: float, source: str, window: int | None = None,
               shift: bool = True) -> SceneRows:
    """One scene's rows (a table of one scene on the rate grid) checked and sorted, positions relative to
    scene_origin (shift=False: as given, origin (0, 0)). TrackFileError "SOURCE: scene NAME: problem" for
    rows off the grid, two rows of one id on one step, a span over MAX_SCENE_SPAN_S, more than
    MAX_PEOPLE_PER_FRAME people in a frame and, with window = t_obs + t_pred, tracks that never have two
    rows within `window` steps; memory: a few arrays of the rows, nothing of the span or the tracks."""
    name = df["scene"].iloc[0]
    where = f"{source}: scene {name}"
    t = df["t"].to_numpy(np.float64)
    k_float = t * rate_hz
    k = np.round(k_float).astype(np.int64)
    off = np.abs(k_float - k)
    if off.size and (off > runtime.GRID_TOLERANCE).any():
        row = int(np.argmax(off))
        raise TrackFileError("{}: t={} is not on the {} Hz grid; resample the tracks to {} Hz first".format(
            where, t[row], rate_hz, rate_hz))
    raw_ids = df["id"].to_numpy()
    uid, agent = np.unique(raw_ids, return_inverse=True)
    agent = agent.reshape(-1).astype(np.int64)
    k0 = int(k.min())
    frame = k - k0
    order = np.lexsort((agent, frame))
    frame, agent, t, raw_ids = frame[order], agent[order], t[order], raw_ids[order]
    span_s = int(frame[-1]) / rate_hz
    stray, gap_s = _stray(frame, t, raw_ids, rate_hz) if span_s > STRAY_GAP_S else (None, 0.0)
    if span_s > MAX_SCENE_SPAN_S:
        raise TrackFileError(f"{where}: column 't' spans {span_s:.3g} s ({int(frame[-1]) + 1:.3g} frames at {rate_hz:g} Hz), "
                             f"more than any recording ({MAX_SCENE_SPAN_S:g} s): "
                             f"{stray or 'stamps not in seconds (milliseconds?)'}")
    if stray and gap_s > STRAY_GAP_S:
        raise TrackFileError(f"{where}: column 't': {stray}")
    same = (frame[1:] == frame[:-1]) & (agent[1:] == agent[:-1])
    if same.any():
        raise TrackFileError("{}: two rows of one id fall on the same {} Hz step".format(where, rate_hz))
    starts = np.flatnonzero(np.r_[True, frame[1:] != frame[:-1]])
    counts = np.diff(np.r_[starts, frame.shape[0]])
    if counts.max() > MAX_PEOPLE_PER_FRAME:
        i = int(np.argmax(counts))
        raise TrackFileError(f"{where}: {int(counts[i])} people at t={float(t[starts[i]])!r}, more than {MAX_PEOPLE_PER_FRAME} "
                             f"in one frame (the context features compare every pair of them); split the scene")
    by_agent = np.lexsort((frame, agent))
    fa, aa = frame[by_agent], agent[by_agent]
    steps = np.diff(fa)[aa[1:] == aa[:-1]]
    if window is not None and steps.size and steps.min() >= window:
        med = float(np.median(steps))
        raise TrackFileError(f"{where}: no track has two rows within {window} grid steps (median step {med:g} steps = "
                             f"{med / rate_hz:.3g} s at {rate_hz:g} Hz), so no window has one: stamps not in seconds "
                             f"(milliseconds?), or tracks not resampled to {rate_hz:g} Hz")
    new_track = np.r_[True, aa[1:] != aa[:-1]]
    first = fa[new_track]  # by agent index, each agent's first frame
    last = fa[np.r_[new_track[1:], True]]
    x = df["x"].to_numpy(np.float64)[order]
    y = df["y"].to_numpy(np.float64)[order]
    origin = scene_origin(x, y) if shift else (0.0, 0.0)
    if origin != (0.0, 0.0):
        x, y = x - origin[0], y - origin[1]
    return SceneRows(name, frame, agent, x, y, uid, k0, int(frame[-1]) + 1, float(rate_hz), origin,
                     np.sort(first), np.sort(last))


def scene_grid(df: pd.DataFrame, rate_hz: float, source: str):
    """One scene's tracks on the common grid, whole: (xy (F, A, 2) with NaN where absent, mask (F, A), ids (A,),
    times (F,)), positions as given (no origin; export.robot.runtime.grid_from_tracks' arrays). The checks of
    scene_rows, and a grid of more than MAX_WHOLE_CELLS cells is refused (prepare builds such a scene in chunks)."""
    rows = scene_rows(df, rate_hz, source, shift=False)
    cells = rows.n_frames * rows.n_agents
    if cells > MAX_WHOLE_CELLS:
        raise TrackFileError(f"{source}: scene {rows.name}: a whole grid of {rows.n_frames} frames x {rows.n_agents} "
                             f"tracks ({cells * 17 / 2**30:.3g} GiB for positions and mask alone) is too large")
    return rows.grid()


def scene_windows(xy, mask, ids, times, cfg: DataConfig, frame_lo: int = 0, frame_hi: int | None = None,
                  perturb=None):
    """All agent-windows of one scene whose frames lie in [frame_lo, frame_hi), from its whole grid.

    A window starting at frame s observes frames s .. s+T_obs-1 and predicts the next T_pred.
    An agent enters a window if it is present at the present frame s+T_obs-1, has at least
    cfg.min_obs observed steps and at least one known future step (on the clean tracks).
    perturb (data_prep.noise.Perturbation): observed positions, context features and neighbours come
    from the perturbed grid and then lose steps of their history; futures and labels stay clean.
    (prepare builds a large scene in chunks instead: scene_block_windows, the same windows.)
    """
    n_frames = xy.shape[0]
    frame_hi = n_frames if frame_hi is None else frame_hi
    t_obs, t_pred = cfg.t_obs, cfg.t_pred
    dt = 1.0 / cfg.rate_hz
    oxy = xy if perturb is None else perturb.positions(xy, mask, cfg.rate_hz)  # what the tracker reports
    feats = features.grid_features(oxy, mask, dt, **_clustering(cfg))  # (F, A, n_features)
    starts = np.arange(frame_lo, frame_hi - (t_obs + t_pred) + 1, max(cfg.stride, 1))
    score_diff = n_people = None  # label rule "robust": _cut_windows labels each window from its future frames
    if _label_rule(cfg) == "thesis":
        score_sum, score_n = features.structure_scores(xy, mask, dt, **_clustering(cfg))  # (F,), (F,): the label, a target
        # window label: structure score of everyone present over the future frames
        csum = np.concatenate([[0.0], np.cumsum(score_sum)])
        cn = np.concatenate([[0], np.cumsum(score_n)])
        lo, hi = starts + t_obs, starts + t_obs + t_pred
        score_diff, n_people = csum[hi] - csum[lo], cn[hi] - cn[lo]
    w = _cut_windows(xy, oxy, mask, feats, ids, times, cfg, starts, score_diff, n_people)
    return w if perturb is None or w["label"].shape[0] == 0 else perturb.windows(w)


def _clustering(cfg: DataConfig) -> dict:
    return dict(eps=cfg.dbscan_eps, min_samples=cfg.dbscan_min_samples, vel_weight_s=cfg.cluster_vel_weight_s)


def _label_rule(cfg: DataConfig) -> str:
    """The config's label rule (data.label_rule), refused when unknown (a DataConfig built without validation)."""
    return label_rule.check_rule(cfg.label_rule)


def _cut_windows(xy, oxy, mask, feats, ids, times, cfg, starts, score_diff, n_people):
    """The windows at grid frames `starts` (S,) of one grid: clean xy, observed (perturbed) oxy, mask, the
    features of oxy (at least up to the last observed frame), and per start the sum of the structure scores
    (score_diff) and the people (n_people) over its future frames (the label of the rule "thesis"); both None:
    the rule "robust" on the window's future frames of xy (data_prep.label_rule.window_labels)."""
    t_obs, t_pred = cfg.t_obs, cfg.t_pred
    empty = _empty_windows(t_obs, t_pred, feats.shape[-1], cfg.k_neighbours)
    if starts.size == 0:
        return empty
    obs_f = starts[:, None] + np.arange(t_obs)  # (S, T_obs)
    fut_f = starts[:, None] + t_obs + np.arange(t_pred)  # (S, T_pred)
    obs_m = mask[obs_f]  # (S, T_obs, A)
    fut_m = mask[fut_f]  # (S, T_pred, A)
    keep = obs_m[:, -1] & (obs_m.sum(1) >= cfg.min_obs) & fut_m.any(1)  # (S, A)
    del obs_m, fut_m
    s_idx, a_idx = np.nonzero(keep)
    if s_idx.size == 0:
        return empty
    if score_diff is None:
        u = np.unique(s_idx)  # the starts that have a window
        score_u, label_u = label_rule.window_labels(xy, mask, fut_f[u], 1.0 / cfg.rate_hz)
        score, label = np.zeros(starts.shape[0]), np.full(starts.shape[0], -1, np.int64)
        score[u], label[u] = score_u, label_u
    else:
        score = np.where(n_people > 0, score_diff / np.maximum(n_people, 1), 0.0)
        label = np.where(n_people > 0, clustering.context_class(score), -1)
    o = obs_f[s_idx]  # (N, T_obs)
    p = fut_f[s_idx]
    a = a_idx[:, None]
    nbr, nbr_mask = window_neighbours(oxy, mask, feats, o[:, -1], a_idx, cfg.k_neighbours)
    scene_noise = features.scene_noise(oxy, mask, o[:, -1], t_obs)  # the scene's jitter at the present frame
    return {
        "obs_xy": np.nan_to_num(oxy[o, a]).astype(np.float32),
        "obs_mask": mask[o, a],
        "ctx": feats[o, a].astype(np.float32),
        "fut_xy": np.nan_to_num(xy[p, a]).astype(np.float32),
        "fut_mask": mask[p, a],
        "nbr": nbr,
        "nbr_mask": nbr_mask,
        "scene_noise": scene_noise,
        "label": label[s_idx].astype(np.int32),
        "label_score": score[s_idx].astype(np.float32),
        "agent_id": ids[a_idx].astype(np.int64),
        "t_last": times[starts[s_idx] + t_obs - 1].astype(np.float64),
    }


def _chunks(v, lead: int, span: int, rows: SceneRows, cells: int) -> list:
    """[(i0, i1)]: the sorted grid frames v cut into consecutive runs whose grid, frames
    max(v[i0] - lead, 0) .. v[i1-1] + span - 1 over the agents alive there, has at most `cells` cells
    (a run of one frame whatever its size)."""
    def cost(i0, i1):
        lo, hi = max(int(v[i0]) - lead, 0), min(int(v[i1 - 1]) + span, rows.n_frames)
        return (hi - lo) * rows.alive(lo, hi)

    out, i0, n = [], 0, int(v.shape[0])
    while i0 < n:
        ok, step = i0 + 1, 1  # ok: a run end within budget; bad: one beyond it (or n + 1)
        while ok + step <= n and cost(i0, ok + step) <= cells:
            ok, step = ok + step, 2 * step
        bad = min(ok + step, n + 1)
        while bad - ok > 1:
            mid = (ok + bad) // 2
            ok, bad = (mid, bad) if cost(i0, mid) <= cells else (ok, mid)
        out.append((i0, ok))
        i0 = ok
    return out


def _scene_scores(rows: SceneRows, cfg: DataConfig, cells: int):
    """(frames (U,) with someone present, csum (U+1,), cn (U+1,)): the running sums of the clean grid's
    structure scores and people over those frames, in chunks; the sums up to grid frame j are
    csum[searchsorted(frames, j)] -- bitwise the whole grid's cumulative sums (empty frames add 0).
    csum and cn are None with the label rule "robust" (it does not use them)."""
    occ = np.unique(rows.frame)
    if _label_rule(cfg) != "thesis":
        return occ, None, None
    ss = np.zeros(occ.shape[0], np.float64)
    nn = np.zeros(occ.shape[0], np.int64)
    for i0, i1 in _chunks(occ, 1, 1, rows, cells):
        lo, hi = max(int(occ[i0]) - 1, 0), int(occ[i1 - 1]) + 1  # one frame before: the displacements
        xy, mask, _, _ = rows.grid(lo, hi)
        s, n = features.structure_scores(xy, mask, 1.0 / cfg.rate_hz, **_clustering(cfg))
        ss[i0:i1], nn[i0:i1] = s[occ[i0:i1] - lo], n[occ[i0:i1] - lo]
    return occ, np.concatenate([[0.0], np.cumsum(ss)]), np.concatenate([[0], np.cumsum(nn)])


def _row_noise(perturb, rows: SceneRows, rate_hz: float):
    """(R, 2) the stage-1 noise that data_prep.noise.position_noise draws for the scene's whole (F, A) grid,
    at the scene's rows (None without position noise): drawn from perturb.rng in blocks of frames, in the
    same order, so the values and the stream's state afterwards are those of the whole grid."""
    level, rng = perturb.level, perturb.rng
    n_frames, n_agents = rows.n_frames, rows.n_agents
    white, ar = level.white_sigma_m > 0, level.ar_sigma_m > 0 and n_frames > 0
    if not (white or ar):
        return None
    out = np.zeros((rows.frame.shape[0], 2))
    block = max(1, NOISE_BLOCK // max(2 * n_agents, 1))
    blocks = [(f0, min(f0 + block, n_frames)) for f0 in range(0, n_frames, block)]
    if white:  # position_noise: out += normal(0, white, (F, A, 2)), then the AR(1) draws
        src = copy.deepcopy(rng) if ar else rng
        for f0, f1 in blocks:
            z = src.normal(0.0, level.white_sigma_m, (f1 - f0, n_agents, 2))
            r0, r1 = np.searchsorted(rows.frame, [f0, f1])
            out[r0:r1] += z[rows.frame[r0:r1] - f0, rows.agent[r0:r1]]
        if ar:
            for f0, f1 in blocks:  # the stream past the white noise
                rng.normal(0.0, level.white_sigma_m, (f1 - f0, n_agents, 2))
    if ar:
        phi = float(np.exp(-1.0 / (rate_hz * level.ar_tau_s)))
        innov = level.ar_sigma_m * np.sqrt(1.0 - phi * phi)
        e = None
        for f0, f1 in blocks:
            w = rng.normal(0.0, 1.0, (f1 - f0, n_agents, 2))
            cut = np.searchsorted(rows.frame, np.arange(f0, f1 + 1))
            for i in range(f1 - f0):
                e = level.ar_sigma_m * w[i] if f0 + i == 0 else phi * e + innov * w[i]
                if cut[i + 1] > cut[i]:
                    out[cut[i]:cut[i + 1]] += e[rows.agent[cut[i]:cut[i + 1]]]
    return out


def _chunked_windows(rows: SceneRows, scores, cfg: DataConfig, frame_lo: int, frame_hi: int, perturb, cells: int):
    """scene_windows(*rows.grid(), cfg, frame_lo, frame_hi, perturb), bitwise, from grid chunks of at most
    `cells` cells (scores: _scene_scores(rows, ...))."""
    t_obs, t_pred = cfg.t_obs, cfg.t_pred
    span = t_obs + t_pred
    dt = 1.0 / cfg.rate_hz
    occ, csum, cn = scores
    cand = occ - (t_obs - 1)  # starts whose present frame has someone: the others have no window
    starts = cand[(cand >= frame_lo) & (cand <= frame_hi - span) & ((cand - frame_lo) % max(cfg.stride, 1) == 0)]
    noise = None if perturb is None else _row_noise(perturb, rows, cfg.rate_hz)
    parts = []
    for i0, i1 in _chunks(starts, 1, span, rows, cells):
        s = starts[i0:i1]
        lo, hi = max(int(s[0]) - 1, 0), int(s[-1]) + span  # one frame before the first: its displacements
        xy, mask, ids, times = rows.grid(lo, hi)
        oxy = xy if noise is None else rows.grid(lo, hi, noise)[0]
        n_obs = int(s[-1]) + t_obs - lo  # features up to the last observed frame
        feats = features.grid_features(oxy[:n_obs], mask[:n_obs], dt, **_clustering(cfg), from_frame=int(s[0]) - lo)
        j_lo, j_hi = np.searchsorted(occ, s + t_obs), np.searchsorted(occ, s + span)
        thesis = csum is not None
        w = _cut_windows(xy, oxy, mask, feats, ids, times, cfg, s - lo, csum[j_hi] - csum[j_lo] if thesis else None,
                         cn[j_hi] - cn[j_lo] if thesis else None)
        del xy, oxy, mask, feats
        if w["label"].shape[0]:
            parts.append(w)
    if not parts:
        return _empty_windows(t_obs, t_pred, len(features.FEATURE_NAMES), cfg.k_neighbours)
    w = parts[0] if len(parts) == 1 else {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
    return w if perturb is None else perturb.windows(w)


def scene_block_windows(rows: SceneRows, cfg: DataConfig, blocks, perturbations=lambda split: [None],
                        cells: int | None = None) -> list:
    """[(split, windows)] of one scene (scene_rows) for every block (split, frame_lo, frame_hi) and every
    entry of perturbations(split) (None: clean), in that order: scene_windows on the whole grid when it
    has at most `cells` (GRID_CELLS) cells, else the same windows from chunks (_chunked_windows)."""
    cells = GRID_CELLS if cells is None else cells
    whole = rows.n_frames * rows.n_agents <= cells
    grid = rows.grid() if whole else None
    scores = None if whole else _scene_scores(rows, cfg, cells)
    out = []
    for split, lo, hi in blocks:
        for perturb in perturbations(split):
            if whole:
                w = scene_windows(*grid, cfg, lo, hi, perturb)
            else:
                w = _chunked_windows(rows, scores, cfg, lo, hi, perturb, cells)
            out.append((split, w))
    return out


def window_neighbours(xy, mask, feats, frame_N, agent_N, k):
    """(nbr (N, k, 4) float32, nbr_mask (N, k)) of agent_N at grid frame frame_N: export.robot.runtime.neighbours
    on each frame, with the frame's backward displacements (feats' dx, dy) -- what the robot computes."""
    n = frame_N.shape[0]
    nbr = np.zeros((n, k, 4), np.float32)
    nbr_mask = np.zeros((n, k), bool)
    if n == 0 or k == 0:
        return nbr, nbr_mask
    order = np.argsort(frame_N, kind="stable")
    frames, starts = np.unique(frame_N[order], return_index=True)
    for f, rows in zip(frames, np.split(order, starts[1:])):
        v, vm = runtime.neighbours(np.nan_to_num(xy[f]), mask[f], feats[f, :, 0:2], agent_N[rows], k)
        nbr[rows], nbr_mask[rows] = v, vm
    return nbr, nbr_mask


def _empty_windows(t_obs, t_pred, n_feat, k=0):
    return {
        "obs_xy": np.zeros((0, t_obs, 2), np.float32),
        "obs_mask": np.zeros((0, t_obs), bool),
        "ctx": np.zeros((0, t_obs, n_feat), np.float32),
        "fut_xy": np.zeros((0, t_pred, 2), np.float32),
        "fut_mask": np.zeros((0, t_pred), bool),
        "nbr": np.zeros((0, k, 4), np.float32),
        "nbr_mask": np.zeros((0, k), bool),
        "scene_noise": np.zeros((0, 2), np.float32),
        "label": np.zeros((0,), np.int32),
        "label_score": np.zeros((0,), np.float32),
        "agent_id": np.zeros((0,), np.int64),
        "t_last": np.zeros((0,), np.float64),
    }


def split_scenes(scenes, kinds: dict, fractions, seed: int) -> dict:
    """Scene -> split, stratified by true kind (one group when kinds are unknown); seeded."""
    rng = np.random.default_rng(seed)
    groups = {}
    for s in sorted(scenes):
        groups.setdefault(kinds.get(s, "unknown"), []).append(s)
    out = {}
    for _, members in sorted(groups.items()):
        members = [members[i] for i in rng.permutation(len(members))]
        n = len(members)
        n_val = int(round(n * fractions[1]))
        n_test = int(round(n * fractions[2]))
        n_train = n - n_val - n_test
        for i, s in enumerate(members):
            out[s] = "train" if i < n_train else ("val" if i < n_train + n_val else "test")
    return out


def split_meta(cfg: DataConfig, source: str, split: str, scenes, split_by: str, origins=None) -> dict:
    """The metadata of one prepared split; origins ({scene: (ox, oy)} or a list in the order of scenes):
    "scene_origins", the [x, y] [m] each scene's stored positions are relative to (module docstring)."""
    meta = {
        "rate_hz": cfg.rate_hz,
        "t_obs": cfg.t_obs,
        "t_pred": cfg.t_pred,
        "k_neighbours": cfg.k_neighbours,
        "feature_names": list(features.FEATURE_NAMES),
        "context_classes": list(clustering.CONTEXT_CLASSES),
        "kinds": list(KINDS),
        "scenes": list(scenes),
        "source": source,
        "split": split,
        "split_by": split_by,
        "window_mode": "train",
        "prep": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
    }
    if origins is not None:
        listed = [origins[s] for s in scenes] if isinstance(origins, dict) else list(origins)
        meta["scene_origins"] = [[float(o[0]), float(o[1])] for o in listed]
    return meta


def with_noise_meta(splits: dict, noise_cfg) -> dict:
    """Record the augmentation (configs.schema.NoiseConfig) in every split's metadata."""
    if noise_cfg is None or not noise_cfg.copies:
        return splits
    info = dict(vars(noise_cfg), splits=list(AUGMENTED_SPLITS))
    return {s: (a, dict(m, noise_augmentation=info)) for s, (a, m) in splits.items()}


def _concat(parts: list, cfg: DataConfig, source: str, split: str) -> dict:
    if not parts:
        raise TrackFileError(f"{source}: split '{split}' has no scenes")
    arrays = {k: np.concatenate([w[k] for w in parts]) for k in parts[0]}
    if arrays["label"].shape[0] == 0:
        raise TrackFileError(
            f"{source}: split '{split}' has no agent-window of {cfg.t_obs}+{cfg.t_pred} steps at {cfg.rate_hz} Hz"
        )
    return arrays


AUGMENTED_SPLITS = ("train", "val")  # the splits noise augmentation adds perturbed replicas to


def augment_replicas(noise_cfg):
    """replicas(split, scene) for _scene_blocks: the clean windows (in train and val with
    noise_cfg.clean_short_history of them cut short, data_prep.noise.clean_copy), plus noise_cfg.copies
    perturbed replicas (data_prep.noise.augmentation) in the train and val splits; None when augmentation
    is off."""
    copies = noise_cfg.copies if noise_cfg is not None else 0
    if not copies:
        return None

    def replicas(split, scene):
        if split not in AUGMENTED_SPLITS:
            return [None]
        return [noise.clean_copy(noise_cfg, scene)] + [noise.augmentation(noise_cfg, r, scene)
                                                        for r in range(1, copies + 1)]

    return replicas


def augment_standing(noise_cfg):
    """standing(split, scene) for _scene_blocks: (fraction, pick stream, Perturbation) of the scene's standing
    replica (data_prep.noise.standing_replica) in the train and val splits, else None; None when it is off."""
    if noise_cfg is None or noise_cfg.standing <= 0 or not noise_cfg.copies:
        return None

    def standing(split, scene):
        if split not in AUGMENTED_SPLITS:
            return None
        return (noise_cfg.standing,) + noise.standing_replica(noise_cfg, scene)

    return standing


def _standing_windows(rows: SceneRows, cfg: DataConfig, blocks, specs: dict) -> list:
    """[(split, windows)] of the standing people of a scene's standing replica (standing_rows, built once) in the
    blocks of the splits of specs {split: (fraction, pick stream, Perturbation)} (the same fraction and picks in
    every split: augment_standing)."""
    fraction, pick, _ = next(iter(specs.values()))
    still, ids = standing_rows(rows, fraction, pick)
    found = scene_block_windows(still, cfg, [b for b in blocks if b[0] in specs], lambda split: [specs[split][2]])
    return [(split, {k: v[np.isin(w["agent_id"], ids)] for k, v in w.items()}) for split, w in found]


def _scene_blocks(tracks, cfg, source, progress, blocks_of, replicas=None, scene_offset: int = 0, only=None,
                  standing=None):
    """Windows of every scene: ({split: [window dicts]}, sorted scene names, {scene: origin});
    blocks_of(name, n_frames) -> [(split, lo, hi)].

    replicas(split, scene_offset + scene index) -> [Perturbation or None, ...]: one set of windows per
    entry (None: clean); default: the clean windows once. only: the splits to build (default all).
    standing(split, scene_offset + scene index) -> None or (fraction, pick stream, Perturbation)
    (augment_standing): after them, the windows of the people standing in the scene's standing replica."""
    parts = {s: [] for s in SPLITS}
    origins = {}
    scenes = sorted(tracks["scene"].unique())
    groups = tracks.groupby("scene", sort=True)
    for si, (name, df) in enumerate(tqdm(groups, total=len(scenes), desc="prepare", unit="scene", disable=not progress,
                                         leave=False)):
        blocks = [b for b in blocks_of(name, None) if only is None or b[0] in only]
        if not blocks:
            continue
        rows = scene_rows(df, cfg.rate_hz, source, cfg.t_obs + cfg.t_pred)
        origins[name] = rows.origin
        blocks = [b for b in blocks_of(name, rows.n_frames) if only is None or b[0] in only]

        def perturbations(split, si=si):
            return [None] if replicas is None else replicas(split, scene_offset + si)

        found = scene_block_windows(rows, cfg, blocks, perturbations)
        specs = {} if standing is None else {split: standing(split, scene_offset + si)
                                             for split in dict.fromkeys(b[0] for b in blocks)}
        specs = {split: spec for split, spec in specs.items() if spec is not None}
        if specs:
            found += _standing_windows(rows, cfg, blocks, specs)
        for split, w in found:
            w["scene"] = np.full(w["label"].shape[0], si, np.int32)
            parts[split].append(w)
    return parts, scenes, origins


def split_blocks(tracks: pd.DataFrame, cfg: DataConfig, kinds: dict):
    """(blocks_of(name, n_frames) -> [(split, lo, hi)], by_time) of prepare()'s split rule.

    Scenes are assigned whole to train / val / test (stratified by kind). If that leaves a split
    empty (e.g. one long recording), every scene is instead cut in time into three consecutive
    blocks by the same fractions, and windows never straddle two blocks. n_frames None: the splits only."""
    assign = split_scenes(sorted(tracks["scene"].unique()), kinds, cfg.split, cfg.seed)
    by_time = len(set(assign.values())) < 3

    def blocks_of(name, n_frames):
        if not by_time:
            return [(assign[name], 0, n_frames)]
        if n_frames is None:
            return [(split, 0, 0) for split in SPLITS]
        edges = np.round(np.cumsum([0.0, *cfg.split]) / sum(cfg.split) * n_frames).astype(int)
        return [(split, edges[i], edges[i + 1]) for i, split in enumerate(SPLITS)]

    return blocks_of, by_time


def prepare(tracks: pd.DataFrame, cfg: DataConfig, source: str, kinds: dict | None = None,
            progress: bool = False, noise_cfg=None) -> dict:
    """Build every split: {split: (arrays, meta)} (split rule: split_blocks); with noise_cfg.copies > 0
    train and val also hold perturbed replicas (augment_replicas)."""
    tracks = validate_tracks(tracks, source)
    kinds = kinds or {}
    blocks_of, by_time = split_blocks(tracks, cfg, kinds)
    parts, scenes, origins = _scene_blocks(tracks, cfg, source, progress, blocks_of, augment_replicas(noise_cfg),
                                           standing=augment_standing(noise_cfg))
    out = {}
    for split in SPLITS:
        arrays = _concat(parts[split], cfg, source, split)
        arrays["kind"] = np.array([KINDS.index(kinds[scenes[i]]) if scenes[i] in kinds else -1 for i in arrays["scene"]],
                                  np.int32)
        out[split] = (arrays, split_meta(cfg, source, split, scenes, "time" if by_time else "scene", origins))
    return with_noise_meta(out, noise_cfg)


def perturbed_split(tracks: pd.DataFrame, cfg: DataConfig, split: str, perturbation_of, source: str = "tracks",
                    kinds: dict | None = None) -> dict:
    """The windows of one split of prepare() (same split rule, same windows and order) with every scene
    perturbed by perturbation_of(scene index) (a data_prep.noise.Perturbation); futures stay clean."""
    tracks = validate_tracks(tracks, source)
    blocks_of, _ = split_blocks(tracks, cfg, kinds or {})
    parts, _, _ = _scene_blocks(tracks, cfg, source, False, blocks_of, lambda sp, si: [perturbation_of(si)],
                                only=(split,))
    return _concat(parts[split], cfg, source, split)


def perturbed_presplit(tracks: pd.DataFrame, cfg: DataConfig, split: str, perturbation_of, source: str = "tracks"):
    """prepare_presplit()'s windows of one split's tracks (every scene whole), perturbed as perturbed_split."""
    tracks = validate_tracks(tracks, source)
    parts, _, _ = _scene_blocks(tracks, cfg, source, False, lambda name, n: [(split, 0, n)],
                                lambda sp, si: [perturbation_of(si)])
    return _concat(parts[split], cfg, source, split)


def prepare_presplit(tracks_by_split: dict, cfg: DataConfig, source: str, progress: bool = False,
                     noise_cfg=None) -> dict:
    """Like prepare(), for data that comes already split (e.g. the ETH/UCY leave-one-out folders)."""
    out = {}
    for i, split in enumerate(s for s in SPLITS if s in tracks_by_split):
        tracks = validate_tracks(tracks_by_split[split], f"{source} [{split}]")
        parts, scenes, origins = _scene_blocks(tracks, cfg, source, progress,
                                               lambda name, n, split=split: [(split, 0, n)],
                                               augment_replicas(noise_cfg), scene_offset=1000 * i,
                                               standing=augment_standing(noise_cfg))
        arrays = _concat(parts[split], cfg, source, split)
        arrays["kind"] = np.full(arrays["label"].shape[0], -1, np.int32)
        out[split] = (arrays, split_meta(cfg, source, split, scenes, "given", origins))
    return with_noise_meta(out, noise_cfg)


def write_prepared(out_dir: str | Path, splits: dict) -> dict:
    """Write {split}.npz for every split into out_dir, all or nothing; returns {split: path}.

    The splits are written into a temporary folder beside out_dir and moved in when all are written
    (export.files.output_folder): a new out_dir is that folder renamed; in an existing one each {split}.npz is
    replaced (atomically) and its other files stay. A split that fails its checks, out_dir being a file, no
    permission or a full disk leave nothing (OutputError naming out_dir and the cause)."""
    from export.files import output_folder

    out_dir = Path(out_dir)
    paths = {split: out_dir / f"{split}.npz" for split in splits}
    with output_folder(out_dir) as tmp:
        for split, (arrays, meta) in splits.items():
            tensors.save(tmp / paths[split].name, arrays, meta, name=paths[split])
    return paths


def load_prepared(data_dir: str | Path) -> dict:
    """{split: (arrays, meta)} from a prepared dir; all splits must agree on rate, horizons and features."""
    data_dir = Path(data_dir)
    if data_dir.exists() and not data_dir.is_dir():
        raise tensors.TensorFileError(f"{data_dir}: a file, not a folder of {{train,val,test}}.npz")
    out = {s: tensors.load(data_dir / f"{s}.npz") for s in SPLITS}
    ref = out["train"][1]
    for split, (_, meta) in out.items():
        for key in ("rate_hz", "t_obs", "t_pred", "k_neighbours", "feature_names"):
            if meta[key] != ref[key]:
                raise tensors.TensorFileError(f"{data_dir / (split + '.npz')}: {key}={meta[key]} differs from train's {ref[key]}")
    return out


def summary(splits: dict) -> str:
    """One line per split: windows, agents, scenes, label counts."""
    lines = []
    for split, (a, meta) in splits.items():
        counts = np.bincount(a["label"][a["label"] >= 0], minlength=3)
        labels = ", ".join(f"{c} {n}" for c, n in zip(meta["context_classes"], counts))
        agents = len(np.unique(a["scene"].astype(np.int64) * (1 << 40) + a["agent_id"]))
        lines.append(
            f"{split:5s}: {a['label'].shape[0]:6d} agent-windows of {agents} agents in {len(np.unique(a['scene']))} scenes, "
            f"labels: {labels}"
        )
    return "\n".join(lines)


def kinds_to_json(kinds: dict) -> str:
    return json.dumps(kinds, indent=1, sort_keys=True)
