"""configs/robot_ethucy.py without the filter bank's second process-noise level (model.slow_filter=False): adaptive
base with standing and correlated-noise hypotheses, smoothed inputs, clean short histories (the step before it)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, slow_filter=False))
