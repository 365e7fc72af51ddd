"""configs/robot_ethucy.py with the adaptive filter bank as base and input track (cv_base="adaptive",
smooth_inputs=True), and 35 % of the clean copy's windows cut to 2..7 observed steps (noise.clean_short_history)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, cv_base="adaptive", smooth_inputs=True),
                               noise=dataclasses.replace(cfg.noise, clean_short_history=0.35))
