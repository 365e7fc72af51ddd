"""configs/robot_ethucy.py with three LSTM layers (configs/ethucy.py's): the speed scale, the clip of the context
features, the quarter-turn average of still windows, the standing replica, adaptive base with standing,
correlated-noise and low process-noise hypotheses, the scene jitter input, smoothed inputs, clean short histories
(the step before one LSTM layer fewer)."""
import dataclasses

from configs.robot_ethucy import get_config as base


def get_config():
    cfg = base()
    return dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, lstm_layers=3))
