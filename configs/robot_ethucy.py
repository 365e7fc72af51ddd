"""The robot recipe on the ETH/UCY leave-one-out folds: configs/ethucy.py made robust to a people tracker.

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/robot_ethucy.py --workdir runs/robot_ethucy
    python -m eval.robustness --ethucy runs/robot_ethucy --out runs/robustness

On top of configs/ethucy.py (heading frame, 8 neighbours with interaction features, LSTM decoder,
mean-Euclidean loss, rotation augmentation, mirror averaging):

  model.cv_base="mix"      the network predicts its offset from a constant-velocity extrapolation whose start
                           and velocity are a learned per-window mix of the last raw step's and of a Kalman
                           filter's present state (export.runtime.cv_kalman; q, r fitted on the training
                           split): the filter where jitter and missed detections derail the last step, the
                           last step where the history is clean and the person turns (UNIV)
  noise.copies=2           train and val hold the clean windows plus 2 perturbed replicas (data_prep/noise.py),
                           each replica-scene with its own level: white noise sigma ~ U(0, 0.25 m), AR(1)
                           sigma ~ U(0, 0.15 m) over 1 s, missed detections p ~ U(0, 0.5), each of the
                           three off with probability 0.5 (noise.p_off), 35 % of the windows cut to 2..7
                           observed steps
  train.epochs=3           each epoch is 3x the clean data, so 3 epochs take the time of 9 clean ones

Chosen on val (python -m eval.robustness --split val --seeds 1, ETH/UCY folds' val/ windows, the mean
over the 9 levels of the context-based ADE) against the two steps before it, configs/robot_ablation/
kalman.py (0.579) and kalman_p_off.py (0.571): this recipe 0.566. The same recipe trains the
deployed model on every dataset (configs/robot.py). Measured numbers: README "On a robot's own tracks".
"""
from ctxjax.config import Config, DataConfig, ModelConfig, NoiseConfig, TrainConfig

NOISE = NoiseConfig(copies=2, white_sigma_m=0.25, ar_sigma_m=0.15, ar_tau_s=1.0, p_missing=0.5, short_history=0.35,
                    p_off=0.5)
MODEL = ModelConfig(frame="heading", neighbours=8, nbr_interaction=True, nbr_hidden=64, decoder="lstm",
                    mirror_average=True, cv_base="mix")
TRAIN = TrainConfig(augment="rotate", loss="ade", epochs=3)


def get_config() -> Config:
    return Config(data=DataConfig(source="eth_ucy", options={"fold": "eth"}, test_windows="standard"),
                  model=MODEL, train=TRAIN, noise=NOISE)
