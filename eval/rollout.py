"""Predictions of exported models (export/robot/runtime.py, numpy) over prepared windows: in batches, and rolled out
autoregressively past the trained horizon (eval.horizons).

Rollout. The autoregressive rollout of the exported numpy model (export/robot/runtime.py) is the only
way a model trained at 5 s predicts 10 s: predict t_pred steps, append the predictions to every
agent's history, recompute that agent's inputs and predict again, until the longest horizon is
covered (at 2.5 Hz: 12 + 12 + 1 of 12 steps). All agent-windows with the same scene and present
time (a "group": everyone the predictor sees at that moment -- present then, with >= min_obs
observed steps and at least one known future step within the longest horizon) are rolled out
jointly, because their inputs depend on each other. At every stage each agent's window is the last
t_obs steps of its track (observed steps keep the prepared inputs; predicted steps are present),
and for the predicted frames
  - positions are the predictions, displacements (dx, dy, speed, heading) their backward
    differences (the first predicted step's from the last observed position),
  - the cluster features (DBSCAN and its indices, export.robot.features.grid_features) are computed per
    frame over the predicted positions and velocities of everyone of the group -- so the context
    of predicted frames comes from predicted positions only (nobody who is not in the group, and
    nobody who would enter the scene later),
  - the k nearest neighbours (models with neighbours) are export.robot.runtime.neighbours over the
    group at the new present step.
These are exactly the inputs export.robot.runtime.Model.windows_from_tracks builds from raw tracks in
which the predicted positions follow the observed ones (bitwise, with the observed positions as
the float32 prepared windows hold them; tests/test_horizons.py).
"""
from __future__ import annotations

import numpy as np

from export.robot import features, runtime

BATCH = 4096  # windows per runtime call
WINDOW_KEYS = ("obs_xy", "obs_mask", "ctx", "nbr", "nbr_mask", "scene_noise")  # the inputs of Model.predict_windows


def group_slots(scene_N, t_last_N, agent_N, rate_hz: float):
    """Joint-rollout groups: (group_N, slot_N, size_G). A group is every window with the same scene and present
    step; slot = rank of the agent id inside its group (0 .. size-1)."""
    frame_N = np.round(np.asarray(t_last_N, np.float64) * rate_hz).astype(np.int64)
    _, group_N = np.unique(np.stack([np.asarray(scene_N, np.int64), frame_N], axis=1), axis=0, return_inverse=True)
    group_N = group_N.reshape(-1)
    agent_N = np.asarray(agent_N, np.int64)
    order = np.lexsort((agent_N, group_N))
    size_G = np.bincount(group_N)
    first_G = np.concatenate([[0], np.cumsum(size_G)[:-1]])
    slot_N = np.empty(group_N.shape[0], np.int64)
    slot_N[order] = np.arange(group_N.shape[0]) - first_G[group_N[order]]
    g, a = group_N[order], agent_N[order]
    if np.any((g[1:] == g[:-1]) & (a[1:] == a[:-1])):
        raise ValueError("two windows of one agent share a scene and present time; cannot roll them out jointly")
    return group_N, slot_N, size_G


def block_features(xy_NxBx2, group_N, slot_N, size_G, dt: float, clustering: dict):
    """Context features (N, B-1, F) float32 of frames 1 .. B-1 of a block of B consecutive frames of every window
    (frame 0 is the one before, for the displacements): export.robot.features.grid_features over everyone of each group,
    on one stacked grid in which group g holds frames g*B .. g*B+B-1 and slot s its agent s."""
    n, b = xy_NxBx2.shape[:2]
    frame_NxB = group_N[:, None] * b + np.arange(b)[None, :]
    grid_xy = np.zeros((size_G.shape[0] * b, int(size_G.max()), 2), np.float64)
    grid_mask = np.zeros(grid_xy.shape[:2], bool)
    grid_xy[frame_NxB, slot_N[:, None]] = xy_NxBx2
    grid_mask[frame_NxB, slot_N[:, None]] = True
    feats = features.grid_features(grid_xy, grid_mask, dt, eps=clustering["eps"], min_samples=clustering["min_samples"],
                                   vel_weight_s=clustering["vel_weight_s"])  # (G*B, S, F); frame g*B: unused
    return feats[frame_NxB[:, 1:], slot_N[:, None]]


def group_neighbours(xy_Nx2, disp_Nx2, group_N, slot_N, size_G, k: int):
    """(nbr (N, k, 4), nbr_mask (N, k)) at one frame: export.robot.runtime.neighbours over everyone of each group."""
    n = xy_Nx2.shape[0]
    nbr, nbr_mask = np.zeros((n, k, 4), np.float64), np.zeros((n, k), bool)
    if k == 0 or n == 0:
        return nbr, nbr_mask
    order = np.argsort(group_N, kind="stable")
    for rows in np.split(order, np.cumsum(size_G)[:-1]):
        s = slot_N[rows]
        xy_A, disp_A = np.zeros((s.size, 2)), np.zeros((s.size, 2), np.float32)
        xy_A[s], disp_A[s] = xy_Nx2[rows], disp_Nx2[rows]
        nbr[rows], nbr_mask[rows] = runtime.neighbours(xy_A, np.ones(s.size, bool), disp_A, s, k)
    return nbr, nbr_mask


def predict(model, windows: dict, bar=None) -> tuple:
    """(pred (N, T_pred, 2), logits (N, 3)) of an exported model (export.robot.runtime.Model.predict_windows) on prepared
    windows (WINDOW_KEYS, those present; other keys are ignored), BATCH windows a call; bar (tqdm) advances by the windows done."""
    preds, logits = [], []
    n = windows["obs_xy"].shape[0]
    for lo in range(0, n, BATCH):
        p, lg = model.predict_windows({k: windows[k][lo:lo + BATCH] for k in WINDOW_KEYS if k in windows})
        preds.append(p)
        logits.append(lg)
        if bar is not None:
            bar.update(p.shape[0])
    if not preds:
        return np.zeros((0, model.t_pred, 2)), np.zeros((0, 3))
    return np.concatenate(preds), np.concatenate(logits)


def predict_mixture(model, windows: dict) -> tuple:
    """(weights (N, K), means (N, K, T_pred, 2), covs (N, K, T_pred, 2, 2)) of an exported model with modes > 0
    (export.robot.runtime.Model.predict_mixture), BATCH windows a call."""
    parts = [model.predict_mixture(*(windows[k][lo:lo + BATCH] if k in windows else None for k in WINDOW_KEYS))
             for lo in range(0, windows["obs_xy"].shape[0], BATCH)]
    return tuple(np.concatenate([p[k] for p in parts]) for k in ("weights", "means", "covs"))


def n_stages(model, n_steps: int) -> int:
    """Runtime calls of a rollout to n_steps: ceil(n_steps / t_pred)."""
    return -(-int(n_steps) // model.t_pred)


def rollout(model, w: dict, n_steps: int, bar=None):
    """(N, n_steps, 2) float64 predictions of an exported model (export.robot.runtime.Model), autoregressively.

    w: prepared windows (obs_xy, obs_mask, ctx, nbr, nbr_mask, scene, t_last, agent_id; e.g. a test split). The
    first stage is model.predict_windows(w) itself; later stages follow the module docstring (groups of the same
    scene and present time, rolled out jointly).
    """
    t_obs, t_pred, k = model.t_obs, model.t_pred, model.k_neighbours
    n = w["obs_xy"].shape[0]
    pred = predict(model, w, bar)[0]
    if n_steps <= t_pred or n == 0:
        return pred[:, :n_steps]
    group_N, slot_N, size_G = group_slots(w["scene"], w["t_last"], w["agent_id"], model.rate_hz)
    # each agent's track: T_obs observed steps, then n_steps predicted ones
    xy = np.zeros((n, t_obs + n_steps, 2), np.float64)
    mask = np.zeros((n, t_obs + n_steps), bool)
    ctx = np.zeros((n, t_obs + n_steps, w["ctx"].shape[2]), np.float32)
    xy[:, :t_obs] = w["obs_xy"]
    mask[:, :t_obs] = w["obs_mask"]
    ctx[:, :t_obs] = w["ctx"]
    done = 0  # predicted steps so far
    while True:
        take = min(t_pred, n_steps - done)
        lo = t_obs + done  # track index of the first new step
        xy[:, lo:lo + take] = pred[:, :take]
        mask[:, lo:lo + take] = True
        done += take
        if done == n_steps:
            return xy[:, t_obs:]
        ctx[:, lo:lo + take] = block_features(xy[:, lo - 1:lo + take], group_N, slot_N, size_G, 1.0 / model.rate_hz,
                                              model.clustering)
        win = slice(done, done + t_obs)  # the last T_obs steps; present = the last predicted one
        nbr, nbr_mask = group_neighbours(xy[:, done + t_obs - 1], ctx[:, done + t_obs - 1, 0:2], group_N, slot_N,
                                         size_G, k)
        later = {"obs_xy": xy[:, win], "obs_mask": mask[:, win], "ctx": ctx[:, win], "nbr": nbr, "nbr_mask": nbr_mask}
        if "scene_noise" in w:  # the tracker's jitter seen at the present step (the predicted steps have none)
            later["scene_noise"] = w["scene_noise"]
        pred = predict(model, later, bar)[0]
