"""configs/robot_ethucy.py with the adaptive filter bank as the base and as the LSTM's input track
(cv_base="adaptive", smooth_inputs=True)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, cv_base="adaptive", smooth_inputs=True))
