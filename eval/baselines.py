"""Baselines that need no training."""
from __future__ import annotations

import numpy as np


def constant_velocity(obs_xy, obs_mask, t_pred: int):
    """Last observed displacement (backward difference at the present step) extrapolated; 0 if the
    previous step is not observed (the agent stands still). (N, T_pred, 2)."""
    last = obs_xy[:, -1]
    prev_ok = obs_mask[:, -2] if obs_xy.shape[1] > 1 else np.zeros(len(obs_xy), bool)
    vel = np.where(prev_ok[:, None], last - obs_xy[:, -2], 0.0)
    steps = np.arange(1, t_pred + 1)[None, :, None]
    return (last[:, None, :] + steps * vel[:, None, :]).astype(np.float32)


def cv_mean(obs_xy, t_pred: int):
    """Mean of the T_obs - 1 observed displacements, extrapolated from the last point. (N, T_pred, 2).

    Full histories only (standard windows)."""
    obs = np.asarray(obs_xy, np.float64)
    vel = (obs[:, -1] - obs[:, 0]) / (obs.shape[1] - 1)
    steps = np.arange(1, t_pred + 1)[None, :, None]
    return obs[:, -1][:, None, :] + steps * vel[:, None, :]


def ls_line(obs_xy, t_pred: int):
    """OLS line of x(t) and y(t) on t = 0..T_obs-1, evaluated at T_obs-1+k. (N, T_pred, 2).

    Full histories only (standard windows)."""
    obs = np.asarray(obs_xy, np.float64)
    t_obs = obs.shape[1]
    t = np.arange(t_obs, dtype=np.float64)
    tc = t - t.mean()
    mean = obs.mean(axis=1)  # (N, 2)
    slope = np.einsum("t,ntd->nd", tc, obs) / np.sum(tc * tc)
    tf = np.arange(t_obs, t_obs + t_pred, dtype=np.float64) - t.mean()
    return mean[:, None, :] + tf[None, :, None] * slope[:, None, :]


def cv_mean_masked(obs_xy, obs_mask, t_pred: int):
    """Mean displacement over the valid observed steps (first valid to the present), extrapolated
    from the present point; standing still with one valid step. Equals cv_mean on full
    histories (computed by it there). (N, T_pred, 2) float64."""
    obs = np.asarray(obs_xy, np.float64)
    mask = np.asarray(obs_mask, bool)
    out = np.empty((obs.shape[0], t_pred, 2))
    full = mask.all(axis=1)
    out[full] = cv_mean(obs[full], t_pred)
    part = ~full
    if part.any():
        o, m = obs[part], mask[part]
        t_obs = o.shape[1]
        first = np.argmax(m, axis=1)  # first valid step (the present step is always valid)
        span = (t_obs - 1) - first
        start = o[np.arange(len(o)), first]
        vel = np.where(span[:, None] > 0, (o[:, -1] - start) / np.maximum(span, 1)[:, None], 0.0)
        steps = np.arange(1, t_pred + 1)[None, :, None]
        out[part] = o[:, -1][:, None, :] + steps * vel[:, None, :]
    return out


def ls_line_masked(obs_xy, obs_mask, t_pred: int):
    """OLS line of x(t), y(t) over the valid observed steps only, evaluated at T_obs-1+k; the mean
    valid position with one valid step. Equals ls_line on full histories (computed by it
    there). (N, T_pred, 2) float64."""
    obs = np.asarray(obs_xy, np.float64)
    mask = np.asarray(obs_mask, bool)
    out = np.empty((obs.shape[0], t_pred, 2))
    full = mask.all(axis=1)
    out[full] = ls_line(obs[full], t_pred)
    part = ~full
    if part.any():
        o, w = obs[part], mask[part].astype(np.float64)
        t_obs = o.shape[1]
        t = np.arange(t_obs, dtype=np.float64)
        n = w.sum(axis=1)  # >= 1
        t_mean = (w * t).sum(axis=1) / n  # (M,)
        tc = (t[None, :] - t_mean[:, None]) * w  # (M, T), 0 at padded steps
        mean = np.einsum("nt,ntd->nd", w, o) / n[:, None]
        sxx = np.sum(tc * tc, axis=1)
        slope = np.einsum("nt,ntd->nd", tc, o) / np.maximum(sxx, 1e-12)[:, None]
        slope = np.where(sxx[:, None] > 0, slope, 0.0)
        tf = np.arange(t_obs, t_obs + t_pred, dtype=np.float64)[None, :] - t_mean[:, None]  # (M, P)
        out[part] = mean[:, None, :] + tf[:, :, None] * slope[:, None, :]
    return out


def kalman_cv(obs_xy, obs_mask, t_pred: int, q: float, r: float):
    """Constant velocity from the present state of a constant-velocity Kalman filter over the valid
    observed steps (export.robot.runtime.cv_kalman, the model's cv_base "kalman" front end); q, r from
    fit_kalman on a training split. (N, T_pred, 2) float64."""
    from export.robot import runtime

    m = np.asarray(obs_mask, bool)
    obs = np.where(m[..., None], np.asarray(obs_xy, np.float64), 0.0)
    return runtime.base_prediction(obs, m, None, t_pred, True, "kalman", q, r)


def fit_kalman(train: dict):
    """(q, r) of kalman_cv with the lowest ADE on a training split's windows (data_prep.normalize.fit_kalman)."""
    from data_prep.normalize import fit_kalman as fit

    return fit(train["obs_xy"], train["obs_mask"], train["fut_xy"], train["fut_mask"])


def adaptive_kalman_cv(obs_xy, obs_mask, t_pred: int, q: float, rs=None, still_q=None, ar=None):
    """Constant velocity from the adaptive filter bank (export.robot.runtime.kalman_bank, the model's cv_base
    "adaptive" front end): one q, the measurement-noise level weighted per window by its likelihood;
    rs: the r hypotheses (default runtime.KF_BANK_R); still_q: with the bank's standing hypotheses
    (model.still_filter, runtime.KF_STILL_Q); ar: with its correlated-noise hypotheses (model.ar_filter,
    runtime.ar_hypotheses(rate_hz); q then may hold several levels, model.slow_filter). (N, T_pred, 2) float64."""
    from export.robot import runtime

    m = np.asarray(obs_mask, bool)
    obs = np.where(m[..., None], np.asarray(obs_xy, np.float64), 0.0)
    return runtime.base_prediction(obs, m, None, t_pred, True, "adaptive", q,
                                   runtime.KF_BANK_R if rs is None else rs, still_q=still_q, ar=ar)


def fit_kalman_bank(train: dict, still_q=None, ar=None, q_factors=None) -> float:
    """q of adaptive_kalman_cv (still_q, ar: with standing and correlated-noise hypotheses; q_factors: its moving
    hypotheses at q times each, model.slow_filter) with the lowest ADE on a training split's windows
    (data_prep.normalize.fit_kalman_bank)."""
    from data_prep.normalize import fit_kalman_bank as fit

    return fit(train["obs_xy"], train["obs_mask"], train["fut_xy"], train["fut_mask"], still_q=still_q, ar=ar,
               q_factors=q_factors)
