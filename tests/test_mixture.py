"""The mixture density head (model.modes = K): its Gaussian by hand, JAX vs numpy runtime parity of every output,
winner-takes-all gradients, a short training, and the config's refusals."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
from scipy.stats import multivariate_normal

from _util import drawn_weights

from configs.schema import ConfigError, validate
from ctxjax import loss as loss_lib
from ctxjax.train import Trainer, batch_slice
from data_prep import normalize
from eval import uncertainty
from export.robot import mixture, runtime
from export.writer import export_model

TOL = 1e-5


def _softplus(x):
    return np.log1p(np.exp(x))


def test_outputs_by_hand():
    """One window, two modes, one step, heading 90 degrees: means, weights and covariances from the formulas."""
    head = np.array([[[[0.5, -1.0, 0.2, 0.3, -0.4], [0.0, 2.0, -1.0, -0.5, 1.5]]]])  # (B=1, P=1, K=2, 5)
    logits = np.array([[1.0, -1.0]])
    base = np.array([[[10.0, 20.0]]])
    cos, sin = np.array([0.0]), np.array([1.0])  # the model's +x is the world's +y
    tgt_mean, tgt_std = np.array([[0.1, 0.0]]), np.array([[2.0, 0.5]])
    log_w, means, (a, b, c), covs = mixture.outputs(head, logits, base, cos, sin, tgt_mean, tgt_std)
    np.testing.assert_allclose(np.exp(log_w), [[np.e / (np.e + 1 / np.e), (1 / np.e) / (np.e + 1 / np.e)]], rtol=1e-12)
    rot = np.array([[0.0, -1.0], [1.0, 0.0]])
    for k in range(2):
        h = head[0, 0, k]
        off = h[0:2] * tgt_std[0] + tgt_mean[0]
        np.testing.assert_allclose(means[0, k, 0], base[0, 0] + rot @ off, rtol=1e-12)
        ak, ck = _softplus(h[2]) * 2.0 + mixture.SCALE_FLOOR_M, _softplus(h[4]) * 0.5 + mixture.SCALE_FLOOR_M
        bk = h[3] * 0.5
        assert (a[0, k, 0], b[0, k, 0], c[0, k, 0]) == pytest.approx((ak, bk, ck), rel=1e-12)
        chol = np.array([[ak, 0.0], [bk, ck]])
        np.testing.assert_allclose(covs[0, k, 0], rot @ chol @ chol.T @ rot.T, rtol=1e-12, atol=1e-15)
        # the NLL in the model's frame is the Gaussian's, and the world frame's (eval.uncertainty) too
        err_world = np.array([0.7, -0.2])
        err_local = rot.T @ err_world
        nll = mixture.local_nll(err_local, ak, bk, ck)
        assert nll == pytest.approx(-multivariate_normal(np.zeros(2), chol @ chol.T).logpdf(err_local), rel=1e-10)
        assert nll == pytest.approx(-uncertainty.gaussian_logpdf(err_world, np.zeros(2), covs[0, k, 0]), rel=1e-10)


MODELS = {"lstm": dict(frame="heading", neighbours=2, decoder="lstm", decoder_hidden=8, nbr_hidden=8, modes=3,
                       cv_base="adaptive", smooth_inputs=True),
          "dense": dict(modes=2)}


@pytest.mark.parametrize("kind, name", [("context", "lstm"), ("free", "dense")])
def test_runtime_matches_jax_mixture(tmp_path, smoke_cfg, smoke_splits, kind, name):
    arrays, meta = smoke_splits["train"]
    short = np.flatnonzero((~arrays["obs_mask"]).any(1))
    rows = np.concatenate([short[:32], np.flatnonzero(arrays["obs_mask"].all(1))[:96]])  # padded histories too
    arrays = {k: v[rows] for k, v in arrays.items()}
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind=kind, **MODELS[name]))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    norm = jax.tree.map(jnp.asarray, normalize.fit_for(arrays, cfg.model))
    params = drawn_weights(trainer, norm, meta["t_obs"], len(meta["feature_names"]), seed=1)
    path = export_model(tmp_path / "m.npz", cfg, params, norm, meta)
    model = runtime.Model.load(path)
    assert model.header["format_version"] == 4  # runtimes of format 3 refuse it: they would compute one trajectory
    assert (~arrays["obs_mask"]).any(), "parity must cover padding"
    apply = jax.jit(lambda p, *x: trainer.model.apply({"params": p}, norm, *x, with_mixture=True))
    pred_j, logits_j, mix = apply(params, arrays["obs_xy"], arrays["obs_mask"], arrays["ctx"], arrays.get("nbr"),
                                  arrays.get("nbr_mask"))
    out = model.predict_mixture(arrays["obs_xy"], arrays["obs_mask"], arrays["ctx"], arrays.get("nbr"),
                                arrays.get("nbr_mask"))
    k = MODELS[name]["modes"]
    assert out["weights"].shape == (arrays["obs_xy"].shape[0], k) and out["covs"].shape[1:] == (k, meta["t_pred"], 2, 2)
    np.testing.assert_allclose(out["weights"].sum(-1), 1.0, rtol=1e-12)
    assert np.max(np.abs(out["weights"] - np.exp(np.asarray(mix["log_w"])))) <= TOL
    assert np.max(np.abs(out["means"] - np.asarray(mix["means"]))) <= TOL
    assert np.max(np.abs(out["covs"] - np.asarray(mix["covs"]))) <= TOL
    assert np.max(np.abs(out["pred"] - np.asarray(pred_j))) <= TOL and np.max(np.abs(out["logits"] - logits_j)) <= TOL
    # the single prediction is the most likely mode's mean, in predict() and in the Trainer's predictor alike
    best = np.argmax(out["weights"], -1)
    np.testing.assert_array_equal(out["pred"], out["means"][np.arange(best.size), best])
    np.testing.assert_array_equal(model.predict_windows(arrays)[0], out["pred"])
    assert np.max(np.abs(trainer.predict(params, norm, arrays)[0] - out["pred"])) <= TOL
    # every covariance is symmetric positive definite
    c = out["covs"]
    assert np.allclose(c[..., 0, 1], c[..., 1, 0]) and np.all(c[..., 0, 0] > 0)
    assert np.all(c[..., 0, 0] * c[..., 1, 1] - c[..., 0, 1] ** 2 > 0)


def test_winner_takes_all():
    """The loss reaches the closest mode's mean alone; the mode cross-entropy is that mode's -log weight."""
    rng = np.random.default_rng(0)
    b, k, p = 4, 3, 5
    fut = rng.normal(size=(b, p, 2)).astype(np.float32)
    means = rng.normal(size=(b, k, p, 2)).astype(np.float32)
    means[np.arange(b), [2, 0, 1, 2]] = fut + 0.01  # the winners
    mask = np.ones((b, p), bool)
    mask[1, 3:] = False
    mix = {"means": jnp.asarray(means), "abc": jnp.asarray(np.abs(rng.normal(size=(b, k, p, 3))) + 0.1, jnp.float32),
           "log_w": jax.nn.log_softmax(jnp.asarray(rng.normal(size=(b, k)), jnp.float32)),
           "cos": jnp.ones(b), "sin": jnp.zeros(b)}
    batch = {"fut_xy": jnp.asarray(fut), "fut_mask": jnp.asarray(mask), "weight": jnp.ones(b),
             "label": -jnp.ones(b, jnp.int32)}
    np.testing.assert_array_equal(loss_lib.winner(mix["means"], batch["fut_xy"], batch["fut_mask"]), [2, 0, 1, 2])

    def f(means):
        return loss_lib.mixture_loss(dict(mix, means=means), jnp.zeros((b, 3)), batch, 0.1, False, 0.5,
                                     kind="ade")[0]

    g = np.asarray(jax.jit(jax.grad(f))(mix["means"]))
    won = np.zeros((b, k), bool)
    won[np.arange(b), [2, 0, 1, 2]] = True
    assert np.all(g[~won] == 0.0) and np.all(np.abs(g[won]).sum(axis=(-1, -2)) > 0)
    _, parts = jax.jit(lambda m: loss_lib.mixture_loss(m, jnp.zeros((b, 3)), batch, 0.1, False, 0.5, kind="ade"))(mix)
    want = -np.mean(np.asarray(mix["log_w"])[np.arange(b), [2, 0, 1, 2]])
    assert float(parts["mode_ce"]) == pytest.approx(want, rel=1e-6)


def test_mixture_trains(smoke_cfg, smoke_splits):
    """A few steps lower the loss and its likelihood term; every part is finite."""
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, modes=3, lstm_layers=1,
                                                                   dense_hidden=(16,)))  # less to compile
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit_for(arrays, cfg.model))
    batch = batch_slice(arrays, np.arange(32), 32)
    seen = []
    for i in range(12):
        state, m = trainer.train_step(state, batch, jax.random.PRNGKey(i))
        seen.append({k: float(v) for k, v in m.items()})
    assert all(np.isfinite(v) for s in seen for v in s.values()) and {"nll", "mode_ce"} <= set(seen[0])
    assert seen[-1]["loss"] < seen[0]["loss"] and seen[-1]["nll"] < seen[0]["nll"]


@pytest.mark.parametrize("option, value, field", [("mirror_average", True, "mirror_average"),
                                                  ("ensemble", 2, "ensemble"), ("residual_gate", True, "residual_gate")])
def test_modes_refuse_what_has_no_mixture_yet(smoke_cfg, option, value, field):
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, modes=3, **{option: value}))
    with pytest.raises(ConfigError, match=f"model.{field} must be .* when model.modes > 0"):
        validate(cfg)


def test_one_trajectory_model_has_no_mixture(smoke_models):
    model = runtime.Model.load(smoke_models["context"][2])
    assert model.header["format_version"] <= 3 and "modes" not in model.header["model"]  # older runtimes read it
    with pytest.raises(ValueError, match="modes 0"):
        model.predict_mixture(np.zeros((1, model.t_obs, 2)), np.ones((1, model.t_obs), bool),
                              np.zeros((1, model.t_obs, 13)))


def test_winner_on_ade_and_fde():
    """winner_final_weight adds the error at each window's last valid step: a mode that ends closer wins then."""
    fut = np.zeros((2, 4, 2), np.float32)
    means = np.zeros((2, 2, 4, 2), np.float32)
    means[:, 0, :3, 0] = 0.1  # mode 0: close on the first three steps, 1.0 off at the last
    means[:, 0, 3, 0] = 1.0   # ADE 0.325
    means[:, 1, :, 0] = 0.4   # mode 1: 0.4 off everywhere (ADE 0.4, FDE 0.4)
    mask = np.ones((2, 4), bool)
    mask[1, 3] = False  # window 1 ends at step 2: mode 0's FDE there is 0.1
    args = jnp.asarray(means), jnp.asarray(fut), jnp.asarray(mask)
    np.testing.assert_array_equal(loss_lib.winner(*args), [0, 0])  # ADE alone: 0.325 < 0.4, 0.1 < 0.4
    # + FDE: window 0: 0.325 + 1.0 > 0.4 + 0.4 -> mode 1; window 1 (last valid step 2): 0.1 + 0.1 < 0.8 -> mode 0
    np.testing.assert_array_equal(loss_lib.winner(*args, final_weight=1.0), [1, 0])


def test_top_mode_term_reaches_the_most_likely_mode():
    """top_mode_weight adds the trajectory error of the most likely mode: the gradient then reaches that mode
    (here not the winner) with the weight's share, and parts["top_mode"] is its error."""
    b, k, p = 1, 3, 2
    fut = np.zeros((b, p, 2), np.float32)
    means = np.zeros((b, k, p, 2), np.float32)
    means[0, 0, :, 0] = 0.01  # the winner
    means[0, 1, :, 0] = 2.0   # the most likely mode (largest weight), 2 m off
    means[0, 2, :, 0] = 3.0
    mix = {"means": jnp.asarray(means), "abc": jnp.ones((b, k, p, 3), jnp.float32),
           "log_w": jax.nn.log_softmax(jnp.asarray([[0.0, 2.0, 0.0]], jnp.float32)), "cos": jnp.ones(b),
           "sin": jnp.zeros(b)}
    batch = {"fut_xy": jnp.asarray(fut), "fut_mask": jnp.ones((b, p), bool), "weight": jnp.ones(b),
             "label": -jnp.ones(b, jnp.int32)}

    def f(means, top):
        return loss_lib.mixture_loss(dict(mix, means=means), jnp.zeros((b, 3)), batch, 0.1, False, 0.0,
                                     top_mode_weight=top, kind="ade")

    g0 = np.asarray(jax.grad(lambda m: f(m, 0.0)[0])(mix["means"]))
    g1 = np.asarray(jax.grad(lambda m: f(m, 0.5)[0])(mix["means"]))
    assert np.all(g0[0, 1] == 0.0) and np.all(g0[0, 2] == 0.0)  # winner-takes-all alone: only mode 0
    np.testing.assert_allclose(g1[0, 1, :, 0], 0.5 / p, rtol=1e-5)  # d(0.5 * mean distance)/dx = 0.5 / P per step
    np.testing.assert_array_equal(g1[0, 0], g0[0, 0])
    assert np.all(g1[0, 2] == 0.0)
    assert float(f(mix["means"], 0.5)[1]["top_mode"]) == pytest.approx(2.0, rel=1e-5)


def test_benchmark_best_of_k_rows(tmp_path, smoke_cfg, smoke_splits):
    """eval.benchmark's best-of-K row of a mixture model: the mean over windows' steps of the closest mode's error,
    by hand from predict_mixture; a one-trajectory model gives no row; the cited best-of-20 rows appear with it."""
    from eval import benchmark

    arrays, meta = smoke_splits["train"]
    arrays = {k: v[:64] for k, v in arrays.items()}
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind="free", modes=3))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    norm = jax.tree.map(jnp.asarray, normalize.fit_for(arrays, cfg.model))
    params = drawn_weights(trainer, norm, meta["t_obs"], len(meta["feature_names"]), seed=2)
    path = export_model(tmp_path / "free.npz", cfg, params, norm, meta)
    rows = benchmark.best_of_k_rows({"free": path}, arrays)
    assert list(rows) == ["context-free, best of 3"]
    means = runtime.Model.load(path).predict_mixture(*(arrays[k] for k in ("obs_xy", "obs_mask", "ctx", "nbr",
                                                                            "nbr_mask")))["means"]
    m = arrays["fut_mask"]
    e = np.linalg.norm(means - arrays["fut_xy"][:, None], axis=-1)  # (N, K, P)
    ade = sum(min(e[i, j][m[i]].sum() for j in range(3)) for i in range(len(m))) / m.sum()
    fde = np.mean([e[i, :, -1].min() for i in range(len(m)) if m[i, -1]])
    assert rows["context-free, best of 3"] == pytest.approx((ade, fde), rel=1e-9)
    plain = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, modes=0))
    one = export_model(tmp_path / "one.npz", plain, drawn_weights(Trainer(plain, meta["t_obs"], meta["t_pred"],
                       len(meta["feature_names"])), norm, meta["t_obs"], len(meta["feature_names"]), seed=2), norm, meta)
    assert benchmark.best_of_k_rows({"free": one}, arrays) == {}
    df = benchmark.table({"eth": {"context-free": (0.5, 1.0), **rows}}, {"eth": 64})
    assert "Social-GAN, best of 20 samples (cited)" in set(df["model"])
    assert "Social-GAN, best of 20 samples (cited)" not in set(benchmark.table({"eth": {"x": (0.5, 1.0)}},
                                                                              {"eth": 1})["model"])


def test_robustness_scores_a_mixture_by_its_most_likely_mode_and_best_of_k(tmp_path, smoke_cfg, smoke_splits):
    """eval.robustness on a mixture model: its row is the most likely mode's ADE/FDE, and a "best of K" row beside
    it (each window's closest mode) that the comparison with the baselines leaves out."""
    from eval import robustness as R
    from eval.rollout import predict_mixture
    from eval.uncertainty import most_likely

    train, meta = smoke_splits["train"]
    test = {k: v[:48] for k, v in smoke_splits["test"][0].items()}
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind="free", modes=3))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    norm = jax.tree.map(jnp.asarray, normalize.fit_for(train, cfg.model))
    params = drawn_weights(trainer, norm, meta["t_obs"], len(meta["feature_names"]), seed=3)
    path = export_model(tmp_path / "m" / "free.npz", cfg, params, norm, meta)
    scene = R.Scene("thor", "thor", lambda perturbation_of: test, {k: v[:256] for k, v in train.items()},
                    meta["rate_hz"])
    df = pd.DataFrame(R.evaluate_scene(scene, {"K3": tmp_path / "m"}, seeds=1))
    clean = df[df["level"] == "clean"].set_index("method")
    w, mu, _ = predict_mixture(runtime.Model.load(path), test)
    e = np.linalg.norm(most_likely(w, mu) - test["fut_xy"], axis=-1)
    m = test["fut_mask"]
    assert clean.loc["K3: context-free", "ADE"] == pytest.approx(e[m].mean(), rel=1e-9)
    best = uncertainty.best_of_k(mu, test["fut_xy"], m)
    assert clean.loc["K3: context-free, best of 3", "ADE"] == pytest.approx(best["ADE"][0] / best["ADE"][1], rel=1e-9)
    assert clean.loc["K3: context-free, best of 3", "FDE"] <= clean.loc["K3: context-free", "FDE"]
    vs = R.versus_baselines(df)
    assert set(vs["method"]) == {"K3: context-free", *R.SHOWN}  # the oracle row is not held against a baseline
    still = R.standing(test, meta["rate_hz"])  # the standing people's columns: the same score on their windows
    if still.any():
        sel = m[still]
        assert clean.loc["K3: context-free", "ADE standing"] == pytest.approx(e[still][sel].mean(), rel=1e-9)
        assert clean.loc["K3: context-free", "windows standing"] == still.sum()
    assert np.isnan(clean.loc["K3: context-free, best of 3", "ADE standing"])
