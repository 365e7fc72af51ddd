"""Context-based and context-free LSTM predictors (Flax), pure functions of parameters and inputs.

Forward pass for a batch of B agent-windows (T = T_obs, P = T_pred, F features, K neighbours):
  frame ("heading"): every input vector rotated so that the present displacement points along +x
  traj_in  (B,T,4) = [position - present position, displacement], standardised, zero where masked
  3 stacked masked LSTMs (carry held over masked steps), dropout after each -> h (B,H) at the present step
  context branch ("context" only): standardised features, zero where masked, flattened with the mask
             (B, T*F + T) -> Dense(ctx_hidden) + ReLU
  neighbours (K > 0): (B,K,4) relative positions and velocities, standardised -> 2 x (Dense + ReLU),
             max over the present ones -> (B, nbr_hidden)
  concat [-> LayerNorm] -> dense_hidden layers with ReLU -> trajectory head: Dense(P*2) ("dense"),
             or an LSTM over the P future steps fed the summary at each step, Dense(2) per step ("lstm");
             context head Dense(N_CONTEXT_CLASSES)
  prediction (B,P,2) = base + rotate_back(gate * (head * tgt_std + tgt_mean)), base = constant-velocity
             extrapolation (residual_cv; from the last displacement, or with cv_base "kalman" from the present
             state of a constant-velocity Kalman filter, export.robot.runtime.cv_kalman, or "mix": the two mixed by a
             learned per-window gate sigmoid(Dense(1)) of the summary after the dense layers, or "adaptive":
             export.robot.runtime.kalman_bank's state, a filter over several noise levels weighted by their
             likelihood, whose posterior over the levels joins the summary before the dense layers) or the present position; gate = sigmoid(Dense(1)) of the summary
             (scene_noise: the standardised scene jitter (B,2) of export.robot.features.scene_noise also joins it)
             after the dense layers (residual_gate), else 1.
  mirror_average (inference only): the mean of that prediction and the mirrored prediction for the
             mirrored scene (y -> -y; the network runs once on a batch of 2B); logits averaged alike.
  still_average (inference only, frame "heading"): where the present heading has no direction (the frame falls
             back to (1, 0)), the mean of the (mirror-averaged) predictions for the scene turned by 0, 90, 180, 270
             degrees, each turned back; logits averaged alike. Those rows are few, so the turned passes run on
             them alone (ctxjax.train.Trainer.predict, as the runtime does), not on every row: with_still returns
             the rows' mask.
  ensemble M > 1: M such networks (weights stacked on a leading axis, each trained on its own loss with
             its own init, dropout and augmentation keys); inference averages their predictions and logits.
The numpy runtime (export/robot/runtime.py) computes the same function; tests/test_export.py checks it.
"""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from configs.schema import ModelConfig, validate_section
from export.robot import geometry  # the model's frame and mirror, one definition (jax.numpy passed in)
from export.robot import mixture  # the mixture head's outputs (model.modes > 0), one definition
from export.robot.runtime import (
    base_prediction,  # where the offset starts (constant velocity, last step or Kalman), one definition
    N_CONTEXT_CLASSES,  # the context classes: export.robot.clustering.CONTEXT_CLASSES
    kalman_bank,  # the adaptive filter of cv_base "adaptive", one definition
    neighbour_inputs,  # one definition for JAX and the robot (array module passed in)
)



class MaskedLSTM(nn.Module):
    """One LSTM layer over time whose carry is held (not updated) at masked steps."""

    hidden: int

    @nn.compact
    def __call__(self, x_BxTxD, mask_BxT):
        cell = nn.LSTMCell(self.hidden, name="cell")
        b = x_BxTxD.shape[0]
        carry = (jnp.zeros((b, self.hidden), x_BxTxD.dtype), jnp.zeros((b, self.hidden), x_BxTxD.dtype))

        def step(cell, carry, inputs):
            x_BxD, m_B = inputs
            new_carry, _ = cell(carry, x_BxD)
            carry = jax.tree.map(lambda n, o: jnp.where(m_B[:, None], n, o), new_carry, carry)
            return carry, carry[1]

        scan = nn.scan(step, variable_broadcast="params", split_rngs={"params": False}, in_axes=1, out_axes=1)
        _, h_BxTxH = scan(cell, carry, (x_BxTxD, mask_BxT))
        return h_BxTxH




def _stack(a, b):
    return jnp.concatenate([a, b], axis=0)


class Predictor(nn.Module):
    cfg: ModelConfig
    t_pred: int

    def __call__(self, norm, obs_xy, obs_mask, ctx, nbr=None, nbr_mask=None, train: bool = False,
                 with_mixture: bool = False, scene=None, with_still: bool = False, detach_ctx_head: bool = False):
        """(pred (B,P,2), logits (B,3)); with_mixture (model.modes > 0): (pred, logits, mixture) with mixture
        {"log_w" (B,K), "means" (B,K,P,2), "abc" (B,K,P,3) the factor L in the model frame, "covs" (B,K,P,2,2),
        "cos", "sin" (B,) the frame}. scene (B, 2): the windows' scene_noise (model.scene_noise). with_still: one
        more output, the rows whose present heading has no direction (B,) bool (model.still_average's rows).
        detach_ctx_head (train.ce_detach): the context head reads the summary through a stop-gradient, so its
        cross-entropy trains the head alone and the trajectory loss alone shapes the rest (the same outputs)."""
        cfg = self.cfg
        # zero every padded entry first, so nothing there (even NaN) reaches the network or its gradients
        obs_xy = jnp.where(obs_mask[..., None], obs_xy, 0.0)
        ctx = jnp.where(obs_mask[..., None], ctx, 0.0)
        k = cfg.neighbours
        if k:
            nbr_mask = nbr_mask[:, :k]
            nbr = jnp.where(nbr_mask[..., None], nbr[:, :k], 0.0)
        if train or not cfg.mirror_average:  # mirror averaging is for inference only (never with modes: schema)
            pred, logits, mix, still = self._forward(norm, obs_xy, obs_mask, ctx, nbr, nbr_mask, train, scene,
                                                     detach_ctx_head)
        else:
            (pred, logits, still), mix = self._mirrored(norm, obs_xy, obs_mask, ctx, nbr, nbr_mask, scene), None
        out = (pred, logits, mix) if with_mixture else (pred, logits)
        return out + (still,) if with_still else out

    def _mirrored(self, norm, obs_xy, obs_mask, ctx, nbr, nbr_mask, scene):
        """(pred, logits, heading undefined (B,)) at inference with mirror_average: the mean of the scene's and the
        mirrored scene's predictions."""
        cfg, k = self.cfg, self.cfg.neighbours
        # the scene and its mirror image in one batch of 2B; the mirror's prediction is mirrored back
        b = obs_xy.shape[0]
        m_xy, m_ctx, m_nbr = geometry.mirror_inputs(obs_xy, ctx, nbr if k else None, jnp)
        pred, logits, _, still = self._forward(
            norm, _stack(obs_xy, m_xy), _stack(obs_mask, obs_mask), _stack(ctx, m_ctx),
            _stack(nbr, m_nbr) if k else None, _stack(nbr_mask, nbr_mask) if k else None, False,
            _stack(scene, scene) if cfg.scene_noise else None)  # the scene's jitter is mirror-invariant
        return (0.5 * (pred[:b] + geometry.mirror_xy(pred[b:], jnp)), 0.5 * (logits[:b] + logits[b:]), still[:b])

    @nn.compact
    def _forward(self, norm, obs_xy, obs_mask, ctx, nbr, nbr_mask, train, scene=None, detach_ctx_head=False):
        """(pred, logits, mixture or None, heading undefined (B,)) of the network on inputs whose padded entries are
        zero."""
        cfg = self.cfg
        m = obs_mask[..., None].astype(obs_xy.dtype)  # (B,T,1)
        k = cfg.neighbours
        bank = None  # the adaptive filter (cv_base "adaptive"): state, posterior [, filtered track]
        if cfg.cv_base == "adaptive":
            bank = kalman_bank(obs_xy, obs_mask, norm["kf_q"], norm["kf_r"], jnp, sequence=cfg.smooth_inputs,
                               still_q=norm["kf_still_q"] if cfg.still_filter else None,
                               ar=norm["kf_ar"] if cfg.ar_filter else None)
        track = bank[3:] if cfg.smooth_inputs else None
        rel, lctx, lnbr, cos, sin = geometry.local_inputs(obs_xy, ctx, nbr if k else None, cfg.frame, track, jnp)
        still = geometry.heading_undefined(geometry.present_heading(ctx, track), jnp)  # still_average's rows
        disp = lctx[..., 0:2] if track is None else geometry.to_local(track[1], cos, sin, jnp)  # filtered velocity (smooth_inputs)
        traj = jnp.concatenate([rel * m, disp * m], axis=-1)  # (B,T,4)
        h = (traj - norm["traj_mean"]) / norm["traj_std"] * m
        for i in range(cfg.lstm_layers):
            h = MaskedLSTM(cfg.lstm_hidden, name=f"lstm_{i}")(h, obs_mask)
            h = nn.Dropout(cfg.dropout, deterministic=not train)(h) * m
        z = h[:, -1, :]  # (B,H) present step, always valid
        if cfg.kind == "context":
            c = (lctx - norm["ctx_mean"]) / norm["ctx_std"] * m  # (B,T,F)
            if cfg.ctx_clip is not None:  # heavy-tailed indices (Dunn, DB) -> bounded standardised inputs
                c = jnp.clip(c, -cfg.ctx_clip, cfg.ctx_clip)
            c = jnp.concatenate([c.reshape(c.shape[0], -1), obs_mask.astype(c.dtype)], axis=-1)
            c = nn.relu(nn.Dense(cfg.ctx_hidden, name="ctx_dense")(c))
            z = jnp.concatenate([z, c], axis=-1)
        if k:
            nm = nbr_mask[..., None].astype(obs_xy.dtype)  # (B,K,1)
            e = neighbour_inputs(lnbr, self.t_pred, cfg.nbr_interaction, jnp)  # (B,K,4 or 7)
            e = (e - norm["nbr_mean"]) / norm["nbr_std"] * nm
            e = nn.relu(nn.Dense(cfg.nbr_hidden, name="nbr_dense_0")(e))
            e = nn.relu(nn.Dense(cfg.nbr_hidden, name="nbr_dense_1")(e)) * nm
            z = jnp.concatenate([z, jnp.max(e, axis=1)], axis=-1)  # ReLU >= 0: absent slots (0) never win
        state = None
        if bank is not None:  # the filter bank's state, and its posterior (B, J) as a noise estimate
            state = bank[:2]
            z = jnp.concatenate([z, bank[2].astype(z.dtype)], axis=-1)
        if cfg.scene_noise:  # the scene's jitter (B, 2), standardised
            z = jnp.concatenate([z, ((scene - norm["scene_mean"]) / norm["scene_std"]).astype(z.dtype)], axis=-1)
        if cfg.layer_norm:
            z = nn.LayerNorm(name="layer_norm")(z)
        for i, width in enumerate(cfg.dense_hidden):
            z = nn.relu(nn.Dense(width, name=f"dense_{i}")(z))
        head, per_step = ("mix_head", mixture.HEAD_WIDTH * cfg.modes) if cfg.modes else ("traj_head", 2)  # as runtime
        if cfg.decoder == "lstm":
            seq = jnp.repeat(z[:, None, :], self.t_pred, axis=1)  # the summary at every future step
            hd = MaskedLSTM(cfg.decoder_hidden, name="decoder")(seq, jnp.ones(seq.shape[:2], bool))
            out = nn.Dense(per_step, name=head)(hd)  # (B,P,per_step)
        else:
            out = nn.Dense(self.t_pred * per_step, name=head)(z).reshape(-1, self.t_pred, per_step)
        gate = nn.sigmoid(nn.Dense(1, name="base_gate")(z)) if cfg.cv_base == "mix" else None  # (B,1)
        base = base_prediction(obs_xy, obs_mask, ctx, self.t_pred, cfg.residual_cv, cfg.cv_base,
                               norm.get("kf_q"), norm.get("kf_r"), jnp, gate, state)  # (B,P,2)
        mix = None
        if cfg.modes:  # K modes: weights, means, covariances (export.robot.mixture); pred = the most likely mean
            head_k = out.reshape(out.shape[0], self.t_pred, cfg.modes, mixture.HEAD_WIDTH)
            log_w, means, abc, covs = mixture.outputs(head_k, nn.Dense(cfg.modes, name="mode_head")(z), base, cos, sin,
                                                      norm["tgt_mean"], norm["tgt_std"], jnp)
            best = jnp.argmax(log_w, axis=-1)
            pred = jnp.take_along_axis(means, best[:, None, None, None], axis=1)[:, 0]
            mix = {"log_w": log_w, "means": means, "abc": jnp.stack(abc, axis=-1), "covs": covs, "cos": cos, "sin": sin}
        else:
            resid = out * norm["tgt_std"] + norm["tgt_mean"]  # (B,P,2) metres, model frame
            if cfg.residual_gate:  # one learned factor in (0, 1) per window: easy to predict "no change" exactly
                resid = resid * nn.sigmoid(nn.Dense(1, name="gate")(z))[:, :, None]
            pred = base + geometry.to_world(resid, cos, sin, jnp)  # (B,P,2) metres
        if cfg.kind == "context":
            logits = nn.Dense(N_CONTEXT_CLASSES, name="ctx_head")(jax.lax.stop_gradient(z) if detach_ctx_head else z)
        else:
            logits = jnp.zeros((pred.shape[0], N_CONTEXT_CLASSES), pred.dtype)
        return pred, logits, mix, still


def make_model(cfg: ModelConfig, t_pred: int) -> Predictor:
    """The network of cfg; ConfigError naming the field unless cfg passes configs.schema's rules of the section."""
    validate_section(cfg)
    return Predictor(cfg, t_pred)


def init_params(model: Predictor, key, norm, t_obs: int, n_features: int):
    """The weights of one network, or (cfg.ensemble > 1) of every member stacked on a leading axis."""
    obs_xy = jnp.zeros((1, t_obs, 2))
    mask = jnp.ones((1, t_obs), bool)
    ctx = jnp.zeros((1, t_obs, n_features))
    k = model.cfg.neighbours
    nbr, nbr_mask = jnp.zeros((1, k, 4)), jnp.ones((1, k), bool)
    scene = jnp.zeros((1, 2)) if model.cfg.scene_noise else None

    def one(member_key):
        return model.init({"params": member_key}, norm, obs_xy, mask, ctx, nbr, nbr_mask, scene=scene)["params"]

    if model.cfg.ensemble == 1:
        return one(key)
    return jax.vmap(one)(member_keys(key, model.cfg.ensemble))


def member_keys(key, members: int):
    """The keys of an ensemble's members (init, dropout and augmentation each split this way)."""
    return jax.random.split(key, members)


def predict(model: Predictor, params, norm, obs_xy, obs_mask, ctx, nbr=None, nbr_mask=None, scene=None,
            with_still: bool = False):
    """Inference: the network's (pred, logits), or the mean of the members' for an ensemble; with_still also the
    rows whose heading has no direction (B,), where model.still_average's turned passes apply (Trainer.predict)."""
    def one(p):
        return model.apply({"params": p}, norm, obs_xy, obs_mask, ctx, nbr, nbr_mask, train=False, scene=scene,
                           with_still=with_still)

    if model.cfg.ensemble == 1:
        return one(params)
    out = jax.vmap(one)(params)
    mean = (jnp.mean(out[0], axis=0), jnp.mean(out[1], axis=0))
    return mean + (out[2][0],) if with_still else mean  # the members share the inputs, so the mask
