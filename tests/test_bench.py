"""eval.bench.runtime on tiny sizes: every backend runs and agrees with the numpy runtime (no timing assertions)."""
import dataclasses

import numpy as np
import pytest

from configs.schema import ModelConfig
from eval.bench import runtime as bench
from export.robot import runtime

TINY = ModelConfig(lstm_hidden=8, lstm_layers=2, ctx_hidden=4, dense_hidden=(16, 8))
try:  # optional, not a project dependency
    import torch  # noqa: F401

    HAS_TORCH = True
except ImportError:
    HAS_TORCH = False


@pytest.fixture(scope="module", params=["context", "free"])
def tiny_model(request, tmp_path_factory):
    kind = request.param
    cfg = dataclasses.replace(TINY, kind=kind)
    return bench.build_model(tmp_path_factory.mktemp(kind) / f"{kind}.npz", cfg, t_obs=4, t_pred=3)


def test_single_core_env_is_complete():
    env = bench.single_core_env({"XLA_FLAGS": "--xla_dump_to=/tmp/x", "OPENBLAS_CORETYPE": "Haswell"})
    assert env["OMP_NUM_THREADS"] == env["OPENBLAS_NUM_THREADS"] == env["MKL_NUM_THREADS"] == "1"
    assert env["XLA_FLAGS"].split() == ["--xla_dump_to=/tmp/x", *bench.XLA_SINGLE_CORE]
    assert env["OPENBLAS_CORETYPE"] == "Haswell"  # left as it is
    assert bench.single_core_env(env) is None


def test_synthetic_ticks_are_full_histories_on_the_grid(tiny_model):
    model = runtime.Model.load(tiny_model)
    xy = bench.synthetic_walk(5, 3 + model.t_obs + 1, model.rate_hz)
    assert np.all((xy >= 0) & (xy <= 16.0))
    ticks = bench.tick_inputs(xy, model.rate_hz, model.t_obs + 1, 3)
    assert len(ticks) == 3 and ticks[0][0].shape == (5 * (model.t_obs + 1),)
    w = model.windows_from_tracks(*ticks[-1])
    ids, mask = w["ids"], w["obs_mask"]
    assert ids.size == 5 and mask.all()


def _run(path, use_torch):
    lines = []
    results = bench.run(path, [2], 3, use_torch=use_torch, out=lines.append)
    return results, lines


def test_bench_runs_and_jax_matches_numpy(tiny_model):
    results, lines = _run(tiny_model, use_torch=False)
    r = results[2]
    d, tol = r["checks"]["JAX vs numpy"]
    assert d <= tol == bench.JAX_TOL
    assert r["checks"]["numpy predict_tracks == predict(windows)"][0] == 0.0
    for col in ("numpy runtime", "features", "numpy network", "JAX network", "JAX total", "matmul floor", "robot tick"):
        assert r["times"][col].shape == (3,) and np.all(r["times"][col] > 0)
    assert "torch network" not in r["times"]
    table = bench.format_table(results)
    assert table.splitlines()[0].startswith("| N | numpy runtime | features |") and "| 2 |" in table
    assert bench.checks_ok(results) and any("JAX vs numpy" in ln and "ok" in ln for ln in lines)


def test_robot_tick_of_a_mixture_model(tmp_path):
    """The robot tick column: the node's whole tick (online predictor + the three messages as ROS 1 bytes)
    of a mixture model, its model predictions those of predict_tracks; the table says what it holds."""
    path = bench.build_model(tmp_path / "mix.npz", dataclasses.replace(TINY, modes=2), t_obs=4, t_pred=3)
    model = runtime.Model.load(path)
    results, lines = _run(path, use_torch=False)
    r = results[2]
    d, tol = r["checks"]["robot tick == predict_tracks"]
    assert d <= tol == bench.ONLINE_TOL and bench.checks_ok(results)
    assert r["times"]["robot tick"].shape == (3,) and np.all(r["times"]["robot tick"] > 0)
    assert bench.format_table(results).splitlines()[0].endswith("| matmul floor | robot tick |")
    note = bench.table_note(model)
    assert "2 modes" in note and "ellipse" in note and "serialised" in note
    # the tick it times carries the modes
    xy = bench.synthetic_walk(2, model.t_obs + 2, model.rate_hz)
    history, msgs = bench.robot_tick_messages(xy, model.rate_hz, model.t_obs + 1, 1)
    tick = bench.robot_tick(model, history)(msgs[0])
    assert all(p.modes.shape == (2, 3, 2) for p in tick.predictions.values())
    from eval import replay
    trajs = replay.ros1_classes(replay.TYPES["predicted_trajectories"])["ctxjax_ros/PredictedTrajectories"]()
    assert all(len(p.modes) == 2 for p in trajs.deserialize(tick.outputs["predicted_trajectories"]).pred_trajs)
    assert "single-trajectory" in bench.table_note(runtime.Model.load(bench.build_model(tmp_path / "one.npz", TINY,
                                                                                        t_obs=4, t_pred=3)))


@pytest.mark.skipif(not HAS_TORCH, reason="torch is not installed (optional, not a project dependency); "
                                          "pip install torch==2.13.0 to run the torch-vs-numpy check")
def test_torch_lstm_matches_numpy(tiny_model):
    results, _ = _run(tiny_model, use_torch=True)
    r = results[2]
    d, tol = r["checks"]["torch vs numpy"]
    assert d <= tol == bench.TORCH_TOL
    assert r["times"]["torch network"].shape == (3,) and "torch total" in r["times"]
    assert bench.checks_ok(results)


def test_torch_check_catches_a_wrong_gate_order(tiny_model):
    """The torch check is not vacuous: swapping flax's f and g gate kernels breaks it."""
    pytest.importorskip("torch", reason="torch is not installed (optional, not a project dependency)")
    model = runtime.Model.load(tiny_model)
    good = bench.torch_network(model)
    for k in range(TINY.lstm_layers):
        pre = f"lstm_{k}/cell/"
        model.params[pre + "if/kernel"], model.params[pre + "ig/kernel"] = (model.params[pre + "ig/kernel"],
                                                                            model.params[pre + "if/kernel"])
    bad = bench.torch_network(model)
    ref = runtime.Model.load(tiny_model)
    xy = bench.synthetic_walk(2, ref.t_obs + 1, ref.rate_hz)
    w = ref.windows_from_tracks(*bench.tick_inputs(xy, ref.rate_hz, ref.t_obs + 1, 1)[0])
    obs_xy, mask, ctx = w["obs_xy"], w["obs_mask"], w["ctx"]
    want = ref.predict(obs_xy, mask, ctx)[0]
    assert bench.max_abs_diff(good(obs_xy, mask, ctx)[0], want) <= bench.TORCH_TOL
    assert bench.max_abs_diff(bad(obs_xy, mask, ctx)[0], want) > bench.TORCH_TOL


def test_untrained_model_with_interaction_neighbours_and_adaptive_base(tmp_path):
    """build_model gives the 7-column neighbour statistics nbr_interaction needs and the adaptive Kalman base's
    kf_q, kf_r (the bank's levels) and, with its standing hypotheses, kf_still_q, its correlated-noise kf_ar and
    (slow_filter) two process-noise levels; JAX and numpy agree on it."""
    cfg = dataclasses.replace(TINY, neighbours=2, nbr_interaction=True, nbr_hidden=4, frame="heading",
                              cv_base="adaptive", smooth_inputs=True, still_filter=True, ar_filter=True,
                              slow_filter=True)
    path = bench.build_model(tmp_path / "nbr.npz", cfg, t_obs=4, t_pred=3)
    model = runtime.Model.load(path)
    assert model.norm["nbr_mean"].shape == model.norm["nbr_std"].shape == (7,)
    np.testing.assert_allclose(model.norm["kf_r"], runtime.KF_BANK_R, rtol=1e-6)
    np.testing.assert_allclose(model.norm["kf_still_q"], [runtime.KF_STILL_Q], rtol=1e-6)
    np.testing.assert_allclose(model.norm["kf_ar"], runtime.ar_hypotheses(model.rate_hz), rtol=1e-6)
    np.testing.assert_allclose(model.norm["kf_q"], 1e-3 * np.asarray(runtime.KF_Q_FACTORS), rtol=1e-6)
    results, _ = _run(path, use_torch=False)
    d, tol = results[2]["checks"]["JAX vs numpy"]
    assert d <= tol and bench.checks_ok(results)


def test_cli_times_the_model_of_a_config(tmp_path, capsys):
    """--config (and --set) time an untrained model of that config's model section and horizons; a bad config or
    --set without --config is one line and exit 2, before anything runs."""
    cfg_file = tmp_path / "tiny.py"
    cfg_file.write_text(
        "import dataclasses\nfrom configs.schema import Config, ModelConfig\n"
        "def get_config():\n    c = Config()\n"
        "    return dataclasses.replace(c, data=dataclasses.replace(c.data, t_obs=4, t_pred=3),\n"
        "                               model=ModelConfig(lstm_hidden=8, lstm_layers=2, ctx_hidden=4, dense_hidden=(16, 8)))\n")
    assert bench.main(["--config", str(cfg_file), "--set", "model.modes=2", "--people", "2", "--ticks", "2",
                       "--no-torch", "--no-pin"]) == 0
    out = capsys.readouterr().out
    assert f"untrained, the model of {cfg_file} with --set model.modes=2" in out
    assert "2 LSTM layers x 8" in out and "T_obs 4, T_pred 3" in out and "2 modes (mixture)" in out
    assert bench.main(["--config", str(tmp_path / "missing.py")]) == 2
    assert "missing.py" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--set", "model.modes=2"])


def test_recalibration_bench_times_every_part_and_ranks_the_outcomes(capsys):
    from eval.bench import recalibrate as bench

    r = bench.run(people=3, modes=2, hz=5.0, seconds=12.0, warmup=6.0)
    assert set(r["parts"]) == {"observe", "record", "radius", "whole"} and len(r["parts"]["whole"]) == 30
    np.testing.assert_allclose(r["parts"]["whole"], np.sum([r["parts"][k] for k in ("observe", "record", "radius")], 0))
    # 3 people, a prediction kept every 1.2 s (at 0, 1.2, ..., 10.8 s), updates until 11.8 s: step j of a kept
    # prediction is an outcome when its time s + 0.4 (j + 1) is reached, and every one is ranked
    kept = np.arange(10) * 1.2
    want = [3 * int(np.sum(kept + 0.4 * (j + 1) <= 11.8 + 1e-9)) for j in range(12)]
    assert r["outcomes"].tolist() == want and want[0] == 30 and want[-1] == 18
    assert bench.main(["--people", "2", "--modes", "2", "--seconds", "4", "--warmup", "2"]) == 0
    out = capsys.readouterr().out
    from export.robot.recalibrate import GAMMA, HISTORY, PRIOR_WINDOWS

    assert f"| shipped ({PRIOR_WINDOWS:g}, {HISTORY}, {GAMMA:g}) | observe |" in out
    assert "| before (100, 2000, 0) | whole |" in out
    assert bench.main(["--seconds", "1", "--warmup", "2"]) == 2
    # a ring shorter than the stream holds its length
    assert bench.run(people=3, modes=2, hz=5.0, seconds=12.0, warmup=6.0, history=5)["outcomes"].tolist() == [5] * 12
