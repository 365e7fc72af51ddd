"""The robot recipe on the ETH/UCY leave-one-out folds: configs/ethucy.py made robust to a people tracker.

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/robot_ethucy.py --workdir runs/robot_ethucy
    python -m eval.robustness --ethucy runs/robot_ethucy --out runs/robustness

On top of configs/ethucy.py (heading frame, 8 neighbours with interaction features, LSTM decoder,
mean-Euclidean loss, rotation augmentation, mirror averaging):

  model.cv_base="kalman"   the network predicts its offset from the constant-velocity extrapolation of a
                           Kalman filter's present state (export.runtime.cv_kalman; q, r fitted on the
                           training split), not from the last raw displacement, which jitter and missed
                           detections derail
  noise.copies=2           train and val hold the clean windows plus 2 perturbed replicas (data_prep/noise.py),
                           each replica-scene with its own level: white noise sigma ~ U(0, 0.25 m), AR(1)
                           sigma ~ U(0, 0.15 m) over 1 s, missed detections p ~ U(0, 0.5), a quarter of the
                           windows cut to 2..7 observed steps
  train.epochs=3           each epoch is 3x the clean data, so 3 epochs take the time of 9 clean ones

The same recipe trains the deployed model on every dataset (configs/robot.py). Measured numbers: README
"On a robot's own tracks".
"""
from ctxjax.config import Config, DataConfig, ModelConfig, NoiseConfig, TrainConfig

NOISE = NoiseConfig(copies=2, white_sigma_m=0.25, ar_sigma_m=0.15, ar_tau_s=1.0, p_missing=0.5, short_history=0.25)
MODEL = ModelConfig(frame="heading", neighbours=8, nbr_interaction=True, nbr_hidden=64, decoder="lstm",
                    mirror_average=True, cv_base="kalman")
TRAIN = TrainConfig(augment="rotate", loss="ade", epochs=3)


def get_config() -> Config:
    return Config(data=DataConfig(source="eth_ucy", options={"fold": "eth"}, test_windows="standard"),
                  model=MODEL, train=TRAIN, noise=NOISE)
