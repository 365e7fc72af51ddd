"""Standardisation statistics, fitted on the training split only (valid entries only)."""
from __future__ import annotations

import numpy as np

from export import runtime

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


def fit(train: dict, residual_cv: bool, frame: str = "world", neighbours: int = 0, nbr_interaction: bool = False) -> dict:
    """Statistics of the training split: trajectory inputs, context features and targets (future - base),
    all in the model's frame (export.runtime.local_inputs); with neighbours > 0 also the neighbour inputs."""
    obs_mask, fut_mask = train["obs_mask"], train["fut_mask"]
    m = obs_mask[..., None]
    obs_xy = np.where(m, train["obs_xy"], 0.0).astype(np.float64)
    ctx = np.where(m, train["ctx"], 0.0).astype(np.float64)
    nbr = None
    if neighbours:
        nbr_mask = train["nbr_mask"][:, :neighbours]
        nbr = np.where(nbr_mask[..., None], train["nbr"][:, :neighbours], 0.0).astype(np.float64)
    rel, lctx, lnbr, cos, sin = runtime.local_inputs(obs_xy, obs_mask, ctx, nbr, frame)
    traj = np.concatenate([rel * m, lctx[..., 0:2] * m], axis=-1)
    traj_mean, traj_std = _mean_std(traj, m, (0, 1))
    ctx_mean, ctx_std = _mean_std(lctx, m, (0, 1))
    base = base_prediction(obs_xy, ctx, fut_mask.shape[1], residual_cv)
    tgt = runtime.to_local((train["fut_xy"] - base) * fut_mask[..., None], cos, sin)
    tgt_mean, tgt_std = _mean_std(tgt, fut_mask[..., None], (0,))
    out = {
        "traj_mean": traj_mean, "traj_std": traj_std,  # (4,)
        "ctx_mean": ctx_mean, "ctx_std": ctx_std,  # (F,)
        "tgt_mean": tgt_mean, "tgt_std": tgt_std,  # (T_pred, 2)
    }
    if neighbours:
        e = runtime.neighbour_inputs(lnbr, fut_mask.shape[1], nbr_interaction)
        out["nbr_mean"], out["nbr_std"] = _mean_std(e, nbr_mask[..., None], (0, 1))  # (4,), or (7,) with interaction
    return out


def fit_for(train: dict, model_cfg) -> dict:
    """fit() with the frame, residual and neighbours of a ctxjax.config.ModelConfig."""
    return fit(train, model_cfg.residual_cv, model_cfg.frame, model_cfg.neighbours, model_cfg.nbr_interaction)
