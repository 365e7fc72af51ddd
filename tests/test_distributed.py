"""Multi-host training: two jax.distributed processes on localhost, each feeding half of every global
batch, train like one process on the whole batch; their checkpoint restores in a single process.

Each process is a tests/_train_worker.py subprocess started with JAX_COORDINATOR_ADDRESS /
JAX_NUM_PROCESSES / JAX_PROCESS_ID (read by ctxjax.parallel.maybe_initialize_distributed inside
train()); on CPU the cross-process all-reduce goes over gloo, jax's default CPU collectives.
"""
import json
import socket

import jax
import numpy as np
import pytest
from _train_worker import finish, launch

from ctxjax.train import train
from data_prep.prepare import write_prepared

TOL = 1e-5


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _leaves(tree) -> dict:
    paths = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {jax.tree_util.keystr(p): np.asarray(x) for p, x in paths}


@pytest.mark.slow
def test_two_processes_train_like_one_on_the_global_batch(tmp_path, smoke_cfg, tiny_splits, tiny_trained):
    """On tiny_splits (tests/conftest.py): 8 steps, 2 epochs, checkpoints at 4, 5 and 8."""
    (tr, _), (va, _) = tiny_splits["train"], tiny_splits["val"]
    write_prepared(tmp_path / "data", tiny_splits)
    address = f"localhost:{_free_port()}"
    procs = [launch(["--data", tmp_path / "data", "--workdir", tmp_path / "dist", "--out", tmp_path / f"p{i}.npz"],
                    tmp_path / f"p{i}.log",
                    {"JAX_COORDINATOR_ADDRESS": address, "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": str(i)})
             for i in range(2)]
    finish(procs)
    z = [np.load(tmp_path / f"p{i}.npz") for i in range(2)]
    for zi in z:
        assert int(zi["process_count"]) == 2 and int(zi["device_count"]) == 2
    states = [{k[len("state"):]: zi[k] for k in zi if k.startswith("state")} for zi in z]
    assert states[0].keys() == states[1].keys() and states[0]
    for k in states[0]:  # replicated: both processes hold the very same values
        np.testing.assert_array_equal(states[0][k], states[1][k], err_msg=k)

    single_dir, single = tiny_trained  # train(smoke_cfg, tr, va, single_dir), once per session (tests/conftest.py)
    ref = _leaves(single)
    assert ref.keys() == states[0].keys()
    assert int(states[0]["['step']"]) == int(single["step"]) > 0
    for k in ref:
        np.testing.assert_allclose(states[0][k], ref[k], rtol=0, atol=TOL, err_msg=k)

    # process 0 alone wrote the metrics; losses and validation agree with the single process
    lines = [json.loads(ln) for ln in (tmp_path / "dist" / "metrics.jsonl").read_text().splitlines()]
    ref_lines = [json.loads(ln) for ln in (single_dir / "metrics.jsonl").read_text().splitlines()]
    assert len(lines) == len(ref_lines) == smoke_cfg.train.epochs
    for a, b in zip(lines, ref_lines):
        assert a["step"] == b["step"]
        for k in ("train_loss", "train_rmse", "train_ce", "val_ade", "val_fde"):
            assert a[k] == pytest.approx(b[k], abs=TOL), (a["step"], k)

    # the checkpoint the two processes wrote together restores here, in one process on one device
    restored = _leaves(train(smoke_cfg, tr, va, tmp_path / "dist", progress=False))
    for k in ref:
        np.testing.assert_array_equal(restored[k], states[0][k], err_msg=k)
