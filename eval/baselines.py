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
