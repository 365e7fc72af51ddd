"""configs/robot_ethucy.py without the clip of the context features (model.ctx_clip=None) and without the
quarter-turn average of still windows (model.still_average=False): the standing replica, adaptive base with
standing, correlated-noise and low process-noise hypotheses, the scene jitter input, smoothed inputs, clean short
histories (the step before the still average)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene_standing_average import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, still_average=False))
