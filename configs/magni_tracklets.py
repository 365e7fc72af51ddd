"""THÖR-MAGNI Scenario 5, one track per 8-s tracklet (the challenge release), for eval.horizons.

    python train.py --config configs/magni_tracklets.py --workdir runs/magni
"""
from configs.schema import Config, DataConfig, TrainConfig


def get_config() -> Config:
    return Config(data=DataConfig(source="magni", path="../shared/data/thor_magni_sc5/Scenario_5.csv",
                                  options={"ids": "tracklet"}),
                  train=TrainConfig(augment="rotate", epochs=20))
