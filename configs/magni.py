"""THÖR-MAGNI Scenario 5, one track per helmet and run (tracklets joined: --ids agent), for eval.horizons.

    python train.py --config configs/magni.py --workdir runs/magni_agent
"""
from configs.schema import Config, DataConfig, TrainConfig


def get_config() -> Config:
    return Config(data=DataConfig(source="magni", path="../shared/data/thor_magni_sc5/Scenario_5.csv",
                                  options={"ids": "agent"}),
                  train=TrainConfig(augment="rotate", epochs=20))
