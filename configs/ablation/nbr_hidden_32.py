"""Ablation: the neighbour encoder 32 wide (the ModelConfig default) instead of 64.

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/nbr_hidden_32.py
        --workdir runs/abl/nbr_hidden_32
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, nbr_hidden=32),
                               models=("context",))
