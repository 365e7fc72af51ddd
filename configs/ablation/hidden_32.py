"""Ablation: hidden sizes halved (LSTM 32, dense 64-64-32, decoder 32).

configs/ethucy.py with one change, the context-based model only (the context-free one is in the full run;
the table: README "Ablation"):

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/ablation/hidden_32.py
        --workdir runs/abl/hidden_32
"""
import dataclasses

from configs.ethucy import get_config as base


def get_config():
    cfg = base()
    model = dataclasses.replace(cfg.model, lstm_hidden=32, dense_hidden=(64, 64, 32), decoder_hidden=32)
    return dataclasses.replace(cfg, model=model, models=("context",))
