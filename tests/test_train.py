"""Model, loss and training: masking, one step, checkpoint round trip, exact resume."""
import dataclasses
import shutil

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctxjax import loss as loss_lib
from data_prep import normalize
from ctxjax.model import init_params, make_model
from ctxjax.train import NonFiniteLossError, Trainer, batch_slice, train


def _batch(arrays, n=16):
    return batch_slice(arrays, np.arange(n), n)


@pytest.mark.parametrize("kind", ["context", "free"])
def test_padded_values_change_neither_output_nor_loss(smoke_cfg, smoke_splits, kind):
    arrays, _ = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg.model, kind=kind)
    model = make_model(cfg, arrays["fut_xy"].shape[1])
    norm = jax.tree.map(jnp.asarray, normalize.fit(arrays, cfg.residual_cv))
    params = init_params(model, jax.random.PRNGKey(0), norm, arrays["obs_xy"].shape[1], arrays["ctx"].shape[2])
    b = _batch(arrays, 64)
    assert (~b["obs_mask"]).any() and (~b["fut_mask"]).any(), "need padded steps in the batch"
    garbage = dict(b)
    garbage["obs_xy"] = np.where(b["obs_mask"][..., None], b["obs_xy"], np.nan).astype(np.float32)
    garbage["ctx"] = np.where(b["obs_mask"][..., None], b["ctx"], 1e6).astype(np.float32)
    garbage["fut_xy"] = np.where(b["fut_mask"][..., None], b["fut_xy"], -1e6).astype(np.float32)

    @jax.jit  # one compilation for both batches (op-by-op dispatch compiled each of ~350 primitives)
    def out(batch):
        pred, logits = model.apply({"params": params}, norm, batch["obs_xy"], batch["obs_mask"], batch["ctx"])
        total, _ = loss_lib.total_loss(pred, logits, batch, 0.1, kind == "context")
        grads = jax.grad(lambda p: loss_lib.total_loss(
            *model.apply({"params": p}, norm, batch["obs_xy"], batch["obs_mask"], batch["ctx"]), batch, 0.1,
            kind == "context")[0])(params)
        return pred, logits, total, grads

    p1, l1, t1, g1 = out(b)
    p2, l2, t2, g2 = out(garbage)
    np.testing.assert_array_equal(p1, p2)
    np.testing.assert_array_equal(l1, l2)
    assert float(t1) == float(t2) and np.isfinite(float(t1))
    jax.tree.map(np.testing.assert_array_equal, g1, g2)


def test_masked_rmse_by_hand():
    pred = jnp.array([[[3.0, 4.0], [1.0, 0.0]]])
    fut = jnp.zeros((1, 2, 2))
    # valid steps: errors^2 = 25 and 1 -> sqrt(13)
    assert float(loss_lib.masked_rmse(pred, fut, jnp.array([[True, True]]))) == pytest.approx(np.sqrt(13.0), rel=1e-6)
    assert float(loss_lib.masked_rmse(pred, fut, jnp.array([[True, False]]))) == pytest.approx(5.0, rel=1e-6)


def test_final_step_weight_by_hand():
    # one window, 3 future steps with errors 3, 4 (last valid step: 4) and a padded third step
    pred = jnp.array([[[3.0, 0.0], [0.0, 4.0], [9.0, 9.0]]])
    batch = {"fut_xy": jnp.zeros((1, 3, 2)), "fut_mask": jnp.array([[True, True, False]]), "weight": jnp.ones(1),
             "label": jnp.zeros(1, jnp.int32)}
    logits = jnp.zeros((1, 3))

    def traj(**kw):
        return float(loss_lib.total_loss(pred, logits, batch, 0.1, False, kind="ade", **kw)[0])

    assert traj() == pytest.approx(3.5, rel=1e-6)  # mean of 3 and 4
    # the "last step" is the horizon's last one (padded here), so the extra term has no valid step
    assert traj(final_weight=2.0) == pytest.approx(3.5, rel=1e-6)
    batch["fut_mask"] = jnp.array([[True, True, True]])
    pred = pred.at[0, 2].set(jnp.array([6.0, 8.0]))  # error 10 at the last step
    assert traj() == pytest.approx(17.0 / 3, rel=1e-6)
    assert traj(final_weight=0.5) == pytest.approx(17.0 / 3 + 0.5 * 10.0, rel=1e-6)
    assert traj(horizon="final") == pytest.approx(10.0, rel=1e-6)


@pytest.mark.parametrize("train_kw", [{"loss_final_weight": -1.0}, {"loss_final_weight": 1.0, "loss_horizon": "final"}])
def test_final_step_weight_is_checked(smoke_cfg, train_kw):
    cfg = dataclasses.replace(smoke_cfg, train=dataclasses.replace(smoke_cfg.train, **train_kw))
    with pytest.raises(ValueError, match="loss_final_weight"):
        Trainer(cfg, 8, 12, 10)


def test_detached_context_head_leaves_the_trunk_to_the_trajectory_loss(smoke_cfg, smoke_splits):
    # train.ce_detach: the cross-entropy's gradient reaches the context head only; the rest of the network gets the
    # trajectory loss's gradient whatever ce_weight is, and the outputs are those of the attached head
    arrays, _ = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg.model, kind="context")
    model = make_model(cfg, arrays["fut_xy"].shape[1])
    norm = jax.tree.map(jnp.asarray, normalize.fit(arrays, cfg.residual_cv))
    params = init_params(model, jax.random.PRNGKey(0), norm, arrays["obs_xy"].shape[1], arrays["ctx"].shape[2])
    b = _batch(arrays, 64)
    assert (b["label"] >= 0).any()

    def grads(ce_weight, detach):
        def f(p):
            pred, logits = model.apply({"params": p}, norm, b["obs_xy"], b["obs_mask"], b["ctx"],
                                       detach_ctx_head=detach)
            return loss_lib.total_loss(pred, logits, b, ce_weight, True)[0]
        return jax.grad(f)(params)

    plain = model.apply({"params": params}, norm, b["obs_xy"], b["obs_mask"], b["ctx"])
    detached = model.apply({"params": params}, norm, b["obs_xy"], b["obs_mask"], b["ctx"], detach_ctx_head=True)
    jax.tree.map(np.testing.assert_array_equal, plain, detached)
    g_none, g_det, g_att = grads(0.0, True), grads(1.0, True), grads(1.0, False)
    trunk = [k for k in params if k != "ctx_head"]
    assert trunk and "ctx_head" in params
    for k in trunk:  # detached: the cross-entropy adds nothing outside the head
        jax.tree.map(lambda a, c: np.testing.assert_allclose(a, c, rtol=0, atol=1e-7), g_none[k], g_det[k])
    assert float(jnp.abs(g_det["ctx_head"]["kernel"]).sum()) > 0  # the head still learns the label
    assert float(jnp.abs(g_none["ctx_head"]["kernel"]).sum()) == 0
    differs = [k for k in trunk if not all(np.allclose(a, c, atol=1e-7) for a, c in zip(
        jax.tree.leaves(g_att[k]), jax.tree.leaves(g_none[k])))]
    assert differs  # attached, the cross-entropy does pull the trunk (so the check above can fail)


def test_one_train_step_lowers_loss_on_its_batch(smoke_cfg, smoke_splits):
    arrays, _ = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, train=dataclasses.replace(smoke_cfg.train, lr=3e-3))
    tr = Trainer(cfg, arrays["obs_xy"].shape[1], arrays["fut_xy"].shape[1], arrays["ctx"].shape[2])
    state = tr.init_state(normalize.fit(arrays, cfg.model.residual_cv))
    b = _batch(arrays, cfg.train.batch_size)
    key = jax.random.PRNGKey(1)
    losses = []
    for _ in range(5):
        state, m = tr.train_step(state, b, key)
        losses.append(float(m["loss"]))
    assert int(state["step"]) == 5
    assert all(np.isfinite(losses)) and losses[-1] < losses[0]


def test_ema_of_the_weights_by_hand(smoke_cfg, smoke_splits):
    """ema_params after 3 steps equals the recursion computed here from the raw weights of each step."""
    arrays, _ = smoke_splits["train"]
    # ema_decay as the interrupted-and-resumed ema test below: the same compiled step (the rate is its input)
    cfg = dataclasses.replace(smoke_cfg, train=dataclasses.replace(smoke_cfg.train, ema_decay=0.9, lr=3e-3))
    tr = Trainer(cfg, arrays["obs_xy"].shape[1], arrays["fut_xy"].shape[1], arrays["ctx"].shape[2], total_steps=100)
    state = tr.init_state(normalize.fit(arrays, cfg.model.residual_cv))
    ema = jax.tree.map(np.asarray, state["params"])
    assert tr.eval_params(state) is state["ema_params"]
    for step in range(3):
        state, _ = tr.train_step(state, _batch(arrays, 16), jax.random.PRNGKey(step))
        d = min(0.9, (1 + step) / (10 + step))  # warm-up: 0.1, 0.18, 0.25
        ema = jax.tree.map(lambda e, p, d=d: d * e + (1 - d) * np.asarray(p), ema, state["params"])
    for a, b in zip(_leaves(ema), _leaves(state["ema_params"])):
        np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-7)
    assert max(np.max(np.abs(a - b)) for a, b in zip(_leaves(state["params"]), _leaves(state["ema_params"]))) > 1e-5
    plain = Trainer(smoke_cfg, arrays["obs_xy"].shape[1], arrays["fut_xy"].shape[1], arrays["ctx"].shape[2])
    assert "ema_params" not in plain.init_state(normalize.fit(arrays, True))
    with pytest.raises(ValueError, match="ema_decay"):
        Trainer(dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, ema_decay=1.0)), 8, 12, 10)


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def test_checkpoint_restore_gives_identical_parameters(tmp_path, smoke_cfg, smoke_splits, smoke_trained):
    (tr, _), (va, _) = smoke_splits["train"], smoke_splits["val"]
    work, s1 = smoke_trained  # train(smoke_cfg, tr, va, work), once per session (tests/conftest.py)
    shutil.copytree(work, tmp_path / "m")
    # a second call finds the finished run and restores it from the checkpoint without training
    s2 = train(smoke_cfg, tr, va, tmp_path / "m", progress=False)
    assert int(s1["step"]) == int(s2["step"]) > 0
    for a, b in zip(_leaves(s1), _leaves(s2)):
        np.testing.assert_array_equal(a, b)


@pytest.mark.slow
@pytest.mark.parametrize("ema_decay", [0.0, 0.9], ids=["plain", "ema"])
def test_interrupted_then_resumed_equals_uninterrupted(tmp_path, smoke_cfg, smoke_splits, ema_decay, request):
    (tr, _), (va, _) = smoke_splits["train"], smoke_splits["val"]
    smoke_cfg = dataclasses.replace(smoke_cfg, train=dataclasses.replace(smoke_cfg.train, ema_decay=ema_decay))
    if ema_decay:
        full_dir = tmp_path / "full"
        full = train(smoke_cfg, tr, va, full_dir, progress=False)
    else:  # the plain smoke training, once per session (tests/conftest.py)
        full_dir, full = request.getfixturevalue("smoke_trained")
    assert ("ema_params" in full) == bool(ema_decay)
    total = int(full["step"])
    stop = total // 2 + 1  # mid-epoch, not on a checkpoint interval
    part = train(smoke_cfg, tr, va, tmp_path / "resumed", stop_at_step=stop, progress=False)
    assert int(part["step"]) == stop
    resumed = train(smoke_cfg, tr, va, tmp_path / "resumed", progress=False)
    assert int(resumed["step"]) == total
    for a, b in zip(_leaves(full), _leaves(resumed)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
    lines_full = (full_dir / "metrics.jsonl").read_text().splitlines()
    lines_res = (tmp_path / "resumed" / "metrics.jsonl").read_text().splitlines()
    assert len(lines_full) == len(lines_res) == smoke_cfg.train.epochs


def test_non_finite_loss_is_a_clear_error(tmp_path, smoke_cfg, smoke_splits):
    (tr, _), (va, _) = smoke_splits["train"], smoke_splits["val"]
    # a learning rate so large that the first update overflows the weights (a NaN rate is refused by the config)
    cfg = dataclasses.replace(smoke_cfg, train=dataclasses.replace(smoke_cfg.train, lr=1e30))
    with pytest.raises(NonFiniteLossError, match=r"non-finite loss .* at step 1 .*context model"):
        train(cfg, tr, va, tmp_path / "nan", progress=False)


KILL_SCRIPT = """
import os, signal, sys
from pathlib import Path
sys.path.insert(0, {root!r})
import numpy as np
from configs import schema as config_lib
from ctxjax import train as train_lib
from data_prep.prepare import load_prepared

cfg = config_lib.load({cfg!r})
splits = load_prepared({data!r})
real_step = train_lib.Trainer.__init__

def init(self, *a, **k):
    real_step(self, *a, **k)
    step_fn = self.train_step
    def killing_step(state, batch, key):
        if int(state["step"]) == {kill_at}:
            os.kill(os.getpid(), signal.SIGKILL)  # no cleanup, no final checkpoint
        return step_fn(state, batch, key)
    self.train_step = killing_step

train_lib.Trainer.__init__ = init
train_lib.train(cfg, splits["train"][0], splits["val"][0], {work!r}, progress=False)
"""


@pytest.mark.slow
def test_killed_process_resumes_to_the_same_parameters(tmp_path, smoke_cfg, smoke_splits, smoke_trained):
    """A training process killed with SIGKILL between checkpoints resumes from its last checkpoint exactly."""
    import subprocess
    import sys
    from pathlib import Path

    from data_prep.prepare import write_prepared

    root = Path(__file__).resolve().parents[1]
    write_prepared(tmp_path / "data", smoke_splits)
    (tr, _), (va, _) = smoke_splits["train"], smoke_splits["val"]
    full = smoke_trained[1]  # train(smoke_cfg, tr, va, ...) uninterrupted, once per session (tests/conftest.py)
    every = smoke_cfg.train.checkpoint_every
    kill_at = every + 2  # two steps past a checkpoint: those two are lost and redone
    assert kill_at < int(full["step"])
    script = KILL_SCRIPT.format(root=str(root), cfg=str(root / "configs" / "smoke.py"), data=str(tmp_path / "data"),
                                kill_at=kill_at, work=str(tmp_path / "killed"))
    r = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=300)
    assert r.returncode == -9, r.stderr[-2000:]
    steps = sorted(int(p.name) for p in (tmp_path / "killed" / "ckpt").iterdir() if p.name.isdigit())
    assert steps and max(steps) == every
    resumed = train(smoke_cfg, tr, va, tmp_path / "killed", progress=False)
    for a, b in zip(_leaves(full), _leaves(resumed)):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6)
