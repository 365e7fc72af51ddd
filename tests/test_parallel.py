"""Data parallelism: 2 forced CPU devices train like 1 device; a 2-device checkpoint resumes on 1 device.

The 2-device side runs in a subprocess (tests/_train_worker.py) because
XLA_FLAGS=--xla_force_host_platform_device_count=2 must be set before jax starts; this process
keeps its single CPU device and runs the 1-device references.
"""
import json

import jax
import numpy as np
import pytest
from _train_worker import finish, launch

from ctxjax import parallel
from configs.schema import Config, TrainConfig
from ctxjax.train import train
from data_prep.prepare import write_prepared

TOL = 1e-5  # float32 sums in another order (per-device partial sums + all-reduce)
TWO_DEVICES = {"XLA_FLAGS": "--xla_force_host_platform_device_count=2"}


def _leaves(tree) -> dict:
    paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(p): np.asarray(x) for p, x in paths}


def _assert_close(a: dict, b: dict, what: str) -> None:
    assert a.keys() == b.keys() and a, what
    for k in a:
        np.testing.assert_allclose(a[k], b[k], rtol=0, atol=TOL, err_msg=f"{what}: {k}")


def _metrics(path) -> list:
    return [json.loads(ln) for ln in path.read_text().splitlines()]


@pytest.mark.slow
def test_two_devices_train_like_one_and_their_checkpoint_resumes_on_one(tmp_path, smoke_cfg, tiny_splits, tiny_trained):
    """On tiny_splits (tests/conftest.py): 8 steps, 2 epochs."""
    (tr, _), (va, _) = tiny_splits["train"], tiny_splits["val"]
    steps_per_epoch = tr["label"].shape[0] // smoke_cfg.train.batch_size
    stop = steps_per_epoch + 3  # mid second epoch: past the first epoch end (one metrics line)
    total = smoke_cfg.train.epochs * steps_per_epoch
    assert stop < total
    write_prepared(tmp_path / "data", tiny_splits)
    proc = launch(["--data", tmp_path / "data", "--workdir", tmp_path / "two", "--out", tmp_path / "two.npz",
                   "--stop-at", stop, "--compare-steps", 3], tmp_path / "two.log", TWO_DEVICES)
    finish([proc])
    z = np.load(tmp_path / "two.npz")

    # the subprocess really ran data-parallel: 2 devices, batch split over both, an all-reduce in the step
    assert int(z["device_count"]) == 2 and int(z["process_count"]) == 1
    assert int(z["all/batch_devices"]) == 2 and bool(z["all/has_all_reduce"])
    assert int(z["one/batch_devices"]) == 1 and not bool(z["one/has_all_reduce"])
    assert "not divisible by the 2 devices" in str(z["odd_batch_error"])

    # direct train steps, 2 devices vs 1 device in the same process: losses and parameters
    np.testing.assert_allclose(z["all/losses"], z["one/losses"], rtol=0, atol=TOL)
    assert np.all(np.isfinite(z["all/losses"])) and z["all/losses"].shape == (3,)
    _assert_close({k[len("all/"):]: z[k] for k in z if k.startswith("all/params")},
                  {k[len("one/"):]: z[k] for k in z if k.startswith("one/params")}, "3 direct steps, 2 vs 1 device")

    # train() to the same step on 1 device (this process): the whole state and the logged losses agree
    one = train(smoke_cfg, tr, va, tmp_path / "one", stop_at_step=stop, progress=False)
    assert int(one["step"]) == stop
    _assert_close({k[len("state"):]: z[k] for k in z if k.startswith("state")}, _leaves(one),
                  f"train() to step {stop}, 2 vs 1 device")
    (m2,), (m1,) = _metrics(tmp_path / "two" / "metrics.jsonl"), _metrics(tmp_path / "one" / "metrics.jsonl")
    for k in ("train_loss", "train_rmse", "train_ce", "val_ade", "val_fde"):
        assert m2[k] == pytest.approx(m1[k], abs=TOL), k

    # the checkpoint the 2-device run left at `stop` resumes here on 1 device, to the uninterrupted result
    ckpt_steps = sorted(int(p.name) for p in (tmp_path / "two" / "ckpt").iterdir() if p.name.isdigit())
    assert ckpt_steps[-1] == stop
    resumed = train(smoke_cfg, tr, va, tmp_path / "two", progress=False)
    full = tiny_trained[1]  # train(smoke_cfg, tr, va, ...) uninterrupted, once per session (tests/conftest.py)
    assert int(resumed["step"]) == int(full["step"]) == total
    assert all(x.sharding.is_equivalent_to(parallel.replicated(parallel.make_mesh()), x.ndim)
               for x in jax.tree_util.tree_leaves(resumed))
    _assert_close(_leaves(resumed), _leaves(full), "resumed on 1 device vs uninterrupted")
    assert len(_metrics(tmp_path / "two" / "metrics.jsonl")) == smoke_cfg.train.epochs


def test_batch_rows_of_each_process():
    mesh = parallel.make_mesh()  # this process: one CPU device, one process
    assert parallel.process_rows(16, mesh) == slice(0, 16)
    batch = {"x": np.arange(12, dtype=np.float32).reshape(6, 2)}
    placed = parallel.put_batch(batch, mesh, 6)
    np.testing.assert_array_equal(np.asarray(placed["x"]), batch["x"])
    assert placed["x"].sharding.is_equivalent_to(parallel.batch_sharding(mesh), 2)
    with pytest.raises(ValueError, match=r"batch\['x'\] has 6 rows, this process feeds 8"):
        parallel.put_batch(batch, mesh, 8)


def test_distributed_settings_config_wins_over_environment(monkeypatch):
    for k in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
        monkeypatch.delenv(k, raising=False)
    assert parallel.distributed_settings(Config()) == ("", 1, 0)
    assert parallel.maybe_initialize_distributed(Config()) is False  # single process: nothing started

    monkeypatch.setenv("JAX_COORDINATOR_ADDRESS", "10.0.0.1:1234")
    monkeypatch.setenv("JAX_NUM_PROCESSES", "4")
    monkeypatch.setenv("JAX_PROCESS_ID", "3")
    assert parallel.distributed_settings(Config()) == ("10.0.0.1:1234", 4, 3)
    cfg = Config(train=TrainConfig(coordinator_address="host0:999", num_processes=2, process_id=1))
    assert parallel.distributed_settings(cfg) == ("host0:999", 2, 1)
    cfg = Config(train=TrainConfig(num_processes=8))  # address and id still from the environment
    assert parallel.distributed_settings(cfg) == ("10.0.0.1:1234", 8, 3)

    monkeypatch.delenv("JAX_COORDINATOR_ADDRESS")
    with pytest.raises(ValueError, match="no coordinator address"):
        parallel.maybe_initialize_distributed(Config(train=TrainConfig(num_processes=2)))
