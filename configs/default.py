"""Default: the embedded simulated crowd, both models, 2.5 Hz, 8 observed / 12 predicted steps.

Run:  python train.py --config configs/default.py --workdir runs/default

Its run time and test table (ADE/FDE [m] and the other metrics of every model): README "What the main job does".
"""
from configs.schema import Config


def get_config() -> Config:
    return Config()
