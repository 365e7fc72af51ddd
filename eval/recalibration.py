"""Recalibrated prediction regions: the levels at which a model's own regions hold the nominal fraction of true
positions, from the ranks of true positions that are already known (Kuleshov et al., 2018, "Accurate
uncertainties for deep learning using calibrated regression", done per horizon step and, online, as the outcomes
arrive).

A true position's rank r (eval/uncertainty.py, coverage_per_agent(ranks=True)) is the predicted probability of
the smallest region {x: p(x) >= p(true position)} that holds it; the alpha region holds the position exactly when
r <= alpha, and a calibrated model's ranks are uniform. If a model's ranks are not uniform but are the same
distribution F from one window to the next, its F^-1(alpha) region holds a fraction alpha: that level is its
recalibrated alpha. Recalibration changes which of the model's regions is reported at each nominal level (their
shapes stay the model's), never the trajectories or the density.

Two estimates of F, per horizon step:

  on val      the ranks of the validation windows (the model's training scenes): fixed before the test windows
              are seen, the offline recalibration.
  online      the same prior, worth PRIOR_WINDOWS windows, pooled with the latest HISTORY ranks of this scene's
              earlier windows whose outcome is already known when the window is predicted (step t of a window
              predicted at time s is known from s + t / rate on: a robot sees where the person went), and the
              quantile asked of them moved by adaptive conformal inference (GAMMA; levels_online). Nothing of a
              window's own future or of any later outcome is used, so it is what a robot that keeps its
              predictions and compares them with its tracks can do; windows are scored in the order of their
              clock, scenes one after the other. The three settings were chosen on val streams (eval/recal_select.py:
              each val recording a new scene); before, they were 100 windows, every rank, no ACI.

Written here with numpy: the recalibration is a weighted quantile per step and time; no library has the
delayed-outcome online variant. The robot runs the same estimate on its own tracks (export/robot/recalibrate.py).
"""
from __future__ import annotations

import numpy as np

from eval.uncertainty import AREA_GRID
# one definition with the robot's online recalibration (export/robot/recalibrate.py): the online estimate's settings
# PRIOR_WINDOWS (the val prior's weight in windows of the scene per step), HISTORY and GAMMA (chosen on val streams)
from export.robot.recalibrate import GAMMA, HISTORY, PRIOR_WINDOWS, SNAP_S, nested, weighted_quantiles

PRIOR_POINTS = 256  # the prior's rank distribution kept as this many quantiles


def prior_points(ranks, mask) -> np.ndarray:
    """(PRIOR_POINTS, P): the validation ranks' quantiles per step (at the midpoints of PRIOR_POINTS equal shares),
    NaN where a step has no valid rank."""
    r, m = np.asarray(ranks, np.float64), np.asarray(mask, bool)
    q = (np.arange(PRIOR_POINTS) + 0.5) / PRIOR_POINTS
    out = np.full((PRIOR_POINTS, r.shape[1]), np.nan)
    for t in range(r.shape[1]):
        if m[:, t].any():
            out[:, t] = np.quantile(r[m[:, t], t], q)
    return out


def levels_on_val(prior, levels, n: int) -> np.ndarray:
    """(n, P, L): every window's recalibrated levels from the val prior alone (prior_points; nominal where NaN)."""
    lv = np.asarray(levels, np.float64)
    out = np.empty((prior.shape[1], len(lv)))
    for t in range(prior.shape[1]):
        ok = np.isfinite(prior[:, t])
        out[t] = weighted_quantiles(prior[ok, t], np.ones(ok.sum()), lv) if ok.any() else lv
    return np.broadcast_to(out, (n,) + out.shape).copy()


def levels_online(ranks, mask, clock, rate_hz: float, levels, prior=None, prior_windows: float = PRIOR_WINDOWS,
                  history: int | None = HISTORY, gamma: float = GAMMA) -> np.ndarray:
    """(N, P, L): each window's recalibrated levels from the prior (prior_points, worth prior_windows windows; None:
    none) and the ranks known at its clock: step t (0-based) of window j is known from clock_j + (t + 1) / rate_hz
    on (to SNAP_S, float rounding; clock [s], (N,); windows with the same clock are predicted together and see the
    same outcomes). Where nothing is known yet, the prior's levels; with no prior either, the nominal ones.

    history: only the latest `history` known ranks of a step count (in the order they became known; None: all; the
    default HISTORY is the robot's ring). gamma > 0: adaptive conformal inference (Gibbs and Candes,
    2021) on top: the quantile asked of the pooled ranks at nominal level a is a_q, starting at a, and at each clock
    the outcomes that became known since the last one move it by gamma * (a - their share covered), covered = a rank
    <= the level its window was given (so the share covered goes to a even where the ranks drift; clipped to [0, 1]).
    The levels are kept nested (recalibrate.nested: a higher nominal level never gets a smaller level). One step per
    clock and not per outcome: a crowd's outcomes come in bursts of correlated people (UNIV: 26
    windows a clock), and a step per outcome swung UNIV's 90 % level between 0.89 and 1.0 (a quarter of its windows
    at >= 0.99, regions of nearly everything)."""
    r, m = np.asarray(ranks, np.float64), np.asarray(mask, bool)
    clock, lv = np.asarray(clock, np.float64), np.asarray(levels, np.float64)
    n, p = r.shape
    out = np.empty((n, p, len(lv)))
    times, inverse = np.unique(clock, return_inverse=True)
    by_time = np.argsort(inverse, kind="stable")  # the windows of each distinct clock: by_time[bounds[i]:bounds[i + 1]]
    bounds = np.searchsorted(inverse[by_time], np.arange(len(times) + 1))
    for t in range(p):
        pv = prior[:, t] if prior is not None else np.zeros(0)
        pv = pv[np.isfinite(pv)]
        pw = np.full(len(pv), prior_windows / max(len(pv), 1))
        known = np.flatnonzero(m[:, t])
        at = clock[known] + (t + 1) / rate_hz
        order = np.argsort(at, kind="stable")
        at, vals, wins = at[order], r[known[order], t], known[order]
        counts = np.searchsorted(at, times + SNAP_S, side="right")  # outcomes known at each distinct clock
        q, last, level = lv.copy(), None, None
        for i, c in enumerate(counts):
            if c != last:
                if gamma > 0 and last is not None:  # the outcomes that became known since the last clock
                    covered = vals[last:c, None] <= out[wins[last:c], t]
                    q = np.clip(q + gamma * (lv - covered.mean(axis=0)), 0.0, 1.0)
                lo = 0 if history is None else max(c - int(history), 0)
                if c == 0 and len(pv) == 0:
                    level = q.copy()
                else:
                    level = weighted_quantiles(np.concatenate([pv, vals[lo:c]]),
                                               np.concatenate([pw, np.ones(c - lo)]), q)
                level = nested(level, lv)  # ACI can move a lower level's quantile past a higher one's
                last = c
            out[by_time[bounds[i]:bounds[i + 1]], t] = level
    return out


def areas_at(area_grid, grid, levels) -> np.ndarray:
    """(N, P, L) the region's area at each window-step's levels (N, P, L), linear between the levels of `grid`
    (uncertainty.AREA_GRID) where area_grid (N, P, G) holds them, from 0 at level 0; above the grid's last level its
    area (an underestimate there)."""
    g = np.concatenate([[0.0], np.asarray(grid, np.float64)])
    a = np.concatenate([np.zeros(area_grid.shape[:2] + (1,)), np.asarray(area_grid, np.float64)], axis=-1)
    x = np.clip(np.asarray(levels, np.float64), 0.0, g[-1])
    hi = np.clip(np.searchsorted(g, x, side="left"), 1, len(g) - 1)
    lo = hi - 1
    f = (x - g[lo]) / (g[hi] - g[lo])
    return np.take_along_axis(a, lo, axis=-1) * (1.0 - f) + np.take_along_axis(a, hi, axis=-1) * f


def recalibrated(per_agent: dict, levels_NxPxL) -> dict:
    """A coverage_per_agent dict (made with ranks=True) whose regions are those at the recalibrated levels: "inside"
    rank <= level, "area" at that level; "levels" stay the nominal ones they stand for."""
    lv = np.asarray(levels_NxPxL)
    return {"inside": per_agent["rank"][..., None] <= lv, "area": areas_at(per_agent["area_grid"], AREA_GRID, lv),
            "levels": per_agent["levels"]}

