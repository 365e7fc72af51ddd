"""adaptive_still_ar_slow_scene_standing_average_clip_speed.py without the speed scale (train.speed_scale=1): three
LSTM layers, the clip of the context features, the quarter-turn average of still windows, the standing replica,
adaptive base with standing, correlated-noise and low process-noise hypotheses, the scene jitter input, smoothed
inputs, clean short histories (the step before the speed scale)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene_standing_average_clip_speed import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, speed_scale=1.0))
