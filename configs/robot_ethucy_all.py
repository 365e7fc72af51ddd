"""Cross-dataset check: the robot recipe trained on ETH/UCY only (all 8 recordings' train and val parts),
for scoring on THÖR and THÖR-MAGNI; its own test split is ETH/UCY val (no ETH/UCY test is held out).

    python train.py --config configs/robot_ethucy_all.py --workdir runs/robot_ethucy_all
    python -m eval.robustness --model "magni:trained on ETH/UCY=runs/robot_ethucy_all/export" ...
"""
import dataclasses

from configs.robot import SOURCES
from configs.robot import get_config as robot_config


def get_config():
    cfg = robot_config()
    sources = [s for s in SOURCES if s["source"] == "eth_ucy"]
    return dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, options={"sources": sources}))
