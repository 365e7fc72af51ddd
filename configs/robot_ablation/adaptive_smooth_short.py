"""configs/robot_ethucy.py without the filter bank's standing hypotheses (model.still_filter=False): adaptive base,
smoothed inputs, clean short histories (the recipe before the standing hypotheses).
All before the standing replica (noise.standing=0)."""
import dataclasses

from configs.robot_ablation.adaptive_still_ar_slow_scene import get_config as base  # before standing, still_average


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, still_filter=False, ar_filter=False, slow_filter=False, scene_noise=False))
