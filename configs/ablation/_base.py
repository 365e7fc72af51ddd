"""Shared by the ablation configs: configs/ethucy.py with one thing switched off, context model only.

Each file here is configs/ethucy.py (the best ETH/UCY configuration) with one change; the benchmark
trains the context-based model only (the context-free one is in the full run):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/world_frame.py --workdir runs/abl/world_frame
    python -m eval.report --ablation "full=runs/ethucy" "world frame=runs/abl/world_frame" ... --out runs/ablation
"""
import dataclasses
import importlib.util
from pathlib import Path


def variant(model=None, train=None):
    """configs/ethucy.py's config with the given ModelConfig / TrainConfig fields replaced, models=("context",)."""
    spec = importlib.util.spec_from_file_location("_ethucy", Path(__file__).resolve().parents[1] / "ethucy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    cfg = module.get_config()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, **(model or {})),
                               train=dataclasses.replace(cfg.train, **(train or {})), models=("context",))
