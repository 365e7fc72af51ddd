"""Training-time augmentation: a random rotation (and reflection) of every window, seeded by the step key;
optionally a random scale of every window (speed_scale).

Everything the model sees is moved consistently: observed and future positions, the displacement
(dx, dy) and heading (cos, sin) features, and the neighbours' relative positions and velocities.
Speed and the clustering indices are invariant under
rotations and reflections (distances in the clustering space do not change), so they stay as they
are. Padded entries are zero and stay zero.

speed_scale (train.speed_scale f > 1): every window's geometry scaled about its present position by a factor s,
log-uniform in [1/f, f]: at the fixed 2.5 Hz grid that is the same walk at s times the speed, with its
neighbours s times as far and as fast. Pedestrian speed is a property of the site, the crowd and the tracker's
time stamps (the ETH scene's people walk at 2.3 m/s on the grid, the other four scenes' at 0.6-1.1 m/s), so a
network trained on some sites must not take its speed prior from them. The speed and the (dx, dy) features scale
with s; the clustering indices are left as they are, which is what clustering the scaled scene with DBSCAN's
radius scaled alike gives (the silhouette, Davies-Bouldin, Calinski-Harabasz and Dunn indices and the number of
clusters are invariant under a scaling of the whole clustering space).
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from export.robot.features import FEATURE_NAMES, SCENE_JITTER_FLOOR_M
from export.robot.geometry import VECTOR_COLUMNS  # context feature columns that are 2-D vectors (the robot's definition)

# context feature columns that are lengths per step and scale with the window
LENGTH_COLUMNS = tuple(FEATURE_NAMES.index(n) for n in ("dx", "dy", "speed"))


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


def speed_scale(batch: dict, key, max_scale: float) -> dict:
    """batch with every window scaled about its present position by s = exp(U(-log f, log f)), f = max_scale:
    observed and future positions, the neighbours' relative positions and velocities, the length features (see
    the module docstring) and the scene's jitter (scene_noise, when present: its jitter is a length). Padded entries
    stay zero (obs_mask, fut_mask)."""
    b = batch["obs_xy"].shape[0]
    log_f = jnp.log(max_scale)
    s = jnp.exp(jax.random.uniform(key, (b,), minval=-log_f, maxval=log_f))
    obs_xy, fut_xy = jnp.asarray(batch["obs_xy"]), jnp.asarray(batch["fut_xy"])
    present = obs_xy[:, -1:, :]  # (B, 1, 2): the present step is always observed

    def about_present(xy, mask):
        return jnp.where(jnp.asarray(mask)[..., None], present + s[:, None, None] * (xy - present), 0.0).astype(xy.dtype)

    ctx = jnp.asarray(batch["ctx"])
    cols = jnp.asarray(LENGTH_COLUMNS)
    ctx = ctx.at[..., cols].set(ctx[..., cols] * s[:, None, None].astype(ctx.dtype))
    out = dict(batch, obs_xy=about_present(obs_xy, batch["obs_mask"]), fut_xy=about_present(fut_xy, batch["fut_mask"]),
               ctx=ctx)
    if "nbr" in batch:  # (B, K, 4): relative position and velocity, both lengths (absent slots are 0 and stay 0)
        nbr = jnp.asarray(batch["nbr"])
        out["nbr"] = nbr * s[:, None, None].astype(nbr.dtype)
    if "scene_noise" in batch:  # (B, 2): log median jitter [m] scales with the scene, log1p(count) does not
        sn = jnp.asarray(batch["scene_noise"])
        floor = jnp.log(jnp.asarray(SCENE_JITTER_FLOOR_M, sn.dtype))
        jit = jnp.maximum(sn[:, 0] + jnp.log(s).astype(sn.dtype), floor)  # a scene at the floor stays there or grows
        out["scene_noise"] = sn.at[:, 0].set(jnp.where(sn[:, 1] > 0, jit, sn[:, 0]))  # no samples: left as it is
    return out
