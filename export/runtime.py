"""Numpy-only runtime for the robot: loads an exported model file and predicts from raw tracks.

Imports numpy and the standard library only; Python 3.8 syntax, numpy >= 1.17 APIs.
Copy `export/runtime.py` and `export/features.py` to the robot; nothing else is needed.

Exported file format (the one definition; `export/writer.py` writes it)
----------------------------------------------------------------------
One `.npz` (a zip of `.npy` arrays, read with allow_pickle=False) holding:
  header                uint8 (bytes,)  UTF-8 JSON, below
  params/<path>         float32         network weights, flax parameter paths joined by "/",
                                        e.g. params/lstm_0/cell/ii/kernel (D, H), params/dense_0/bias (W,);
                                        (M, ...) for an ensemble of M members (header model.ensemble)
  norm/<name>           float32         standardisation fitted on the training split:
                                        traj_mean, traj_std (4,); ctx_mean, ctx_std (F,); tgt_mean, tgt_std (T_pred, 2);
                                        nbr_mean, nbr_std (4,), (7,) with nbr_interaction (models with neighbours)
header keys: magic ("CTXJAX-MODEL"), format_version (1: the plain network, every model option below
  at its MODEL_DEFAULTS value; 2: any option set; 3: cv_base "kalman" or "mix" (norm/kf_q, norm/kf_r (1,) hold
  the filter's fitted noise parameters) or "adaptive" (norm/kf_q (1,), norm/kf_r (J,) the bank); the writer writes the lowest that describes the file, so that
  an older runtime refuses a file with options it does not know instead of silently ignoring them),
  model_kind ("context" | "free"),
  rate_hz, t_obs, t_pred, feature_names, context_classes, clustering {eps, min_samples, vel_weight_s},
  model (ctxjax.config.ModelConfig without dropout: lstm_hidden, lstm_layers, ctx_hidden, ctx_clip,
  dense_hidden, residual_cv, frame, neighbours, nbr_hidden, nbr_interaction, decoder, layer_norm, residual_gate, mirror_average,
  ensemble, cv_base; a key absent from an older file takes the value that reproduces the older network), config (the full training
  config), normalisation (the norm/ names), tensors {name: shape}, training_data, git_revision.

The forward pass (Model.predict; the same as ctxjax/model.py, tested to 1e-5)
--------------------------------------------------------------------------
frame "heading": every input vector (positions relative to the present one, displacements, the
  heading (cos, sin) features, neighbours) is rotated so that the present displacement points along
  +x (unrotated when it is 0), and the predicted offsets are rotated back. "world": no rotation.
neighbours k > 0: the k nearest other people at the present step (relative position, velocity
  relative to the agent's own), standardised, two ReLU dense layers each, max-pooled over the
  present ones (0 when none) and concatenated to the LSTM summary; nbr_interaction: each neighbour's
  inputs also hold interaction() (distance, time and distance of closest approach), nbr_mean/std (7,).
decoder "lstm": an LSTM run over the T_pred future steps with the summary as input at every step,
  Dense(2) per step; "dense": one Dense(T_pred * 2). layer_norm: LayerNorm on the summary before
  the dense layers. residual_gate: the offset (metres, model frame) times sigmoid(Dense(1)) of the
  summary after the dense layers. mirror_average: the mean of the prediction and the mirrored
  prediction for the mirrored scene (y -> -y in every input vector), logits averaged alike.
  ensemble M > 1: every params/ tensor has a leading axis of M members; the prediction and logits
  are the members' mean (inside the mirror average). cv_base (base_prediction): the offset starts
  from the last displacement's extrapolation ("last"), from cv_kalman's present state ("kalman"), or
  from their mix by sigmoid(Dense(1)) "base_gate" of the summary after the dense layers ("mix"), or
  from kalman_bank's adaptive state ("adaptive"; its posterior (B, J) over the noise hypotheses is
  concatenated to the summary after the neighbours, before the layer norm and the dense layers).
A file with another magic, an unknown format version, missing tensors, a truncated zip, non-finite
weights or statistics, or a standard deviation <= 0 is refused with ModelFileError naming the file.
"""
from __future__ import print_function

import json
import zipfile

import numpy as np

try:  # the runtime works as `export.runtime` in the project and as a lone `runtime.py` on the robot
    from export import features
except ImportError:  # pragma: no cover - exercised on the robot only
    import features  # type: ignore

MAGIC = "CTXJAX-MODEL"
FORMAT_VERSION = 3  # the newest format this runtime reads (it reads every version from 1)
GRID_TOLERANCE = 1e-3  # largest allowed |t * rate - round(t * rate)| [steps]


HEADING_MIN_DISP = 1e-9  # [m] a present displacement shorter than this leaves the frame unrotated
LAYER_NORM_EPS = 1e-6  # flax.linen.LayerNorm's default epsilon
MODEL_DEFAULTS = {"frame": "world", "neighbours": 0, "nbr_hidden": 32, "nbr_interaction": False,
                  "decoder": "dense", "decoder_hidden": 64, "layer_norm": False, "ctx_clip": None,
                  "residual_gate": False, "mirror_average": False, "ensemble": 1,
                  "cv_base": "last"}  # header["model"] keys absent from older files


VERSION_3_OPTIONS = ("cv_base",)  # options that runtimes reading up to version 2 do not know


def format_version_for(model):
    """The lowest format version that describes a file with header["model"] `model`: 1 when every
    option has its MODEL_DEFAULTS value (the network the first runtimes compute), 3 when an option of
    VERSION_3_OPTIONS is set (cv_base "kalman": a version-2 runtime would silently use the last step),
    else 2."""
    if any(model.get(k, MODEL_DEFAULTS[k]) != MODEL_DEFAULTS[k] for k in VERSION_3_OPTIONS):
        return 3
    return 1 if all(model.get(k, v) == v for k, v in MODEL_DEFAULTS.items()) else 2


class ModelFileError(ValueError):
    """An exported model file that cannot be used; the message names the file and the problem."""


def fuse_lstm(p, dtype=np.float64):
    """One flax LSTMCell's weights with the gates side by side in the order i, f, o, g: (W (D, 4H), U (H, 4H),
    b (4H,)), the sigmoid gates' columns pre-scaled by 0.5 (exact) for sigmoid(x) = 0.5 * (tanh(x / 2) + 1)."""
    order = "ifog"
    hidden = p["hi/kernel"].shape[0]
    scale = np.full(4 * hidden, 0.5)
    scale[3 * hidden:] = 1.0
    w = np.concatenate([p["i" + g + "/kernel"] for g in order], axis=1) * scale
    u = np.concatenate([p["h" + g + "/kernel"] for g in order], axis=1) * scale
    b = np.concatenate([p["h" + g + "/bias"] for g in order]) * scale
    return w.astype(dtype), u.astype(dtype), b.astype(dtype)


def lstm_layer_fused(fused, x_BxTxD, mask_BxT):
    """lstm_layer with fuse_lstm's weights: per step one matmul and one tanh for the four gates."""
    w, u, b = fused
    bsz, t, d = x_BxTxD.shape
    hidden = u.shape[0]
    dtype = x_BxTxD.dtype
    # time-major, so that every per-step slice below is contiguous: input projections of all steps (T, B, 4H)
    xw = (np.ascontiguousarray(x_BxTxD.transpose(1, 0, 2)).reshape(t * bsz, d) @ w + b).reshape(t, bsz, 4 * hidden)
    c = np.zeros((bsz, hidden), dtype)
    h = np.zeros((bsz, hidden), dtype)
    out = np.empty((t, bsz, hidden), dtype)
    z = np.empty((bsz, 4 * hidden), dtype)
    full = np.asarray(mask_BxT, bool).all(axis=0)
    for s in range(t):
        np.matmul(h, u, out=z)
        z += xw[s]
        np.tanh(z, out=z)  # i, f, o: tanh(x / 2); g: tanh(x)
        sig = z[:, :3 * hidden]
        sig *= 0.5
        sig += 0.5  # i, f, o: sigmoid(x)
        new_c = sig[:, hidden:2 * hidden] * c
        new_c += sig[:, :hidden] * z[:, 3 * hidden:]
        if full[s]:
            c = new_c
            h = np.tanh(new_c, out=out[s])
            h *= sig[:, 2 * hidden:]
        else:  # the carry is held at masked steps
            new_h = np.tanh(new_c)
            new_h *= sig[:, 2 * hidden:]
            m = mask_BxT[:, s, None]
            c = np.where(m, new_c, c)
            h = np.where(m, new_h, h)
            out[s] = h
    return out.transpose(1, 0, 2)


def lstm_layer(p, x_BxTxD, mask_BxT):
    """Flax LSTMCell over time; the carry is held at masked steps. Returns h (B, T, H)."""
    return lstm_layer_fused(fuse_lstm(p, x_BxTxD.dtype), x_BxTxD, mask_BxT)


def heading_frame(disp_Bx2):
    """(cos, sin) (B,) of the present heading: the displacement's direction, (1, 0) where it is ~0."""
    d = np.asarray(disp_Bx2, np.float64)
    n = np.sqrt(np.sum(d * d, axis=-1))
    moving = n > HEADING_MIN_DISP
    safe = np.where(moving, n, 1.0)
    return np.where(moving, d[..., 0] / safe, 1.0), np.where(moving, d[..., 1] / safe, 0.0)


def to_local(v, cos, sin):
    """World vectors (B, ..., 2) into the heading frame of each row (cos, sin (B,))."""
    c = cos.reshape((-1,) + (1,) * (v.ndim - 2))
    s = sin.reshape((-1,) + (1,) * (v.ndim - 2))
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], axis=-1)


def to_world(v, cos, sin):
    """Inverse of to_local."""
    return to_local(v, cos, -sin)


VECTOR_COLUMNS = ((0, 1), (3, 4))  # context feature columns that are 2-D vectors: (dx, dy), (cos, sin) heading


MIRROR_XY = np.array([1.0, -1.0])  # the reflection y -> -y


def mirror_inputs(obs_xy, ctx, nbr):
    """The inputs of the scene mirrored in y: positions, the y component of every vector feature, neighbours."""
    ctx = np.array(ctx, copy=True)
    for _, j in VECTOR_COLUMNS:  # (dx, dy) -> (dx, -dy), (cos, sin) -> (cos, -sin); scalars are invariant
        ctx[..., j] *= -1.0
    return obs_xy * MIRROR_XY, ctx, None if nbr is None else nbr * np.tile(MIRROR_XY, 2)


def _stack(a, b):
    return None if a is None else np.concatenate([a, b], axis=0)


def local_inputs(obs_xy, obs_mask, ctx, nbr, frame):
    """The model's input vectors in its frame: (rel (B,T,2), ctx (B,T,F), nbr (B,K,4) or None, cos, sin).

    rel = position - present position; ctx's vector columns and nbr's (relative position, relative
    velocity) rotated for frame "heading". Masked entries must already be 0 (they stay 0).
    """
    rel = obs_xy - obs_xy[:, -1:, :]
    if frame == "world":
        cos, sin = np.ones(obs_xy.shape[0]), np.zeros(obs_xy.shape[0])
        return rel, ctx, nbr, cos, sin
    if frame != "heading":
        raise ValueError("model frame must be 'world' or 'heading', got {!r}".format(frame))
    cos, sin = heading_frame(ctx[:, -1, 0:2])
    ctx = np.array(ctx, copy=True)
    for i, j in VECTOR_COLUMNS:
        ctx[..., [i, j]] = to_local(ctx[..., [i, j]], cos, sin)
    if nbr is not None:
        nbr = np.concatenate([to_local(nbr[..., 0:2], cos, sin), to_local(nbr[..., 2:4], cos, sin)], axis=-1)
    return to_local(rel, cos, sin), ctx, nbr, cos, sin


def neighbours(xy_Ax2, mask_A, disp_Ax2, agents_B, k):
    """The k nearest other people of each agent in one frame: (nbr (B, k, 4), nbr_mask (B, k)).

    nbr[b, j] = (x_n - x_a, y_n - y_a, dx_n - dx_a, dy_n - dy_a) [m, m/step] of the j-th nearest person
    n != a present in the frame (mask_A), by distance (ties: lower index first); disp_Ax2 are the
    backward displacements of the frame (export.features' dx, dy). Slots beyond the people present are
    zero and masked. World frame.
    """
    agents_B = np.asarray(agents_B, np.int64)
    b = agents_B.shape[0]
    out = np.zeros((b, k, 4), np.float64)
    out_mask = np.zeros((b, k), bool)
    present = np.flatnonzero(mask_A)
    if b == 0 or k == 0 or present.size < 2:
        return out, out_mask
    pos = np.asarray(xy_Ax2, np.float64)[present]
    vel = np.asarray(disp_Ax2, np.float64)[present]
    where = np.searchsorted(present, agents_B)  # agents_B are present: their row in `present`
    d = pos[None, :, :] - pos[where][:, None, :]  # (B, P, 2)
    dist = np.sum(d * d, axis=-1)
    dist[np.arange(b), where] = np.inf  # not one's own neighbour
    n = min(k, present.size - 1)
    order = np.argsort(dist, axis=1, kind="stable")[:, :n]  # (B, n)
    rows = np.arange(b)[:, None]
    out[:, :n, 0:2] = d[rows, order]
    out[:, :n, 2:4] = vel[order] - vel[where][:, None, :]
    out_mask[:, :n] = True
    return out, out_mask


def interaction(nbr, horizon, xp=np):
    """(..., 3) per neighbour from nbr (..., 4) = (relative position p [m], relative velocity v [m/step]):
    the distance |p|, the time of closest approach t* = clip(-p.v / |v|^2, 0, horizon) as a fraction of
    the horizon, and the distance then |p + t* v|. Rotation and reflection invariant; zero rows give 0.
    xp: the array module (numpy here; jax.numpy in ctxjax/model.py, so that both compute one definition)."""
    p, v = nbr[..., 0:2], nbr[..., 2:4]
    vv = xp.sum(v * v, axis=-1)
    t = xp.clip(-xp.sum(p * v, axis=-1) / xp.maximum(vv, 1e-12), 0.0, float(horizon))
    t = xp.where(vv > 1e-12, t, 0.0)
    close = p + t[..., None] * v
    return xp.stack([xp.sqrt(xp.sum(p * p, axis=-1)), t / float(horizon), xp.sqrt(xp.sum(close * close, axis=-1))],
                    axis=-1)


def neighbour_inputs(lnbr, horizon, with_interaction, xp=np):
    """The neighbour encoder's inputs before standardisation: lnbr (..., 4), with interaction() appended."""
    return xp.concatenate([lnbr, interaction(lnbr, horizon, xp)], axis=-1) if with_interaction else lnbr


def cv_kalman(obs_xy, obs_mask, q, r, xp=np, loglik=False):
    """Present state of a constant-velocity Kalman filter over each window's valid observed steps:
    (position (B, 2), velocity (B, 2) [m/step]).

    Time in steps (dt = 1). Per axis the state is (p, v), independent and alike for x and y (isotropic
    noise), so one 2x2 covariance per window serves both axes. Model: p' = p + v, v' = v + w with the
    discrete white-noise acceleration covariance q * [[1/4, 1/2], [1/2, 1]] [m^2/step^4]; measurement
    z = p + e, e ~ N(0, r^2) [m]. Two-point start: at the first valid step the state is (z, 0); at the
    second, g steps later, (z, (z - z_first) / g) with covariance r^2 [[1, 1/g], [1/g, 2/g^2]]; after that
    predict + update, and a masked step is predicted only, so holes widen the covariance instead of
    faking a standing person. A window with one valid step gives velocity 0. The present step (T-1) must
    be valid. (The two-point start keeps every covariance on the scale of r^2, so float32 (JAX) and
    float64 (numpy) agree; a diffuse prior does not.) q and r: scalars, (1,) or one per window (B,).
    loglik: also return the innovations' Gaussian log-likelihood (B,) over the updates after the
    two-point start (constant 2 log 2 pi per update left out; 0 with fewer than three valid steps).
    Written here rather than taken from a library (filterpy, pykalman) because it must run batched,
    masked and identical in jax.numpy (ctxjax/model.py passes xp=jnp) and on the robot's bare numpy.
    """
    q = xp.asarray(q, obs_xy.dtype).reshape(-1)  # (1,) or (B,)
    r2 = xp.asarray(r, obs_xy.dtype).reshape(-1) ** 2
    b = obs_xy.shape[0]
    zero = xp.zeros((b,), obs_xy.dtype)
    ll = zero
    pos = obs_xy[:, 0, :] * 0.0
    vel = pos
    first_z, first_t = pos, zero
    p00, p01, p11 = zero, zero, zero
    count = xp.zeros((b,), obs_xy.dtype)  # valid steps seen so far (0, 1, 2 = two or more)
    for t in range(obs_xy.shape[1]):
        z = obs_xy[:, t, :]
        valid = obs_mask[:, t]
        pp = pos + vel  # predict
        a00 = p00 + 2.0 * p01 + p11 + 0.25 * q
        a01 = p01 + p11 + 0.5 * q
        a11 = p11 + q
        s = a00 + r2  # update with z
        k0, k1 = a00 / s, a01 / s
        innov = z - pp
        g = float(t) - first_t  # steps since the first valid one (>= 1 at the second)
        g_safe = xp.where(g > 0, g, 1.0)
        init1 = valid & (count == 0)
        init2 = valid & (count == 1)
        upd = valid & (count >= 2)
        if loglik:  # per axis -(innov^2 / s + log s) / 2, both axes share s
            ll = ll + xp.where(upd, -0.5 * (xp.sum(innov * innov, axis=-1) / s + 2.0 * xp.log(s)), 0.0)
        c1, c2, cu = init1[:, None], init2[:, None], upd[:, None]
        new_pos = xp.where(c1 | c2, z, xp.where(cu, pp + k0[:, None] * innov, pp))
        new_vel = xp.where(c1, 0.0 * z, xp.where(c2, (z - first_z) / g_safe[:, None],
                                                 xp.where(cu, vel + k1[:, None] * innov, vel)))
        n00 = xp.where(init1 | init2, r2 + zero, xp.where(upd, a00 - k0 * a00, a00))
        n01 = xp.where(init1, zero, xp.where(init2, r2 / g_safe, xp.where(upd, a01 - k0 * a01, a01)))
        n11 = xp.where(init1, zero, xp.where(init2, 2.0 * r2 / (g_safe * g_safe), xp.where(upd, a11 - k1 * a01, a11)))
        # before a row's first valid step pos and vel stay 0 (pp = 0); its covariance drifts there but is
        # overwritten at the first and the second valid step, so no separate "not started" branch is needed
        pos, vel, p00, p01, p11 = new_pos, new_vel, n00, n01, n11
        first_z = xp.where(c1, z, first_z)
        first_t = xp.where(init1, float(t) + zero, first_t)
        count = xp.minimum(count + xp.where(valid, 1.0, 0.0), 2.0)
    if loglik:
        return pos, vel, ll
    return pos, vel


# [m] the measurement-noise hypotheses of the adaptive filter (cv_base "adaptive"): from an annotated track
# (a few mm) to a jittery lidar/camera tracker (0.4 m); the exporter stores them as norm/kf_r
KF_BANK_R = (0.005, 0.02, 0.05, 0.1, 0.2, 0.4)


def kalman_bank(obs_xy, obs_mask, q, rs, xp=np):
    """An adaptive constant-velocity Kalman filter: cv_kalman run once per measurement-noise hypothesis
    r_j of rs (J,) with the same q, each window's states mixed by the posterior of the hypotheses under
    their innovations' likelihood (equal priors; multiple-model adaptive estimation). A clean track
    puts the weight on the small r (close to the last step), a jittery one on the large r (smoothing),
    without being told the noise level. Returns (position (B, 2), velocity (B, 2) [m/step],
    posterior (B, J)); with fewer than three valid steps there is no innovation and the posterior is
    uniform (every hypothesis then gives the same two-point state)."""
    rs = xp.asarray(rs, obs_xy.dtype).reshape(-1)
    j, b = rs.shape[0], obs_xy.shape[0]
    tiled_xy = xp.concatenate([obs_xy] * j, axis=0)  # (J*B, T, 2), hypothesis-major
    tiled_mask = xp.concatenate([obs_mask] * j, axis=0)
    pos, vel, ll = cv_kalman(tiled_xy, tiled_mask, q, xp.repeat(rs, b), xp, loglik=True)
    ll = ll.reshape(j, b)
    w = xp.exp(ll - xp.max(ll, axis=0, keepdims=True))
    w = w / xp.sum(w, axis=0, keepdims=True)  # (J, B)
    pos = xp.sum(w[..., None] * pos.reshape(j, b, 2), axis=0)
    vel = xp.sum(w[..., None] * vel.reshape(j, b, 2), axis=0)
    return pos, vel, xp.transpose(w)


CV_BASES = ("last", "kalman", "mix", "adaptive")


def base_prediction(obs_xy, obs_mask, ctx, t_pred, residual_cv, cv_base="last", kf_q=None, kf_r=None, xp=np,
                    gate=None, state=None):
    """(B, T_pred, 2): what the network predicts an offset from (masked entries of obs_xy / ctx already 0).

    residual_cv False: the present position at every step. cv_base "last": the present position plus
    k times the last displacement (ctx's dx, dy at the present step; 0 after a missed step). "kalman":
    cv_kalman's present position plus k times its velocity (kf_q, kf_r: the fitted noise parameters).
    "mix": gate * "last" + (1 - gate) * "kalman" (position and velocity), gate (B, 1) in (0, 1) learned
    per window (the network's sigmoid(Dense(1)) "base_gate"; None: 0, the Kalman base, as in the
    training statistics). "adaptive": kalman_bank's mixed state (kf_q: the fitted q, kf_r: the bank of r,
    (J,)); state: that (position, velocity) when the caller already has it. xp: the array module (numpy
    here and in training statistics; jax.numpy in ctxjax/model.py).
    """
    if cv_base not in CV_BASES:
        raise ValueError("model cv_base must be one of {}, got {!r}".format(CV_BASES, cv_base))
    if cv_base == "last":
        pos, vel = obs_xy[:, -1, :], ctx[:, -1, 0:2]
    elif cv_base == "adaptive":
        pos, vel = state if state is not None else kalman_bank(obs_xy, obs_mask, kf_q, kf_r, xp)[:2]
    else:
        pos, vel = cv_kalman(obs_xy, obs_mask, kf_q, kf_r, xp)
        if cv_base == "mix" and gate is not None:
            pos = gate * obs_xy[:, -1, :] + (1.0 - gate) * pos
            vel = gate * ctx[:, -1, 0:2] + (1.0 - gate) * vel
    steps = xp.arange(1, t_pred + 1, dtype=obs_xy.dtype)[None, :, None]
    if not residual_cv:
        return pos[:, None, :] + steps * 0.0
    return pos[:, None, :] + steps * vel[:, None, :]


def _layer_norm(p, name, x):
    mean = x.mean(axis=-1, keepdims=True)
    var = ((x - mean) ** 2).mean(axis=-1, keepdims=True)
    return (x - mean) / np.sqrt(var + LAYER_NORM_EPS) * p[name + "/scale"] + p[name + "/bias"]


def _dense(p, name, x):
    return x @ p[name + "/kernel"] + p[name + "/bias"]


def _scope(params, prefix):
    n = len(prefix) + 1
    return {k[n:]: v for k, v in params.items() if k.startswith(prefix + "/")}


def grid_from_tracks(t, ids, x, y, rate_hz, source="tracks"):
    """Tracks on the rate grid -> (xy (F, A, 2) NaN where absent, mask (F, A), unique ids (A,), times (F,)).

    t [s], ids, x, y [m] are 1-D arrays of equal length; every t must lie on the k / rate_hz grid.
    """
    t = np.asarray(t, np.float64)
    k_float = t * rate_hz
    k = np.round(k_float).astype(np.int64)
    off = np.abs(k_float - k)
    if off.size and (off > GRID_TOLERANCE).any():
        row = int(np.argmax(off))
        raise ValueError("{}: t={} is not on the {} Hz grid; resample the tracks to {} Hz first".format(
            source, t[row], rate_hz, rate_hz))
    uid, agent = np.unique(np.asarray(ids), return_inverse=True)
    agent = agent.reshape(-1)
    k0 = k.min() if k.size else 0
    n_frames = int(k.max() - k0 + 1) if k.size else 0
    if np.unique((k - k0) * max(len(uid), 1) + agent).size != k.size:
        raise ValueError("{}: two rows of one id fall on the same {} Hz step".format(source, rate_hz))
    xy = np.full((n_frames, len(uid), 2), np.nan)
    mask = np.zeros((n_frames, len(uid)), dtype=bool)
    xy[k - k0, agent, 0] = np.asarray(x, np.float64)
    xy[k - k0, agent, 1] = np.asarray(y, np.float64)
    mask[k - k0, agent] = True
    return xy, mask, uid, (k0 + np.arange(n_frames)) / rate_hz


class Model(object):
    """An exported predictor: `Model.load(path)`, then `predict(...)` or `predict_tracks(...)`."""

    def __init__(self, header, params, norm, source="<memory>"):
        self.header = header
        self.params = params
        self.norm = norm
        self.source = source
        self.kind = header["model_kind"]
        self.t_obs = int(header["t_obs"])
        self.t_pred = int(header["t_pred"])
        self.rate_hz = float(header["rate_hz"])
        self.clustering = header["clustering"]
        self.context_classes = list(header["context_classes"])
        self.dtype = np.float64  # inputs, positions and outputs
        self.net_dtype = np.float32  # LSTM and dense arithmetic, as trained in JAX
        self.model_cfg = dict(MODEL_DEFAULTS, **header["model"])
        if self.model_cfg["cv_base"] not in CV_BASES:
            raise ModelFileError("{}: unknown model cv_base {!r}".format(source, self.model_cfg["cv_base"]))
        for group, arrays in (("params", params), ("norm", norm)):  # NaN weights would give NaN trajectories
            for name in sorted(arrays):
                if not np.all(np.isfinite(arrays[name])):
                    raise ModelFileError("{}: {}/{} holds non-finite values".format(source, group, name))
        for name in sorted(norm):
            if name.endswith("_std") and not np.all(norm[name] > 0):
                raise ModelFileError("{}: norm/{} must be > 0 everywhere (a standard deviation), its minimum is {}".format(
                    source, name, float(np.min(norm[name]))))
        if self.model_cfg["cv_base"] != "last" and not all(k in norm for k in ("kf_q", "kf_r")):
            raise ModelFileError("{}: cv_base {!r} needs norm/kf_q and norm/kf_r".format(source, self.model_cfg["cv_base"]))
        if self.model_cfg["cv_base"] != "last":
            kq, kr = np.asarray(norm["kf_q"]), np.asarray(norm["kf_r"])
            if kq.size != 1 or not kr.size or not (np.all(np.isfinite(kq)) and np.all(np.isfinite(kr))
                                                     and np.all(kq >= 0) and np.all(kr > 0)):
                raise ModelFileError("{}: norm/kf_q must be one finite value >= 0 and norm/kf_r finite values > 0, "
                                     "got {} and {}".format(source, kq.tolist(), kr.tolist()))
            if (self.model_cfg["cv_base"] == "adaptive") != (kr.size > 1):
                raise ModelFileError("{}: cv_base {!r} with {} values in norm/kf_r".format(
                    source, self.model_cfg["cv_base"], kr.size))
        self.k_neighbours = int(self.model_cfg["neighbours"])
        self.members = int(self.model_cfg["ensemble"])
        per_member = ([params] if self.members == 1 else  # an ensemble's tensors are stacked on a leading axis
                      [{k: v[i] for k, v in params.items()} for i in range(self.members)])
        self._members = [self._prepare(p) for p in per_member]
        self._frame_cache = {}  # cluster indices of recent frames (features.grid_features' cache)

    def _prepare(self, params):
        """One network's weights in the runtime's dtype, its LSTM gates fused."""
        lstm = [fuse_lstm(_scope(params, "lstm_{}/cell".format(i)), self.net_dtype)
                for i in range(int(self.header["model"]["lstm_layers"]))]
        decoder = (fuse_lstm(_scope(params, "decoder/cell"), self.net_dtype)
                   if self.model_cfg["decoder"] == "lstm" else None)
        return {"lstm": lstm, "decoder": decoder, "net": {k: v.astype(self.net_dtype) for k, v in params.items()}}

    @classmethod
    def load(cls, path):
        path = str(path)
        try:
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
        except (IOError, OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
            raise ModelFileError("{}: not a readable model file ({}: {})".format(path, type(e).__name__, e)) from None
        if "header" not in data:
            raise ModelFileError("{}: no header; not a ctxjax model file".format(path))
        try:
            header = json.loads(bytes(bytearray(data.pop("header"))).decode("utf-8"))
        except ValueError as e:
            raise ModelFileError("{}: header is not valid JSON ({})".format(path, e)) from None
        if header.get("magic") != MAGIC:
            raise ModelFileError("{}: magic {!r}, expected {!r}".format(path, header.get("magic"), MAGIC))
        version = header.get("format_version")
        if not isinstance(version, int) or isinstance(version, bool) or not 1 <= version <= FORMAT_VERSION:
            raise ModelFileError("{}: format version {!r} is not supported (this runtime reads 1 to {})".format(
                path, version, FORMAT_VERSION))
        missing = [n for n in header.get("tensors", {}) if n not in data]
        if missing:
            raise ModelFileError("{}: tensors missing: {}".format(path, missing[:5]))
        for name, shape in header["tensors"].items():
            if list(data[name].shape) != list(shape):
                raise ModelFileError("{}: tensor {} has shape {}, header says {}".format(
                    path, name, data[name].shape, shape))
        params = {k[len("params/"):]: v.astype(np.float64) for k, v in data.items() if k.startswith("params/")}
        norm = {k[len("norm/"):]: v.astype(np.float64) for k, v in data.items() if k.startswith("norm/")}
        return cls(header, params, norm, source=path)

    def predict(self, obs_xy, obs_mask, ctx, nbr=None, nbr_mask=None):
        """Windows -> (pred (B, T_pred, 2) [m], logits (B, 3); zeros for a context-free model).

        obs_xy (B, T_obs, 2), obs_mask (B, T_obs) bool (True at the present step T_obs-1), ctx (B, T_obs, F);
        nbr (B, K, 4), nbr_mask (B, K) (neighbours(); needed when the model uses K >= model k neighbours).
        """
        obs_mask = np.asarray(obs_mask, bool)
        mk = obs_mask[..., None]
        obs_xy = np.where(mk, np.asarray(obs_xy, self.dtype), 0.0)
        ctx = np.where(mk, np.asarray(ctx, self.dtype), 0.0)
        k = self.k_neighbours
        if k:
            if nbr is None or nbr_mask is None or np.shape(nbr_mask)[1] < k:
                raise ValueError("{}: the model uses {} neighbours; pass nbr (B, >={}, 4) and nbr_mask".format(
                    self.source, k, k))
            nbr_mask = np.asarray(nbr_mask, bool)[:, :k]
            nbr = np.where(nbr_mask[..., None], np.asarray(nbr, self.dtype)[:, :k], 0.0)
        else:
            nbr = nbr_mask = None
        if not self.model_cfg["mirror_average"]:
            return self._members_mean(obs_xy, obs_mask, ctx, nbr, nbr_mask)
        b = obs_xy.shape[0]  # the scene and its mirror image in one batch of 2B; the mirror's prediction mirrored back
        m_xy, m_ctx, m_nbr = mirror_inputs(obs_xy, ctx, nbr)
        pred, logits = self._members_mean(_stack(obs_xy, m_xy), _stack(obs_mask, obs_mask), _stack(ctx, m_ctx),
                                          _stack(nbr, m_nbr), _stack(nbr_mask, nbr_mask))
        return 0.5 * (pred[:b] + pred[b:] * MIRROR_XY), 0.5 * (logits[:b] + logits[b:])

    def _members_mean(self, obs_xy, obs_mask, ctx, nbr, nbr_mask):
        """The network's (pred, logits), or the mean over an ensemble's members."""
        rel, lctx, lnbr, cos, sin = local_inputs(obs_xy, obs_mask, ctx, nbr, self.model_cfg["frame"])
        if lnbr is not None:  # the encoder's inputs, (B, K, 4 or 7)
            lnbr = neighbour_inputs(lnbr, self.t_pred, self.model_cfg["nbr_interaction"])
        local = rel, lctx, lnbr, cos, sin  # shared by the members
        outs = [self._forward(m, obs_xy, obs_mask, ctx, nbr_mask, local) for m in self._members]
        if len(outs) == 1:
            return outs[0]
        return sum(o[0] for o in outs) / len(outs), sum(o[1] for o in outs) / len(outs)

    def _forward(self, member, obs_xy, obs_mask, ctx, nbr_mask, local):
        """One network (`member`: _prepare's weights) on inputs whose padded entries are zero; `local`:
        local_inputs() of them, the neighbours already as neighbour_inputs()."""
        p, nm, mcfg, nd = member["net"], self.norm, self.model_cfg, self.net_dtype
        mk = obs_mask[..., None]
        k = self.k_neighbours
        rel, lctx, lnbr, cos, sin = local
        traj = np.concatenate([rel * mk, lctx[..., 0:2] * mk], axis=-1)  # (B, T, 4)
        h = ((traj - nm["traj_mean"]) / nm["traj_std"] * mk).astype(nd)
        for fused in member["lstm"]:
            h = lstm_layer_fused(fused, h, obs_mask) * mk  # (B, T, H)
        z = h[:, -1, :]
        if self.kind == "context":
            c = (lctx - nm["ctx_mean"]) / nm["ctx_std"] * mk  # (B, T, F)
            if mcfg.get("ctx_clip") is not None:
                c = np.clip(c, -mcfg["ctx_clip"], mcfg["ctx_clip"])
            c = np.concatenate([c.reshape(c.shape[0], -1), obs_mask.astype(self.dtype)], axis=-1).astype(nd)
            z = np.concatenate([z, np.maximum(_dense(p, "ctx_dense", c), 0.0)], axis=-1)
        if k:
            nm_k = nbr_mask[..., None]
            e = ((lnbr - nm["nbr_mean"]) / nm["nbr_std"] * nm_k).astype(nd)  # lnbr: neighbour_inputs()
            e = np.maximum(_dense(p, "nbr_dense_0", e), 0.0)
            e = np.maximum(_dense(p, "nbr_dense_1", e), 0.0) * nm_k
            z = np.concatenate([z, e.max(axis=1)], axis=-1)  # ReLU >= 0: absent slots (0) never win
        state = None
        if mcfg["cv_base"] == "adaptive":  # the filter bank's state, and its posterior (B, J) as a noise estimate
            kpos, kvel, post = kalman_bank(obs_xy, obs_mask, nm["kf_q"], nm["kf_r"])
            state = (kpos, kvel)
            z = np.concatenate([z, post.astype(nd)], axis=-1)
        if mcfg["layer_norm"]:
            z = _layer_norm(p, "layer_norm", z)
        for i in range(len(mcfg["dense_hidden"])):
            z = np.maximum(_dense(p, "dense_{}".format(i), z), 0.0)
        if member["decoder"] is not None:
            seq = np.repeat(z[:, None, :], self.t_pred, axis=1)
            hd = lstm_layer_fused(member["decoder"], seq, np.ones(seq.shape[:2], bool))  # (B, P, Hd)
            out = _dense(p, "traj_head", hd).astype(self.dtype)
        else:
            out = _dense(p, "traj_head", z).astype(self.dtype).reshape(-1, self.t_pred, 2)
        gate = None
        if mcfg["cv_base"] == "mix":  # (B, 1): how much of the last step's extrapolation, against the filter's
            gate = 1.0 / (1.0 + np.exp(-_dense(p, "base_gate", z).astype(self.dtype)))
        base = base_prediction(obs_xy, obs_mask, ctx, self.t_pred, mcfg["residual_cv"], mcfg["cv_base"],
                               nm.get("kf_q"), nm.get("kf_r"), gate=gate, state=state)
        resid = out * nm["tgt_std"] + nm["tgt_mean"]
        if mcfg["residual_gate"]:
            g = _dense(p, "gate", z).astype(self.dtype)  # (B, 1)
            resid = resid * (1.0 / (1.0 + np.exp(-g)))[:, :, None]
        pred = base + to_world(resid, cos, sin)
        logits = _dense(p, "ctx_head", z).astype(self.dtype) if self.kind == "context" else np.zeros((pred.shape[0], 3))
        return pred, logits

    def windows_from_tracks(self, t, ids, x, y, min_obs=None):
        """Windows ending at the latest time in the tracks, for every agent present then with >= min_obs steps.

        Returns {"ids" (B,), "obs_xy", "obs_mask", "ctx", "nbr" (B, k, 4), "nbr_mask" (B, k), "t_last"} with
        k = the model's neighbours (the arguments of predict()). Uses T_obs + 1 frames of history: the
        extra frame gives the displacement at the first observed step, as in the offline preparation.
        """
        min_obs = int(self.header.get("min_obs", 2)) if min_obs is None else min_obs
        t = np.asarray(t, np.float64)
        t_last = float(np.max(t))
        keep = t >= t_last - (self.t_obs + 0.5) / self.rate_hz
        xy, mask, uid, _ = grid_from_tracks(t[keep], np.asarray(ids)[keep], np.asarray(x)[keep],
                                            np.asarray(y)[keep], self.rate_hz)
        cache = self._frame_cache
        feats = features.grid_features(xy, mask, 1.0 / self.rate_hz, eps=self.clustering["eps"],
                                       min_samples=self.clustering["min_samples"],
                                       vel_weight_s=self.clustering["vel_weight_s"], cache=cache,
                                       from_frame=xy.shape[0] - self.t_obs)  # earlier frames are cut below
        for key in list(cache)[:-2 * (self.t_obs + 1)]:  # keep the most recent frames (list(): thread-safe)
            cache.pop(key, None)
        xy, mask, feats = xy[-self.t_obs:], mask[-self.t_obs:], feats[-self.t_obs:]  # (T, A, ...)
        if xy.shape[0] < self.t_obs:  # shorter history than one window: pad at the front, masked
            pad = self.t_obs - xy.shape[0]
            xy = np.concatenate([np.full((pad,) + xy.shape[1:], np.nan), xy])
            mask = np.concatenate([np.zeros((pad, mask.shape[1]), bool), mask])
            feats = np.concatenate([np.zeros((pad,) + feats.shape[1:], feats.dtype), feats])
        sel = mask[-1] & (mask.sum(0) >= min_obs)
        obs_xy = np.nan_to_num(np.transpose(xy[:, sel], (1, 0, 2)))
        nbr, nbr_mask = neighbours(np.nan_to_num(xy[-1]), mask[-1], feats[-1, :, 0:2], np.flatnonzero(sel),
                                   self.k_neighbours)
        return {"ids": uid[sel], "obs_xy": obs_xy, "obs_mask": mask[:, sel].T,
                "ctx": np.transpose(feats[:, sel], (1, 0, 2)), "nbr": nbr, "nbr_mask": nbr_mask, "t_last": t_last}

    def predict_windows(self, w):
        """predict() on the dict of windows_from_tracks (or of a prepared split)."""
        return self.predict(w["obs_xy"], w["obs_mask"], w["ctx"], w.get("nbr"), w.get("nbr_mask"))

    def predict_tracks(self, t, ids, x, y, min_obs=None):
        """Raw tracks (on the model's rate grid) -> {id: {"t": (T_pred,), "xy": (T_pred, 2), "context": str}}."""
        w = self.windows_from_tracks(t, ids, x, y, min_obs)
        uid, t_last = w["ids"], w["t_last"]
        if uid.size == 0:
            return {}
        pred, logits = self.predict_windows(w)
        times = t_last + np.arange(1, self.t_pred + 1) / self.rate_hz
        out = {}
        for i, a in enumerate(uid.tolist()):
            context = self.context_classes[int(np.argmax(logits[i]))] if self.kind == "context" else None
            out[a] = {"t": times, "xy": pred[i], "context": context}
        return out
