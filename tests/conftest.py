"""Shared fixtures: the shrunk smoke config and its prepared data (simulated; seconds to build)."""
from __future__ import annotations

from pathlib import Path

import pytest

from configs import schema as config_lib

ROOT = Path(__file__).resolve().parents[1]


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
    """{kind: (trainer, state, exported path)}: a smoke model of each kind after a few Adam steps
    (weights away from their init), exported with export.writer."""
    import dataclasses

    import jax
    import numpy as np

    from data_prep import normalize
    from ctxjax.train import Trainer, batch_slice
    from export.writer import export_model

    tr_arrays, meta = smoke_splits["train"]
    out = {}
    for kind in ("context", "free"):
        cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind=kind))
        trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
        state = trainer.init_state(normalize.fit(tr_arrays, cfg.model.residual_cv))
        for i in range(5):
            b = batch_slice(tr_arrays, np.arange(i * 16, (i + 1) * 16), 16)
            state, _ = trainer.train_step(state, b, jax.random.PRNGKey(i))
        path = export_model(tmp_path_factory.mktemp(kind) / f"{kind}.npz", cfg, state["params"], state["norm"], meta,
                            training_data="smoke")
        out[kind] = (trainer, state, path)
    return out
