"""The mixture density head's outputs (model.modes = K > 0), written once for numpy (the robot) and for
jax.numpy (the model, its loss): every function takes the array module `xp` (numpy by default).

The head gives, per window, K mode logits and, per mode and future step, 5 numbers: the offset (2, in the
standardised units of the single-trajectory head) and the raw entries of a lower-triangular factor of the
step's 2-D covariance in the model's frame,
    L = [[a, 0], [b, c]],  a = softplus(ra) * sx + SCALE_FLOOR_M,  c = softplus(rc) * sy + SCALE_FLOOR_M,  b = rb * sy,
with (sx, sy) the target statistics' per-step standard deviation (norm tgt_std), so that the raw outputs are
of order one at every horizon. The covariance in the model's frame is L L^T; in the world frame R L L^T R^T with
R the frame's rotation (the frame's columns of L rotated like any vector). The mode's mean is the
single-trajectory head's prediction with the mode's offset: base + to_world(offset * tgt_std + tgt_mean).
"""
from __future__ import division

try:  # the runtime works as `export.robot.runtime` in the project and as a lone `runtime.py` on the robot
    from export.robot.geometry import to_world
except ImportError:  # pragma: no cover - exercised on the robot only
    from geometry import to_world  # type: ignore

import numpy as np

SCALE_FLOOR_M = 1e-3  # [m] the smallest standard deviation a mode's Gaussian can have (keeps L invertible)
HEAD_WIDTH = 5  # numbers per mode and step: offset (2), ra, rb, rc


def softplus(x, xp=np):
    """log(1 + exp(x)), stable for large |x|."""
    return xp.logaddexp(0.0, x)


def log_softmax(x, xp=np):
    """log of the softmax over the last axis, stable."""
    z = x - xp.max(x, axis=-1, keepdims=True)
    return z - xp.log(xp.sum(xp.exp(z), axis=-1, keepdims=True))


def factors(raw_BxKxPx3, tgt_std_Px2, xp=np):
    """(a, b, c) (B, K, P) of L from the head's raw (ra, rb, rc)."""
    sx, sy = tgt_std_Px2[:, 0], tgt_std_Px2[:, 1]
    a = softplus(raw_BxKxPx3[..., 0], xp) * sx + SCALE_FLOOR_M
    c = softplus(raw_BxKxPx3[..., 2], xp) * sy + SCALE_FLOOR_M
    return a, raw_BxKxPx3[..., 1] * sy, c


def outputs(head_BxPxKx5, mode_logits_BxK, base_BxPx2, cos, sin, tgt_mean, tgt_std, xp=np):
    """The mixture: (log_weights (B, K), means (B, K, P, 2) world [m], (a, b, c) (B, K, P) of L in the model's
    frame, covs (B, K, P, 2, 2) world [m^2])."""
    h = xp.transpose(head_BxPxKx5, (0, 2, 1, 3))  # (B, K, P, 5)
    offset = h[..., 0:2] * tgt_std + tgt_mean  # model frame [m]
    means = base_BxPx2[:, None] + to_world(offset, cos, sin, xp)
    a, b, c = factors(h[..., 2:5], tgt_std, xp)
    return log_softmax(mode_logits_BxK, xp), means, (a, b, c), world_covariance(a, b, c, cos, sin, xp)


def world_covariance(a, b, c, cos, sin, xp=np):
    """R L L^T R^T (B, K, P, 2, 2) [m^2] of the factors (a, b, c) (B, K, P) and the frames' rotation
    R = [[cos, -sin], [sin, cos]] (B,), written out: the columns of R L are u = R (a, b) and v = R (0, c), and
    the covariance is u u^T + v v^T (an einsum over 2x2 blocks costs ~10x more in numpy at the robot's sizes)."""
    cs, sn = cos[:, None, None], sin[:, None, None]
    u0, u1 = cs * a - sn * b, sn * a + cs * b
    v0, v1 = -sn * c, cs * c
    c01 = u0 * u1 + v0 * v1
    return xp.stack([xp.stack([u0 * u0 + v0 * v0, c01], axis=-1), xp.stack([c01, u1 * u1 + v1 * v1], axis=-1)],
                    axis=-2)


def local_nll(err_local, a, b, c, xp=np):
    """-log N(err; 0, L L^T) of 2-D errors in the model's frame (..., 2) [nats; metres]."""
    z0 = err_local[..., 0] / a
    z1 = (err_local[..., 1] - b * z0) / c
    return 0.5 * (z0 * z0 + z1 * z1) + xp.log(a) + xp.log(c) + np.log(2.0 * np.pi)
