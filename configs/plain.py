"""The plain network on the embedded simulated crowd: the schema's defaults (world frame, no neighbours, dense
decoder, RMSE loss, no augmentation), the main job's default before it took the options of configs/default.py.
README "Longer horizons" and "What the main job does" quote its numbers.

Run:  python train.py --config configs/plain.py --workdir runs/plain
"""
from configs.schema import Config


def get_config() -> Config:
    return Config()
