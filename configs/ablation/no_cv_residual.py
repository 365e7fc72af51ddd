"""Ablation: offsets from the present position instead of from constant velocity.

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/no_cv_residual.py
        --workdir runs/abl/no_cv_residual
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, residual_cv=False),
                               models=("context",))
