"""ETH/UCY leave-one-out, the standard protocol: 2.5 Hz, 8 observed / 12 predicted steps.

The fold and data path are set by the benchmark command for each of the 5 folds:

    python -m eval.benchmark --data ../shared/data/eth_ucy --workdir runs/ethucy

Training windows follow the training rules (partial histories kept with masks) on the fold's
train/ folder, checkpoint selection on val/, and the test/ folder is read in the standard
(Social-GAN) windows. The model (chosen on the folds' val/ ADE; see README "ETH/UCY benchmark"):

  model.frame="heading"   inputs and outputs rotated to each person's present heading
  model.neighbours=8      the 8 nearest other people at the present step (relative position and velocity)
  model.nbr_interaction   and of each, the distance, time and distance of closest approach under
                          constant velocity
  model.nbr_hidden=64     the neighbour encoder's two dense layers 64 wide (default 32)
  model.decoder="lstm"    an LSTM over the 12 future steps instead of one dense layer
  train.loss="ade"        mean Euclidean error (in standardised per-step units), not the RMSE
  train.augment="rotate"  random rotation and reflection of every training window
  model.mirror_average    at inference, the mean of the prediction and of the mirrored prediction for
                          the mirrored scene (validation and test alike)

One seed per run (`--seed N`, the same as `--set train.seed=N`). The results (AVG and per-scene ADE/FDE [m] of
train.seed 0, 1, 2 for both models and the baselines, val AVG, the run time per seed, the issue's targets) are in
README "ETH/UCY benchmark"; the numpy runtime's latency for this model in README "On the robot".
"""
from configs.schema import Config, DataConfig, ModelConfig, TrainConfig


def get_config() -> Config:
    return Config(data=DataConfig(source="eth_ucy", options={"fold": "eth"}, test_windows="standard"),
                  model=ModelConfig(frame="heading", neighbours=8, nbr_interaction=True, nbr_hidden=64,
                                    decoder="lstm", mirror_average=True),
                  train=TrainConfig(augment="rotate", loss="ade"))
