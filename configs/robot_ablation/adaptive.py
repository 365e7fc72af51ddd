"""configs/robot_ethucy.py with the adaptive filter bank as the base (cv_base="adaptive") instead of the learned mix."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, cv_base="adaptive"))
