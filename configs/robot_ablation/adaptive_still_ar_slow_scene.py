"""configs/robot_ethucy.py without the standing replica (noise.standing=0): adaptive base with standing,
correlated-noise and low process-noise hypotheses, the scene jitter input, smoothed inputs, clean short histories
(the step before it)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, noise=dataclasses.replace(cfg.noise, standing=0.0))
