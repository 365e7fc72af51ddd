"""ETH/UCY leave-one-out, the standard protocol: 2.5 Hz, 8 observed / 12 predicted steps.

The fold and data path are set by the benchmark command for each of the 5 folds:

    python -m eval.benchmark --data ../shared/data/eth_ucy --workdir runs/ethucy

Training windows follow the training rules (partial histories kept with masks) on the fold's
train/ folder, checkpoint selection on val/, and the test/ folder is read in the standard
(Social-GAN) windows. Expected: see the README's ETH/UCY table (measured with this config).
"""
from ctxjax.config import Config, DataConfig


def get_config() -> Config:
    return Config(data=DataConfig(source="eth_ucy", options={"fold": "eth"}, test_windows="standard"))
