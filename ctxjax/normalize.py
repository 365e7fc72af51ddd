"""Standardisation statistics, fitted on the training split only (valid entries only)."""
from __future__ import annotations

import numpy as np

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


def base_prediction(obs_xy: np.ndarray, ctx: np.ndarray, t_pred: int, residual_cv: bool) -> np.ndarray:
    """(N, T_pred, 2): what the network predicts an offset from: constant velocity, or the present position."""
    last = obs_xy[:, -1, :]
    if not residual_cv:
        return np.repeat(last[:, None, :], t_pred, axis=1)
    steps = np.arange(1, t_pred + 1, dtype=obs_xy.dtype)[None, :, None]
    return last[:, None, :] + steps * ctx[:, -1, None, 0:2]


def fit(train: dict, residual_cv: bool) -> dict:
    """Statistics of the training split: trajectory inputs, context features and targets (future - base)."""
    obs_mask, fut_mask = train["obs_mask"], train["fut_mask"]
    traj = trajectory_inputs(train["obs_xy"], obs_mask, train["ctx"])
    traj_mean, traj_std = _mean_std(traj, obs_mask[..., None], (0, 1))
    ctx_mean, ctx_std = _mean_std(train["ctx"], obs_mask[..., None], (0, 1))
    base = base_prediction(train["obs_xy"], train["ctx"], fut_mask.shape[1], residual_cv)
    tgt = (train["fut_xy"] - base) * fut_mask[..., None]
    tgt_mean, tgt_std = _mean_std(tgt, fut_mask[..., None], (0,))
    return {
        "traj_mean": traj_mean, "traj_std": traj_std,  # (4,)
        "ctx_mean": ctx_mean, "ctx_std": ctx_std,  # (F,)
        "tgt_mean": tgt_mean, "tgt_std": tgt_std,  # (T_pred, 2)
    }
