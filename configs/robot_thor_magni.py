"""Cross-dataset check: the robot recipe trained on THÖR + THÖR-MAGNI only, for scoring on ETH/UCY.

    python train.py --config configs/robot_thor_magni.py --workdir runs/robot_thor_magni
    python -m eval.robustness --model "ethucy:trained on THÖR+MAGNI=runs/robot_thor_magni/export" ...
"""
import dataclasses

from configs.robot import SOURCES
from configs.robot import get_config as robot_config


def get_config():
    cfg = robot_config()
    sources = [s for s in SOURCES if s["source"] in ("thor", "magni")]
    return dataclasses.replace(cfg, data=dataclasses.replace(cfg.data, options={"sources": sources}))
