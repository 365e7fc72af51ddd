"""Training-time augmentation: a random rotation (and reflection) of every window, seeded by the step key.

Everything the model sees is moved consistently: observed and future positions, the displacement
(dx, dy) and heading (cos, sin) features, and the neighbours' relative positions and velocities.
Speed and the clustering indices are invariant under
rotations and reflections (distances in the clustering space do not change), so they stay as they
are. Padded entries are zero and stay zero.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from export.robot.geometry import VECTOR_COLUMNS  # context feature columns that are 2-D vectors (the robot's definition)


def _apply(m_Bx2x2, v_Bx_x2):
    return jnp.einsum("bij,btj->bti", m_Bx2x2, v_Bx_x2)


def rotate_reflect(batch: dict, key, reflect: bool = True) -> dict:
    """batch with every window rotated by a uniform random angle (and mirrored with probability 1/2)."""
    k_rot, k_ref = jax.random.split(key)
    b = batch["obs_xy"].shape[0]
    theta = jax.random.uniform(k_rot, (b,), maxval=2 * jnp.pi)
    c, s = jnp.cos(theta), jnp.sin(theta)
    m = jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)  # (B, 2, 2)
    if reflect:
        flip = jnp.where(jax.random.bernoulli(k_ref, 0.5, (b,)), -1.0, 1.0)
        m = m * jnp.stack([jnp.ones_like(flip), flip], -1)[:, None, :]  # mirror y, then rotate
    ctx = jnp.asarray(batch["ctx"])
    for i, j in VECTOR_COLUMNS:
        ctx = ctx.at[..., [i, j]].set(_apply(m, ctx[..., [i, j]]))
    out = dict(batch, obs_xy=_apply(m, batch["obs_xy"]), fut_xy=_apply(m, batch["fut_xy"]), ctx=ctx)
    if "nbr" in batch:  # (B, K, 4): relative position and relative velocity, both vectors
        nbr = jnp.asarray(batch["nbr"])
        out["nbr"] = jnp.concatenate([_apply(m, nbr[..., 0:2]), _apply(m, nbr[..., 2:4])], axis=-1)
    return out
