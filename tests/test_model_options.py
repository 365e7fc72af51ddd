"""The accuracy options (heading frame, neighbours, LSTM decoder, layer norm, loss kinds): JAX vs numpy
runtime parity, the neighbour arrays, rotation equivariance and hand-computed losses."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from _util import drawn_weights

from ctxjax import loss as loss_lib
from data_prep import normalize
from ctxjax.model import member_keys
from ctxjax.train import Trainer, batch_slice
from export.robot import geometry, runtime
from export.writer import export_model

TOL = 1e-5
ALL_ON = dict(frame="heading", neighbours=3, decoder="lstm", decoder_hidden=8, nbr_hidden=8, layer_norm=True,
              residual_gate=True, mirror_average=True, ensemble=2, nbr_interaction=True, cv_base="kalman")


def _heading_cfg(smoke_cfg):
    """The heading-frame model with 3 neighbours, trained with rotations and the ADE loss: one configuration for the
    equivariance, mirror and ensemble tests, so that they share its compilations (ctxjax.train._compiled)."""
    return dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, frame="heading", neighbours=3),
                               train=dataclasses.replace(smoke_cfg.train, augment="rotate", loss="ade"))


def _trained(cfg, arrays, meta, steps=3):
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit_for(arrays, cfg.model))
    for i in range(steps):
        state, m = trainer.train_step(state, batch_slice(arrays, np.arange(i * 16, (i + 1) * 16), 16),
                                      jax.random.PRNGKey(i))
        assert np.isfinite(float(m["loss"]))
    return trainer, state


def _perturbed(cfg, arrays, meta, seed=0):
    """A model of cfg with seeded random weights (_util.drawn_weights: no init or train step compiled per option
    set)."""
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    norm = jax.tree.map(jnp.asarray, normalize.fit_for(arrays, cfg.model, meta["rate_hz"]))
    params = drawn_weights(trainer, norm, meta["t_obs"], len(meta["feature_names"]), seed=seed)
    return trainer, {"params": params, "norm": norm}


@pytest.mark.parametrize("kind, options", [("context", ALL_ON), ("free", ALL_ON), ("context", dict(frame="heading")),
                                           ("context", dict(neighbours=2)),
                                           ("free", dict(decoder="lstm", decoder_hidden=8)),
                                           ("context", dict(cv_base="kalman")), ("free", dict(cv_base="mix")),
                                           ("context", dict(cv_base="adaptive", frame="heading", mirror_average=True,
                                                            neighbours=2)),
                                           ("context", dict(cv_base="adaptive", smooth_inputs=True, frame="heading",
                                                            mirror_average=True, neighbours=2)),
                                           ("free", dict(cv_base="adaptive", smooth_inputs=True)),
                                           ("context", dict(cv_base="adaptive", smooth_inputs=True, still_filter=True,
                                                            frame="heading", mirror_average=True, neighbours=2)),
                                           ("context", dict(cv_base="adaptive", smooth_inputs=True, still_filter=True,
                                                            ar_filter=True, frame="heading", mirror_average=True,
                                                            neighbours=2)),
                                           ("free", dict(cv_base="adaptive", smooth_inputs=True, still_filter=True,
                                                         ar_filter=True, slow_filter=True)),
                                           ("context", dict(cv_base="adaptive", smooth_inputs=True, still_filter=True,
                                                            ar_filter=True, slow_filter=True, scene_noise=True,
                                                            frame="heading", mirror_average=True, neighbours=2)),
                                           ("free", dict(scene_noise=True)),
                                           ("context", dict(cv_base="adaptive", smooth_inputs=True, still_filter=True,
                                                            ar_filter=True, slow_filter=True, scene_noise=True,
                                                            frame="heading", mirror_average=True, still_average=True,
                                                            neighbours=2)),
                                           ("free", dict(frame="heading", still_average=True, neighbours=2))],
                         ids=["context-all", "free-all", "heading", "neighbours", "lstm-decoder", "kalman", "mix",
                              "adaptive", "smooth-heading", "smooth-world", "still", "ar", "slow", "scene",
                              "scene-plain", "still-average", "still-average-raw"])
def test_runtime_matches_jax_with_model_options(tmp_path, smoke_cfg, smoke_splits, kind, options):
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind=kind, **options))
    trainer, state = _perturbed(cfg, arrays, meta)
    path = export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta)
    pred_j, logits_j = trainer.predict(state["params"], state["norm"], arrays)
    model = runtime.Model.load(path)
    want = (8 if options.get("still_average") else 7 if options.get("scene_noise") else 6 if options.get("ar_filter") else 5 if options.get("still_filter")
            else 3 if options.get("cv_base", "last") != "last" else 2)
    assert model.header["format_version"] == want  # older runtimes refuse it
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
    if options.get("scene_noise"):
        assert np.ptp(arrays["scene_noise"][:, 0]) > 0.1, "the smoke scenes' jitter must vary"
        with pytest.raises(ValueError, match="scene"):
            model.predict(arrays["obs_xy"], arrays["obs_mask"], arrays["ctx"], arrays["nbr"], arrays["nbr_mask"])
        noisier = dict(arrays, scene_noise=arrays["scene_noise"] + np.float32([1.0, 0.0]))  # e times the jitter
        pred_m = model.predict_windows(noisier)[0]
        assert np.max(np.abs(pred_m - pred_n)) > 1e-4
        pred_mj = trainer.predict(state["params"], state["norm"], noisier)[0]
        assert np.max(np.abs(pred_m - pred_mj)) <= TOL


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


def test_interaction_features_hand_computed():
    nbr = np.array([[3.0, 4.0, 0.0, 0.0],  # still relative to the agent: closest now, at distance 5
                    [-2.0, 0.0, 1.0, 0.0],  # coming straight at it at 1 m/step: meets it after 2 steps
                    [0.0, 3.0, 1.0, 0.0],  # passing sideways: closest now (t* = 0), at 3 m
                    [-20.0, 3.0, 1.0, 0.0],  # closest after 20 steps, clipped to the horizon (12): (-8, 3)
                    [2.0, 0.0, 1.0, 0.0]])  # moving away: t* = 0
    expect = [[5.0, 0.0, 5.0], [2.0, 2 / 12, 0.0], [3.0, 0.0, 3.0], [np.hypot(20, 3), 1.0, np.hypot(8, 3)],
              [2.0, 0.0, 2.0]]
    np.testing.assert_allclose(runtime.interaction(nbr, 12), expect, rtol=1e-12)
    np.testing.assert_allclose(np.asarray(runtime.interaction(jnp.asarray(nbr), 12, jnp)), expect, rtol=1e-6)
    np.testing.assert_array_equal(runtime.interaction(np.zeros((2, 3, 4)), 12), 0.0)  # padded slots
    rot = np.array([[0.6, -0.8], [0.8, 0.6]]) @ np.diag([1.0, -1.0])  # a rotation after a reflection
    moved = np.concatenate([nbr[:, 0:2] @ rot.T, nbr[:, 2:4] @ rot.T], axis=-1)
    np.testing.assert_allclose(runtime.interaction(moved, 12), expect, rtol=1e-9, atol=1e-12)
    assert runtime.neighbour_inputs(nbr, 12, False) is nbr
    np.testing.assert_allclose(runtime.neighbour_inputs(nbr, 12, True), np.concatenate([nbr, expect], -1), rtol=1e-12)


def test_prepared_neighbours_equal_the_runtime_from_raw_tracks(smoke_cfg, smoke_tracks, smoke_splits, tmp_path):
    """The robot computes the neighbours and the scene's jitter itself from raw tracks; they equal the prepared
    arrays."""
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, neighbours=meta["k_neighbours"],
                                                                   scene_noise=True))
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
            np.testing.assert_allclose(w["scene_noise"][i], arrays["scene_noise"][j], atol=1e-5)  # the scene's jitter
            checked += 1
    assert checked > 20 and arrays["nbr_mask"].any() and np.ptp(arrays["scene_noise"], axis=0).min() > 0


def _rotate(v, theta):
    c, s = np.cos(theta), np.sin(theta)
    return v @ np.array([[c, s], [-s, c]], np.float32)  # rows are vectors: v R^T


def test_heading_frame_makes_the_model_rotation_equivariant(smoke_cfg, smoke_splits):
    """In the heading frame, rotating the whole scene rotates the prediction (and changes nothing else)."""
    arrays, meta = smoke_splits["train"]
    cfg = _heading_cfg(smoke_cfg)
    trainer, state = _trained(cfg, arrays, meta)
    sub = {k: v[:200] for k, v in arrays.items()}
    theta = 0.9
    rot = dict(sub, obs_xy=_rotate(sub["obs_xy"], theta), fut_xy=_rotate(sub["fut_xy"], theta))
    ctx = sub["ctx"].copy()
    for i, j in geometry.VECTOR_COLUMNS:
        ctx[..., [i, j]] = _rotate(ctx[..., [i, j]], theta)
    rot["ctx"] = ctx
    rot["nbr"] = np.concatenate([_rotate(sub["nbr"][..., 0:2], theta), _rotate(sub["nbr"][..., 2:4], theta)], -1)
    pred, logits = trainer.predict(state["best_params"], state["norm"], sub)
    pred_r, logits_r = trainer.predict(state["best_params"], state["norm"], rot)
    assert np.max(np.abs(pred_r - _rotate(pred, theta))) < 1e-4
    assert np.max(np.abs(logits_r - logits)) < 1e-4
    # the world-frame model is not equivariant (weights away from their init: no train step to compile)
    wcfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, frame="world"))
    wtrainer, wstate = _perturbed(wcfg, arrays, meta)
    p, _ = wtrainer.predict(wstate["params"], wstate["norm"], sub)
    p_r, _ = wtrainer.predict(wstate["params"], wstate["norm"], rot)
    assert np.max(np.abs(p_r - _rotate(p, theta))) > 1e-3


def _mirror(w):
    out = dict(w, obs_xy=w["obs_xy"] * np.float32([1, -1]), fut_xy=w["fut_xy"] * np.float32([1, -1]),
               nbr=w["nbr"] * np.float32([1, -1, 1, -1]))
    ctx = w["ctx"].copy()
    for _, j in geometry.VECTOR_COLUMNS:
        ctx[..., j] *= -1
    out["ctx"] = ctx
    return out


def test_mirror_average_is_the_mean_of_the_two_passes_and_reflection_equivariant(smoke_cfg, smoke_splits):
    """mirror_average = (f(x) + M f(Mx)) / 2 with the same weights; mirroring the scene then mirrors the
    prediction exactly, which the plain network (trained with reflections, but not exactly symmetric) does not."""
    arrays, meta = smoke_splits["train"]
    cfg = _heading_cfg(smoke_cfg)
    trainer, state = _trained(cfg, arrays, meta)
    mcfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, mirror_average=True))
    mtrainer = Trainer(mcfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    sub = {k: v[:200] for k, v in arrays.items()}
    params, norm = state["params"], state["norm"]
    p, lg = trainer.predict(params, norm, sub)
    q, lq = trainer.predict(params, norm, _mirror(sub))
    avg, avg_lg = mtrainer.predict(params, norm, sub)
    assert np.max(np.abs(avg - 0.5 * (p + q * np.float32([1, -1])))) < 1e-5
    assert np.max(np.abs(avg_lg - 0.5 * (lg + lq))) < 1e-5
    assert np.max(np.abs(avg - p)) > 1e-4  # the average is not the plain prediction
    avg_m, avg_lm = mtrainer.predict(params, norm, _mirror(sub))
    assert np.max(np.abs(avg_m - avg * np.float32([1, -1]))) < 1e-5
    assert np.max(np.abs(avg_lm - avg_lg)) < 1e-5
    assert np.max(np.abs(q - p * np.float32([1, -1]))) > 1e-4
    # training ignores the option: the same loss and gradients as the plain model
    batch = batch_slice(arrays, np.arange(16), 16)
    _, m1 = trainer.train_step(jax.tree.map(jnp.copy, state), batch, jax.random.PRNGKey(7))
    _, m2 = mtrainer.train_step(jax.tree.map(jnp.copy, state), batch, jax.random.PRNGKey(7))
    assert float(m1["loss"]) == float(m2["loss"])


def _turned(w, k):
    """The windows' scene turned by k quarter turns (geometry.rotate_inputs), futures too."""
    xy, ctx, nbr = geometry.rotate_inputs(w["obs_xy"], w["ctx"], w["nbr"], k)
    return dict(w, obs_xy=xy, ctx=ctx, nbr=nbr, fut_xy=geometry.rotate_quarter(w["fut_xy"], k))


def _with_still_rows(arrays, n_still):
    """The first 64 windows, the first n_still of them made still: every valid observed position the present one
    and the context's displacement 0, so that the present heading has no direction."""
    sub = {k: np.array(v[:64], copy=True) for k, v in arrays.items()}
    present = sub["obs_xy"][:n_still, -1:, :]
    sub["obs_xy"][:n_still] = np.where(sub["obs_mask"][:n_still, :, None], present, 0.0)
    sub["ctx"][:n_still, :, 0:2] = 0.0
    return sub


@pytest.mark.parametrize("smooth", [True, False], ids=["filter-bank", "raw"])
def test_still_average_is_the_mean_over_quarter_turns_where_the_heading_is_undefined(tmp_path, smoke_cfg,
                                                                                    smoke_splits, smooth):
    """With still_average, a still window's prediction is the mean of the plain (mirror-averaged) predictions of
    the scene turned by 0, 90, 180, 270 degrees, each turned back; moving windows keep the plain prediction; turning
    the scene by a quarter turn then turns every prediction (the plain model's still windows do not follow); the
    runtime computes the same; training ignores the option."""
    arrays, meta = smoke_splits["train"]
    bank = dict(cv_base="adaptive", smooth_inputs=True, still_filter=True, ar_filter=True, slow_filter=True) if smooth \
        else {}
    plain_cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(
        smoke_cfg.model, frame="heading", mirror_average=True, neighbours=2, **bank))
    cfg = dataclasses.replace(plain_cfg, model=dataclasses.replace(plain_cfg.model, still_average=True))
    plain, state = _perturbed(plain_cfg, arrays, meta)
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    params, norm = state["params"], state["norm"]
    n_still = 10
    sub = _with_still_rows(arrays, n_still)
    p0, l0 = plain.predict(params, norm, sub)
    turns = [plain.predict(params, norm, _turned(sub, q)) for q in range(4)]
    want = sum(geometry.rotate_quarter(turns[q][0], -q) for q in range(4)) / 4.0
    want_logits = sum(t[1] for t in turns) / 4.0
    pred, logits = trainer.predict(params, norm, sub)
    assert np.max(np.abs(pred[:n_still] - want[:n_still])) < 1e-5
    assert np.max(np.abs(logits[:n_still] - want_logits[:n_still])) < 1e-5
    assert np.max(np.abs(pred[:n_still] - p0[:n_still])) > 1e-3  # the plain network's still rows differ
    assert np.max(np.abs(pred[n_still:] - p0[n_still:])) < 1e-5  # moving rows: the plain prediction
    assert np.max(np.abs(logits[n_still:] - l0[n_still:])) < 1e-5
    # a quarter turn of the whole scene turns every prediction: the still rows too, which the plain model's do not
    pt, _ = trainer.predict(params, norm, _turned(sub, 1))
    assert np.max(np.abs(pt - geometry.rotate_quarter(pred, 1))) < 1e-5
    assert np.max(np.abs(turns[1][0][:n_still] - geometry.rotate_quarter(p0[:n_still], 1))) > 1e-3
    # the runtime: the same function, still and moving rows, padding included
    model = runtime.Model.load(export_model(tmp_path / "m.npz", cfg, params, norm, meta))
    assert model.header["format_version"] == 8 and model.header["model"]["still_average"] is True
    assert (~sub["obs_mask"][n_still:]).any()
    pred_n, logits_n = model.predict_windows(sub)
    assert np.max(np.abs(pred_n - pred)) <= TOL and np.max(np.abs(logits_n - logits)) <= TOL
    # training ignores the option: the same loss as the plain model
    batch = batch_slice(sub, np.arange(16), 16)
    start = plain.init_state(normalize.fit_for(arrays, plain_cfg.model, meta["rate_hz"]))
    _, m1 = plain.train_step(jax.tree.map(jnp.copy, start), batch, jax.random.PRNGKey(3))
    _, m2 = trainer.train_step(jax.tree.map(jnp.copy, start), batch, jax.random.PRNGKey(3))
    assert float(m1["loss"]) == float(m2["loss"])


def test_ensemble_is_the_mean_of_its_members_each_trained_on_its_own_loss(smoke_cfg, smoke_splits):
    """An ensemble of 2: init, one train step and the prediction equal those of two single networks run with
    the members' keys (the runtime's average is covered by the parity test above)."""
    arrays, meta = smoke_splits["train"]
    single = _heading_cfg(smoke_cfg)
    ens = dataclasses.replace(single, model=dataclasses.replace(single.model, ensemble=2))
    t_obs, t_pred, n_feat = meta["t_obs"], meta["t_pred"], len(meta["feature_names"])
    t1, t2 = Trainer(single, t_obs, t_pred, n_feat), Trainer(ens, t_obs, t_pred, n_feat)
    norm = normalize.fit_for(arrays, single.model)  # numpy: every state gets its own buffers (the step donates them)
    batch = batch_slice(arrays, np.arange(32), 32)
    key = jax.random.PRNGKey(5)
    s2, m2 = t2.train_step(t2.init_state(norm), batch, key)
    init_key = jax.random.fold_in(jax.random.PRNGKey(single.train.seed), 0)  # Trainer.init_state's
    losses, preds = [], []
    for i, (k_init, k_step) in enumerate(zip(member_keys(init_key, 2), member_keys(key, 2))):
        s1, m1 = t1.train_step(t1.init_state(norm, key=k_init), batch, k_step)  # the member's init key
        member = jax.tree.map(lambda a, i=i: a[i], s2["params"])
        for a, b in zip(jax.tree_util.tree_leaves(member), jax.tree_util.tree_leaves(s1["params"])):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-5, atol=1e-6)
        losses.append(float(m1["loss"]))
        preds.append(t1.predict(s1["params"], norm, arrays)[0])
    assert abs(float(m2["loss"]) - np.mean(losses)) < 1e-5
    p_ens, _ = t2.predict(s2["params"], norm, arrays)
    assert np.max(np.abs(p_ens - 0.5 * (preds[0] + preds[1]))) < 1e-5
    assert np.max(np.abs(preds[0] - preds[1])) > 1e-4  # the members differ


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


def _refuses_statistic(model, name, bad, missing=True):
    """Model() refuses the file with norm/<name> replaced by `bad` (its listed shape updated), naming it; missing:
    and refuses it without norm/<name>."""
    norm = dict(model.norm, **{name: np.asarray(bad, np.float64)})
    header = dict(model.header, tensors=dict(model.header["tensors"], **{"norm/" + name: list(norm[name].shape)}))
    with pytest.raises(runtime.ModelFileError, match=name):
        runtime.Model(header, model.params, norm, source="m.npz")
    if missing:
        norm = {k: v for k, v in model.norm.items() if k != name}
        with pytest.raises(runtime.ModelFileError, match=r"tensors missing: \['norm/{}'\]".format(name)):
            runtime.Model(model.header, model.params, norm, source="m.npz")


def test_still_filter_file_needs_its_position_noise(tmp_path, smoke_cfg, smoke_splits):
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, cv_base="adaptive",
                                                                   still_filter=True))
    trainer, state = _perturbed(cfg, arrays, meta)
    np.testing.assert_allclose(np.asarray(state["norm"]["kf_still_q"]), [runtime.KF_STILL_Q], rtol=1e-6)
    path = export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta)
    model = runtime.Model.load(path)
    assert model.header["model"]["still_filter"] is True and model.header["format_version"] == 5
    bank = len(runtime.KF_BANK_R)  # the summary holds the posterior over 2J hypotheses
    plain = runtime.model_tensors(dict(model.header, model=dict(model.header["model"], still_filter=False)))
    want = runtime.model_tensors(model.header)
    assert want["params/dense_0/kernel"][0] == plain["params/dense_0/kernel"][0] + bank
    for bad in (0.0, -1e-3, [1e-3, 1e-3]):
        _refuses_statistic(model, "kf_still_q", np.atleast_1d(bad))


def test_ar_filter_file_needs_its_hypotheses(tmp_path, smoke_cfg, smoke_splits):
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, cv_base="adaptive",
                                                                   still_filter=True, ar_filter=True))
    with pytest.raises(ValueError, match="rate_hz"):
        normalize.fit_for(arrays, cfg.model)  # the AR(1) coefficient per step needs the rate
    trainer, state = _perturbed(cfg, arrays, meta)
    np.testing.assert_allclose(np.asarray(state["norm"]["kf_ar"]), runtime.ar_hypotheses(meta["rate_hz"]), rtol=1e-6)
    path = export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta)
    model = runtime.Model.load(path)
    assert model.header["model"]["ar_filter"] is True and model.header["format_version"] == 6
    n_ar = len(runtime.KF_AR_SIGMA)  # the summary holds the posterior over 2J + 2A hypotheses
    still = runtime.model_tensors(dict(model.header, model=dict(model.header["model"], ar_filter=False)))
    want = runtime.model_tensors(model.header)
    assert want["params/dense_0/kernel"][0] == still["params/dense_0/kernel"][0] + 2 * n_ar
    good = np.asarray(model.norm["kf_ar"])
    for bad in (good * [0, 1, 1], good * [1, 0, 1] + [0, 1, 0], good * [1, 1, -1], good[:, :2]):
        _refuses_statistic(model, "kf_ar", bad)
    # a hand-edited file whose weights fit the options (the summary without the J standing weights) but which has
    # correlated-noise hypotheses without the standing ones: refused by the rule, not left to fail in predict
    kernel = model.params["dense_0/kernel"]
    params = dict(model.params, **{"dense_0/kernel": np.concatenate([kernel[:-2 * n_ar - len(runtime.KF_BANK_R)],
                                                                    kernel[-2 * n_ar:]])})
    header = dict(model.header, model=dict(model.header["model"], still_filter=False),
                  tensors=dict(model.header["tensors"], **{"params/dense_0/kernel": list(params["dense_0/kernel"].shape)}))
    with pytest.raises(runtime.ModelFileError, match=r"ar_filter needs still_filter"):
        runtime.Model(header, params, model.norm, source="m.npz")


def test_slow_filter_file_holds_its_process_noise_levels(tmp_path, smoke_cfg, smoke_splits):
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, cv_base="adaptive",
                                                                   still_filter=True, ar_filter=True, slow_filter=True))
    trainer, state = _perturbed(cfg, arrays, meta)
    kq = np.asarray(state["norm"]["kf_q"])
    np.testing.assert_allclose(kq / kq[0], runtime.KF_Q_FACTORS, rtol=1e-6)  # the fitted q times each factor
    path = export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta)
    model = runtime.Model.load(path)
    assert model.header["model"]["slow_filter"] is True and model.header["format_version"] == 6
    n_more = (len(runtime.KF_Q_FACTORS) - 1) * (len(runtime.KF_BANK_R) + len(runtime.KF_AR_SIGMA))
    ar = runtime.model_tensors(dict(model.header, model=dict(model.header["model"], slow_filter=False)))
    want = runtime.model_tensors(model.header)
    assert want["params/dense_0/kernel"][0] == ar["params/dense_0/kernel"][0] + n_more
    assert want["norm/kf_q"] == [len(runtime.KF_Q_FACTORS)] and ar["norm/kf_q"] == [1]
    _refuses_statistic(model, "kf_q", model.norm["kf_q"][:1], missing=False)
    # weights cut to fit the options (a hand-edited file): slow_filter without ar_filter is refused by its rule
    header = dict(model.header, model=dict(model.header["model"], ar_filter=False))
    rows = runtime.model_tensors(header)["params/dense_0/kernel"][0]
    params = dict(model.params, **{"dense_0/kernel": model.params["dense_0/kernel"][:rows]})
    header["tensors"] = dict(header["tensors"], **{"params/dense_0/kernel": list(params["dense_0/kernel"].shape)})
    with pytest.raises(runtime.ModelFileError, match=r"slow_filter needs ar_filter"):
        runtime.Model(header, params, model.norm, source="m.npz")


def test_mirror_average_reuses_the_filter_bank_bitwise(tmp_path, smoke_cfg, smoke_splits):
    # Model._predict runs the bank once and mirrors it for the mirrored scene; that must be exactly what running
    # the bank on the mirrored inputs gives (isotropic linear filters, exact sign flips), holes included
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(
        smoke_cfg.model, cv_base="adaptive", smooth_inputs=True, still_filter=True, ar_filter=True, slow_filter=True,
        frame="heading", mirror_average=True, neighbours=2))
    trainer, state = _perturbed(cfg, arrays, meta)
    model = runtime.Model.load(export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta))
    assert (~arrays["obs_mask"]).any()
    m = arrays["obs_mask"].astype(bool)
    xy = np.where(m[..., None], arrays["obs_xy"], 0.0).astype(np.float64)
    ctx = np.where(m[..., None], arrays["ctx"], 0.0).astype(np.float64)
    nm = arrays["nbr_mask"][:, :2].astype(bool)
    nbr = np.where(nm[..., None], arrays["nbr"][:, :2], 0.0).astype(np.float64)
    m_xy, m_ctx, m_nbr = geometry.mirror_inputs(xy, ctx, nbr)
    full, full_logits, _ = model._members_mean(np.concatenate([xy, m_xy]), np.concatenate([m, m]),
                                               np.concatenate([ctx, m_ctx]), np.concatenate([nbr, m_nbr]),
                                               np.concatenate([nm, nm]))  # the bank run on all 2B rows
    b = xy.shape[0]
    pred, logits = model.predict(xy, m, ctx, nbr, nm)
    assert np.array_equal(pred, 0.5 * (full[:b] + geometry.mirror_xy(full[b:])))
    assert np.array_equal(logits, 0.5 * (full_logits[:b] + full_logits[b:]))


def test_scene_noise_file_needs_its_statistics(tmp_path, smoke_cfg, smoke_splits):
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, scene_noise=True))
    trainer, state = _perturbed(cfg, arrays, meta)
    x = arrays["scene_noise"].astype(np.float64)  # the statistics of the windows' scene jitter
    np.testing.assert_allclose(np.asarray(state["norm"]["scene_mean"]), x.mean(0), rtol=1e-5)
    np.testing.assert_allclose(np.asarray(state["norm"]["scene_std"]), x.std(0), rtol=1e-5)
    model = runtime.Model.load(export_model(tmp_path / "m.npz", cfg, state["params"], state["norm"], meta))
    assert model.header["model"]["scene_noise"] is True and model.header["format_version"] == 7
    plain = runtime.model_tensors(dict(model.header, model=dict(model.header["model"], scene_noise=False)))
    want = runtime.model_tensors(model.header)
    assert want["params/dense_0/kernel"][0] == plain["params/dense_0/kernel"][0] + 2
    assert want["norm/scene_mean"] == want["norm/scene_std"] == [2]
    _refuses_statistic(model, "scene_mean", [0.0])
    _refuses_statistic(model, "scene_std", [1.0, 0.0], missing=False)  # a standard deviation must be > 0
    w = {k: arrays[k][:4] for k in ("obs_xy", "obs_mask", "ctx", "nbr", "nbr_mask", "scene_noise")}
    bad = dict(w, scene_noise=np.where(np.arange(8).reshape(4, 2) == 5, np.nan, w["scene_noise"]))
    with pytest.raises(ValueError, match="scene holds non-finite values"):
        model.predict_windows(bad)
    with pytest.raises(ValueError, match=r"pass scene \(B, 2\).*got \(3, 2\)"):
        model.predict_windows(dict(w, scene_noise=w["scene_noise"][:3]))
    free = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, scene_noise=False))
    assert "scene_noise" not in runtime.Model.load(export_model(tmp_path / "p.npz", free, *_perturbed(
        free, arrays, meta)[1].values(), meta)).header["model"]  # the header older runtimes read
