"""Ablation: no rotation / reflection augmentation.

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/no_augment.py
        --workdir runs/abl/no_augment
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, augment="none"),
                               models=("context",))
