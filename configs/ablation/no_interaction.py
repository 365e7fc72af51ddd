"""Ablation: neighbours without the interaction features (distance, time and distance of closest approach).

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/no_interaction.py
        --workdir runs/abl/no_interaction
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, nbr_interaction=False),
                               models=("context",))
