"""configs/robot_ethucy.py without the filter bank's correlated-noise hypotheses (model.ar_filter=False): adaptive
base with standing hypotheses, smoothed inputs, clean short histories (the recipe before the correlated-noise
hypotheses).
All before the standing replica (noise.standing=0)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    cfg = dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, standing=0.0))  # before the standing replica
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, ar_filter=False, slow_filter=False, scene_noise=False))
