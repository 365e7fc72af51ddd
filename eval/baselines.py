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
