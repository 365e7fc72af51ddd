"""The model's frame and the mirror, written once for numpy (the robot, the normalisation statistics) and
for jax.numpy (the model): every function takes the array module `xp` (numpy by default).

numpy works in float64 (the frame of each row is computed in float64 whatever the input's dtype, as the
robot and the training statistics always have); jax.numpy in the model's dtype.
"""
from __future__ import annotations

import numpy as np

HEADING_MIN_DISP = 1e-9  # [m] a present displacement shorter than this leaves the frame unrotated
VECTOR_COLUMNS = ((0, 1), (3, 4))  # context feature columns that are 2-D vectors: (dx, dy), (cos, sin) heading
MIRROR_XY = (1.0, -1.0)  # the reflection y -> -y
FRAMES = ("world", "heading")


def _set_columns(a, columns, values, xp):
    """a with a[..., columns] = values (a copy for numpy; an .at update for jax.numpy)."""
    if xp is np:
        out = np.array(a, copy=True)
        out[..., columns] = values
        return out
    return a.at[..., columns].set(values)


def _norm(disp_Bx2, xp):
    d = np.asarray(disp_Bx2, np.float64) if xp is np else disp_Bx2
    return d, xp.sqrt(xp.sum(d * d, axis=-1))


def heading_frame(disp_Bx2, xp=np):
    """(cos, sin) (B,) of the present heading: the displacement's direction, (1, 0) where it is ~0."""
    d, n = _norm(disp_Bx2, xp)
    moving = n > HEADING_MIN_DISP
    safe = xp.where(moving, n, 1.0)
    return xp.where(moving, d[..., 0] / safe, 1.0), xp.where(moving, d[..., 1] / safe, 0.0)


def present_heading(ctx, track=None):
    """The displacement (B, 2) whose direction is the heading frame: the last one of the context features, or
    with track (smooth_inputs: the filter bank's positions and velocities) the present filtered velocity."""
    return ctx[:, -1, 0:2] if track is None else track[1][:, -1]


def heading_undefined(disp_Bx2, xp=np):
    """(B,) bool: the present heading has no direction (heading_frame falls back to (1, 0) there)."""
    return ~(_norm(disp_Bx2, xp)[1] > HEADING_MIN_DISP)


def rotate_quarter(v, k, xp=np):
    """Vectors (..., 2) rotated anticlockwise by k quarter turns: swaps and sign flips, exact in floating point."""
    k %= 4
    if k == 0:
        return v
    if k == 2:
        return -v
    x, y = v[..., 0], v[..., 1]
    return xp.stack([-y, x], axis=-1) if k == 1 else xp.stack([y, -x], axis=-1)


def rotate_inputs(obs_xy, ctx, nbr, k, xp=np):
    """The inputs of the scene rotated by k quarter turns about the origin (as mirror_inputs): positions, every
    vector feature, neighbours (B, K, 4: relative position and relative velocity)."""
    for i, j in VECTOR_COLUMNS:
        ctx = _set_columns(ctx, [i, j], rotate_quarter(ctx[..., [i, j]], k, xp), xp)
    if nbr is not None:
        nbr = xp.concatenate([rotate_quarter(nbr[..., 0:2], k, xp), rotate_quarter(nbr[..., 2:4], k, xp)], axis=-1)
    return rotate_quarter(obs_xy, k, xp), ctx, nbr


def quarter_turns(obs_xy, ctx, nbr, xp=np):
    """model.still_average's extra inputs: the scene turned by 1, 2 and 3 quarter turns (rotate_inputs), stacked
    turn-major (3S rows for S windows); nbr may be None."""
    turns = [rotate_inputs(obs_xy, ctx, nbr, q, xp) for q in (1, 2, 3)]
    return tuple(None if t[0] is None else xp.concatenate(t) for t in zip(*turns))


def quarter_mean(out, turned, vector=True, xp=np):
    """The mean of the outputs `out` (S, ...) of S windows and of `turned` (3S, ...), the outputs for their
    quarter_turns() inputs, each turned back first (vector: outputs (..., 2) in the world frame; else scalars,
    e.g. logits); summed in the order of the turns."""
    s = out.shape[0]
    back = [turned[(q - 1) * s:q * s] for q in (1, 2, 3)]
    if vector:
        back = [rotate_quarter(v, -q, xp) for q, v in zip((1, 2, 3), back)]
    return (out + back[0] + back[1] + back[2]) / 4.0


def to_local(v, cos, sin, xp=np):
    """World vectors (B, ..., 2) into the heading frame of each row (cos, sin (B,))."""
    shape = (-1,) + (1,) * (v.ndim - 2)
    c, s = cos.reshape(shape), sin.reshape(shape)
    return xp.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def to_world(v, cos, sin, xp=np):
    """Inverse of to_local."""
    return to_local(v, cos, -sin, xp)


def mirror_xy(v, xp=np):
    """The reflection y -> -y of vectors (..., 2) (exact: a sign flip)."""
    return v * xp.asarray(MIRROR_XY, v.dtype)


def mirror_inputs(obs_xy, ctx, nbr, xp=np):
    """The inputs of the scene mirrored in y: positions, the y component of every vector feature, neighbours
    (B, K, 4: relative position and relative velocity)."""
    ys = [j for _, j in VECTOR_COLUMNS]  # (dx, dy) -> (dx, -dy), (cos, sin) -> (cos, -sin); scalars are invariant
    ctx = _set_columns(ctx, ys, -ctx[..., ys], xp)
    if nbr is not None:
        nbr = xp.concatenate([mirror_xy(nbr[..., 0:2], xp), mirror_xy(nbr[..., 2:4], xp)], axis=-1)
    return mirror_xy(obs_xy, xp), ctx, nbr


def local_inputs(obs_xy, ctx, nbr, frame, track=None, xp=np):
    """The model's input vectors in its frame: (rel (B,T,2), ctx (B,T,F), nbr (B,K,4) or None, cos, sin).

    rel = position - present position; ctx's vector columns and nbr's (relative position, relative
    velocity) rotated for frame "heading". Masked entries must already be 0 (they stay 0; rel is not
    masked here, the callers multiply by the mask). track (smooth_inputs): (positions, velocities)
    (B, T, 2) of the adaptive filter, which then give rel and the present heading instead of the raw
    positions and the last raw displacement.
    """
    pos, heading = (obs_xy if track is None else track[0]), present_heading(ctx, track)
    rel = pos - pos[:, -1:, :]
    b = obs_xy.shape[0]
    if frame == "world":
        dtype = np.float64 if xp is np else obs_xy.dtype
        return rel, ctx, nbr, xp.ones((b,), dtype), xp.zeros((b,), dtype)
    if frame != "heading":
        raise ValueError("model frame must be 'world' or 'heading', got {!r}".format(frame))
    cos, sin = heading_frame(heading, xp)
    for i, j in VECTOR_COLUMNS:
        ctx = _set_columns(ctx, [i, j], to_local(ctx[..., [i, j]], cos, sin, xp), xp)
    if nbr is not None:
        nbr = xp.concatenate([to_local(nbr[..., 0:2], cos, sin, xp), to_local(nbr[..., 2:4], cos, sin, xp)], axis=-1)
    return to_local(rel, cos, sin, xp), ctx, nbr, cos, sin
