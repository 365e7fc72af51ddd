"""Ablation: loss on the final step only.

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/final_loss.py
        --workdir runs/abl/final_loss
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, loss_horizon="final"),
                               models=("context",))
