"""Ablation: one dense trajectory head instead of the LSTM decoder.

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/dense_head.py
        --workdir runs/abl/dense_head
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, decoder="dense"),
                               models=("context",))
