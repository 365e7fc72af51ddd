"""ETH/UCY leave-one-out, the standard protocol: 2.5 Hz, 8 observed / 12 predicted steps.

The fold and data path are set by the benchmark command for each of the 5 folds:

    python -m eval.benchmark --data ../shared/data/eth_ucy --workdir runs/ethucy

Training windows follow the training rules (partial histories kept with masks) on the fold's
train/ folder, checkpoint selection on val/, and the test/ folder is read in the standard
(Social-GAN) windows. Training windows are rotated and mirrored at random (train.augment).
Measured (8.5 min on 2 CPU cores), AVG ADE/FDE [m]: constant velocity 0.520/1.141, context-based
0.517/1.118, context-free 0.519/1.135 (seed 0; per scene: README); mean of seeds 0-2: context-based
0.520/1.130, context-free 0.521/1.138. Without the augmentation the networks
scored 0.562/1.227 and 0.538/1.187 (HOTEL, whose people walk along another axis than most
training scenes, went from 0.50 to 0.34 ADE with it).
"""
from ctxjax.config import Config, DataConfig, TrainConfig


def get_config() -> Config:
    return Config(data=DataConfig(source="eth_ucy", options={"fold": "eth"}, test_windows="standard"),
                  train=TrainConfig(augment="rotate"))
