"""configs/robot_ethucy.py without the scene jitter input (model.scene_noise=False): adaptive base with standing,
correlated-noise and low process-noise hypotheses, smoothed inputs, clean short histories (the step before it)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, scene_noise=False))
