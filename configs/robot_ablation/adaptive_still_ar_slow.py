"""configs/robot_ethucy.py without the scene jitter input (model.scene_noise=False): adaptive base with standing,
correlated-noise and low process-noise hypotheses, smoothed inputs, clean short histories (the step before it).
All before the standing replica (noise.standing=0)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    cfg = dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, standing=0.0))  # before the standing replica
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, scene_noise=False))
