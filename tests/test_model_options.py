"""The accuracy options (heading frame, neighbours, LSTM decoder, layer norm, loss kinds): JAX vs numpy
runtime parity, the neighbour arrays, rotation equivariance and hand-computed losses."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ctxjax import loss as loss_lib
from ctxjax import normalize
from ctxjax.train import Trainer, batch_slice
from export import runtime
from export.writer import export_model

TOL = 1e-5
ALL_ON = dict(frame="heading", neighbours=3, decoder="lstm", decoder_hidden=8, nbr_hidden=8, layer_norm=True,
              residual_gate=True)


def _trained(cfg, arrays, meta, steps=3):
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit_for(arrays, cfg.model))
    for i in range(steps):
        state, m = trainer.train_step(state, batch_slice(arrays, np.arange(i * 16, (i + 1) * 16), 16),
                                      jax.random.PRNGKey(i))
        assert np.isfinite(float(m["loss"]))
    return trainer, state


@pytest.mark.parametrize("kind, options", [("context", ALL_ON), ("free", ALL_ON), ("context", dict(frame="heading")),
                                           ("context", dict(neighbours=2)),
                                           ("free", dict(decoder="lstm", decoder_hidden=8))],
                         ids=["context-all", "free-all", "heading", "neighbours", "lstm-decoder"])
def test_runtime_matches_jax_with_model_options(tmp_path, smoke_cfg, smoke_splits, kind, options):
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind=kind, **options),
                              train=dataclasses.replace(smoke_cfg.train, augment="rotate", loss="ade"))
    trainer, state = _trained(cfg, arrays, meta)
    path = export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta)
    pred_j, logits_j = trainer.predict(state["params"], state["norm"], arrays)
    model = runtime.Model.load(path)
    pred_n, logits_n = model.predict_windows(arrays)
    assert (~arrays["obs_mask"]).any() and (~arrays["nbr_mask"]).any(), "parity must cover padding"
    assert np.max(np.abs(pred_n - pred_j)) <= TOL
    assert np.max(np.abs(logits_n - logits_j)) <= TOL
    if options.get("neighbours"):
        with pytest.raises(ValueError, match="neighbours"):
            model.predict(arrays["obs_xy"], arrays["obs_mask"], arrays["ctx"])
        # the neighbours matter: moving them changes the prediction
        moved = dict(arrays, nbr=arrays["nbr"] + np.float32(0.5))
        assert np.max(np.abs(model.predict_windows(moved)[0] - pred_n)) > 1e-4


def test_neighbours_hand_computed():
    xy = np.array([[0.0, 0.0], [3.0, 0.0], [0.0, 1.0], [9.0, 9.0], [1.0, 1.0]])
    mask = np.array([True, True, True, False, True])
    disp = np.array([[0.1, 0.0], [0.0, 0.2], [0.0, 0.0], [5.0, 5.0], [-0.1, 0.0]])
    nbr, m = runtime.neighbours(xy, mask, disp, np.array([0, 4]), k=4)
    # agent 0: neighbours at distances 1 (agent 2), sqrt 2 (agent 4), 3 (agent 1); agent 3 is absent
    np.testing.assert_allclose(nbr[0, :3], [[0, 1, -0.1, 0], [1, 1, -0.2, 0], [3, 0, -0.1, 0.2]])
    np.testing.assert_array_equal(m[0], [True, True, True, False])
    np.testing.assert_array_equal(nbr[0, 3], 0.0)
    # agent 4 at (1, 1): agent 2 at distance 1 and agent 0 at sqrt 2, then agent 1 at sqrt 5
    np.testing.assert_allclose(nbr[1, :3], [[-1, 0, 0.1, 0], [-1, -1, 0.2, 0], [2, -1, 0.1, 0.2]])
    alone, m1 = runtime.neighbours(xy, np.array([True, False, False, False, False]), disp, np.array([0]), k=2)
    assert not m1.any() and not alone.any()


def test_prepared_neighbours_equal_the_runtime_from_raw_tracks(smoke_cfg, smoke_tracks, smoke_splits, tmp_path):
    """The robot computes the neighbours itself from raw tracks; they equal the prepared arrays."""
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, neighbours=meta["k_neighbours"]))
    trainer, state = _trained(cfg, arrays, meta, steps=1)
    model = runtime.Model.load(export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta))
    tracks, _ = smoke_tracks
    si = int(arrays["scene"][0])
    df = tracks[tracks["scene"] == meta["scenes"][si]]
    in_scene = np.flatnonzero(arrays["scene"] == si)
    checked = 0
    for t_last in np.unique(arrays["t_last"][in_scene])[::2]:
        past = df[df["t"] <= t_last + 1e-9]
        w = model.windows_from_tracks(past["t"].to_numpy(), past["id"].to_numpy(), past["x"].to_numpy(),
                                      past["y"].to_numpy())
        row = {int(a): i for i, a in enumerate(w["ids"].tolist())}
        for j in in_scene[np.isclose(arrays["t_last"][in_scene], t_last)]:
            i = row[int(arrays["agent_id"][j])]
            np.testing.assert_array_equal(w["nbr_mask"][i], arrays["nbr_mask"][j])
            np.testing.assert_allclose(w["nbr"][i], arrays["nbr"][j], atol=1e-5)
            checked += 1
    assert checked > 20 and arrays["nbr_mask"].any()


def _rotate(v, theta):
    c, s = np.cos(theta), np.sin(theta)
    return v @ np.array([[c, s], [-s, c]], np.float32)  # rows are vectors: v R^T


def test_heading_frame_makes_the_model_rotation_equivariant(smoke_cfg, smoke_splits):
    """In the heading frame, rotating the whole scene rotates the prediction (and changes nothing else)."""
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, frame="heading", neighbours=3))
    trainer, state = _trained(cfg, arrays, meta)
    sub = {k: v[:200] for k, v in arrays.items()}
    theta = 0.9
    rot = dict(sub, obs_xy=_rotate(sub["obs_xy"], theta), fut_xy=_rotate(sub["fut_xy"], theta))
    ctx = sub["ctx"].copy()
    for i, j in runtime.VECTOR_COLUMNS:
        ctx[..., [i, j]] = _rotate(ctx[..., [i, j]], theta)
    rot["ctx"] = ctx
    rot["nbr"] = np.concatenate([_rotate(sub["nbr"][..., 0:2], theta), _rotate(sub["nbr"][..., 2:4], theta)], -1)
    pred, logits = trainer.predict(state["best_params"], state["norm"], sub)
    pred_r, logits_r = trainer.predict(state["best_params"], state["norm"], rot)
    assert np.max(np.abs(pred_r - _rotate(pred, theta))) < 1e-4
    assert np.max(np.abs(logits_r - logits)) < 1e-4
    # the world-frame model is not equivariant
    wcfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, frame="world"))
    wtrainer, wstate = _trained(wcfg, arrays, meta)
    p, _ = wtrainer.predict(wstate["params"], wstate["norm"], sub)
    p_r, _ = wtrainer.predict(wstate["params"], wstate["norm"], rot)
    assert np.max(np.abs(p_r - _rotate(p, theta))) > 1e-3


def test_ade_loss_and_final_horizon_hand_computed():
    pred = jnp.zeros((2, 3, 2))
    fut = jnp.array([[[3.0, 4.0], [0.0, 1.0], [0.0, 2.0]], [[6.0, 8.0], [9.0, 9.0], [0.0, 0.0]]])
    mask = jnp.array([[True, True, True], [True, False, False]])
    batch = {"fut_xy": fut, "fut_mask": mask, "weight": jnp.ones(2), "label": jnp.array([-1, -1])}
    logits = jnp.zeros((2, 3))
    ade, parts = loss_lib.total_loss(pred, logits, batch, 0.1, False, kind="ade")
    assert abs(float(ade) - (5 + 1 + 2 + 10) / 4) < 1e-4 and float(parts["ce"]) == 0.0
    rmse, _ = loss_lib.total_loss(pred, logits, batch, 0.1, False, kind="rmse")
    assert abs(float(rmse) - np.sqrt((25 + 1 + 4 + 100) / 4)) < 1e-4
    final, _ = loss_lib.total_loss(pred, logits, batch, 0.1, False, kind="ade", horizon="final")
    assert abs(float(final) - 2.0) < 1e-4  # only row 0 has a valid last step
    scaled, _ = loss_lib.total_loss(pred, logits, batch, 0.1, False, step_scale=jnp.full((3, 2), 2.0), kind="ade")
    assert abs(float(scaled) - float(ade) / 2) < 1e-4
    grad = jax.grad(lambda p: loss_lib.total_loss(p, logits, batch, 0.1, False, kind="ade")[0])(pred)
    assert np.all(np.isfinite(np.asarray(grad))) and float(jnp.abs(grad[1, 1:]).max()) == 0.0  # masked steps: no gradient


def test_unknown_options_are_refused(smoke_cfg):
    for model_kw, train_kw, match in ((dict(frame="polar"), {}, "frame"), (dict(decoder="gru"), {}, "decoder"),
                                      ({}, dict(loss="huber"), "train.loss"),
                                      (dict(neighbours=99), {}, "k_neighbours")):
        cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, **model_kw),
                                  train=dataclasses.replace(smoke_cfg.train, **train_kw))
        with pytest.raises(ValueError, match=match):
            Trainer(cfg, 8, 12, 10)
