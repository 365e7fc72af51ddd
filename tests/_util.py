"""Helpers shared by several test modules (imported as `_util`; pytest puts tests/ on sys.path)."""
from __future__ import annotations

import ast
import os
from pathlib import Path

import pytest

from data_prep.tracks import TrackFileError

ROOT = Path(__file__).resolve().parents[1]


def shared_data() -> Path:
    """../shared/data (or $CTXJAX_SHARED_DATA); skips the test, naming the path, when it is absent."""
    env = os.environ.get("CTXJAX_SHARED_DATA")
    path = Path(env) if env else ROOT.parent / "shared" / "data"
    if not path.is_dir():
        pytest.skip(f"shared data not found at {path}")
    return path


def import_roots(path) -> set:
    """Top-level module names a Python file imports."""
    roots = set()
    for node in ast.walk(ast.parse(Path(path).read_text())):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            roots.add((node.module or "").split(".")[0])
    return roots


def refused(fn, *args, **kwargs) -> str:
    """The one-line TrackFileError message of fn(*args, **kwargs)."""
    with pytest.raises(TrackFileError) as e:
        fn(*args, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def drawn_weights(trainer, norm, t_obs: int, n_features: int, scale: float = 0.05, seed: int = 0):
    """Seeded random weights of the trainer's network at its init's shapes and scales (kernels N(0, 1/fan_in),
    biases scale x N(0, 1), layer-norm scales 1 + scale x N(0, 1)): weights away from any init, as after training,
    without compiling the init or a train step (the shapes come from tracing the init)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from ctxjax.model import init_params

    shapes = jax.eval_shape(lambda: init_params(trainer.model, jax.random.PRNGKey(0), norm, t_obs, n_features))
    rng = np.random.default_rng(seed)

    def draw(path, leaf):
        name, z = jax.tree_util.keystr(path), rng.standard_normal(leaf.shape)
        if name.endswith("kernel']"):
            return jnp.asarray(z / np.sqrt(leaf.shape[-2]), leaf.dtype)
        return jnp.asarray((1.0 if name.endswith("scale']") else 0.0) + scale * z, leaf.dtype)

    return jax.tree_util.tree_map_with_path(draw, shapes)


def export_mixture_model(path, smoke_cfg, smoke_splits, modes: int = 3, kind: str = "context", seed: int = 2, **options):
    """A smoke-size mixture model (model.modes = modes, other options as given) with drawn_weights, exported to
    path (export.writer.export_model; no init or train step compiled); returns the path."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from ctxjax.train import Trainer
    from data_prep import normalize
    from export.writer import export_model

    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind=kind, modes=modes, **options))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    norm = jax.tree.map(jnp.asarray, normalize.fit_for(arrays, cfg.model))
    params = drawn_weights(trainer, norm, meta["t_obs"], len(meta["feature_names"]), seed=seed)
    return export_model(path, cfg, params, norm, meta, training_data="smoke")
