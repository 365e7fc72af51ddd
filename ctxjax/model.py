"""Context-based and context-free LSTM predictors (Flax), pure functions of parameters and inputs.

Forward pass for a batch of B agent-windows (T = T_obs, P = T_pred, F features):
  traj_in  (B,T,4) = [position - present position, displacement], standardised, zero where masked
  3 stacked masked LSTMs (carry held over masked steps), dropout after each -> h (B,H) at the present step
  context branch ("context" only): standardised features, zero where masked, flattened with the mask
             (B, T*F + T) -> Dense(ctx_hidden) + ReLU
  concat -> dense_hidden layers with ReLU -> trajectory head Dense(P*2) and context head Dense(3)
  prediction (B,P,2) = base + head * tgt_std + tgt_mean, base = constant-velocity extrapolation
             (residual_cv) or the present position.
"""
from __future__ import annotations

import flax.linen as nn
import jax
import jax.numpy as jnp

from ctxjax.config import ModelConfig

N_CONTEXT_CLASSES = 3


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


class Predictor(nn.Module):
    cfg: ModelConfig
    t_pred: int

    @nn.compact
    def __call__(self, norm, obs_xy, obs_mask, ctx, train: bool = False):
        cfg = self.cfg
        m = obs_mask[..., None].astype(obs_xy.dtype)  # (B,T,1)
        # zero every padded entry first, so nothing there (even NaN) reaches the network or its gradients
        obs_xy = jnp.where(obs_mask[..., None], obs_xy, 0.0)
        ctx = jnp.where(obs_mask[..., None], ctx, 0.0)
        last = obs_xy[:, -1, :]  # (B,2)
        traj = jnp.concatenate([(obs_xy - last[:, None, :]) * m, ctx[..., 0:2] * m], axis=-1)  # (B,T,4)
        h = (traj - norm["traj_mean"]) / norm["traj_std"] * m
        for i in range(cfg.lstm_layers):
            h = MaskedLSTM(cfg.lstm_hidden, name=f"lstm_{i}")(h, obs_mask)
            h = nn.Dropout(cfg.dropout, deterministic=not train)(h) * m
        z = h[:, -1, :]  # (B,H) present step, always valid
        if cfg.kind == "context":
            c = (ctx - norm["ctx_mean"]) / norm["ctx_std"] * m  # (B,T,F)
            if cfg.ctx_clip is not None:  # heavy-tailed indices (Dunn, DB) -> bounded standardised inputs
                c = jnp.clip(c, -cfg.ctx_clip, cfg.ctx_clip)
            c = jnp.concatenate([c.reshape(c.shape[0], -1), obs_mask.astype(c.dtype)], axis=-1)
            c = nn.relu(nn.Dense(cfg.ctx_hidden, name="ctx_dense")(c))
            z = jnp.concatenate([z, c], axis=-1)
        for i, width in enumerate(cfg.dense_hidden):
            z = nn.relu(nn.Dense(width, name=f"dense_{i}")(z))
        out = nn.Dense(self.t_pred * 2, name="traj_head")(z).reshape(-1, self.t_pred, 2)
        steps = jnp.arange(1, self.t_pred + 1, dtype=obs_xy.dtype)[None, :, None]
        base = last[:, None, :] + (steps * ctx[:, -1, None, 0:2] if cfg.residual_cv else 0.0)
        pred = base + out * norm["tgt_std"] + norm["tgt_mean"]  # (B,P,2) metres
        if cfg.kind == "context":
            logits = nn.Dense(N_CONTEXT_CLASSES, name="ctx_head")(z)
        else:
            logits = jnp.zeros((pred.shape[0], N_CONTEXT_CLASSES), pred.dtype)
        return pred, logits


def make_model(cfg: ModelConfig, t_pred: int) -> Predictor:
    if cfg.kind not in ("context", "free"):
        raise ValueError(f"model kind must be 'context' or 'free', got {cfg.kind!r}")
    return Predictor(cfg, t_pred)


def init_params(model: Predictor, key, norm, t_obs: int, n_features: int):
    obs_xy = jnp.zeros((1, t_obs, 2))
    mask = jnp.ones((1, t_obs), bool)
    ctx = jnp.zeros((1, t_obs, n_features))
    return model.init({"params": key}, norm, obs_xy, mask, ctx)["params"]
