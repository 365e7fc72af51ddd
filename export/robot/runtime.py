"""Numpy-only runtime for the robot: loads an exported model file and predicts from raw tracks.

Imports numpy and the standard library only; Python 3.8 syntax, numpy >= 1.17 APIs.
Copy `export/robot/runtime.py` and `export/robot/features.py` to the robot; nothing else is needed.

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
  the filter's fitted noise parameters) or "adaptive" (norm/kf_q (1,), norm/kf_r (J,) the bank); 4: modes;
  5: still_filter (norm/kf_still_q (1,)); 6: ar_filter (norm/kf_ar (A, 3)) and slow_filter (norm/kf_q (Q,));
  7: scene_noise (norm/scene_mean, norm/scene_std (2,)); 8: still_average (no tensors: how the network is run);
  the writer writes the lowest that describes the file, so that an older runtime refuses a file with options it
  does not know instead of silently ignoring them; this runtime refuses a file whose options its version does not allow),
  model_kind ("context" | "free"),
  rate_hz, t_obs, t_pred, feature_names, context_classes, clustering {eps, min_samples, vel_weight_s},
  model (configs.schema.ModelConfig without dropout: lstm_hidden, lstm_layers, ctx_hidden, ctx_clip,
  dense_hidden, residual_cv, frame, neighbours, nbr_hidden, nbr_interaction, decoder, layer_norm, residual_gate, mirror_average,
  still_average, ensemble, cv_base, smooth_inputs, modes, still_filter, ar_filter, slow_filter, scene_noise; a key absent
  from an older file
  takes the value that reproduces the older network), config (the full training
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
  still_average (frame "heading"): a window whose present heading has no direction (shorter than
  geometry.HEADING_MIN_DISP; the frame falls back to (1, 0)) gets the mean of the (mirror-averaged)
  predictions for its scene turned by 0, 90, 180 and 270 degrees about the origin, each turned back
  (geometry.quarter_turns, quarter_mean); logits averaged alike; every other window is unchanged.
  ensemble M > 1: every params/ tensor has a leading axis of M members; the prediction and logits
  are the members' mean (inside the mirror average). cv_base (base_prediction): the offset starts
  from the last displacement's extrapolation ("last"), from cv_kalman's present state ("kalman"), or
  from their mix by sigmoid(Dense(1)) "base_gate" of the summary after the dense layers ("mix"), or
  from kalman_bank's adaptive state ("adaptive"; its posterior (B, J) over the noise hypotheses is
  concatenated to the summary after the neighbours, before the layer norm and the dense layers).
  still_filter (with cv_base "adaptive"): the bank also holds J standing hypotheses (still_kalman,
  norm/kf_still_q (1,) their position noise), its posterior (B, 2J) joins the summary instead.
  ar_filter (with still_filter): the bank also holds A correlated-noise hypotheses, moving and standing
  (ar_kalman, norm/kf_ar (A, 3)); its posterior (B, 2J + 2A) joins the summary. slow_filter (with ar_filter):
  every moving hypothesis also at the further process-noise levels of norm/kf_q (Q,) (KF_Q_FACTORS times the
  fitted q); the posterior is (B, (Q + 1)(J + A)).
  scene_noise: the windows' scene jitter (B, 2) (features.scene_noise over everyone in view; predict's
  scene argument, windows_from_tracks computes it), standardised by norm/scene_mean, scene_std, is
  concatenated to the summary after the bank's posterior.
  smooth_inputs (with cv_base "adaptive"): the LSTM's inputs are the filter bank's track instead of the
  raw one (filtered positions relative to the present filtered one, filtered velocities instead of
  the raw displacements), and the heading frame is that of the filtered present velocity; the
  context features and the neighbours stay raw.

What Model.load refuses (one ModelFileError "PATH: problem", naming the header key or the tensor)
------------------------------------------------------------------------------------------------
Nothing it cannot use gets past the load: no TypeError / KeyError, no failure later in predict(), and
no file that would compute another network than the one trained.
  The archive: a missing or unreadable file, not a zip (a lone .npy: said so), a cut or damaged zip
  or member (bad CRC), a member that is not a .npy, appears twice, or is not listed in header tensors;
  a member larger than its listed shape needs (4 bytes per float32 plus NPY_HEADER_MAX bytes) or a
  header above MAX_HEADER_BYTES, refused from the zip directory before anything is read; a member
  whose own .npy header has another dtype (header: 1-D uint8, tensors: float32) or shape than listed,
  refused before its data is read. Arrays are read with np.load(allow_pickle=False).
  The header: not UTF-8 JSON or not an object; another magic; a format_version outside 1..FORMAT_VERSION;
  a missing key; model_kind not "context" | "free"; rate_hz not a finite number in (0, MAX_RATE_HZ];
  t_obs not an int in 2..MAX_STEPS, t_pred not in 1..MAX_STEPS, min_obs (optional, default 2) not in
  1..t_obs; feature_names other than export/robot/features.py's FEATURE_NAMES (the columns this runtime
  computes and rotates); context_classes not 3 strings; clustering not exactly {eps > 0, min_samples
  int >= 1, vel_weight_s >= 0} (finite numbers); tensors not {name: [int >= 0, ...]}.
  The model options (header model): a key this runtime does not know (MODEL_DEFAULTS, MODEL_REQUIRED,
  kind: a newer writer's option, or dropout, which the writer leaves out), a missing MODEL_REQUIRED key,
  kind other than model_kind, a value of another type or range (OPTION_RULES: sizes ints >= 1,
  lstm_layers and len(dense_hidden) <= MAX_LAYERS, neighbours 0..MAX_NEIGHBOURS, frame "world" |
  "heading", decoder "dense" | "lstm", cv_base in CV_BASES, ctx_clip null or > 0, flags true | false;
  an option without a rule: the type of its MODEL_DEFAULTS value), and an option the file's
  format_version does not allow (format_version_for: version 1 with any option away from its
  default, version 2 with a VERSION_3_OPTIONS option set).
  The tensors: not those the options need (model_tensors: one missing, a weight the options do not use,
  or another shape; numpy would broadcast some silently; an unused statistic is allowed); non-finite
  weights or statistics; a standard deviation <= 0; filter parameters kf_q not one value >= 0, kf_r
  not > 0, or a bank of fewer than two;
  kf_still_q not one value > 0; kf_ar not rows (std > 0, phi in [0, 1), white std > 0); ar_filter without
  still_filter.
"""
from __future__ import print_function

import json
import zipfile

import numpy as np
from numpy.lib import format as npy_format

try:  # the runtime works as `export.robot.runtime` in the project and as a lone `runtime.py` on the robot
    from export.robot import clustering, features, mixture
    from export.robot.geometry import (heading_undefined, local_inputs, mirror_inputs, mirror_xy, present_heading,
                                       quarter_mean, quarter_turns, to_local, to_world)
except ImportError:  # pragma: no cover - exercised on the robot only
    import clustering  # type: ignore
    import features  # type: ignore
    import mixture  # type: ignore
    from geometry import (heading_undefined, local_inputs, mirror_inputs, mirror_xy, present_heading,  # type: ignore
                          quarter_mean, quarter_turns, to_local, to_world)

MAGIC = "CTXJAX-MODEL"
FORMAT_VERSION = 8  # the newest format this runtime reads (it reads every version from 1)
GRID_TOLERANCE = 1e-3  # largest allowed |t * rate - round(t * rate)| [steps]


LAYER_NORM_EPS = 1e-6  # flax.linen.LayerNorm's default epsilon
MODEL_DEFAULTS = {"frame": "world", "neighbours": 0, "nbr_hidden": 32, "nbr_interaction": False,
                  "decoder": "dense", "decoder_hidden": 64, "layer_norm": False, "ctx_clip": None,
                  "residual_gate": False, "mirror_average": False, "ensemble": 1,
                  "cv_base": "last", "smooth_inputs": False, "modes": 0,
                  "still_filter": False, "ar_filter": False,
                  "slow_filter": False, "scene_noise": False,
                  "still_average": False}  # header["model"] keys absent from older files


VERSION_3_OPTIONS = ("cv_base", "smooth_inputs")  # options that runtimes reading up to version 2 do not know
VERSION_4_OPTIONS = ("modes",)  # options that runtimes reading up to version 3 do not know
VERSION_5_OPTIONS = ("still_filter",)  # options that runtimes reading up to version 4 do not know
VERSION_6_OPTIONS = ("ar_filter", "slow_filter")  # options that runtimes reading up to version 5 do not know
VERSION_7_OPTIONS = ("scene_noise",)  # options that runtimes reading up to version 6 do not know
VERSION_8_OPTIONS = ("still_average",)  # options that runtimes reading up to version 7 do not know


def format_version_for(model):
    """The lowest format version that describes a file with header["model"] `model`: 1 when every
    option has its MODEL_DEFAULTS value (the network the first runtimes compute), 3 when an option of
    VERSION_3_OPTIONS is set (cv_base "kalman": a version-2 runtime would silently use the last step),
    else 2; 4 when an option of VERSION_4_OPTIONS is set (modes: a mixture head); 5 with VERSION_5_OPTIONS
    (still_filter: the filter bank's standing hypotheses), 6 with VERSION_6_OPTIONS (ar_filter: its
    correlated-noise hypotheses; slow_filter: its second process-noise level), 7 with VERSION_7_OPTIONS
    (scene_noise: the scene's jitter as an input), 8 with VERSION_8_OPTIONS (still_average: the mean over quarter turns
    where the heading has no direction)."""
    if any(model.get(k, MODEL_DEFAULTS[k]) != MODEL_DEFAULTS[k] for k in VERSION_8_OPTIONS):
        return 8
    if any(model.get(k, MODEL_DEFAULTS[k]) != MODEL_DEFAULTS[k] for k in VERSION_7_OPTIONS):
        return 7
    if any(model.get(k, MODEL_DEFAULTS[k]) != MODEL_DEFAULTS[k] for k in VERSION_6_OPTIONS):
        return 6
    if any(model.get(k, MODEL_DEFAULTS[k]) != MODEL_DEFAULTS[k] for k in VERSION_5_OPTIONS):
        return 5
    if any(model.get(k, MODEL_DEFAULTS[k]) != MODEL_DEFAULTS[k] for k in VERSION_4_OPTIONS):
        return 4
    if any(model.get(k, MODEL_DEFAULTS[k]) != MODEL_DEFAULTS[k] for k in VERSION_3_OPTIONS):
        return 3
    return 1 if all(model.get(k, v) == v for k, v in MODEL_DEFAULTS.items()) else 2


class ModelFileError(ValueError):
    """An exported model file that cannot be used; the message names the file and the problem."""


def fuse_lstm(p, dtype=np.float64):
    """One flax LSTMCell's weights with the gates stacked in the order i, f, o, g, transposed for
    lstm_layer_fused: (W^T (4H, D), U^T (4H, H), b (4H, 1)), the sigmoid gates' rows scaled by -1 and the
    cell gate's by -2 (exact), so that one exp gives all four: sigmoid(x) = 1 / (1 + exp(-x)) and
    tanh(x) = 2 / (1 + exp(-2x)) - 1."""
    order = "ifog"
    hidden = p["hi/kernel"].shape[0]
    scale = np.full(4 * hidden, -1.0)
    scale[3 * hidden:] = -2.0
    w = np.concatenate([p["i" + g + "/kernel"] for g in order], axis=1) * scale
    u = np.concatenate([p["h" + g + "/kernel"] for g in order], axis=1) * scale
    b = np.concatenate([p["h" + g + "/bias"] for g in order]) * scale
    return (np.ascontiguousarray(w.T, dtype), np.ascontiguousarray(u.T, dtype),
            np.ascontiguousarray(b[:, None], dtype))


def lstm_layer_fused(fused, x_BxTxD, mask_BxT):
    """lstm_layer with fuse_lstm's weights: per step one matmul and one exp for the four gates. An input of
    one step (B, 1, D) with a mask of T steps is the same input at every step (the decoder's), projected once.

    Units along rows, people along columns (z = U^T h, (4H, B)): every gate's block is then a contiguous run of
    rows and the cell updates work in place (~12 % faster per layer than people along rows at the robot's 20
    people and 64 units). The gates come from one exp and two divisions instead of a tanh (numpy's float32 exp
    is vectorised, its tanh is not: 6-10 % less per layer at 20-40 people); exp overflows to inf for a
    saturated gate, which gives its limit (0, or -1 for the cell gate) exactly."""
    wt, ut, bt = fused
    bsz, t_in, d = x_BxTxD.shape
    t = mask_BxT.shape[1]
    hidden = ut.shape[1]
    dtype = x_BxTxD.dtype
    xw = wt @ np.ascontiguousarray(x_BxTxD.transpose(1, 2, 0))  # input projections of all steps (T, 4H, B)
    xw += bt
    if t_in != t:
        if t_in != 1:
            raise ValueError("lstm input of {} steps with a mask of {}".format(t_in, t))
        xw = np.broadcast_to(xw, (t, 4 * hidden, bsz))
    c = np.zeros((hidden, bsz), dtype)
    h = np.zeros((hidden, bsz), dtype)
    out = np.empty((t, hidden, bsz), dtype)
    z = np.empty((4 * hidden, bsz), dtype)
    ig = np.empty((hidden, bsz), dtype)
    sig = z[:3 * hidden]
    i_gate, f_gate, o_gate, g_gate = (z[k * hidden:(k + 1) * hidden] for k in range(4))
    mask_BxT = np.asarray(mask_BxT, bool)
    full = mask_BxT.all(axis=0)
    with np.errstate(over="ignore"):
        for s in range(t):
            np.matmul(ut, h, out=z)
            z += xw[s]  # -x (i, f, o), -2x (g)
            np.exp(z, out=z)
            z += 1.0
            np.divide(1.0, sig, out=sig)  # i, f, o: sigmoid(x)
            np.divide(2.0, g_gate, out=g_gate)
            g_gate -= 1.0  # g: tanh(x)
            np.multiply(i_gate, g_gate, out=ig)
            if full[s]:
                c *= f_gate
                c += ig
                h = np.tanh(c, out=out[s])
                h *= o_gate
            else:  # the carry is held at masked steps
                new_c = f_gate * c
                new_c += ig
                new_h = np.tanh(new_c)
                new_h *= o_gate
                m = mask_BxT[:, s]
                c = np.where(m, new_c, c)
                h = np.where(m, new_h, h)
                out[s] = h
    return out.transpose(2, 0, 1)


def lstm_layer(p, x_BxTxD, mask_BxT):
    """Flax LSTMCell over time; the carry is held at masked steps. Returns h (B, T, H)."""
    return lstm_layer_fused(fuse_lstm(p, x_BxTxD.dtype), x_BxTxD, mask_BxT)


def _stack(a, b):
    return None if a is None else np.concatenate([a, b], axis=0)


def neighbours(xy_Ax2, mask_A, disp_Ax2, agents_B, k):
    """The k nearest other people of each agent in one frame: (nbr (B, k, 4), nbr_mask (B, k)).

    nbr[b, j] = (x_n - x_a, y_n - y_a, dx_n - dx_a, dy_n - dy_a) [m, m/step] of the j-th nearest person
    n != a present in the frame (mask_A), by distance (ties: lower index first); disp_Ax2 are the
    backward displacements of the frame (export.robot.features' dx, dy). Slots beyond the people present are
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


def cv_kalman(obs_xy, obs_mask, q, r, xp=np, loglik=False, sequence=False, fast=True):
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
    sequence: also return the filtered state after every step, positions and velocities (B, T, 2) each
    (0 before a row's first valid step; the prediction at a masked step).
    fast: with numpy and every step valid (the robot's usual tick), the same arithmetic without the
    per-row branches (_cv_kalman_full; bitwise equal, tested), about 2x faster.
    Written here rather than taken from a library (filterpy, pykalman) because it must run batched,
    masked and identical in jax.numpy (ctxjax/model.py passes xp=jnp) and on the robot's bare numpy.
    """
    q = xp.asarray(q, obs_xy.dtype).reshape(-1)  # (1,) or (B,)
    r2 = xp.asarray(r, obs_xy.dtype).reshape(-1) ** 2
    if fast and xp is np and obs_xy.shape[1] >= 2 and bool(np.all(obs_mask)):
        return _cv_kalman_full(obs_xy, q, r2, loglik, sequence)
    b = obs_xy.shape[0]
    zero = xp.zeros((b,), obs_xy.dtype)
    ll = zero
    pos = obs_xy[:, 0, :] * 0.0
    vel = pos
    first_z, first_t = pos, zero
    p00, p01, p11 = zero, zero, zero
    count = xp.zeros((b,), obs_xy.dtype)  # valid steps seen so far (0, 1, 2 = two or more)
    seq_pos, seq_vel = [], []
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
        first_z, first_t, count = _advance_start(z, t, valid, init1, first_z, first_t, count, xp)
        if sequence:
            seq_pos.append(pos)
            seq_vel.append(vel)
    return _kalman_outputs(pos, vel, ll, seq_pos, seq_vel, loglik, sequence, xp)


def _advance_start(z, t, valid, init1, first_z, first_t, count, xp):
    """The two-point start's bookkeeping after step t (cv_kalman, ar_kalman): the first valid step's position and
    time, and the valid steps seen so far (0, 1, 2 = two or more)."""
    return (xp.where(init1[:, None], z, first_z), xp.where(init1, float(t) + first_t * 0.0, first_t),
            xp.minimum(count + xp.where(valid, 1.0, 0.0), 2.0))


def _cv_kalman_full(obs_xy, q, r2, loglik, sequence):
    """cv_kalman's arithmetic when every step of every window is valid: the first step initialises,
    the second is the two-point start (g = 1), every later one predicts and updates."""
    b = obs_xy.shape[0]
    zero = np.zeros((b,), obs_xy.dtype)
    first_z = obs_xy[:, 0, :]
    pos, vel = first_z, 0.0 * first_z
    p00, p01, p11 = r2 + zero, zero, zero
    ll = zero
    seq_pos, seq_vel = [pos], [vel]
    for t in range(1, obs_xy.shape[1]):
        z = obs_xy[:, t, :]
        if t == 1:  # two-point start, g = 1 step
            pos, vel = z, (z - first_z) / 1.0
            p00, p01, p11 = r2 + zero, r2 / 1.0 + zero, 2.0 * r2 / (1.0 * 1.0) + zero
        else:
            pp = pos + vel
            a00 = p00 + 2.0 * p01 + p11 + 0.25 * q
            a01 = p01 + p11 + 0.5 * q
            a11 = p11 + q
            s = a00 + r2
            k0, k1 = a00 / s, a01 / s
            innov = z - pp
            if loglik:
                ll = ll + -0.5 * (_sq_norm(innov) / s + 2.0 * np.log(s))
            pos, vel = pp + k0[:, None] * innov, vel + k1[:, None] * innov
            p00, p01, p11 = a00 - k0 * a00, a01 - k0 * a01, a11 - k1 * a01
        seq_pos.append(pos)
        seq_vel.append(vel)
    return _kalman_outputs(pos, vel, ll, seq_pos, seq_vel, loglik, sequence, np)


def _sq_norm(v):
    """Squared length of 2-vectors along the last axis, bitwise np.sum(v * v, axis=-1) (a sum of two terms is one
    addition however numpy reduces), a third of its time on the bank's (H, B, 2) arrays: numpy's reduction over
    an axis of length 2 costs more than the arithmetic."""
    return v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1]


def _kalman_outputs(pos, vel, ll, seq_pos, seq_vel, loglik, sequence, xp):
    """cv_kalman's return value: (pos, vel) [+ (ll,)] [+ (positions, velocities) (..., T, 2): the steps' (..., 2)
    states stacked before their last axis, (B, T, 2) per row, (H, B, T, 2) for the bank's hypotheses]."""
    out = (pos, vel) + ((ll,) if loglik else ())
    if sequence:
        out = out + (xp.stack(seq_pos, axis=-2), xp.stack(seq_vel, axis=-2))
    return out


def _still_kalman_full(obs_xy, q, r2, sequence):
    """still_kalman's arithmetic when every step of every window is valid (r2: (B,))."""
    pos, p = obs_xy[:, 0, :], r2
    ll = np.zeros_like(r2)
    seq_pos = [pos]
    for t in range(1, obs_xy.shape[1]):
        a = p + q
        s = a + r2
        k = a / s
        innov = obs_xy[:, t, :] - pos
        if t >= 2:
            ll = ll + -0.5 * (_sq_norm(innov) / s + 2.0 * np.log(s))
        pos = pos + k[:, None] * innov
        p = a - k * a
        seq_pos.append(pos)
    return (pos, ll) + ((np.stack(seq_pos, axis=1),) if sequence else ())


# [m] the measurement-noise hypotheses of the adaptive filter (cv_base "adaptive"): from an annotated track
# (a few mm) to a jittery lidar/camera tracker (0.4 m); the exporter stores them as norm/kf_r
KF_BANK_R = (0.005, 0.02, 0.05, 0.1, 0.2, 0.4)
# [m^2/step] the position random walk of the bank's standing hypotheses (model.still_filter): a person who stands
# or sits and shifts about 3 cm per 0.4 s step; the exporter stores it as norm/kf_still_q
KF_STILL_Q = 1e-3


def still_kalman(obs_xy, obs_mask, q, r, xp=np, sequence=False, fast=True):
    """A constant-position Kalman filter over each window's valid observed steps (someone standing or
    seated): (position (B, 2), log-likelihood (B,)) [+ (positions (B, T, 2),) with sequence].

    Per axis p' = p + w, w ~ N(0, q) [m^2/step]; z = p + e, e ~ N(0, r^2). Starts at the first valid
    step (p = z, variance r^2); a masked step is predicted only. The log-likelihood sums the innovations
    from the third valid step on, as cv_kalman's does after its two-point start, so the two filters'
    likelihoods score the same measurements and can be compared (kalman_bank); with q = 0 the position is
    the mean of the valid steps (tested). q, r: scalars, (1,) or (B,). Same arithmetic for numpy and
    jax.numpy (xp), like cv_kalman; fast: with numpy and every step valid, the same arithmetic without the
    per-row branches (_still_kalman_full; bitwise equal, tested)."""
    q = xp.asarray(q, obs_xy.dtype).reshape(-1)
    r2 = xp.asarray(r, obs_xy.dtype).reshape(-1) ** 2
    b = obs_xy.shape[0]
    zero = xp.zeros((b,), obs_xy.dtype)
    if fast and xp is np and obs_xy.shape[1] >= 2 and bool(np.all(obs_mask)):
        return _still_kalman_full(obs_xy, q, r2 + zero, sequence)
    pos = obs_xy[:, 0, :] * 0.0
    p = r2 + zero
    ll = zero
    count = zero  # valid steps seen so far (0, 1, 2 = two or more)
    seq_pos = []
    for t in range(obs_xy.shape[1]):
        z = obs_xy[:, t, :]
        valid = obs_mask[:, t]
        a = p + q
        s = a + r2
        k = a / s
        innov = z - pos
        init = valid & (count == 0)
        upd = valid & (count >= 1)
        ll = ll + xp.where(valid & (count >= 2), -0.5 * (xp.sum(innov * innov, axis=-1) / s + 2.0 * xp.log(s)), 0.0)
        pos = xp.where(init[:, None], z, xp.where(upd[:, None], pos + k[:, None] * innov, pos))
        p = xp.where(init, r2 + zero, xp.where(upd, a - k * a, a))
        count = xp.minimum(count + xp.where(valid, 1.0, 0.0), 2.0)
        if sequence:
            seq_pos.append(pos)
    return (pos, ll) + ((xp.stack(seq_pos, axis=1),) if sequence else ())


# the bank's correlated-noise hypotheses (model.ar_filter): a people tracker's position error is not white; its own
# smoothing, body sway and partial occlusions keep it on one side of the person for a second or more (AR(1),
# data_prep/noise.py). Stationary std [m] of each hypothesis, one correlation time [s] (2 s: on the ETH/UCY val
# windows it explained 1 s correlated noise as well as a 1 s hypothesis did, so it is not tuned to the test level)
# and the white part beside it [m]; the exporter stores them per hypothesis as norm/kf_ar (A, 3) = (std, phi per
# step, white std), phi = exp(-1 / (rate_hz * tau))
KF_AR_SIGMA = (0.05, 0.1, 0.2)
KF_AR_TAU_S = 2.0
KF_AR_WHITE_M = 0.005


# the process-noise levels of the bank's moving hypotheses with model.slow_filter, as factors of the fitted q: the
# fitted q is one compromise over all walkers; people who keep a straighter course than it assumes are better
# extrapolated at q/10, and under tracker noise the likelihood picks that level for them (README "On a robot's own
# tracks": the measurements). q is fitted with both levels; the exporter stores q * these as norm/kf_q
KF_Q_FACTORS = (1.0, 0.1)


def ar_hypotheses(rate_hz, sigmas=KF_AR_SIGMA, tau_s=KF_AR_TAU_S, white_m=KF_AR_WHITE_M):
    """norm/kf_ar (A, 3) float32 of a model at rate_hz: per hypothesis (stationary std [m], AR(1) coefficient per
    step, white std [m])."""
    phi = float(np.exp(-1.0 / (float(rate_hz) * float(tau_s))))
    return np.array([[s, phi, white_m] for s in sigmas], np.float32)


def ar_kalman(obs_xy, obs_mask, q, ar, moving, xp=np, sequence=False, fast=True):
    """A Kalman filter whose measurement noise is correlated in time (someone seen by a tracker whose error
    drifts): z = p + n + e, n an AR(1) process n' = phi n + u (stationary std s), e ~ N(0, r0^2) white.
    moving (B,) bool (or one bool for all rows): p follows cv_kalman's constant-velocity model (state p, v, n
    per axis; process noise q as there), else still_kalman's standing one (p, n; position random walk q; its
    velocity entries stay exactly 0). q (B,) or one value, ar (B, 3): per window (s, phi, r0). Returns
    (position (B, 2), velocity (B, 2), log-likelihood (B,)) [+ (positions, velocities) (B, T, 2) after every step
    with sequence]; the position is the person's, the drift n removed.

    Starts as its white twins do, so the likelihoods of all the bank's filters score the same measurements
    (from the third valid step): standing, at the first valid step p = z - n with n at its stationary prior;
    moving, a two-point start at the second valid step, g steps after the first: p = z - n,
    v = (z - z_first - (n - n_first)) / g, whose covariance follows from the AR(1) correlation phi^g of the two
    drifts. With s = 0 it is cv_kalman (moving) or still_kalman (standing) (tested), so one call can run every
    hypothesis of the bank (kalman_bank with ar). Tested against batch least squares with q = 0. The
    covariance is shared by x and y. Same arithmetic for numpy and jax.numpy (xp); fast: with numpy and every
    step valid, the same arithmetic without the per-row branches (_ar_covariances, _ar_states; bitwise equal,
    tested).
    Written here for the reason cv_kalman is: batched, masked and identical in JAX and bare numpy."""
    dt = obs_xy.dtype
    b = obs_xy.shape[0]
    zero = xp.zeros((b,), dt)
    mv = xp.asarray(moving, bool) | xp.zeros((b,), bool)
    noise = _ar_noise(xp.asarray(q, dt).reshape(-1) + zero, xp.asarray(ar, dt), mv, xp)
    (qpp, qpv, qvv), s2, phi, r2, drive = noise
    if fast and xp is np and obs_xy.shape[1] >= 2 and bool(np.all(obs_mask)):
        cov = _ar_covariances(noise, mv, obs_xy.shape[1])
        return _ar_states(obs_xy, phi[:, None], mv[:, None], [(k0[:, None], k1[:, None], k2[:, None], s_, log_s2)
                                                              for k0, k1, k2, s_, log_s2 in cov], sequence)
    pos = obs_xy[:, 0, :] * 0.0
    vel, drift, first_z = pos, pos, pos
    first_t, count, ll = zero, zero, zero
    # covariance of (p, v, n): [[a, bb, c], [bb, d, e], [c, e, f]] (standing: bb, d, e stay 0)
    a, bb, c, d, e, f = s2 + r2, zero, -s2, zero, zero, s2
    seq_pos, seq_vel = [], []
    for t in range(obs_xy.shape[1]):
        z = obs_xy[:, t, :]
        valid = obs_mask[:, t]
        pp, pn = pos + vel, phi[:, None] * drift  # predict
        pa, pb, pc, pd, pe = a + 2.0 * bb + d + qpp, bb + d + qpv, phi * (c + e), d + qvv, phi * e
        pf = phi * phi * f + drive
        h0, h1, h2 = pa + pc, pb + pe, pc + pf  # P H' with H = (1, 0, 1)
        s_ = pa + 2.0 * pc + pf + r2
        innov = z - pp - pn
        g = float(t) - first_t
        g_safe = xp.where(g > 0, g, 1.0)
        init1 = valid & (count == 0)
        init2 = valid & (count == 1) & mv  # the moving filters' two-point start
        upd = valid & ~init1 & ~init2
        ll = ll + xp.where(valid & (count >= 2), -0.5 * (xp.sum(innov * innov, axis=-1) / s_ + 2.0 * xp.log(s_)), 0.0)
        k0, k1, k2 = h0 / s_, h1 / s_, h2 / s_
        ag = 1.0 - xp.power(phi, g_safe)  # 1 - the correlation of the drifts g steps apart
        c1, c2, cu = init1[:, None], init2[:, None], upd[:, None]
        pos = xp.where(c1 | c2, z, xp.where(cu, pp + k0[:, None] * innov, pp))
        vel = xp.where(c1, 0.0 * z, xp.where(c2, (z - first_z) / g_safe[:, None], xp.where(cu, vel + k1[:, None] * innov,
                                                                                         vel)))
        drift = xp.where(c1 | c2, 0.0 * z, xp.where(cu, pn + k2[:, None] * innov, pn))
        fresh = init1 | init2
        a = xp.where(fresh, s2 + r2, xp.where(upd, pa - k0 * h0, pa))
        bb = xp.where(init1, zero, xp.where(init2, (ag * s2 + r2) / g_safe, xp.where(upd, pb - k0 * h1, pb)))
        c = xp.where(fresh, -s2, xp.where(upd, pc - k0 * h2, pc))
        d = xp.where(init1, zero, xp.where(init2, 2.0 * (ag * s2 + r2) / (g_safe * g_safe), xp.where(upd, pd - k1 * h1,
                                                                                                      pd)))
        e = xp.where(init1, zero, xp.where(init2, -ag * s2 / g_safe, xp.where(upd, pe - k1 * h2, pe)))
        f = xp.where(fresh, s2, xp.where(upd, pf - k2 * h2, pf))
        first_z, first_t, count = _advance_start(z, t, valid, init1, first_z, first_t, count, xp)
        if sequence:
            seq_pos.append(pos)
            seq_vel.append(vel)
    return _kalman_outputs(pos, vel, ll, seq_pos, seq_vel, True, sequence, xp)


def _ar_noise(q, ar, mv, xp=np):
    """ar_kalman's noise terms per row (q (N,), ar (N, 3) = (s, phi, r0), mv (N,) bool): ((qpp, qpv, qvv), s^2, phi,
    r0^2, drive); the process noise of (p, v) is cv_kalman's q [[1/4, 1/2], [1/2, 1]] for a moving row, still_kalman's
    q on p alone for a standing one; drive is the AR(1) innovation variance."""
    s2, phi, r2 = ar[:, 0] ** 2, ar[:, 1], ar[:, 2] ** 2
    qpp, qpv, qvv = xp.where(mv, 0.25 * q, q), xp.where(mv, 0.5 * q, 0.0), xp.where(mv, q, 0.0)
    return (qpp, qpv, qvv), s2, phi, r2, (1.0 - phi * phi) * s2


def _ar_covariances(noise, mv, t_obs):
    """ar_kalman's covariance recursion when every step of every row is valid (_ar_noise's terms, mv (N,)): the first
    step initialises, the second is the moving rows' two-point start (g = 1) and the standing ones' first update,
    every later one predicts and updates. Per step 1..t_obs-1: (k0, k1, k2, s, 2 log s), each (N,). They do not
    depend on the measurements, only on the rows' noise (so the bank computes them once per hypothesis)."""
    (qpp, qpv, qvv), s2, phi, r2, drive = noise
    zero = np.zeros(s2.shape, s2.dtype)
    a, bb, c, d, e, f = s2 + r2, zero, -s2, zero, zero, s2
    phi2 = phi * phi
    steps = []
    for t in range(1, int(t_obs)):
        pa, pb, pc, pd, pe = a + 2.0 * bb + d + qpp, bb + d + qpv, phi * (c + e), d + qvv, phi * e
        pf = phi2 * f + drive
        h0, h1, h2 = pa + pc, pb + pe, pc + pf
        s_ = pa + 2.0 * pc + pf + r2
        k0, k1, k2 = h0 / s_, h1 / s_, h2 / s_
        a, bb, c = pa - k0 * h0, pb - k0 * h1, pc - k0 * h2
        d, e, f = pd - k1 * h1, pe - k1 * h2, pf - k2 * h2
        if t == 1:  # the moving rows' two-point start (g = 1) instead of the update
            ag = 1.0 - phi
            a, bb, c = np.where(mv, s2 + r2, a), np.where(mv, (ag * s2 + r2) / 1.0, bb), np.where(mv, -s2, c)
            d = np.where(mv, 2.0 * (ag * s2 + r2) / (1.0 * 1.0), d)
            e, f = np.where(mv, -ag * s2 / 1.0, e), np.where(mv, s2, f)
        steps.append((k0, k1, k2, s_, 2.0 * np.log(s_)))
    return steps


def _ar_states(obs_xy, phi, mv, steps, sequence):
    """ar_kalman's state recursion with every step valid, on the gains of _ar_covariances shaped to broadcast against
    the states: per row (phi, mv, k* (N, 1); states (N, 2)) or per hypothesis and window (phi, mv, k* (H, 1, 1),
    s (H, 1); states (H, B, 2), obs_xy (B, T, 2) shared by the hypotheses). Returns (position, velocity,
    log-likelihood) [+ (positions, velocities) with a T axis before the last]."""
    pos = np.broadcast_to(obs_xy[:, 0, :], np.broadcast(phi, obs_xy[:, 0, :]).shape)
    vel = drift = 0.0 * pos
    ll = np.zeros(pos.shape[:-1], obs_xy.dtype)
    seq_pos, seq_vel = [pos], [vel]
    for t, (k0, k1, k2, s_, log_s2) in enumerate(steps, start=1):
        z = obs_xy[:, t, :]
        pp, pn = pos + vel, phi * drift
        innov = z - pp - pn
        if t >= 2:
            ll = ll + -0.5 * (_sq_norm(innov) / s_ + log_s2)
        pos, vel, drift = pp + k0 * innov, vel + k1 * innov, pn + k2 * innov
        if t == 1:  # the moving rows' two-point start
            pos = np.where(mv, z, pos)
            vel = np.where(mv, (z - obs_xy[:, 0, :]) / 1.0, vel)
            drift = np.where(mv, 0.0 * z, drift)
        seq_pos.append(pos)
        seq_vel.append(vel)
    return _kalman_outputs(pos, vel, ll, seq_pos, seq_vel, True, sequence, np)


def kalman_bank(obs_xy, obs_mask, q, rs, xp=np, sequence=False, still_q=None, ar=None, fast=True):
    """An adaptive constant-velocity Kalman filter: cv_kalman run once per measurement-noise hypothesis
    r_j of rs (J,) with the same q, each window's states mixed by the posterior of the hypotheses under
    their innovations' likelihood (equal priors; multiple-model adaptive estimation). A clean track
    puts the weight on the small r (close to the last step), a jittery one on the large r (smoothing),
    without being told the noise level. Returns (position (B, 2), velocity (B, 2) [m/step],
    posterior (B, J)); with fewer than three valid steps there is no innovation and the posterior is
    uniform (every hypothesis then gives the same two-point state). sequence: also the filtered
    positions and velocities after every step (B, T, 2), mixed by the same (final) posterior.

    still_q (model.still_filter; None: off): J more hypotheses, a person standing still, still_kalman with
    position noise still_q and the same r_j (velocity 0), all 2J with equal priors; the posterior is then
    (B, 2J), the moving ones first. A constant-velocity filter reads the wander of tracker noise around a
    standing or seated person as velocity and extrapolates it; the standing hypotheses explain it as noise.
    With fewer than three valid steps they get weight 0 (nothing tells standing from walking yet), so
    short histories keep the two-point state.

    ar (model.ar_filter, with still_q; None: off): (A, 3) correlated-noise hypotheses (ar_kalman; rows
    (s, phi, r0), ar_hypotheses()), each once moving (q) and once standing (still_q): the posterior is
    (B, 2J + 2A), ordered moving, standing, moving correlated, standing correlated. Correlated tracker noise
    around a standing person looks like slow walking to the white-noise filters; these explain it as drift.
    The standing ones weigh 0 with fewer than three valid steps, as above. With ar, q may hold several
    process-noise levels (Q,) (model.slow_filter): every moving hypothesis runs at each, and the posterior is
    (B, (Q + 1)(J + A)) (_ar_bank's order). fast=False (with ar): ar_kalman's general path even where every step
    is valid (for the tests)."""
    rs = xp.asarray(rs, obs_xy.dtype).reshape(-1)
    j, b = rs.shape[0], obs_xy.shape[0]
    origin = obs_xy[:, -1:, :]  # the present position (always valid): the filter runs on small relative
    obs_xy = obs_xy - origin  # coordinates, so float32 keeps mm precision however large the map frame is
    if ar is not None:  # every hypothesis in one ar_kalman run (the white ones are its s = 0 case)
        return _ar_bank(obs_xy, obs_mask, origin, q, rs, still_q, ar, xp, sequence, fast)
    tiled_xy = xp.concatenate([obs_xy] * j, axis=0)  # (J*B, T, 2), hypothesis-major
    tiled_mask = xp.concatenate([obs_mask] * j, axis=0)
    tiled_r = xp.repeat(rs, b)
    run = cv_kalman(tiled_xy, tiled_mask, q, tiled_r, xp, loglik=True, sequence=sequence)
    ll = run[2].reshape(j, b)
    t = obs_xy.shape[1]
    still = None
    if still_q is not None:
        still = still_kalman(tiled_xy, tiled_mask, still_q, tiled_r, xp, sequence=sequence)
        enough = xp.sum(xp.where(obs_mask, 1.0, 0.0), axis=1) >= 3.0  # (B,): an innovation to weigh them by
        ll = xp.concatenate([ll, xp.where(enough[None, :], still[1].reshape(j, b), -1e30)], axis=0)
    w = xp.exp(ll - xp.max(ll, axis=0, keepdims=True))
    w = w / xp.sum(w, axis=0, keepdims=True)  # (J or 2J, B)
    moving, standing = w[:j], w[j:]  # the standing hypotheses' velocity is 0: only their positions enter
    pos = xp.sum(moving[..., None] * run[0].reshape(j, b, 2), axis=0)
    vel = xp.sum(moving[..., None] * run[1].reshape(j, b, 2), axis=0)
    if still is not None:
        pos = pos + xp.sum(standing[..., None] * still[0].reshape(j, b, 2), axis=0)
    pos = pos + origin[:, 0, :]
    if not sequence:
        return pos, vel, xp.transpose(w)
    seq_pos = xp.sum(moving[..., None, None] * run[3].reshape(j, b, t, 2), axis=0)
    seq_vel = xp.sum(moving[..., None, None] * run[4].reshape(j, b, t, 2), axis=0)
    if still is not None:
        seq_pos = seq_pos + xp.sum(standing[..., None, None] * still[2].reshape(j, b, t, 2), axis=0)
    return pos, vel, xp.transpose(w), seq_pos + origin, seq_vel


def _ar_bank(obs_xy, obs_mask, origin, q, rs, still_q, ar, xp, sequence, fast=True):
    """kalman_bank with correlated-noise hypotheses: the white and the correlated ones as rows of one ar_kalman
    run, hypothesis-major: moving white (J per q of q (Q,), q-major), standing white (J), moving correlated (A per
    q), standing correlated (A); H = (Q + 1) (J + A). fast: with numpy and every step valid, _ar_bank_full (bitwise
    ar_kalman's result, tested)."""
    dt = obs_xy.dtype
    j, b, t = rs.shape[0], obs_xy.shape[0], obs_xy.shape[1]
    ar = xp.asarray(ar, dt).reshape(-1, 3)
    n_ar = ar.shape[0]
    qv = xp.asarray(q, dt).reshape(-1)  # (Q,) the moving hypotheses' process-noise levels
    n_q = qv.shape[0]
    sq = xp.asarray(still_q, dt).reshape(-1)[0]
    white = xp.stack([rs * 0.0, rs * 0.0, rs], axis=1)  # (J, 3): s = 0, phi = 0, r0 = r_j
    rows = xp.concatenate([xp.tile(white, (n_q, 1)), white, xp.tile(ar, (n_q, 1)), ar], axis=0)  # (H, 3)
    h = rows.shape[0]
    moving = np.concatenate([np.ones(j * n_q, bool), np.zeros(j, bool), np.ones(n_ar * n_q, bool), np.zeros(n_ar, bool)])
    enough = xp.sum(xp.where(obs_mask, 1.0, 0.0), axis=1) >= 3.0  # (B,): an innovation to weigh standing by
    qs = xp.concatenate([xp.repeat(qv, j), sq + xp.zeros((j,), dt), xp.repeat(qv, n_ar), sq + xp.zeros((n_ar,), dt)])
    if fast and xp is np and t >= 2 and bool(np.all(obs_mask)):  # the robot's usual tick: (H, B, ...) outputs
        run = _ar_bank_full(obs_xy, qs, rows, moving, sequence)
    else:
        run = ar_kalman(xp.concatenate([obs_xy] * h, axis=0), xp.concatenate([obs_mask] * h, axis=0), xp.repeat(qs, b),
                        xp.repeat(rows, b, axis=0), np.repeat(moving, b), xp, sequence, fast)
    ll = xp.where(xp.asarray(moving)[:, None] | enough[None, :], run[2].reshape(h, b), -1e30)
    w = xp.exp(ll - xp.max(ll, axis=0, keepdims=True))
    w = w / xp.sum(w, axis=0, keepdims=True)  # (H, B)
    pos = xp.sum(w[..., None] * run[0].reshape(h, b, 2), axis=0) + origin[:, 0, :]
    vel = xp.sum(w[..., None] * run[1].reshape(h, b, 2), axis=0)  # the standing rows' velocities are exactly 0
    if not sequence:
        return pos, vel, xp.transpose(w)
    return (pos, vel, xp.transpose(w), xp.sum(w[..., None, None] * run[3].reshape(h, b, t, 2), axis=0) + origin,
            xp.sum(w[..., None, None] * run[4].reshape(h, b, t, 2), axis=0))


_AR_GAINS = {}  # _ar_gains' results by their arguments' bytes (a model has one bank, and a few window lengths)


def _ar_gains(qs, rows, moving, t_obs):
    """_ar_covariances for H hypotheses (qs (H,), rows (H, 3) = (s, phi, r0), moving (H,) bool), shaped for
    _ar_states on (H, B, 2) states: (phi (H, 1, 1), moving (H, 1, 1), per step (k0, k1, k2 (H, 1, 1), s (H, 1),
    2 log s (H, 1))). Cached: a model's bank is the same every tick, and with every step valid the gains do not
    depend on the measurements, so they are computed once per hypothesis instead of once per window and tick."""
    key = (qs.dtype.str, qs.tobytes(), rows.tobytes(), np.asarray(moving, bool).tobytes(), int(t_obs))
    hit = _AR_GAINS.get(key)
    if hit is not None:
        return hit
    mv = np.asarray(moving, bool)
    noise = _ar_noise(qs + np.zeros(qs.shape, qs.dtype), rows, mv)
    steps = [(k0[:, None, None], k1[:, None, None], k2[:, None, None], s_[:, None], log_s2[:, None])
             for k0, k1, k2, s_, log_s2 in _ar_covariances(noise, mv, t_obs)]
    out = (noise[2][:, None, None], mv[:, None, None], steps)
    if len(_AR_GAINS) >= 64:  # bounded: a key per set of hypotheses and window length
        _AR_GAINS.clear()
    _AR_GAINS[key] = out
    return out


def _ar_bank_full(obs_xy, qs, rows, moving, sequence):
    """ar_kalman of every hypothesis (qs (H,), rows (H, 3), moving (H,)) on every window (obs_xy (B, T, 2), every
    step valid), as _ar_bank's tiled run computes it but shaped (H, B, ...): (position (H, B, 2), velocity,
    log-likelihood (H, B)) [+ (positions, velocities) (H, B, T, 2)]. Per tick only the states are updated (the
    gains come from _ar_gains): the same arithmetic on the same values as ar_kalman's fast path (bitwise equal,
    tested), with about a fifth of its array operations."""
    phi, mv, steps = _ar_gains(qs, rows, moving, obs_xy.shape[1])
    return _ar_states(obs_xy, phi, mv, steps, sequence)


CV_BASES = ("last", "kalman", "mix", "adaptive")


def base_prediction(obs_xy, obs_mask, ctx, t_pred, residual_cv, cv_base="last", kf_q=None, kf_r=None, xp=np,
                    gate=None, state=None, still_q=None, ar=None):
    """(B, T_pred, 2): what the network predicts an offset from (masked entries of obs_xy / ctx already 0).

    residual_cv False: the present position at every step. cv_base "last": the present position plus
    k times the last displacement (ctx's dx, dy at the present step; 0 after a missed step). "kalman":
    cv_kalman's present position plus k times its velocity (kf_q, kf_r: the fitted noise parameters).
    "mix": gate * "last" + (1 - gate) * "kalman" (position and velocity), gate (B, 1) in (0, 1) learned
    per window (the network's sigmoid(Dense(1)) "base_gate"; None: 0, the Kalman base, as in the
    training statistics). "adaptive": kalman_bank's mixed state (kf_q: the fitted q, kf_r: the bank of r,
    (J,), still_q: its standing hypotheses' position noise, None: none; ar: its correlated-noise hypotheses
    (A, 3), None: none); state: that (position, velocity)
    when the caller already has it. xp: the array module (numpy
    here and in training statistics; jax.numpy in ctxjax/model.py).
    """
    if cv_base not in CV_BASES:
        raise ValueError("model cv_base must be one of {}, got {!r}".format(CV_BASES, cv_base))
    if cv_base == "last":
        pos, vel = obs_xy[:, -1, :], ctx[:, -1, 0:2]
    elif cv_base == "adaptive":
        pos, vel = state if state is not None else kalman_bank(obs_xy, obs_mask, kf_q, kf_r, xp, still_q=still_q,
                                                                     ar=ar)[:2]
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


ORIGIN_EXTENT_M = 1000.0  # [m] rows all within this of (0, 0) are used as they are (data_prep/prepare.py's rule)
ORIGIN_GRID_M = 100.0  # [m] beyond: the origin is the mean present position rounded to a multiple of this
MAX_ABS_POSITION_M = 1e8  # [m] |x|, |y| above this are no positions in metres (UTM stays below 1e7; data_prep uses these)
MAX_ABS_TIME_S = 1e10  # [s] |t| above this is no time in seconds (unix seconds are 1.7e9; data_prep uses these)
ROW_LIMITS = (("t", MAX_ABS_TIME_S, "s", "not a time in seconds (milliseconds, microseconds or nanoseconds?)"),
               ("x", MAX_ABS_POSITION_M, "m", "not a position in metres"),
               ("y", MAX_ABS_POSITION_M, "m", "not a position in metres"))


def check_rows(t, ids, x, y, source="tracks"):
    """ValueError naming the first bad row ("SOURCE: row I: x = nan is not finite"): t, x, y not finite or
    beyond MAX_ABS_TIME_S / MAX_ABS_POSITION_M (float64 cannot carry a walk at 1e200 m, and such values are
    other units or garbage), or a float id that is NaN or infinite (NaN ids never compare equal: every row
    would be a person of its own). t, x, y: float64 arrays of one length."""
    for (name, limit, unit, why), v in zip(ROW_LIMITS, (t, x, y)):
        bad = ~np.isfinite(v)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError("{}: row {}: {} = {} is not finite".format(source, i, name, v[i]))
        bad = np.abs(v) > limit
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError("{}: row {}: {} = {:g} is beyond +-{:g} {}: {}".format(source, i, name, v[i], limit, unit, why))
    ids = np.asarray(ids)
    if ids.dtype.kind in "fc":
        bad = ~np.isfinite(ids)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ValueError("{}: row {}: id = {} is not a track id".format(source, i, ids[i]))


def tracks_origin(x, y, present):
    """(ox, oy) [m] float64 that Model.windows_from_tracks subtracts from the positions x, y (float64 (R,), finite)
    before anything else: (0.0, 0.0) when every |x|, |y| <= ORIGIN_EXTENT_M (so that positions near (0, 0) are
    computed exactly as they are), else the mean of the rows `present` (bool (R,), the present frame's) rounded to a
    multiple of ORIGIN_GRID_M. The network runs in float32, 0.5 m coarse at a UTM northing (5e6 m); relative to this
    origin the positions are small and keep sub-mm precision, and being rounded it stays the same from one tick to
    the next (the frame cache of features.grid_features keeps working) unless the people move 100 m."""
    if x.size == 0 or max(np.max(np.abs(x)), np.max(np.abs(y))) <= ORIGIN_EXTENT_M:
        return (0.0, 0.0)
    return tuple(float(np.round(np.mean(v[present]) / ORIGIN_GRID_M) * ORIGIN_GRID_M) for v in (x, y))


def grid_from_tracks(t, ids, x, y, rate_hz, source="tracks"):
    """Tracks on the rate grid -> (xy (F, A, 2) NaN where absent, mask (F, A), unique ids (A,), times (F,)).

    t [s], ids, x, y [m] are 1-D arrays of equal length; every t must lie on the k / rate_hz grid, and the rows
    must pass check_rows (ValueError naming the row otherwise: NaN marks absence in xy). Positions are taken as
    given (float64); Model.windows_from_tracks subtracts tracks_origin() first.
    """
    t = np.asarray(t, np.float64)
    check_rows(t, ids, np.asarray(x, np.float64), np.asarray(y, np.float64), source)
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
    mask = np.zeros((n_frames, len(uid)), dtype=bool)
    mask[k - k0, agent] = True
    if np.count_nonzero(mask) != k.size:  # fewer cells than rows: two rows on one cell
        raise ValueError("{}: two rows of one id fall on the same {} Hz step".format(source, rate_hz))
    xy = np.full((n_frames, len(uid), 2), np.nan)
    xy[k - k0, agent, 0] = np.asarray(x, np.float64)
    xy[k - k0, agent, 1] = np.asarray(y, np.float64)
    return xy, mask, uid, (k0 + np.arange(n_frames)) / rate_hz


# ------------------------------------------------------------------------------------ model file checks
# Everything Model.load reads is checked before it is used, so that a bad file is one ModelFileError
# "PATH: problem" at load time, never a TypeError / KeyError, a failure in predict(), or a network
# other than the one trained (the module docstring lists the refusals).

MAX_HEADER_BYTES = 1 << 20  # [bytes] the JSON header (the writer's is ~5 kB, the full training config included)
NPY_HEADER_MAX = 1024  # [bytes] a .npy member's own header (~128 for the shapes here): the slack of the size bound
MAX_RATE_HZ = 1000.0  # [Hz] model rates above this are refused (no tracker publishes that fast)
MAX_STEPS = 10000  # t_obs, t_pred above this are refused (4000 s at 2.5 Hz; the default model: 8 and 12)
MAX_NEIGHBOURS = 1000  # model option neighbours above this is refused (the windows are (B, k, 4))
MAX_MODES = 1000  # model option modes above this is refused (the mixture head: (B, K, P, ...))
MAX_LAYERS = 100  # model options lstm_layers, len(dense_hidden) above this are refused (the default: 3, 3)
N_CONTEXT_CLASSES = len(clustering.CONTEXT_CLASSES)
MODEL_KINDS = ("context", "free")
MODEL_REQUIRED = ("lstm_hidden", "lstm_layers", "ctx_hidden", "dense_hidden", "residual_cv")  # in every file
HEADER_REQUIRED = ("model_kind", "rate_hz", "t_obs", "t_pred", "feature_names", "context_classes", "clustering",
                   "model", "tensors")  # besides magic and format_version; min_obs is optional (default 2)
CLUSTERING_KEYS = ("eps", "min_samples", "vel_weight_s")


def _is_int(v):
    return isinstance(v, int) and not isinstance(v, bool)  # JSON true is no count


def _is_finite(v):
    """v is a JSON number (not a bool), finite (NaN and Infinity parse as floats) and within float range."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        return False
    return abs(v) <= 1e300 if isinstance(v, int) else (v == v and abs(v) <= 1e300)


def _int_in(lo, hi=None):
    return lambda v: _is_int(v) and v >= lo and (hi is None or v <= hi)


def _short(v):
    """v for a one-line message: its repr, cut at 80 characters."""
    text = repr(v)
    return text if len(text) <= 80 else text[:77] + "..."


def _json_type(v):
    for kinds, name in ((bool, "a boolean"), (dict, "an object"), (list, "a list"), (str, "a string"),
                        ((int, float), "a number")):
        if isinstance(v, kinds):
            return name
    return "null" if v is None else type(v).__name__


# model option -> (test, what it must be); an option of MODEL_DEFAULTS without a rule here must have the
# type of its default (so that a new boolean option is checked as one without an entry)
OPTION_RULES = {
    "lstm_hidden": (_int_in(1), "an int >= 1"), "lstm_layers": (_int_in(1, MAX_LAYERS), "an int in 1..{}".format(MAX_LAYERS)),
    "ctx_hidden": (_int_in(1), "an int >= 1"), "nbr_hidden": (_int_in(1), "an int >= 1"),
    "decoder_hidden": (_int_in(1), "an int >= 1"), "ensemble": (_int_in(1), "an int >= 1 (members)"),
    "neighbours": (_int_in(0, MAX_NEIGHBOURS), "an int in 0..{}".format(MAX_NEIGHBOURS)),
    "modes": (_int_in(0, MAX_MODES), "an int in 0..{}".format(MAX_MODES)),
    "dense_hidden": (lambda v: isinstance(v, (list, tuple)) and len(v) <= MAX_LAYERS and all(_int_in(1)(w) for w in v),
                     "a list of at most {} ints >= 1".format(MAX_LAYERS)),
    "ctx_clip": (lambda v: v is None or (_is_finite(v) and v > 0), "null or a finite number > 0"),
    "frame": (lambda v: isinstance(v, str) and v in ("world", "heading"), "'world' or 'heading'"),
    "decoder": (lambda v: isinstance(v, str) and v in ("dense", "lstm"), "'dense' or 'lstm'"),
    "cv_base": (lambda v: isinstance(v, str) and v in CV_BASES, "one of {}".format(", ".join(map(repr, CV_BASES)))),
    "residual_cv": (lambda v: isinstance(v, bool), "true or false"),
}


def _option_rule(key):
    if key in OPTION_RULES:
        return OPTION_RULES[key]
    default = MODEL_DEFAULTS[key]
    if isinstance(default, bool):
        return (lambda v: isinstance(v, bool)), "true or false"
    return (lambda v: type(v) is type(default)), "of the type of its default {!r}".format(default)


def check_header(header, path):
    """Refuse a header this runtime cannot use: a ModelFileError "PATH: header KEY ..." at the first problem.

    Every key the runtime reads is checked for presence, type and range; model options that this runtime
    does not know, or that the file's format_version does not allow, are refused (an older runtime must
    not silently compute another network than the one trained, and neither may this one)."""
    if not isinstance(header, dict):
        raise ModelFileError("{}: header must be a JSON object, got {}".format(path, _json_type(header)))
    if header.get("magic") != MAGIC:
        raise ModelFileError("{}: magic {}, expected {!r}".format(path, _short(header.get("magic")), MAGIC))
    version = header.get("format_version")
    if not _is_int(version) or not 1 <= version <= FORMAT_VERSION:
        raise ModelFileError("{}: format version {} is not supported (this runtime reads 1 to {})".format(
            path, _short(version), FORMAT_VERSION))
    for key in HEADER_REQUIRED:
        if key not in header:
            raise ModelFileError("{}: header {} is missing".format(path, key))

    def refuse(key, want, got):
        raise ModelFileError("{}: header {} must be {}, got {}".format(path, key, want, _short(got)))

    h = header
    if not isinstance(h["model_kind"], str) or h["model_kind"] not in MODEL_KINDS:
        refuse("model_kind", "'context' or 'free'", h["model_kind"])
    if not (_is_finite(h["rate_hz"]) and 0 < h["rate_hz"] <= MAX_RATE_HZ):
        refuse("rate_hz", "a finite number > 0 (at most {:g} Hz)".format(MAX_RATE_HZ), h["rate_hz"])
    if not _int_in(2, MAX_STEPS)(h["t_obs"]):
        refuse("t_obs", "an int in 2..{} (observed steps)".format(MAX_STEPS), h["t_obs"])
    if not _int_in(1, MAX_STEPS)(h["t_pred"]):
        refuse("t_pred", "an int in 1..{} (predicted steps)".format(MAX_STEPS), h["t_pred"])
    if "min_obs" in h and not _int_in(1, h["t_obs"])(h["min_obs"]):
        refuse("min_obs", "an int in 1..t_obs ({})".format(h["t_obs"]), h["min_obs"])
    names = h["feature_names"]  # a list from JSON; a tuple in a header built in memory
    if not (isinstance(names, (list, tuple)) and list(names) == list(features.FEATURE_NAMES)):  # the columns computed
        refuse("feature_names", "{} (the features of export/robot/features.py)".format(list(features.FEATURE_NAMES)),
               h["feature_names"])
    cc = h["context_classes"]
    if not (isinstance(cc, (list, tuple)) and len(cc) == N_CONTEXT_CLASSES and all(isinstance(c, str) for c in cc)):
        refuse("context_classes", "a list of {} strings".format(N_CONTEXT_CLASSES), cc)
    cl = h["clustering"]
    if not isinstance(cl, dict):
        refuse("clustering", "an object {eps, min_samples, vel_weight_s}", cl)
    for key in sorted(cl):
        if key not in CLUSTERING_KEYS:
            raise ModelFileError("{}: header clustering key {} is not a clustering parameter (they are {})".format(
                path, _short(key), ", ".join(CLUSTERING_KEYS)))
    for key, test, want in (("eps", lambda v: _is_finite(v) and v > 0, "a finite number > 0 [m]"),
                            ("min_samples", _int_in(1), "an int >= 1"),
                            ("vel_weight_s", lambda v: _is_finite(v) and v >= 0, "a finite number >= 0 [s]")):
        if key not in cl:
            raise ModelFileError("{}: header clustering.{} is missing".format(path, key))
        if not test(cl[key]):
            refuse("clustering." + key, want, cl[key])
    check_model_options(h["model"], h["model_kind"], version, path)
    tensors = h["tensors"]
    if not isinstance(tensors, dict):
        refuse("tensors", "an object {name: shape}", tensors)
    for name in sorted(tensors):
        shape = tensors[name]
        if not (isinstance(shape, (list, tuple)) and len(shape) <= 8 and all(_int_in(0, 2 ** 40)(d) for d in shape)):
            refuse("tensors[{}]".format(_short(name)), "a shape (a list of ints >= 0)", shape)


def check_model_options(model, kind, version, path):
    """header["model"]: known options only, each of its type and range, none beyond the file's format_version."""
    if not isinstance(model, dict):
        raise ModelFileError("{}: header model must be an object (the model options), got {}".format(
            path, _json_type(model)))
    known = set(MODEL_DEFAULTS) | set(MODEL_REQUIRED) | {"kind"}
    for key in sorted(model):
        if key not in known:
            raise ModelFileError("{}: header model option {} is unknown to this runtime (a newer writer's option "
                                 "it cannot compute; use the runtime.py of the project that wrote the file)".format(
                                     path, _short(key)))
    for key in MODEL_REQUIRED:
        if key not in model:
            raise ModelFileError("{}: header model.{} is missing".format(path, key))
    if "kind" in model and model["kind"] != kind:
        raise ModelFileError("{}: header model.kind {} disagrees with model_kind {!r}".format(
            path, _short(model["kind"]), kind))
    for key in sorted(model):
        if key == "kind":
            continue
        test, want = _option_rule(key)
        if not test(model[key]):
            raise ModelFileError("{}: header model.{} must be {}, got {}".format(path, key, want, _short(model[key])))
    need = format_version_for(model)
    if need > version:
        newer = {2: VERSION_3_OPTIONS, 3: VERSION_4_OPTIONS, 4: VERSION_5_OPTIONS, 5: VERSION_6_OPTIONS,
                 6: VERSION_7_OPTIONS, 7: VERSION_8_OPTIONS}
        limited = MODEL_DEFAULTS if version == 1 else sum((newer[v] for v in range(version, FORMAT_VERSION)), ())
        key = next(k for k in sorted(limited) if model.get(k, MODEL_DEFAULTS[k]) != MODEL_DEFAULTS[k])
        raise ModelFileError("{}: header model.{}={} needs format version {}, the file says {} (a runtime of "
                             "version {} would silently compute another network)".format(
                                 path, key, _short(model[key]), need, version, version))


def model_tensors(header, bank=None, ar=None):
    """{name: shape} of every tensor the forward pass of a checked header reads, no more and no less:
    the weights follow from the model options (ctxjax/model.py's layers), the statistics from t_pred,
    feature_names and the options. bank: the size J of the filter bank, the length of the file's norm/kf_r
    (cv_base "adaptive": the summary then holds its posterior (J,); None: KF_BANK_R's); ar: the number A of
    its correlated-noise hypotheses, the rows of norm/kf_ar (ar_filter; None: KF_AR_SIGMA's). A model option
    that adds or reshapes weights must be added here."""
    m = dict(MODEL_DEFAULTS, **header["model"])
    t_obs, t_pred, n_feat = header["t_obs"], header["t_pred"], len(header["feature_names"])
    norm = {"traj_mean": [4], "traj_std": [4], "ctx_mean": [n_feat], "ctx_std": [n_feat],
            "tgt_mean": [t_pred, 2], "tgt_std": [t_pred, 2]}
    params = {}

    def dense(name, n_in, n_out):
        params[name + "/kernel"], params[name + "/bias"] = [n_in, n_out], [n_out]

    def lstm(name, n_in, hidden):  # flax LSTMCell: input kernels ii.. without bias, hidden kernels hi.. with
        for g in "ifgo":
            params["{}/cell/i{}/kernel".format(name, g)] = [n_in, hidden]
            params["{}/cell/h{}/kernel".format(name, g)] = [hidden, hidden]
            params["{}/cell/h{}/bias".format(name, g)] = [hidden]

    hidden = m["lstm_hidden"]
    for i in range(m["lstm_layers"]):
        lstm("lstm_{}".format(i), 4 if i == 0 else hidden, hidden)
    width = hidden  # of the summary
    if header["model_kind"] == "context":
        dense("ctx_dense", t_obs * (n_feat + 1), m["ctx_hidden"])
        width += m["ctx_hidden"]
    if m["neighbours"]:
        n_in = 7 if m["nbr_interaction"] else 4
        norm["nbr_mean"], norm["nbr_std"] = [n_in], [n_in]
        dense("nbr_dense_0", n_in, m["nbr_hidden"])
        dense("nbr_dense_1", m["nbr_hidden"], m["nbr_hidden"])
        width += m["nbr_hidden"]
    if m["cv_base"] != "last":
        norm["kf_q"], norm["kf_r"] = [1], [1]
        if m["cv_base"] == "adaptive":
            bank = len(KF_BANK_R) if bank is None else bank
            norm["kf_r"] = [bank]
            width += 2 * bank if m["still_filter"] else bank  # the posterior (standing hypotheses: twice as many)
            if m["still_filter"]:
                norm["kf_still_q"] = [1]
            n_ar = 0
            if m["ar_filter"]:  # moving and standing, A each
                n_ar = len(KF_AR_SIGMA) if ar is None else ar
                norm["kf_ar"] = [n_ar, 3]
                width += 2 * n_ar
            if m["slow_filter"]:  # the moving hypotheses once more at each further q
                norm["kf_q"] = [len(KF_Q_FACTORS)]
                width += (len(KF_Q_FACTORS) - 1) * (bank + n_ar)
    if m["scene_noise"]:
        norm["scene_mean"], norm["scene_std"] = [2], [2]
        width += 2
    if m["layer_norm"]:
        params["layer_norm/scale"], params["layer_norm/bias"] = [width], [width]
    for i, w in enumerate(m["dense_hidden"]):
        dense("dense_{}".format(i), width, w)
        width = w
    head, per_step = ("mix_head", mixture.HEAD_WIDTH * m["modes"]) if m["modes"] else ("traj_head", 2)
    if m["decoder"] == "lstm":
        lstm("decoder", width, m["decoder_hidden"])
        dense(head, m["decoder_hidden"], per_step)
    else:
        dense(head, width, t_pred * per_step)
    if m["modes"]:
        dense("mode_head", width, m["modes"])
    if m["cv_base"] == "mix":
        dense("base_gate", width, 1)
    if m["residual_gate"]:
        dense("gate", width, 1)
    if header["model_kind"] == "context":
        dense("ctx_head", width, N_CONTEXT_CLASSES)
    lead = [m["ensemble"]] if m["ensemble"] > 1 else []  # an ensemble's weights: its members stacked
    out = dict(("params/" + k, lead + v) for k, v in params.items())
    out.update(("norm/" + k, v) for k, v in norm.items())
    return out


def check_tensors(header, shapes, path):
    """Refuse tensors (shapes: {name: shape}) that are not those of the header's model: one missing, a
    weight the options do not use (options and weights disagree: the file was edited), or one of another
    shape (numpy would broadcast some of them silently). A statistic the options do not use is allowed
    (eval.bench.runtime writes nbr_mean, nbr_std for every model): it changes nothing the network computes."""
    bank = shapes.get("norm/kf_r")
    if dict(MODEL_DEFAULTS, **header["model"])["cv_base"] == "adaptive" and bank is not None:
        if len(bank) != 1 or bank[0] < 2:
            raise ModelFileError("{}: tensor norm/kf_r has shape {}; cv_base 'adaptive' needs the filter bank's "
                                 "noise levels, (J,) with J >= 2".format(path, list(bank)))
    ar = shapes.get("norm/kf_ar")
    want = model_tensors(header, bank[0] if bank is not None and len(bank) == 1 else None,
                         ar[0] if ar is not None and len(ar) == 2 else None)
    missing = sorted(n for n in want if n not in shapes)
    if missing:
        raise ModelFileError("{}: tensors missing: {}".format(path, missing[:5]))
    extra = sorted(n for n in shapes if n not in want and not n.startswith("norm/"))
    if extra:
        raise ModelFileError("{}: tensor {} is not part of the header's model (its options and weights "
                             "disagree)".format(path, _short(extra[0])))
    for name in sorted(want):
        if list(shapes[name]) != want[name]:
            raise ModelFileError("{}: tensor {} has shape {}, the header's model needs {}".format(
                path, name, list(shapes[name]), want[name]))


def _starts_with(path, prefix):
    try:
        with open(path, "rb") as f:
            return f.read(len(prefix)) == prefix
    except (IOError, OSError):
        return False


def _unreadable(path, e, member=None):
    where = "" if member is None else " at {}".format(member)
    return ModelFileError("{}: not a readable model file{} ({}: {})".format(
        path, where, type(e).__name__, " ".join(str(e).split())[:200]))


def _read_member(zf, info, path, name, kind, shape):
    """One .npy member: its own header first (dtype, shape), then the array with np.load(allow_pickle=False).
    kind "header": a 1-D uint8 array; "tensor": float32 of `shape`."""
    try:
        with zf.open(info) as f:
            version = npy_format.read_magic(f)
            if version == (1, 0):
                got_shape, _, dtype = npy_format.read_array_header_1_0(f)
            elif version == (2, 0):
                got_shape, _, dtype = npy_format.read_array_header_2_0(f)
            else:
                raise ValueError(".npy format version {}.{} (the writer uses 1.0)".format(*version))
    except Exception as e:  # a damaged member fails in zipfile, zlib or numpy's .npy reader, each its own way
        raise _unreadable(path, e, name) from None
    if kind == "header":
        if not (dtype.kind == "u" and dtype.itemsize == 1 and len(got_shape) == 1):
            raise ModelFileError("{}: header must be a 1-D uint8 array (UTF-8 JSON), got {} {}".format(
                path, dtype, list(got_shape)))
    else:
        if not (dtype.kind == "f" and dtype.itemsize == 4):
            raise ModelFileError("{}: tensor {} must be float32, got {}".format(path, name, dtype))
        if list(got_shape) != list(shape):
            raise ModelFileError("{}: tensor {} has shape {}, header says {}".format(path, name, list(got_shape), shape))
    try:
        with zf.open(info) as f:
            return np.load(f, allow_pickle=False)
    except Exception as e:  # as above: truncated data, a bad CRC
        raise _unreadable(path, e, name) from None


def _read_model_file(zf, path):
    """(header, {name: array}) of an open model archive, every check before the data it guards is read."""
    members = {}
    for info in zf.infolist():
        name = info.filename
        if not name.endswith(".npy"):
            raise ModelFileError("{}: archive member {} is not a .npy array".format(path, _short(name)))
        if name[:-4] in members:
            raise ModelFileError("{}: archive member {} appears twice".format(path, _short(name)))
        members[name[:-4]] = info
    if "header" not in members:
        raise ModelFileError("{}: no header; not a ctxjax model file".format(path))
    info = members.pop("header")
    if info.file_size > MAX_HEADER_BYTES + NPY_HEADER_MAX:
        raise ModelFileError("{}: header is {} bytes, more than the {} a header may have".format(
            path, info.file_size, MAX_HEADER_BYTES))
    blob = _read_member(zf, info, path, "header", "header", None)
    try:
        header = json.loads(blob.tobytes().decode("utf-8"))
    except (ValueError, RecursionError) as e:  # RecursionError: nesting deeper than the parser's stack
        raise ModelFileError("{}: header is not valid JSON ({})".format(path, " ".join(str(e).split())[:200])) from None
    check_header(header, path)
    listed = header["tensors"]
    unlisted = sorted(n for n in members if n not in listed)
    if unlisted:  # every byte read is accounted for by the header
        raise ModelFileError("{}: archive member {} is not listed in header tensors".format(path, _short(unlisted[0])))
    missing = sorted(n for n in listed if n not in members)
    if missing:
        raise ModelFileError("{}: tensors missing: {}".format(path, missing[:5]))
    check_tensors(header, listed, path)
    for name in sorted(listed):  # sizes from the zip directory, before anything is read
        n = 4
        for d in listed[name]:
            n *= d
        if members[name].file_size > n + NPY_HEADER_MAX:
            raise ModelFileError("{}: tensor {} is {} bytes in the archive, its shape {} needs at most {}".format(
                path, name, members[name].file_size, listed[name], n + NPY_HEADER_MAX))
    return header, {name: _read_member(zf, members[name], path, name, "tensor", listed[name]) for name in sorted(listed)}


class Model(object):
    """An exported predictor: `Model.load(path)`, then `predict(...)` or `predict_tracks(...)`."""

    def __init__(self, header, params, norm, source="<memory>"):
        check_header(header, source)  # Model.load has checked it already; a header built in memory is checked here
        check_tensors(header, dict([("params/" + k, list(np.shape(v))) for k, v in params.items()]
                                   + [("norm/" + k, list(np.shape(v))) for k, v in norm.items()]), source)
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
        for group, arrays in (("params", params), ("norm", norm)):  # NaN weights would give NaN trajectories
            for name in sorted(arrays):
                if not np.all(np.isfinite(arrays[name])):
                    raise ModelFileError("{}: {}/{} holds non-finite values".format(source, group, name))
        for name in sorted(norm):
            if name.endswith("_std") and not np.all(norm[name] > 0):
                raise ModelFileError("{}: norm/{} must be > 0 everywhere (a standard deviation), its minimum is {}".format(
                    source, name, float(np.min(norm[name]))))
        for option in ("smooth_inputs", "still_filter", "ar_filter", "slow_filter"):
            if self.model_cfg[option] and self.model_cfg["cv_base"] != "adaptive":
                raise ModelFileError("{}: {} needs cv_base 'adaptive', got {!r}".format(
                    source, option, self.model_cfg["cv_base"]))
        if self.model_cfg["still_filter"]:  # check_tensors: present
            sq = np.asarray(norm["kf_still_q"])
            if sq.size != 1 or not (np.all(np.isfinite(sq)) and np.all(sq > 0)):
                raise ModelFileError("{}: norm/kf_still_q must be one finite value > 0, got {}".format(
                    source, sq.tolist()))
        if self.model_cfg["slow_filter"] and not self.model_cfg["ar_filter"]:
            raise ModelFileError("{}: slow_filter needs ar_filter".format(source))
        if self.model_cfg["ar_filter"]:
            if not self.model_cfg["still_filter"]:
                raise ModelFileError("{}: ar_filter needs still_filter".format(source))
            ka = np.asarray(norm["kf_ar"])  # check_tensors: (A, 3)
            if not (ka.shape[0] >= 1 and np.all(ka[:, 0] > 0) and np.all((ka[:, 1] >= 0) & (ka[:, 1] < 1))
                    and np.all(ka[:, 2] > 0)):
                raise ModelFileError("{}: norm/kf_ar must hold rows (std > 0, phi in [0, 1), white std > 0), got {}".format(
                    source, ka.tolist()))
        if self.model_cfg["cv_base"] != "last":  # check_tensors: both present
            kq, kr = np.asarray(norm["kf_q"]), np.asarray(norm["kf_r"])
            n_q = len(KF_Q_FACTORS) if self.model_cfg["slow_filter"] else 1
            if kq.size != n_q or not kr.size or not (np.all(np.isfinite(kq)) and np.all(np.isfinite(kr))
                                                     and np.all(kq >= 0) and np.all(kr > 0)):
                raise ModelFileError("{}: norm/kf_q must be {} finite value(s) >= 0 (slow_filter: one per KF_Q_FACTORS) "
                                     "and norm/kf_r finite values > 0, got {} and {}".format(
                                         source, n_q, kq.tolist(), kr.tolist()))
            if (self.model_cfg["cv_base"] == "adaptive") != (kr.size > 1):
                raise ModelFileError("{}: cv_base {!r} with {} values in norm/kf_r".format(
                    source, self.model_cfg["cv_base"], kr.size))
        if self.model_cfg["modes"] and (self.model_cfg["mirror_average"] or self.model_cfg["ensemble"] > 1
                                        or self.model_cfg["residual_gate"]):
            raise ModelFileError("{}: modes > 0 needs mirror_average false, ensemble 1 and residual_gate false".format(
                source))
        if self.model_cfg["still_average"] and (self.model_cfg["modes"] or self.model_cfg["frame"] != "heading"):
            raise ModelFileError("{}: still_average needs frame 'heading' and modes 0".format(source))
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
        """The model of an exported file; a ModelFileError "PATH: problem" for a file it cannot use (the
        refusals: the module docstring). The zip directory and every member's own .npy header are checked
        against the header before any array is read, so a bad file cannot make it read or allocate more
        than its header accounts for."""
        path = str(path)
        try:
            zf = zipfile.ZipFile(path)
        except Exception as e:  # a missing file, a directory, not a zip (or a cut one): each its own exception
            if isinstance(e, zipfile.BadZipFile) and _starts_with(path, b"\x93NUMPY"):
                raise ModelFileError("{}: a single .npy array, not a model file (an .npz archive of the exporter)".format(
                    path)) from None
            raise _unreadable(path, e) from None
        with zf:
            header, data = _read_model_file(zf, path)
        params = {k[len("params/"):]: v.astype(np.float64) for k, v in data.items() if k.startswith("params/")}
        norm = {k[len("norm/"):]: v.astype(np.float64) for k, v in data.items() if k.startswith("norm/")}
        return cls(header, params, norm, source=path)

    def predict(self, obs_xy, obs_mask, ctx, nbr=None, nbr_mask=None, scene=None):
        """Windows -> (pred (B, T_pred, 2) [m], logits (B, 3); zeros for a context-free model).

        obs_xy (B, T_obs, 2), obs_mask (B, T_obs) bool (True at the present step T_obs-1), ctx (B, T_obs, F);
        nbr (B, K, 4), nbr_mask (B, K) (neighbours(); needed when the model uses K >= model k neighbours).
        scene (B, 2): the windows' scene jitter (features.scene_noise; needed by a model with scene_noise).
        A model with modes: pred is the most likely mode's mean (predict_mixture has them all).
        """
        return self._predict(obs_xy, obs_mask, ctx, nbr, nbr_mask, scene)[:2]

    def predict_mixture(self, obs_xy, obs_mask, ctx, nbr=None, nbr_mask=None, scene=None):
        """predict()'s windows -> {"pred", "logits" (as predict), "weights" (B, K) summing to 1, "means" (B, K,
        T_pred, 2) [m], "covs" (B, K, T_pred, 2, 2) [m^2]} of a model with modes > 0 (export/robot/mixture.py)."""
        if not self.model_cfg["modes"]:
            raise ValueError("{}: the model has one trajectory (modes 0), no mixture".format(self.source))
        pred, logits, (weights, means, covs) = self._predict(obs_xy, obs_mask, ctx, nbr, nbr_mask, scene)
        return {"pred": pred, "logits": logits, "weights": weights, "means": means, "covs": covs}

    def _predict(self, obs_xy, obs_mask, ctx, nbr, nbr_mask, scene=None):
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
        if self.model_cfg["scene_noise"]:
            if scene is None or np.shape(scene) != (obs_xy.shape[0], 2):
                raise ValueError("{}: the model reads the scene's jitter; pass scene (B, 2) (features.scene_noise, as "
                                 "windows_from_tracks gives), got {}".format(
                                     self.source, None if scene is None else np.shape(scene)))
            scene = np.asarray(scene, self.dtype)
            if not np.all(np.isfinite(scene)):
                raise ValueError("{}: scene holds non-finite values".format(self.source))
        else:
            scene = None
        bank = self._bank(obs_xy, obs_mask)
        out = self._mirrored(obs_xy, obs_mask, ctx, nbr, nbr_mask, scene, bank)
        if not self.model_cfg["still_average"]:
            return out
        # still_average: where the present heading has no direction, the mean of the predictions for the scene turned
        # by 0, 90, 180 and 270 degrees, each turned back (only those rows are run again, in one batch of 3S)
        still = heading_undefined(present_heading(ctx, bank[3:] if self.model_cfg["smooth_inputs"] else None))  # (B,)
        if not still.any():
            return out
        idx = np.nonzero(still)[0]
        xy3, ctx3, nbr3 = quarter_turns(obs_xy[idx], ctx[idx], None if nbr is None else nbr[idx])
        rep = lambda a: None if a is None else np.concatenate([a[idx]] * 3)  # noqa: E731
        tp, tl, _ = self._mirrored(xy3, rep(obs_mask), ctx3, nbr3, rep(nbr_mask),
                                   rep(scene))  # the scene's jitter is rotation-invariant
        pred, logits = np.array(out[0]), np.array(out[1])
        pred[idx] = quarter_mean(pred[idx], tp)
        logits[idx] = quarter_mean(logits[idx], tl, vector=False)
        return pred, logits, None  # no modes (refused)

    def _mirrored(self, obs_xy, obs_mask, ctx, nbr, nbr_mask, scene, bank=None):
        """The network's (pred, logits, mixture or None) on checked inputs; with mirror_average the mean of the
        scene's and the mirrored scene's predictions. bank: _bank() of these inputs when the caller has it."""
        if not self.model_cfg["mirror_average"]:
            return self._members_mean(obs_xy, obs_mask, ctx, nbr, nbr_mask, bank, scene)
        b = obs_xy.shape[0]  # the scene and its mirror image in one batch of 2B; the mirror's prediction mirrored back
        m_xy, m_ctx, m_nbr = mirror_inputs(obs_xy, ctx, nbr)
        if bank is None:
            bank = self._bank(obs_xy, obs_mask)
        if bank is not None:  # the mirrored scene's filter bank is the mirror image of the scene's: the filters are
            # isotropic and linear, and a sign flip is exact in floating point, so this is bitwise what running the
            # bank on the mirrored inputs gives (tested), at half the cost; the posterior is the same
            bank = tuple(_stack(a, a if i == 2 else mirror_xy(a)) for i, a in enumerate(bank))
        pred, logits, _ = self._members_mean(_stack(obs_xy, m_xy), _stack(obs_mask, obs_mask), _stack(ctx, m_ctx),
                                          _stack(nbr, m_nbr), _stack(nbr_mask, nbr_mask), bank,
                                          None if scene is None else _stack(scene, scene))  # mirror-invariant
        return 0.5 * (pred[:b] + mirror_xy(pred[b:])), 0.5 * (logits[:b] + logits[b:]), None  # no modes (refused)

    def _bank(self, obs_xy, obs_mask):
        """kalman_bank()'s outputs for cv_base "adaptive" (state, posterior [, filtered track]) in float64, else None."""
        mcfg = self.model_cfg
        if mcfg["cv_base"] != "adaptive":
            return None
        # in float32 as in JAX: the posterior is exp of likelihood differences of up to ~1e3, so float64 here against
        # float32 there would differ by ~1e-5 m (runs on relative coordinates, see kalman_bank); the outputs go on in
        # float64
        f32 = np.float32
        still_q = self.norm["kf_still_q"].astype(f32) if mcfg["still_filter"] else None
        ar = self.norm["kf_ar"].astype(f32) if mcfg["ar_filter"] else None
        bank = kalman_bank(obs_xy.astype(f32), obs_mask, self.norm["kf_q"].astype(f32),
                           self.norm["kf_r"].astype(f32), sequence=mcfg["smooth_inputs"], still_q=still_q, ar=ar)
        return tuple(np.asarray(a, self.dtype) for a in bank)

    def _members_mean(self, obs_xy, obs_mask, ctx, nbr, nbr_mask, bank=None, scene=None):
        """The network's (pred, logits, mixture or None), or the mean over an ensemble's members; bank: _bank() of
        these inputs when the caller has it."""
        mcfg = self.model_cfg
        if bank is None:
            bank = self._bank(obs_xy, obs_mask)
        track = bank[3:] if mcfg["smooth_inputs"] else None
        rel, lctx, lnbr, cos, sin = local_inputs(obs_xy, ctx, nbr, mcfg["frame"], track)
        if lnbr is not None:  # the encoder's inputs, (B, K, 4 or 7)
            lnbr = neighbour_inputs(lnbr, self.t_pred, mcfg["nbr_interaction"])
        disp = lctx[..., 0:2] if track is None else to_local(track[1], cos, sin)  # the LSTM's displacement input
        local = rel, lctx, lnbr, cos, sin, disp, bank, scene  # shared by the members
        outs = [self._forward(m, obs_xy, obs_mask, ctx, nbr_mask, local) for m in self._members]
        if len(outs) == 1:
            return outs[0]
        return sum(o[0] for o in outs) / len(outs), sum(o[1] for o in outs) / len(outs), None  # no modes (refused)

    def _forward(self, member, obs_xy, obs_mask, ctx, nbr_mask, local):
        """One network (`member`: _prepare's weights) on inputs whose padded entries are zero; `local`:
        (rel, ctx, nbr, cos, sin) of local_inputs() of them, the neighbours already as neighbour_inputs(), the
        LSTM's displacement input (B, T, 2), kalman_bank()'s outputs (None unless cv_base "adaptive") and the
        scene's jitter (B, 2) (None unless scene_noise)."""
        p, nm, mcfg, nd = member["net"], self.norm, self.model_cfg, self.net_dtype
        mk = obs_mask[..., None]
        k = self.k_neighbours
        rel, lctx, lnbr, cos, sin, disp, bank, scene = local
        traj = np.concatenate([rel * mk, disp * mk], axis=-1)  # (B, T, 4)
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
        if bank is not None:  # the filter bank's state, and its posterior (B, J) as a noise estimate
            state = bank[:2]
            z = np.concatenate([z, bank[2].astype(nd)], axis=-1)
        if scene is not None:  # the scene's jitter (B, 2), standardised
            z = np.concatenate([z, ((scene - nm["scene_mean"]) / nm["scene_std"]).astype(nd)], axis=-1)
        if mcfg["layer_norm"]:
            z = _layer_norm(p, "layer_norm", z)
        for i in range(len(mcfg["dense_hidden"])):
            z = np.maximum(_dense(p, "dense_{}".format(i), z), 0.0)
        modes = mcfg["modes"]
        head, per_step = ("mix_head", mixture.HEAD_WIDTH * modes) if modes else ("traj_head", 2)
        if member["decoder"] is not None:
            # the same input at every future step: projected once (lstm_layer_fused)
            hd = lstm_layer_fused(member["decoder"], z[:, None, :], np.ones((z.shape[0], self.t_pred), bool))
            out = _dense(p, head, hd).astype(self.dtype)
        else:
            out = _dense(p, head, z).astype(self.dtype).reshape(-1, self.t_pred, per_step)
        gate = None
        if mcfg["cv_base"] == "mix":  # (B, 1): how much of the last step's extrapolation, against the filter's
            gate = 1.0 / (1.0 + np.exp(-_dense(p, "base_gate", z).astype(self.dtype)))
        base = base_prediction(obs_xy, obs_mask, ctx, self.t_pred, mcfg["residual_cv"], mcfg["cv_base"],
                               nm.get("kf_q"), nm.get("kf_r"), gate=gate, state=state)
        logits = _dense(p, "ctx_head", z).astype(self.dtype) if self.kind == "context" else np.zeros((z.shape[0], 3))
        if modes:  # the mixture (export/robot/mixture.py); the single prediction is the most likely mode's mean
            head_k = out.reshape(out.shape[0], self.t_pred, modes, mixture.HEAD_WIDTH)
            log_w, means, _, covs = mixture.outputs(head_k, _dense(p, "mode_head", z).astype(self.dtype), base, cos,
                                                    sin, nm["tgt_mean"], nm["tgt_std"])
            best = np.argmax(log_w, axis=-1)
            return means[np.arange(means.shape[0]), best], logits, (np.exp(log_w), means, covs)
        resid = out * nm["tgt_std"] + nm["tgt_mean"]
        if mcfg["residual_gate"]:
            g = _dense(p, "gate", z).astype(self.dtype)  # (B, 1)
            resid = resid * (1.0 / (1.0 + np.exp(-g)))[:, :, None]
        pred = base + to_world(resid, cos, sin)
        return pred, logits, None

    def windows_from_tracks(self, t, ids, x, y, min_obs=None):
        """Windows ending at the latest time in the tracks, for every agent present then with >= min_obs steps.

        Returns {"ids" (B,), "obs_xy", "obs_mask", "ctx", "nbr" (B, k, 4), "nbr_mask" (B, k), "t_last", "origin"},
        and "scene_noise" (B, 2) (features.scene_noise) for a model with scene_noise
        with k = the model's neighbours (the arguments of predict()). Uses T_obs + 1 frames of history: the
        extra frame gives the displacement at the first observed step, as in the offline preparation.
        Positions: obs_xy are relative to "origin" (2,) float64 [m] (absolute = obs_xy + origin; predictions of
        predict_windows alike), tracks_origin() of the rows used, subtracted in float64 before anything else:
        (0, 0) for rows within 1 km of (0, 0), so that float32 keeps sub-mm precision at UTM magnitudes.
        The rows must pass check_rows (finite, in seconds and metres; ValueError naming the row), and there must
        be at least one (ValueError; predict_tracks returns {} for none).
        """
        min_obs = int(self.header.get("min_obs", 2)) if min_obs is None else min_obs
        t, x, y = (np.asarray(v, np.float64) for v in (t, x, y))
        check_rows(t, ids, x, y)
        if t.size == 0:
            raise ValueError("tracks: no rows (windows end at the latest time of the rows)")
        t_last = float(np.max(t))
        keep = t >= t_last - (self.t_obs + 0.5) / self.rate_hz
        x, y = x[keep], y[keep]
        origin = tracks_origin(x, y, t[keep] >= t_last - 0.5 / self.rate_hz)
        if origin != (0.0, 0.0):  # float64, before any float32 (the filter bank, the network)
            x, y = x - origin[0], y - origin[1]
        xy, mask, uid, _ = grid_from_tracks(t[keep], np.asarray(ids)[keep], x, y, self.rate_hz)
        cache = self._frame_cache
        feats = features.grid_features(xy, mask, 1.0 / self.rate_hz, eps=self.clustering["eps"],
                                       min_samples=self.clustering["min_samples"],
                                       vel_weight_s=self.clustering["vel_weight_s"], cache=cache,
                                       from_frame=xy.shape[0] - self.t_obs)  # earlier frames are cut below
        for key in list(cache)[:-2 * (self.t_obs + 1)]:  # keep the most recent frames (list(): thread-safe)
            cache.pop(key, None)
        scene = None
        if self.model_cfg["scene_noise"]:  # (1, 2): everyone in view (only for a model that reads it: per tick)
            scene = features.scene_noise(xy, mask, [xy.shape[0] - 1], self.t_obs)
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
        w = {"ids": uid[sel], "obs_xy": obs_xy, "obs_mask": mask[:, sel].T,
             "ctx": np.transpose(feats[:, sel], (1, 0, 2)), "nbr": nbr, "nbr_mask": nbr_mask, "t_last": t_last,
             "origin": np.array(origin, np.float64)}
        if scene is not None:
            w["scene_noise"] = np.repeat(scene, int(sel.sum()), axis=0)
        return w

    def predict_windows(self, w):
        """predict() on the dict of windows_from_tracks (or of a prepared split)."""
        return self.predict(w["obs_xy"], w["obs_mask"], w["ctx"], w.get("nbr"), w.get("nbr_mask"), w.get("scene_noise"))

    def predict_tracks(self, t, ids, x, y, min_obs=None):
        """Raw tracks (on the model's rate grid) -> {id: {"t": (T_pred,), "xy": (T_pred, 2), "context": str}}.

        Positions in and out are absolute: computed relative to windows_from_tracks' origin and moved back in
        float64, so tracks shifted by a UTM offset give the predictions of the unshifted ones plus the offset.
        No rows: {}. Rows that fail check_rows: ValueError naming the row."""
        if np.size(t) == 0:
            return {}
        w = self.windows_from_tracks(t, ids, x, y, min_obs)
        uid, t_last = w["ids"], w["t_last"]
        if uid.size == 0:
            return {}
        pred, logits = self.predict_windows(w)
        if np.any(w["origin"] != 0.0):
            pred = pred + w["origin"]
        times = t_last + np.arange(1, self.t_pred + 1) / self.rate_hz
        out = {}
        for i, a in enumerate(uid.tolist()):
            context = self.context_classes[int(np.argmax(logits[i]))] if self.kind == "context" else None
            out[a] = {"t": times, "xy": pred[i], "context": context}
        return out
