"""Write a trained model to the flat file the numpy runtime loads (format: export/robot/runtime.py)."""
from __future__ import annotations

import dataclasses
import json
import subprocess
from pathlib import Path

import jax
import numpy as np

from export.files import atomic_write
from export.robot import runtime


def git_revision() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, timeout=5,
                             cwd=Path(__file__).resolve().parent)
        return out.stdout.strip() or "unknown"
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def flatten(tree, prefix: str) -> dict:
    """Nested dict of arrays -> {"prefix/a/b": float32 array}."""
    flat = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        name = "/".join([prefix] + [str(p.key) for p in path])
        flat[name] = np.asarray(leaf, np.float32)
    return flat


def export_model(path: str | Path, cfg, params, norm, meta: dict, training_data: str = "") -> Path:
    """Write params + norm + header to `path` (atomically) and return it; cfg: the run's configs.schema.Config
    (read as dataclasses, so that export/ imports nothing above it)."""
    path = Path(path)
    tensors = {**flatten(params, "params"), **flatten(norm, "norm")}
    prep = meta.get("prep", {})
    model = {k: v for k, v in dataclasses.asdict(cfg.model).items() if k != "dropout"}
    if not model.get("modes"):  # one trajectory: the header older runtimes (format 3) read, which do not know "modes"
        model.pop("modes", None)
    if not model.get("still_filter"):  # the header older runtimes (format 4) read, which do not know "still_filter"
        model.pop("still_filter", None)
    for key in ("ar_filter", "slow_filter"):  # the header older runtimes (format 5) read, which do not know them
        if not model.get(key):
            model.pop(key, None)
    if not model.get("scene_noise"):  # the header older runtimes (format 6) read, which do not know it
        model.pop("scene_noise", None)
    if not model.get("still_average"):  # the header older runtimes (format 7) read, which do not know it
        model.pop("still_average", None)
    header = {
        "magic": runtime.MAGIC,
        "format_version": runtime.format_version_for(model),
        "model_kind": cfg.model.kind,
        "rate_hz": meta["rate_hz"],
        "t_obs": meta["t_obs"],
        "t_pred": meta["t_pred"],
        "feature_names": meta["feature_names"],
        "context_classes": meta["context_classes"],
        "clustering": {
            "eps": prep.get("dbscan_eps", cfg.data.dbscan_eps),
            "min_samples": prep.get("dbscan_min_samples", cfg.data.dbscan_min_samples),
            "vel_weight_s": prep.get("cluster_vel_weight_s", cfg.data.cluster_vel_weight_s),
        },
        "min_obs": prep.get("min_obs", cfg.data.min_obs),
        "model": model,
        "config": dataclasses.asdict(cfg),
        "normalisation": sorted(k for k in tensors if k.startswith("norm/")),
        "tensors": {k: list(v.shape) for k, v in tensors.items()},
        "training_data": training_data,
        "git_revision": git_revision(),
    }
    blob = np.frombuffer(json.dumps(header, sort_keys=True).encode("utf-8"), dtype=np.uint8)

    def write(tmp):
        with open(tmp, "wb") as f:
            np.savez(f, header=blob, **tensors)

    atomic_write(path, write)
    return path
