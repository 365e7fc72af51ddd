"""configs/robot_ethucy.py plus the filter bank's standing hypotheses (model.still_filter): a constant-position
filter per noise level beside the constant-velocity ones, so that tracker noise around a standing or seated
person is not extrapolated as velocity (export.robot.runtime.kalman_bank, still_kalman)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, still_filter=True))
