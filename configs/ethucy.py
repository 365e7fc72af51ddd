"""ETH/UCY leave-one-out, the standard protocol: 2.5 Hz, 8 observed / 12 predicted steps; the model and
training options of configs/default.py (chosen on the folds' val ADE; see README "ETH/UCY benchmark").

The fold and data path are set by the benchmark command for each of the 5 folds:

    python -m eval.benchmark --data ../shared/data/eth_ucy --workdir runs/ethucy

Training windows follow the training rules (partial histories kept with masks) on the fold's
train/ folder, checkpoint selection on val/, and the test/ folder is read in the standard
(Social-GAN) windows.

One seed per run (`--seed N`, the same as `--set train.seed=N`). The results (AVG and per-scene ADE/FDE [m] of
train.seed 0, 1, 2 for both models and the baselines, val AVG, the run time per seed, the issue's targets) are in
README "ETH/UCY benchmark"; the numpy runtime's latency for this model in README "On the robot".
"""
import dataclasses

from configs.default import get_config as base
from configs.schema import Config, DataConfig


def get_config() -> Config:
    return dataclasses.replace(base(), data=DataConfig(source="eth_ucy", options={"fold": "eth"}, test_windows="standard"))
