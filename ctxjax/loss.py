"""Training loss: masked trajectory RMSE (or mean Euclidean error) plus weighted context cross-entropy; for a mixture
head (model.modes > 0) winner-takes-all over the modes with the winner's Gaussian likelihood."""
from __future__ import annotations

import jax
import jax.numpy as jnp
import optax

from export.robot import geometry, mixture  # the model frame and the mixture's Gaussian, one definition

RMSE_EPS = 1e-9  # keeps the sqrt differentiable at zero error


def masked_rmse(pred_BxPx2, fut_BxPx2, mask_BxP):
    """sqrt(mean over valid steps of the squared Euclidean error); padded steps never count."""
    sq = jnp.where(mask_BxP, jnp.sum((pred_BxPx2 - jnp.where(mask_BxP[..., None], fut_BxPx2, 0.0)) ** 2, -1), 0.0)
    return jnp.sqrt(jnp.sum(sq) / jnp.maximum(jnp.sum(mask_BxP), 1) + RMSE_EPS)


def masked_mean_distance(pred_BxPx2, fut_BxPx2, mask_BxP):
    """Mean over valid steps of the Euclidean error (the ADE of the batch); padded steps never count."""
    sq = jnp.sum((pred_BxPx2 - jnp.where(mask_BxP[..., None], fut_BxPx2, 0.0)) ** 2, -1)
    dist = jnp.sqrt(jnp.where(mask_BxP, sq, 0.0) + RMSE_EPS)
    return jnp.sum(jnp.where(mask_BxP, dist, 0.0)) / jnp.maximum(jnp.sum(mask_BxP), 1)


def masked_cross_entropy(logits_Bx3, label_B, weight_B):
    """Mean cross-entropy over windows with a defined label (label >= 0) and weight > 0."""
    valid = (label_B >= 0) & (weight_B > 0)
    ce = optax.softmax_cross_entropy_with_integer_labels(logits_Bx3, jnp.maximum(label_B, 0))
    return jnp.sum(jnp.where(valid, ce, 0.0)) / jnp.maximum(jnp.sum(valid), 1)


def total_loss(pred, logits, batch, ce_weight: float, use_context_head: bool, step_scale=None, kind: str = "rmse",
               horizon: str = "full", final_weight: float = 0.0):
    """(loss, parts). batch["weight"] is 0 for rows that pad a batch; their steps are masked out too.

    step_scale (P, 2), if given, divides the error of every step and coordinate first (the error is
    then in standardised target units, which weights the near horizon as much as the far one);
    without it the error is in metres. kind "rmse": root of the mean squared error over valid steps;
    "ade": mean Euclidean error. horizon "final": only the last step counts (where it is valid).
    final_weight > 0 (horizon "full" only) adds final_weight times the same error over the last step
    alone, weighting the far end of the horizon more without losing the other steps' supervision.
    parts["rmse"] is the trajectory term whichever kind it is.
    """
    fut_mask = batch["fut_mask"] & (batch["weight"][:, None] > 0)
    last_step = (jnp.arange(fut_mask.shape[1]) == fut_mask.shape[1] - 1)[None, :]
    if horizon == "final":
        fut_mask = fut_mask & last_step
    fut = jnp.where(fut_mask[..., None], batch["fut_xy"], 0.0)
    if step_scale is not None:
        pred, fut = pred / step_scale, fut / step_scale
    error = masked_rmse if kind == "rmse" else masked_mean_distance
    term = error(pred, fut, fut_mask)
    if final_weight and horizon == "full":
        term = term + final_weight * error(pred, fut, fut_mask & last_step)
    ce = masked_cross_entropy(logits, batch["label"], batch["weight"]) if use_context_head else jnp.zeros(())
    return term + ce_weight * ce, {"rmse": term, "ce": ce}


def winner(means_BxKxPx2, fut_BxPx2, mask_BxP, final_weight: float = 0.0):
    """The mode closest to the future (B,) int: the smallest mean Euclidean error over the valid steps, plus
    final_weight times the error at the last valid step (the FDE), (winner-takes-all; no gradient flows
    through the choice)."""
    fut = jnp.where(mask_BxP[..., None], fut_BxPx2, 0.0)[:, None]
    dist = jnp.sqrt(jnp.sum((means_BxKxPx2 - fut) ** 2, -1) + RMSE_EPS)  # (B,K,P)
    m = mask_BxP[:, None, :]
    err = jnp.sum(jnp.where(m, dist, 0.0), -1) / jnp.maximum(jnp.sum(m, -1), 1)
    if final_weight:
        n = mask_BxP.shape[1]
        last = jnp.max(jnp.where(mask_BxP, jnp.arange(n), -1), axis=-1)  # (B,) -1: no valid step
        at_last = jnp.take_along_axis(dist, jnp.maximum(last, 0)[:, None, None], axis=-1)[..., 0]  # (B,K)
        err = err + final_weight * jnp.where(last[:, None] >= 0, at_last, 0.0)
    return jnp.argmin(jax.lax.stop_gradient(err), axis=-1)


def _take(a, k):
    """a[b, k[b]] for every row b: one mode's entries (B, ...) of (B, K, ...)."""
    return jnp.take_along_axis(a, k.reshape((-1, 1) + (1,) * (a.ndim - 2)), axis=1)[:, 0]


def mixture_loss(mix, logits, batch, ce_weight: float, use_context_head: bool, nll_weight: float,
                 winner_final_weight: float = 0.0, top_mode_weight: float = 0.0, **trajectory):
    """(loss, parts) of a mixture head (model.modes > 0), winner-takes-all: total_loss of the winning mode's mean
    (the closest to the future, by ADE + winner_final_weight x FDE; `trajectory`: total_loss's step_scale, kind,
    horizon, final_weight), plus nll_weight times that mode's Gaussian negative log-likelihood per valid step
    [nats, metres], plus the cross-entropy of the mode probabilities against the winner (weight 1), plus
    top_mode_weight times the trajectory error of the most likely mode (the single prediction a planner gets;
    its choice carries no gradient): without it the most likely mode is trained only on the windows it wins."""
    fut_mask = batch["fut_mask"] & (batch["weight"][:, None] > 0)
    k = winner(mix["means"], batch["fut_xy"], fut_mask, winner_final_weight)
    mean, abc = _take(mix["means"], k), _take(mix["abc"], k)  # (B,P,2), (B,P,3)
    loss, parts = total_loss(mean, logits, batch, ce_weight, use_context_head, **trajectory)
    if top_mode_weight:
        top = jnp.argmax(jax.lax.stop_gradient(mix["log_w"]), axis=-1)
        top_term, _ = total_loss(_take(mix["means"], top), logits, batch, 0.0, False, **trajectory)
        loss = loss + top_mode_weight * top_term
        parts = {**parts, "top_mode": top_term}
    err = geometry.to_local(jnp.where(fut_mask[..., None], batch["fut_xy"], 0.0) - mean, mix["cos"], mix["sin"], jnp)
    nll = mixture.local_nll(err, abc[..., 0], abc[..., 1], abc[..., 2], jnp)
    nll = jnp.sum(jnp.where(fut_mask, nll, 0.0)) / jnp.maximum(jnp.sum(fut_mask), 1)
    rows = jnp.any(fut_mask, -1)
    mode_ce = -jnp.take_along_axis(mix["log_w"], k[:, None], axis=1)[:, 0]
    mode_ce = jnp.sum(jnp.where(rows, mode_ce, 0.0)) / jnp.maximum(jnp.sum(rows), 1)
    return loss + nll_weight * nll + mode_ce, {**parts, "nll": nll, "mode_ce": mode_ce}
