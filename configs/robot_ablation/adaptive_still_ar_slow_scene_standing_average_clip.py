"""configs/robot_ethucy.py with three LSTM layers and without the speed scale (train.speed_scale=1): the clip of the context features, the
quarter-turn average of still windows, the standing replica, adaptive base with standing, correlated-noise and low
process-noise hypotheses, the scene jitter input, smoothed inputs, clean short histories (the step before the speed
scale)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, lstm_layers=3),
                               train=dataclasses.replace(cfg.train, speed_scale=1.0))
