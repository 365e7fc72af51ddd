"""configs/robot_ethucy.py without the standing replica (noise.standing=0), the quarter-turn average of still
windows and the clip of the context features: adaptive base with standing, correlated-noise and low process-noise hypotheses, the scene jitter
input, smoothed inputs, clean short histories (the step before the standing replica)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene_standing import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, standing=0.0))
