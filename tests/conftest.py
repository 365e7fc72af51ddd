"""Shared fixtures: the shrunk smoke config and its prepared data (simulated; seconds to build).

Before jax starts, this sets for the whole test session (and every subprocess a test starts, which inherits
the environment):
- XLA_FLAGS += TEST_XLA_FLAGS: XLA's CPU compiler at its lowest optimisation level. Compiling, not running,
  is most of the suite's time (tiny models, a few steps each); this compiles about 3x faster and every
  tolerance still holds (the arithmetic is the same float32 operations; parity with the numpy runtime stays
  <= 1e-5). Flags already in XLA_FLAGS come after these and win.
- JAX_COMPILATION_CACHE_DIR: a persistent compilation cache in a temporary folder of this run (removed at
  the end; a folder already set in the environment is used and kept), every compilation written
  (min compile time 0), so subprocesses (a killed training, the CLI, the 2-device worker) load what this
  process or an earlier subprocess compiled instead of compiling it again.
"""
from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

TEST_XLA_FLAGS = ("--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false "
                  "--xla_cpu_parallel_codegen_split_count=1")
os.environ["XLA_FLAGS"] = f"{TEST_XLA_FLAGS} {os.environ.get('XLA_FLAGS', '')}".strip()
_OWN_CACHE = "JAX_COMPILATION_CACHE_DIR" not in os.environ
if _OWN_CACHE:
    os.environ["JAX_COMPILATION_CACHE_DIR"] = tempfile.mkdtemp(prefix="ctxjax-test-jax-cache-")
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"

import jax  # noqa: E402  (after the environment above: jax reads it when imported)
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])  # if imported earlier
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

from configs import schema as config_lib  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def pytest_unconfigure(config):
    if _OWN_CACHE and not hasattr(config, "workerinput"):  # the pytest-xdist controller or a plain run
        shutil.rmtree(os.environ["JAX_COMPILATION_CACHE_DIR"], ignore_errors=True)


@pytest.fixture(scope="session")
def smoke_cfg():
    return config_lib.load(ROOT / "configs" / "smoke.py")


@pytest.fixture(scope="session")
def smoke_tracks(smoke_cfg):
    from data_prep.simulate import simulate

    return simulate(smoke_cfg.sim)


@pytest.fixture(scope="session")
def smoke_splits(smoke_cfg, smoke_tracks):
    from data_prep.prepare import prepare

    tracks, kinds = smoke_tracks
    return prepare(tracks, smoke_cfg.data, "simulated", kinds)


@pytest.fixture(scope="session")
def smoke_models(tmp_path_factory, smoke_cfg, smoke_splits):
    """{kind: (trainer, state {"params", "norm"}, exported path)}: a smoke model of each kind with seeded random
    weights away from any init (_util.drawn_weights; no init or train step to compile), exported with
    export.writer."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from _util import drawn_weights
    from data_prep import normalize
    from ctxjax.train import Trainer
    from export.writer import export_model

    tr_arrays, meta = smoke_splits["train"]
    out = {}
    for seed, kind in enumerate(("context", "free")):
        cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind=kind))
        trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
        norm = jax.tree.map(jnp.asarray, normalize.fit(tr_arrays, cfg.model.residual_cv))
        state = {"params": drawn_weights(trainer, norm, meta["t_obs"], len(meta["feature_names"]), seed=seed),
                 "norm": norm}
        path = export_model(tmp_path_factory.mktemp(kind) / f"{kind}.npz", cfg, state["params"], state["norm"], meta,
                            training_data="smoke")
        out[kind] = (trainer, state, path)
    return out


@pytest.fixture(scope="session")
def smoke_trained(tmp_path_factory, smoke_cfg, smoke_splits):
    """(work dir, final state) of one uninterrupted train() on the smoke config and data, run once per session
    and shared by the tests that compare with it (resume, kill, restore, 2 devices, 2 processes). Read only:
    a test that trains on in it works on a copy (shutil.copytree)."""
    from ctxjax.train import train

    (tr, _), (va, _) = smoke_splits["train"], smoke_splits["val"]
    work = tmp_path_factory.mktemp("smoke_trained") / "w"
    return work, train(smoke_cfg, tr, va, work, progress=False)


@pytest.fixture(scope="session")
def tiny_splits(smoke_splits):
    """The smoke splits cut to 64 train / 32 val / 32 test windows: 4 train steps an epoch (batch 16), 8 in all;
    for the tests whose property does not depend on the run length (2 devices, 2 processes)."""
    rows = {"train": 64, "val": 32, "test": 32}
    return {s: ({k: v[:rows[s]] for k, v in arrays.items()}, meta) for s, (arrays, meta) in smoke_splits.items()}


@pytest.fixture(scope="session")
def tiny_trained(tmp_path_factory, smoke_cfg, tiny_splits):
    """(work dir, final state) of one uninterrupted train() on the smoke config and tiny_splits, once per session.
    Read only, like smoke_trained."""
    from ctxjax.train import train

    (tr, _), (va, _) = tiny_splits["train"], tiny_splits["val"]
    work = tmp_path_factory.mktemp("tiny_trained") / "w"
    return work, train(smoke_cfg, tr, va, work, progress=False)


@pytest.fixture(scope="session")
def smoke_job(tmp_path_factory, smoke_cfg):
    """(work dir, result, log lines) of the main job (eval.pipeline.run) on the smoke config, run once per
    session (tests/test_report.py). Read only: copy it to change it."""
    from eval.pipeline import run

    wd = tmp_path_factory.mktemp("smoke_job") / "smoke"
    logs = []
    res = run(smoke_cfg, wd, progress=False, log=logs.append)
    return wd, res, logs
