"""Training loss: masked trajectory RMSE [m] plus weighted context cross-entropy."""
from __future__ import annotations

import jax.numpy as jnp
import optax

RMSE_EPS = 1e-9  # keeps the sqrt differentiable at zero error


def masked_rmse(pred_BxPx2, fut_BxPx2, mask_BxP):
    """sqrt(mean over valid steps of the squared Euclidean error); padded steps never count."""
    sq = jnp.where(mask_BxP, jnp.sum((pred_BxPx2 - jnp.where(mask_BxP[..., None], fut_BxPx2, 0.0)) ** 2, -1), 0.0)
    return jnp.sqrt(jnp.sum(sq) / jnp.maximum(jnp.sum(mask_BxP), 1) + RMSE_EPS)


def masked_cross_entropy(logits_Bx3, label_B, weight_B):
    """Mean cross-entropy over windows with a defined label (label >= 0) and weight > 0."""
    valid = (label_B >= 0) & (weight_B > 0)
    ce = optax.softmax_cross_entropy_with_integer_labels(logits_Bx3, jnp.maximum(label_B, 0))
    return jnp.sum(jnp.where(valid, ce, 0.0)) / jnp.maximum(jnp.sum(valid), 1)


def total_loss(pred, logits, batch, ce_weight: float, use_context_head: bool, step_scale=None):
    """(loss, parts). batch["weight"] is 0 for rows that pad a batch; their steps are masked out too.

    step_scale (P, 2), if given, divides the error of every step and coordinate before the RMSE
    (the loss is then an RMSE in standardised target units, which weights the near horizon as
    much as the far one); without it the RMSE is in metres.
    """
    fut_mask = batch["fut_mask"] & (batch["weight"][:, None] > 0)
    if step_scale is None:
        rmse = masked_rmse(pred, batch["fut_xy"], fut_mask)
    else:
        fut = jnp.where(fut_mask[..., None], batch["fut_xy"], 0.0)
        rmse = masked_rmse(pred / step_scale, fut / step_scale, fut_mask)
    ce = masked_cross_entropy(logits, batch["label"], batch["weight"]) if use_context_head else jnp.zeros(())
    return rmse + ce_weight * ce, {"rmse": rmse, "ce": ce}
