"""Default: the embedded simulated crowd, both models, 2.5 Hz, 8 observed / 12 predicted steps.

Run:  python train.py --config configs/default.py --workdir runs/default
Expected on 2 CPU cores: about 3 minutes end to end. Measured test ADE/FDE [m]: constant
velocity 0.660/1.670, context-based 0.640/1.546, context-free 0.661/1.580 (README has the table).
"""
from configs.schema import Config


def get_config() -> Config:
    return Config()
