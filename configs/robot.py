"""The model a robot deploys: the robot recipe (configs/robot_ethucy.py) trained on every real dataset.

    python train.py --config configs/robot.py --workdir runs/robot

Data (data.source="multi", paths relative to the project root):
  - ETH/UCY: the train and val parts of all 8 recordings (options fold="all");
  - THÖR (CLiFF-LHMP, 2 runs): each run cut in time, 60 / 20 / 20 %;
  - THÖR-MAGNI Scenario 5, tracklets joined per agent: runs assigned whole (2 train, 1 val, 1 test).
The test split is therefore THÖR's last 20 % and one MAGNI run. Options, noise augmentation and the
Kalman front end: those of the per-fold recipe (configs/robot_ethucy.py), chosen there.
Exports runs/robot/export/{context,free}.npz; README "On the robot" points to context.npz.
"""
import dataclasses

from configs.robot_ethucy import MODEL, NOISE, TRAIN
from configs.schema import Config, DataConfig

DATA = "../shared/data"
SOURCES = (
    {"source": "eth_ucy", "path": f"{DATA}/eth_ucy", "options": {"fold": "all"}},
    {"source": "thor", "path": f"{DATA}/thor_cliff"},
    {"source": "magni", "path": f"{DATA}/thor_magni_sc5/Scenario_5.csv", "options": {"ids": "agent"}},
)


def get_config() -> Config:
    return Config(data=DataConfig(source="multi", options={"sources": list(SOURCES)}), model=MODEL,
                  train=dataclasses.replace(TRAIN, epochs=4), noise=NOISE)
