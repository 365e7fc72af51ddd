"""The training-speed changes keep the arithmetic: the traced-length schedule, the shared compilations, the
jitted init, and (when torch is installed) the PyTorch twin of eval.bench.train --torch."""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest

from ctxjax import train as train_lib
from eval.bench.train import synthetic_windows
from configs.schema import Config, ModelConfig, TrainConfig


def _tiny(lstm_layers=2, **model):
    return Config(model=ModelConfig(lstm_hidden=8, lstm_layers=lstm_layers, ctx_hidden=4, dense_hidden=(8,), **model),
                  train=TrainConfig(batch_size=16))


def test_trainers_share_compilations_and_keep_their_own_schedule():
    cfg = _tiny(lstm_layers=1)  # the schedule does not depend on the network: the cheapest to compile
    arrays = synthetic_windows(32, 8, 12, 10)
    from data_prep import normalize

    a = train_lib.Trainer(cfg, 8, 12, 10, total_steps=3)
    a2 = train_lib.Trainer(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, seed=5, epochs=2)), 8, 12, 10,
                           total_steps=3)
    b = train_lib.Trainer(cfg, 8, 12, 10, total_steps=50)
    # the seed, the epochs, the run length and the cosine rates are not constants of the step (lr_table is)
    c = train_lib.Trainer(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, lr=2e-3, lr_final=0.5)), 8, 12, 10)
    assert a.compiled_step is a2.compiled_step is b.compiled_step is c.compiled_step and a.predict_fn is b.predict_fn
    # a constant rate is compiled into the step
    const = [train_lib.Trainer(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, lr=lr, lr_schedule="constant")),
                               8, 12, 10) for lr in (1e-3, 2e-3)]
    assert const[0].compiled_step is not const[1].compiled_step and const[0].compiled_step is not a.compiled_step
    # the rate table is optax's schedule with the run length a constant, bitwise, clamped after the run
    for total in (3, 50, 70000):
        table = train_lib.lr_table(cfg, total)
        assert table.dtype == np.float32 and table.shape == (max(train_lib.LR_TABLE_MIN, 1 << total.bit_length()),)
        schedule = jax.jit(optax.cosine_decay_schedule(cfg.train.lr, total, alpha=cfg.train.lr_final))
        steps = sorted({0, 1, total // 3, total // 2, total - 1, total, total + 1, table.shape[0] - 1})
        np.testing.assert_array_equal(table[steps], np.array([schedule(jnp.int32(i)) for i in steps]))
    assert train_lib.lr_table(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, lr_schedule="constant")),
                              50).shape == (1,)
    # the shared step follows each trainer's run length as optax's schedule with that constant would
    norm = normalize.fit(arrays, True)
    batch = train_lib.batch_slice(arrays, np.arange(16), 16)
    for trainer, total in ((a2, 3), (b, 50)):
        state = trainer.init_state(norm)
        params = jax.tree.map(jnp.copy, state["params"])
        tx = optax.adam(optax.cosine_decay_schedule(cfg.train.lr, total, alpha=cfg.train.lr_final))
        opt = tx.init(params)

        reference_step = _reference_step(trainer, state["norm"], batch, tx)

        for step in range(3):
            key = jax.random.PRNGKey(step)
            params, opt = reference_step(params, opt, key)
            state, _ = trainer.train_step(state, batch, key)
        for x, y in zip(jax.tree.leaves(state["params"]), jax.tree.leaves(params)):
            np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-7)


def test_jitted_init_gives_the_eager_weights():
    from data_prep import normalize
    from ctxjax.model import init_params, make_model

    # one network with every module that has weights (the plain network's modules are among them; flax derives
    # each module's key from its name; the adaptive filter bank has no weights, and eagerly it is most of the time)
    for options in (dict(frame="heading", neighbours=3, nbr_interaction=True, decoder="lstm", cv_base="mix",
                         layer_norm=True, residual_gate=True),):
        cfg = dataclasses.replace(_tiny(**options), data=dataclasses.replace(Config().data, k_neighbours=3))
        arrays = synthetic_windows(32, 8, 12, 10)
        arrays["nbr"] = np.random.default_rng(0).normal(size=(32, 3, 4)).astype(np.float32)
        arrays["nbr_mask"] = np.ones((32, 3), bool)
        norm = jax.tree.map(jnp.asarray, normalize.fit_for(arrays, cfg.model))
        trainer = train_lib.Trainer(cfg, 8, 12, 10, total_steps=7)
        eager = init_params(make_model(cfg.model, 12), jax.random.fold_in(jax.random.PRNGKey(cfg.train.seed), 0), norm, 8,
                            10)
        state = trainer.init_state(norm)
        for x, y in zip(jax.tree.leaves(state["params"]), jax.tree.leaves(eager)):
            np.testing.assert_array_equal(x, y)
        # the optimiser state is the trainer's own optimiser's initial state (built for another run length)
        own = trainer.tx.init(eager)
        assert jax.tree.structure(state["opt_state"]) == jax.tree.structure(own)
        for x, y in zip(jax.tree.leaves(state["opt_state"]), jax.tree.leaves(own)):
            assert x.dtype == y.dtype
            np.testing.assert_array_equal(x, y)


def _reference_step(trainer, norm, batch, tx):
    """One jitted Adam step of optax's own schedule on the trainer's loss."""
    @jax.jit
    def step(params, opt, key):
        grads = jax.grad(lambda p: _loss(trainer, p, norm, batch, key))(params)
        updates, opt = tx.update(grads, opt, params)
        return optax.apply_updates(params, updates), opt

    return step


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
    from eval.bench import train as bench_train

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
