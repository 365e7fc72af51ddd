"""Default: the embedded simulated crowd, both models, 2.5 Hz, 8 observed / 12 predicted steps, with the
model and training options that won on the ETH/UCY folds' val ADE (configs/ethucy.py is this config on
ETH/UCY data):

  model.frame="heading"   inputs and outputs rotated to each person's present heading
  model.neighbours=8      the 8 nearest other people at the present step (relative position and velocity)
  model.nbr_interaction   and of each, the distance, time and distance of closest approach under
                          constant velocity
  model.nbr_hidden=64     the neighbour encoder's two dense layers 64 wide (the schema's default: 32)
  model.decoder="lstm"    an LSTM over the 12 future steps instead of one dense layer
  model.mirror_average    at inference, the mean of the prediction and of the mirrored prediction for
                          the mirrored scene (validation and test alike)
  train.loss="ade"        mean Euclidean error (in standardised per-step units), not the RMSE
  train.augment="rotate"  random rotation and reflection of every training window

Run:  python train.py --config configs/default.py --workdir runs/default

Its run time and test table (ADE/FDE [m] and the other metrics of every model): README "What the main job does".
"""
from configs.schema import Config, ModelConfig, TrainConfig


def get_config() -> Config:
    return Config(model=ModelConfig(frame="heading", neighbours=8, nbr_interaction=True, nbr_hidden=64,
                                    decoder="lstm", mirror_average=True),
                  train=TrainConfig(augment="rotate", loss="ade"))
