"""configs/robot_ethucy.py without the scene jitter input (model.scene_noise=False): adaptive base with standing,
correlated-noise and low process-noise hypotheses, smoothed inputs, clean short histories (the step before it).
All before the standing replica (noise.standing=0)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene import get_config as base  # before standing, still_average


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, scene_noise=False))
