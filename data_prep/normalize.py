"""Standardisation statistics, fitted on the training split only (valid entries only)."""
from __future__ import annotations

import numpy as np

from export.robot import geometry, runtime

STD_FLOOR = 1e-6  # a feature with smaller spread is left unscaled (std = 1)


def _mean_std(x: np.ndarray, w: np.ndarray, axis):
    """Weighted mean/std of x over `axis`, with weights w broadcastable to x."""
    w = np.broadcast_to(w, x.shape).astype(np.float64)
    n = np.maximum(w.sum(axis), 1.0)
    mean = (x * w).sum(axis) / n
    var = (((x - mean) ** 2) * w).sum(axis) / n
    std = np.sqrt(var)
    return mean.astype(np.float32), np.where(std < STD_FLOOR, 1.0, std).astype(np.float32)


def trajectory_inputs(obs_xy: np.ndarray, obs_mask: np.ndarray, ctx: np.ndarray) -> np.ndarray:
    """(N, T_obs, 4): position relative to the present position, and displacement (dx, dy) since the previous step."""
    m = obs_mask[..., None]
    rel = (obs_xy - obs_xy[:, -1:, :]) * m
    return np.concatenate([rel, ctx[..., 0:2] * m], axis=-1)


def base_prediction(obs_xy: np.ndarray, ctx: np.ndarray, t_pred: int, residual_cv: bool, obs_mask=None,
                    cv_base: str = "last", kf=None) -> np.ndarray:
    """(N, T_pred, 2): what the network predicts an offset from (export.robot.runtime.base_prediction);
    kf = (kf_q, kf_r) for cv_base "kalman"."""
    mask = np.ones(obs_xy.shape[:2], bool) if obs_mask is None else obs_mask
    q, r = kf if kf is not None else (None, None)
    return runtime.base_prediction(obs_xy, mask, ctx, t_pred, residual_cv, cv_base, q, r)


KF_FIT_ROWS = 8000  # windows (evenly spaced) the Kalman parameters are fitted on


def _base_ade(obs_xy, obs_mask, fut_xy, fut_mask, cv_base, q, r, still_q=None, ar=None, q_factors=None):
    q = q if q_factors is None else q * np.asarray(q_factors)
    pred = runtime.base_prediction(obs_xy, obs_mask, None, fut_xy.shape[1], True, cv_base, q, r, still_q=still_q, ar=ar)
    err = np.sqrt(np.sum((pred - fut_xy) ** 2, axis=-1))
    return float(np.sum(err * fut_mask) / max(fut_mask.sum(), 1))


def _fit_rows(obs_xy, obs_mask, fut_xy, fut_mask, max_rows):
    """At most max_rows evenly spaced windows, padded entries zeroed, in float64: (obs, mask, fut, fut_mask)."""
    n = obs_xy.shape[0]
    idx = np.linspace(0, n - 1, min(n, max_rows)).astype(np.int64) if n > max_rows else np.arange(n)
    m = np.asarray(obs_mask, bool)[idx]
    fm = np.asarray(fut_mask, bool)[idx]
    return (np.where(m[..., None], np.asarray(obs_xy, np.float64)[idx], 0.0), m,
            np.where(fm[..., None], np.asarray(fut_xy, np.float64)[idx], 0.0), fm)


def fit_kalman(obs_xy, obs_mask, fut_xy, fut_mask, max_rows: int = KF_FIT_ROWS) -> tuple:
    """(q [m^2/step^4], r [m]) of export.robot.runtime.cv_kalman with the lowest ADE of its constant-velocity
    extrapolation on these windows: a log grid (q 1e-6..1, r 3e-3..1), then a finer one around the best (within those bounds).
    Deterministic; at most max_rows evenly spaced windows are used."""
    rows = _fit_rows(obs_xy, obs_mask, fut_xy, fut_mask, max_rows)
    lq, lr = np.linspace(-6, 0, 9), np.linspace(-2.5, 0, 9)
    for _ in range(2):
        scores = np.array([[_base_ade(*rows, "kalman", 10 ** a, 10 ** b) for b in lr] for a in lq])
        i, j = np.unravel_index(np.argmin(scores), scores.shape)
        dq, dr = lq[1] - lq[0], lr[1] - lr[0]
        best = lq[i], lr[j]
        lq = np.linspace(max(best[0] - dq, -6.0), min(best[0] + dq, 0.0), 5)
        lr = np.linspace(max(best[1] - dr, -2.5), min(best[1] + dr, 0.0), 5)
    return float(10 ** best[0]), float(10 ** best[1])


def fit_kalman_bank(obs_xy, obs_mask, fut_xy, fut_mask, rs=runtime.KF_BANK_R, max_rows: int = KF_FIT_ROWS,
                    still_q=None, ar=None, q_factors=None) -> float:
    """q [m^2/step^4] of export.robot.runtime.kalman_bank (the r hypotheses rs fixed; still_q: with its standing
    hypotheses; ar: with its correlated-noise hypotheses (A, 3); q_factors: its moving hypotheses at q times each)
    with the lowest ADE of its constant-velocity extrapolation on these windows: a log grid 1e-6..1,
    then a finer one around the best. Deterministic; at most max_rows evenly spaced windows are used."""
    rows = _fit_rows(obs_xy, obs_mask, fut_xy, fut_mask, max_rows)
    lq = np.linspace(-6, 0, 13)
    for _ in range(2):
        scores = [_base_ade(*rows, "adaptive", 10 ** a, rs, still_q, ar, q_factors) for a in lq]
        best, dq = lq[int(np.argmin(scores))], lq[1] - lq[0]
        lq = np.linspace(max(best - dq, -6.0), min(best + dq, 0.0), 5)
    return float(10 ** best)


def _stat_inputs(train: dict, residual_cv: bool, frame: str, neighbours: int, nbr_interaction: bool, cv_base: str,
                 kf, smooth_inputs: bool, still_q=None, ar=None, scene_noise: bool = False) -> dict:
    """{statistic: (values, weights, axis)} of rows of the training split: what fit() and fit_streaming()
    standardise (one definition of the model's inputs for both)."""
    obs_mask, fut_mask = train["obs_mask"], train["fut_mask"]
    m = obs_mask[..., None]
    obs_xy = np.where(m, train["obs_xy"], 0.0).astype(np.float64)
    ctx = np.where(m, train["ctx"], 0.0).astype(np.float64)
    nbr = None
    if neighbours:
        nbr_mask = train["nbr_mask"][:, :neighbours]
        nbr = np.where(nbr_mask[..., None], train["nbr"][:, :neighbours], 0.0).astype(np.float64)
    bank = track = None
    if cv_base == "adaptive":  # run once: the base's state and (smooth_inputs) the input track; with the
        # stored float32 kf_q, kf_r that the runtime and the model use
        bank = runtime.kalman_bank(obs_xy, obs_mask, np.asarray(kf[0], np.float32), np.asarray(kf[1], np.float32),
                                   sequence=smooth_inputs, still_q=None if still_q is None else np.float32(still_q),
                                   ar=None if ar is None else np.asarray(ar, np.float32))
        track = bank[3:] if smooth_inputs else None
    rel, lctx, lnbr, cos, sin = geometry.local_inputs(obs_xy, ctx, nbr, frame, track)
    disp = lctx[..., 0:2] if track is None else geometry.to_local(track[1], cos, sin)
    if bank is not None:
        base = runtime.base_prediction(obs_xy, obs_mask, ctx, fut_mask.shape[1], residual_cv, cv_base, state=bank[:2])
    else:
        base = base_prediction(obs_xy, ctx, fut_mask.shape[1], residual_cv, obs_mask, cv_base, kf)
    out = {
        "traj": (np.concatenate([rel * m, disp * m], axis=-1), m, (0, 1)),  # (4,)
        "ctx": (lctx, m, (0, 1)),  # (F,)
        "tgt": (geometry.to_local((train["fut_xy"] - base) * fut_mask[..., None], cos, sin), fut_mask[..., None], (0,)),
    }
    if neighbours:  # (4,), or (7,) with interaction
        out["nbr"] = (runtime.neighbour_inputs(lnbr, fut_mask.shape[1], nbr_interaction), nbr_mask[..., None], (0, 1))
    if scene_noise:  # (2,): the scene's jitter (export.robot.features.scene_noise), every window
        x = np.asarray(train["scene_noise"], np.float64)
        out["scene"] = (x, np.ones((x.shape[0], 1)), (0,))
    return out


def _fit_kf(train: dict, cv_base: str, smooth_inputs: bool, still_q=None, ar=None, q_factors=None):
    """The base's filter parameters fitted on the training split: (kf_q, kf_r) for "kalman"/"mix" (fit_kalman),
    (kf_q, the bank's r) for "adaptive" (fit_kalman_bank; still_q, ar: q fitted with the standing and
    correlated-noise hypotheses; q_factors: kf_q is q times each), None
    for "last"."""
    if smooth_inputs and cv_base != "adaptive":
        raise ValueError(f"model smooth_inputs needs cv_base 'adaptive', got {cv_base!r}")
    if cv_base not in ("kalman", "mix", "adaptive"):
        return None
    obs_mask = train["obs_mask"]
    obs_xy = np.where(obs_mask[..., None], train["obs_xy"], 0.0).astype(np.float64)
    if cv_base == "adaptive":  # q fitted, the bank of r hypotheses fixed (export.robot.runtime.KF_BANK_R)
        q = fit_kalman_bank(obs_xy, obs_mask, train["fut_xy"], train["fut_mask"], still_q=still_q, ar=ar,
                            q_factors=q_factors)
        return (q if q_factors is None else q * np.asarray(q_factors),
                np.asarray(runtime.KF_BANK_R))
    return fit_kalman(obs_xy, obs_mask, train["fut_xy"], train["fut_mask"])  # "mix": statistics of the Kalman base


def fit(train: dict, residual_cv: bool, frame: str = "world", neighbours: int = 0, nbr_interaction: bool = False,
        cv_base: str = "last", smooth_inputs: bool = False, still_filter: bool = False, ar_filter: bool = False,
        rate_hz: float | None = None, slow_filter: bool = False, scene_noise: bool = False) -> dict:
    """Statistics of the training split: trajectory inputs, context features and targets (future - base),
    all in the model's frame (export.robot.geometry.local_inputs); with neighbours > 0 also the neighbour inputs;
    with cv_base "kalman" first the filter's noise parameters kf_q, kf_r (fit_kalman), shape (1,); with
    "adaptive" kf_q (1,) (fit_kalman_bank) and kf_r (J,) the bank of runtime.KF_BANK_R; smooth_inputs:
    the trajectory inputs of the filter bank's track (export.robot.runtime.Model._members_mean); still_filter:
    the bank's standing hypotheses, kf_still_q (1,) = runtime.KF_STILL_Q; ar_filter: its correlated-noise
    hypotheses, kf_ar (A, 3) = runtime.ar_hypotheses(rate_hz) (the AR(1) coefficient per step needs the rate);
    slow_filter: kf_q (Q,) = the fitted q times runtime.KF_Q_FACTORS; scene_noise: scene_mean, scene_std (2,) of the
    windows' scene_noise."""
    if still_filter and cv_base != "adaptive":
        raise ValueError(f"model still_filter needs cv_base 'adaptive', got {cv_base!r}")
    if ar_filter and not still_filter:
        raise ValueError("model ar_filter needs still_filter")
    if slow_filter and not ar_filter:
        raise ValueError("model slow_filter needs ar_filter")
    if ar_filter and rate_hz is None:
        raise ValueError("model ar_filter needs the data's rate_hz")
    still_q = np.float32(runtime.KF_STILL_Q) if still_filter else None
    ar = runtime.ar_hypotheses(rate_hz) if ar_filter else None
    kf = _fit_kf(train, cv_base, smooth_inputs, still_q, ar, runtime.KF_Q_FACTORS if slow_filter else None)
    stats = _stat_inputs(train, residual_cv, frame, neighbours, nbr_interaction, cv_base, kf, smooth_inputs, still_q,
                         ar, scene_noise)
    out = {}
    for key, (x, w, axis) in stats.items():
        out[f"{key}_mean"], out[f"{key}_std"] = _mean_std(x, w, axis)
    if kf is not None:
        out["kf_q"], out["kf_r"] = np.array(kf[0], np.float32).reshape(-1), np.array(kf[1], np.float32).reshape(-1)
    if still_q is not None:
        out["kf_still_q"] = np.array([still_q], np.float32)
    if ar is not None:
        out["kf_ar"] = ar
    return out


def fit_for(train: dict, model_cfg, rate_hz: float | None = None) -> dict:
    """fit() with the options of a configs.schema.ModelConfig (rate_hz: the data's, needed by ar_filter)."""
    return fit(train, model_cfg.residual_cv, model_cfg.frame, model_cfg.neighbours, model_cfg.nbr_interaction,
               model_cfg.cv_base, model_cfg.smooth_inputs, model_cfg.still_filter, model_cfg.ar_filter, rate_hz,
               model_cfg.slow_filter, model_cfg.scene_noise)


# ----------------------------------------------------------------------------- streaming (sharded splits)

CHUNK_ROWS = 8192  # rows per chunk in fit_streaming (~10 MB of float64 temporaries)


class StreamingMeanStd:
    """Two-pass weighted mean and std over chunks, with the result rules of _mean_std."""

    def __init__(self):
        self.wx = self.w = self.sq = None
        self.mean = None

    def add(self, pass_: int, x: np.ndarray, w: np.ndarray, axis: tuple) -> None:
        w = np.broadcast_to(w, x.shape).astype(np.float64)
        if pass_ == 0:
            wx, ws = (x * w).sum(axis), w.sum(axis)
            self.wx = wx if self.wx is None else self.wx + wx
            self.w = ws if self.w is None else self.w + ws
        else:
            if self.mean is None:
                self.mean = self.wx / np.maximum(self.w, 1.0)
            sq = (((x - self.mean) ** 2) * w).sum(axis)
            self.sq = sq if self.sq is None else self.sq + sq

    def result(self) -> tuple:
        n = np.maximum(self.w, 1.0)
        std = np.sqrt(self.sq / n)
        return (self.wx / n).astype(np.float32), np.where(std < STD_FLOOR, 1.0, std).astype(np.float32)


def fit_streaming(arrays, model_cfg, chunk_rows: int = CHUNK_ROWS) -> dict:
    """fit_for(arrays, model_cfg) in two passes over chunks of `chunk_rows` rows.

    arrays: anything whose arrays slice by rows (a data_prep.shards.ShardedSplit, or a dict of numpy arrays).
    At most one chunk and its float64 temporaries are in memory. The first pass sums weights and weighted
    values, the second the weighted squared deviations from the means of the first -- the formulas of
    _mean_std, so the numbers equal fit_for's up to the order of float64 summation. The Kalman bases fit
    their parameters on the whole split and are refused here.
    """
    if model_cfg.cv_base != "last" or model_cfg.smooth_inputs:  # (still_filter needs cv_base "adaptive")
        raise ValueError(f"model.cv_base={model_cfg.cv_base!r} is not supported with sharded data (its Kalman "
                         f"parameters are fitted in memory); use data.source='prepared'")
    n = arrays["label"].shape[0]
    names = ("obs_xy", "obs_mask", "ctx", "fut_xy", "fut_mask") + (("nbr", "nbr_mask") if model_cfg.neighbours else ()) + (
        ("scene_noise",) if model_cfg.scene_noise else ())
    stats = {}
    for pass_ in (0, 1):
        for lo in range(0, n, chunk_rows):
            chunk = {k: np.asarray(arrays[k][lo:lo + chunk_rows]) for k in names}
            inputs = _stat_inputs(chunk, model_cfg.residual_cv, model_cfg.frame, model_cfg.neighbours,
                                  model_cfg.nbr_interaction, "last", None, False, scene_noise=model_cfg.scene_noise)
            for key, (x, w, axis) in inputs.items():
                stats.setdefault(key, StreamingMeanStd()).add(pass_, x, w, axis)
    out = {}
    for key, s in stats.items():
        out[f"{key}_mean"], out[f"{key}_std"] = s.result()
    return out
