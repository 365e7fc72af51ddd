"""Ablation: world frame instead of the heading frame.

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/world_frame.py
        --workdir runs/abl/world_frame
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, frame="world"),
                               models=("context",))
