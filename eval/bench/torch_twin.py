"""The ctxjax network and train step in PyTorch eager: the reference of `python -m eval.bench.train --torch`.

Benchmark code only. torch is optional and never a project dependency (install the CPU build:
`pip install torch==2.13.0`). The twin is built from the JAX model's own initial weights and
normalisation (`TorchTrainer(cfg, params, norm, ...)`), so both start from the same point, and runs
what `ctxjax.train.Trainer.train_step` runs:

- the same forward pass as `ctxjax.model.Predictor` in training mode: padded entries zeroed, the
  heading frame, standardised inputs, stacked LSTMs whose carry is held at masked steps (written
  by hand: `torch.nn.LSTM` cannot hold the carry at holes inside a sequence), dropout after each,
  the context branch, the neighbour encoder, dense layers, dense or LSTM decoder, the
  constant-velocity residual;
- the same loss (`ctxjax.loss.total_loss`: masked RMSE or mean distance in standardised or metre
  units + ce_weight x masked cross-entropy, padded rows weighted 0);
- the same optimiser (Adam, optax's defaults, with optax's cosine decay or a constant rate);
- the random rotation/reflection augmentation (its own random stream: torch's, not JAX's).

Options outside those of the default network and of configs/ethucy.py raise NotImplementedError
(layer_norm, residual_gate, cv_base other than "last", ensembles, EMA, loss_final_weight, ...).
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F

from configs.schema import Config
from export.robot.geometry import HEADING_MIN_DISP, VECTOR_COLUMNS

GATES = "ifgo"  # flax.linen.LSTMCell's gate order, which is also torch's (input, forget, cell, output)
RMSE_EPS = 1e-9  # ctxjax.loss.RMSE_EPS


def check_supported(cfg: Config) -> None:
    """Raise NotImplementedError naming the first option the twin does not run."""
    m, t = cfg.model, cfg.train
    unsupported = {
        "model.layer_norm": m.layer_norm, "model.residual_gate": m.residual_gate,
        "model.cv_base": m.cv_base != "last", "model.smooth_inputs": m.smooth_inputs,
        "model.still_filter": m.still_filter, "model.ar_filter": m.ar_filter, "model.slow_filter": m.slow_filter, "model.scene_noise": m.scene_noise,
        "model.ensemble": m.ensemble != 1, "model.ctx_clip": m.ctx_clip is not None,
        "train.ema_decay": t.ema_decay != 0.0, "train.loss_horizon": t.loss_horizon != "full",
        "train.loss_final_weight": t.loss_final_weight != 0.0,
    }
    bad = [name for name, on in unsupported.items() if on]
    if bad:
        raise NotImplementedError(f"the PyTorch twin does not implement {', '.join(bad)}")


def _t(a) -> torch.Tensor:
    return torch.from_numpy(np.array(a, np.float32, copy=True))


class TorchPredictor(torch.nn.Module):
    """ctxjax.model.Predictor in training mode, with its weights copied from the flax parameter tree."""

    def __init__(self, cfg: Config, t_pred: int, params, norm):
        super().__init__()
        check_supported(cfg)
        self.cfg, self.t_pred = cfg.model, t_pred
        self.norm = {k: _t(v) for k, v in norm.items()}
        self.w = torch.nn.ParameterDict()
        for scope, sub in params.items():
            if "cell" in sub:  # an LSTM: the four input kernels and four recurrent kernels + biases, fused
                cell = sub["cell"]
                self.w[scope + "__wi"] = torch.nn.Parameter(_t(np.concatenate([cell["i" + g]["kernel"] for g in GATES], 1)))
                self.w[scope + "__wh"] = torch.nn.Parameter(_t(np.concatenate([cell["h" + g]["kernel"] for g in GATES], 1)))
                self.w[scope + "__b"] = torch.nn.Parameter(_t(np.concatenate([cell["h" + g]["bias"] for g in GATES])))
            else:  # a Dense layer
                self.w[scope + "__kernel"] = torch.nn.Parameter(_t(sub["kernel"]))
                self.w[scope + "__bias"] = torch.nn.Parameter(_t(sub["bias"]))

    def flax_grads(self) -> dict:
        """The gradients of the last backward pass in the flax parameter layout (for the agreement check)."""
        out = {}
        for name, p in self.w.items():
            scope, kind = name.split("__")
            g = p.grad.numpy()
            if kind in ("kernel", "bias"):
                out.setdefault(scope, {})[kind] = g
                continue
            cell = out.setdefault(scope, {}).setdefault("cell", {})
            parts = np.split(g, 4, axis=-1)
            for gate, part in zip(GATES, parts):
                if kind == "wi":
                    cell.setdefault("i" + gate, {})["kernel"] = part
                elif kind == "wh":
                    cell.setdefault("h" + gate, {})["kernel"] = part
                else:
                    cell.setdefault("h" + gate, {})["bias"] = part
        return out

    def _dense(self, name, x):
        return x @ self.w[name + "__kernel"] + self.w[name + "__bias"]

    def _lstm(self, name, x_BxTxD, mask_BxT):
        """The masked LSTM: the input projection of every step in one matmul, one recurrent matmul per step."""
        wi, wh, b = self.w[name + "__wi"], self.w[name + "__wh"], self.w[name + "__b"]
        xz = x_BxTxD @ wi + b
        bsz, t_len = x_BxTxD.shape[:2]
        hidden = wh.shape[0]
        h = x_BxTxD.new_zeros(bsz, hidden)
        c = x_BxTxD.new_zeros(bsz, hidden)
        m = mask_BxT[..., None]
        outs = []
        for t in range(t_len):
            i, f, g, o = (xz[:, t] + h @ wh).chunk(4, dim=-1)
            c_new = torch.sigmoid(f) * c + torch.sigmoid(i) * torch.tanh(g)
            h_new = torch.sigmoid(o) * torch.tanh(c_new)
            h = torch.where(m[:, t], h_new, h)
            c = torch.where(m[:, t], c_new, c)
            outs.append(h)
        return torch.stack(outs, dim=1)

    def forward(self, obs_xy, obs_mask, ctx, nbr=None, nbr_mask=None, train: bool = True):
        cfg, n = self.cfg, self.norm
        m3 = obs_mask[..., None]
        obs_xy = torch.where(m3, obs_xy, 0.0)
        ctx = torch.where(m3, ctx, 0.0)
        k = cfg.neighbours
        if k:
            nbr_mask = nbr_mask[:, :k]
            nbr = torch.where(nbr_mask[..., None], nbr[:, :k], 0.0)
        rel = obs_xy - obs_xy[:, -1:, :]
        bsz = obs_xy.shape[0]
        lctx, lnbr = ctx, nbr
        cos, sin = obs_xy.new_ones(bsz), obs_xy.new_zeros(bsz)
        if cfg.frame == "heading":
            head = ctx[:, -1, 0:2]
            norm_ = torch.sqrt(torch.sum(head * head, dim=-1))
            moving = norm_ > HEADING_MIN_DISP
            safe = torch.where(moving, norm_, 1.0)
            cos = torch.where(moving, head[:, 0] / safe, 1.0)
            sin = torch.where(moving, head[:, 1] / safe, 0.0)
            lctx = ctx.clone()
            for i, j in VECTOR_COLUMNS:
                lctx[..., [i, j]] = _to_local(ctx[..., [i, j]], cos, sin)
            if k:
                lnbr = torch.cat([_to_local(nbr[..., 0:2], cos, sin), _to_local(nbr[..., 2:4], cos, sin)], dim=-1)
            rel = _to_local(rel, cos, sin)
        mf = m3.to(obs_xy.dtype)
        traj = torch.cat([rel * mf, lctx[..., 0:2] * mf], dim=-1)
        h = (traj - n["traj_mean"]) / n["traj_std"] * mf
        for i in range(cfg.lstm_layers):
            h = self._lstm(f"lstm_{i}", h, obs_mask)
            h = F.dropout(h, cfg.dropout, training=train) * mf
        z = h[:, -1, :]
        if cfg.kind == "context":
            c = (lctx - n["ctx_mean"]) / n["ctx_std"] * mf
            c = torch.cat([c.reshape(bsz, -1), obs_mask.to(c.dtype)], dim=-1)
            z = torch.cat([z, torch.relu(self._dense("ctx_dense", c))], dim=-1)
        if k:
            nm = nbr_mask[..., None].to(obs_xy.dtype)
            e = torch.cat([lnbr, _interaction(lnbr, self.t_pred)], dim=-1) if cfg.nbr_interaction else lnbr
            e = (e - n["nbr_mean"]) / n["nbr_std"] * nm
            e = torch.relu(self._dense("nbr_dense_0", e))
            e = torch.relu(self._dense("nbr_dense_1", e)) * nm
            z = torch.cat([z, torch.amax(e, dim=1)], dim=-1)
        for i in range(len(cfg.dense_hidden)):
            z = torch.relu(self._dense(f"dense_{i}", z))
        if cfg.decoder == "lstm":
            seq = z[:, None, :].expand(bsz, self.t_pred, z.shape[-1])
            hd = self._lstm("decoder", seq, obs_mask.new_ones(bsz, self.t_pred))
            out = self._dense("traj_head", hd)
        else:
            out = self._dense("traj_head", z).reshape(bsz, self.t_pred, 2)
        steps = torch.arange(1, self.t_pred + 1, dtype=obs_xy.dtype)[None, :, None]
        base = obs_xy[:, -1:, :] + (steps * ctx[:, -1, None, 0:2] if cfg.residual_cv else 0.0)
        resid = out * n["tgt_std"] + n["tgt_mean"]
        pred = base + _to_local(resid, cos, -sin)
        logits = self._dense("ctx_head", z) if cfg.kind == "context" else pred.new_zeros(bsz, 3)
        return pred, logits


def _to_local(v, cos, sin):
    shape = (-1,) + (1,) * (v.dim() - 2)
    c, s = cos.reshape(shape), sin.reshape(shape)
    return torch.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1]], dim=-1)


def _interaction(nbr, horizon):
    """export.robot.runtime.interaction in torch."""
    p, v = nbr[..., 0:2], nbr[..., 2:4]
    vv = torch.sum(v * v, dim=-1)
    t = torch.clamp(-torch.sum(p * v, dim=-1) / torch.clamp(vv, min=1e-12), 0.0, float(horizon))
    t = torch.where(vv > 1e-12, t, 0.0)
    close = p + t[..., None] * v
    return torch.stack([torch.sqrt(torch.sum(p * p, dim=-1)), t / float(horizon),
                        torch.sqrt(torch.sum(close * close, dim=-1))], dim=-1)


def _rotate_reflect(batch: dict, gen: torch.Generator) -> dict:
    """ctxjax.augment.rotate_reflect with torch's random stream."""
    b = batch["obs_xy"].shape[0]
    theta = torch.rand(b, generator=gen) * (2 * math.pi)
    c, s = torch.cos(theta), torch.sin(theta)
    m = torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)
    flip = torch.where(torch.rand(b, generator=gen) < 0.5, -1.0, 1.0)
    m = m * torch.stack([torch.ones_like(flip), flip], -1)[:, None, :]

    def apply(v):
        return torch.einsum("bij,btj->bti", m, v)

    ctx = batch["ctx"].clone()
    for i, j in VECTOR_COLUMNS:
        ctx[..., [i, j]] = apply(batch["ctx"][..., [i, j]])
    out = dict(batch, obs_xy=apply(batch["obs_xy"]), fut_xy=apply(batch["fut_xy"]), ctx=ctx)
    if "nbr" in batch:
        out["nbr"] = torch.cat([apply(batch["nbr"][..., 0:2]), apply(batch["nbr"][..., 2:4])], dim=-1)
    return out


def total_loss(pred, logits, batch, cfg: Config, tgt_std):
    """ctxjax.loss.total_loss for horizon "full" (the trajectory term + ce_weight x cross-entropy)."""
    t = cfg.train
    fut_mask = batch["fut_mask"] & (batch["weight"][:, None] > 0)
    fut = torch.where(fut_mask[..., None], batch["fut_xy"], 0.0)
    if t.loss_space == "standardised":
        pred, fut = pred / tgt_std, fut / tgt_std
    sq = torch.sum((pred - fut) ** 2, dim=-1)
    count = torch.clamp(fut_mask.sum(), min=1)
    if t.loss == "rmse":
        term = torch.sqrt(torch.sum(torch.where(fut_mask, sq, 0.0)) / count + RMSE_EPS)
    else:
        dist = torch.sqrt(torch.where(fut_mask, sq, 0.0) + RMSE_EPS)
        term = torch.sum(torch.where(fut_mask, dist, 0.0)) / count
    ce = logits.new_zeros(())
    if cfg.model.kind == "context":
        label = batch["label"]
        valid = (label >= 0) & (batch["weight"] > 0)
        nll = -torch.gather(torch.log_softmax(logits, -1), 1, torch.clamp(label, min=0)[:, None].long())[:, 0]
        ce = torch.sum(torch.where(valid, nll, 0.0)) / torch.clamp(valid.sum(), min=1)
    return term + t.ce_weight * ce


def to_torch(batch: dict) -> dict:
    """A host batch (ctxjax.train.batch_slice) as torch tensors (no copy)."""
    return {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in batch.items()}


class TorchTrainer:
    """The twin of ctxjax.train.Trainer's train step: forward, loss, backward, Adam (+ schedule)."""

    def __init__(self, cfg: Config, params, norm, t_pred: int, total_steps: int, seed: int = 0):
        self.cfg = cfg
        self.model = TorchPredictor(cfg, t_pred, params, norm)
        t = cfg.train
        self.opt = torch.optim.Adam(self.model.parameters(), lr=t.lr, betas=(0.9, 0.999), eps=1e-8)
        steps = max(total_steps, 1)
        cosine = t.lr_schedule == "cosine"

        def factor(s):  # optax.cosine_decay_schedule(lr, total_steps, alpha=lr_final) / lr, or 1 (constant)
            if not cosine:
                return 1.0
            return (1 - t.lr_final) * 0.5 * (1 + math.cos(math.pi * min(s, steps) / steps)) + t.lr_final

        self.sched = torch.optim.lr_scheduler.LambdaLR(self.opt, factor)
        self.gen = torch.Generator().manual_seed(seed)

    def loss(self, batch: dict, train: bool = True):
        if train and self.cfg.train.augment == "rotate":
            batch = _rotate_reflect(batch, self.gen)
        pred, logits = self.model(batch["obs_xy"], batch["obs_mask"], batch["ctx"], batch.get("nbr"),
                                  batch.get("nbr_mask"), train=train)
        return total_loss(pred, logits, batch, self.cfg, self.model.norm["tgt_std"])

    def train_step(self, batch: dict, train: bool = True) -> float:
        self.opt.zero_grad(set_to_none=True)
        loss = self.loss(batch, train)
        loss.backward()
        self.opt.step()
        self.sched.step()
        return float(loss.detach())
