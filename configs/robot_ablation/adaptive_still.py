"""configs/robot_ethucy.py without the filter bank's correlated-noise hypotheses (model.ar_filter=False): adaptive
base with standing hypotheses, smoothed inputs, clean short histories (the recipe before the correlated-noise
hypotheses).
All before the standing replica (noise.standing=0)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene import get_config as base  # before standing, still_average


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, ar_filter=False, slow_filter=False, scene_noise=False))
