"""Candidate: configs/robot_ethucy_v2.py with the learned mix of the last-step and Kalman bases (cv_base="mix")."""
import dataclasses

from configs.robot_ethucy_v2 import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, cv_base="mix"))
