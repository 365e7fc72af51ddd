"""configs/robot_ethucy.py without the filter bank's standing hypotheses (model.still_filter=False): adaptive base,
smoothed inputs, clean short histories (the recipe before the standing hypotheses)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, still_filter=False, ar_filter=False, slow_filter=False, scene_noise=False))
