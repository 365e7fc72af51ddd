"""Ablation: no neighbour encoder.

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/no_neighbours.py
        --workdir runs/abl/no_neighbours
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, neighbours=0),
                               models=("context",))
