"""Default: the embedded simulated crowd, both models, 2.5 Hz, 8 observed / 12 predicted steps.

Run:  python train.py --config configs/default.py --workdir runs/default
Expected on 2 CPU cores: about 5 minutes end to end; the context-based model's test ADE/FDE
below constant velocity's (see README for the measured table).
"""
from ctxjax.config import Config


def get_config() -> Config:
    return Config()
