"""configs/robot_ethucy.py without clean short histories (noise.clean_short_history=0): adaptive base, smoothed inputs."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, still_filter=False, ar_filter=False, slow_filter=False, scene_noise=False),
                               noise=dataclasses.replace(cfg.noise, clean_short_history=0.0))
