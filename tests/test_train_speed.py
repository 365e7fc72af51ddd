"""The training-speed changes keep the arithmetic: the LSTM layer, the traced-length schedule, the shared
compilations, and (when torch is installed) the PyTorch twin of ctxjax.bench_train --torch."""
from __future__ import annotations

import dataclasses

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ctxjax import train as train_lib
from ctxjax.bench_train import synthetic_windows
from ctxjax.config import Config, ModelConfig, TrainConfig
from ctxjax.model import MaskedLSTM


class FlaxCellLSTM(nn.Module):
    """The reference: flax.linen.LSTMCell scanned over time, carry held at masked steps (the former layer)."""

    hidden: int

    @nn.compact
    def __call__(self, x, mask):
        cell = nn.LSTMCell(self.hidden, name="cell")
        zeros = jnp.zeros((x.shape[0], self.hidden), x.dtype)

        def step(cell, carry, inputs):
            x_t, m_t = inputs
            new, _ = cell(carry, x_t)
            carry = jax.tree.map(lambda n, o: jnp.where(m_t[:, None], n, o), new, carry)
            return carry, carry[1]

        scan = nn.scan(step, variable_broadcast="params", split_rngs={"params": False}, in_axes=1, out_axes=1)
        return scan(cell, (zeros, zeros), (x, mask))[1]


def _inputs(b=6, t=7, d=5, seed=0):
    kx, km = jax.random.split(jax.random.PRNGKey(seed))
    x = jax.random.normal(kx, (b, t, d))
    mask = jax.random.bernoulli(km, 0.6, (b, t)).at[:, -1].set(True)
    return x, mask


def test_lstm_layer_has_flax_cells_parameters_and_values():
    x, mask = _inputs()
    ours, ref = MaskedLSTM(8), FlaxCellLSTM(8)
    p_ours, p_ref = ours.init(jax.random.PRNGKey(3), x, mask), ref.init(jax.random.PRNGKey(3), x, mask)
    assert jax.tree.structure(p_ours) == jax.tree.structure(p_ref)  # same names: exported files unchanged
    for a, b in zip(jax.tree.leaves(p_ours), jax.tree.leaves(p_ref)):
        np.testing.assert_array_equal(a, b)  # same initialisation
    np.testing.assert_allclose(ours.apply(p_ref, x, mask), ref.apply(p_ref, x, mask), atol=1e-6)

    def loss(module, params, x):  # every step's output counts, masked steps included
        return jnp.sum(jnp.sin(module.apply(params, x, mask)) * jnp.arange(1.0, 9.0))

    g_ours = jax.grad(lambda p, x: loss(ours, p, x), argnums=(0, 1))(p_ref, x)
    g_ref = jax.grad(lambda p, x: loss(ref, p, x), argnums=(0, 1))(p_ref, x)
    for a, b in zip(jax.tree.leaves(g_ours), jax.tree.leaves(g_ref)):
        np.testing.assert_allclose(a, b, atol=2e-5, rtol=1e-5)


def test_lstm_constant_input_equals_the_repeated_input():
    x, mask = _inputs()
    z = x[:, 0, :]  # (B, D): the decoder's summary, the same at every step
    layer = MaskedLSTM(4)
    p = layer.init(jax.random.PRNGKey(0), z, mask)
    np.testing.assert_allclose(layer.apply(p, z, mask), layer.apply(p, jnp.repeat(z[:, None], x.shape[1], 1), mask),
                               atol=1e-6)
    g1 = jax.grad(lambda p: jnp.sum(layer.apply(p, z, mask) ** 2))(p)
    g2 = jax.grad(lambda p: jnp.sum(layer.apply(p, jnp.repeat(z[:, None], x.shape[1], 1), mask) ** 2))(p)
    for a, b in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)):
        np.testing.assert_allclose(a, b, atol=1e-5)


@pytest.mark.parametrize("total", [1, 7, 300, 12345])
def test_cosine_schedule_with_traced_length_equals_optax_in_jit(total):
    counts = jnp.arange(0, total + 3, max(total // 97, 1), dtype=jnp.int32)
    ref = jax.jit(jax.vmap(optax.cosine_decay_schedule(1e-3, total, alpha=0.01)))(counts)
    ours = jax.jit(jax.vmap(lambda c, t: train_lib.cosine_schedule(1e-3, t, 0.01)(c), in_axes=(0, None)))(
        counts, jnp.int32(total))
    np.testing.assert_array_equal(np.asarray(ours), np.asarray(ref))


def _tiny(**model):
    return Config(model=ModelConfig(lstm_hidden=8, lstm_layers=2, ctx_hidden=4, dense_hidden=(8,), **model),
                  train=TrainConfig(batch_size=16))


def test_trainers_share_one_compilation_and_keep_their_own_schedule():
    cfg = _tiny()
    arrays = synthetic_windows(32, 8, 12, 10)
    from ctxjax import normalize

    a = train_lib.Trainer(cfg, 8, 12, 10, total_steps=3)
    b = train_lib.Trainer(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=5, epochs=2)), 8, 12, 10,
                          total_steps=50)
    assert a._step is b._step and a.predict_fn is b.predict_fn  # seed, epochs, run length: inputs, not constants
    c = train_lib.Trainer(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, lr=2e-3)), 8, 12, 10)
    assert c._step is not a._step
    # the shared step follows each trainer's run length as optax's schedule with that constant would
    norm = normalize.fit(arrays, True)
    batch = train_lib.batch_slice(arrays, np.arange(16), 16)
    for trainer, total in ((a, 3), (b, 50)):
        state = trainer.init_state(norm)
        params = jax.tree.map(jnp.copy, state["params"])
        tx = optax.adam(optax.cosine_decay_schedule(cfg.train.lr, total, alpha=cfg.train.lr_final))
        opt = tx.init(params)

        @jax.jit
        def reference_step(params, opt, key):
            grads = jax.grad(lambda p: _loss(trainer, p, state["norm"], batch, key))(params)
            updates, opt = tx.update(grads, opt, params)
            return optax.apply_updates(params, updates), opt

        for step in range(3):
            key = jax.random.PRNGKey(step)
            params, opt = reference_step(params, opt, key)
            state, _ = trainer.train_step(state, batch, key)
        for x, y in zip(jax.tree.leaves(state["params"]), jax.tree.leaves(params)):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)


def _loss(trainer, params, norm, batch, key):
    from ctxjax import loss as loss_lib

    pred, logits = trainer.model.apply({"params": params}, norm, batch["obs_xy"], batch["obs_mask"], batch["ctx"],
                                       train=True, rngs={"dropout": key})
    return loss_lib.total_loss(pred, logits, batch, trainer.cfg.train.ce_weight, True, step_scale=norm["tgt_std"])[0]


@pytest.mark.parametrize("options", [
    {},  # the default network's options
    dict(frame="heading", neighbours=3, nbr_interaction=True, decoder="lstm"),  # configs/ethucy.py's
])
def test_torch_twin_agrees_with_jax_on_one_step(options):
    pytest.importorskip("torch", reason="torch (optional, pip install torch==2.13.0) is not installed")
    from ctxjax import bench_train

    cfg = dataclasses.replace(_tiny(**options), data=dataclasses.replace(Config().data, k_neighbours=3))
    cfg = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, loss="ade" if options else "rmse"))
    config_name = "tiny"
    orig = bench_train.bench_config
    bench_train.bench_config = lambda name: cfg if name == config_name else orig(name)
    try:
        a = bench_train.agreement(config_name, 16)
    finally:
        bench_train.bench_config = orig
    assert abs(a["loss_jax"] - a["loss_torch"]) <= 1e-5 * abs(a["loss_jax"])
    assert abs(a["after_jax"] - a["after_torch"]) <= 1e-5 * abs(a["after_jax"])
    assert a["after_jax"] != a["loss_jax"]  # the step changed the weights
    assert a["grad_rel_err"] <= 1e-5
