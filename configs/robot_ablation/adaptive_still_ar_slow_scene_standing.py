"""configs/robot_ethucy.py without the quarter-turn average of still windows (model.still_average=False): the
standing replica, adaptive base with standing, correlated-noise and low process-noise hypotheses, the scene jitter
input, smoothed inputs, clean short histories (the step before it). The same trained weights: the option acts at
inference only."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, still_average=False))
