"""adaptive_still_ar_slow_scene_standing_average_clip.py without the clip of the context features
(model.ctx_clip=None): the quarter-turn average of still windows, the standing replica, adaptive base with
standing, correlated-noise and low process-noise hypotheses, the scene jitter input, smoothed inputs, clean short
histories, no speed scale (the step before the clip)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene_standing_average_clip import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, ctx_clip=None))
