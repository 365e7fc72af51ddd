"""The robot recipe on the ETH/UCY leave-one-out folds: configs/ethucy.py made robust to a people tracker.

    python -m eval.benchmark --data ../shared/data/eth_ucy --config configs/robot_ethucy.py --workdir runs/robot_ethucy
    python -m eval.robustness --model ethucy:robot=runs/robot_ethucy --out runs/robustness

On top of configs/ethucy.py (heading frame, 8 neighbours with interaction features, LSTM decoder,
mean-Euclidean loss, rotation augmentation, mirror averaging):

  model.cv_base="adaptive"  the network predicts its offset from a constant-velocity extrapolation of an
                            adaptive Kalman filter (export.robot.runtime.kalman_bank): one constant-velocity filter
                            per measurement-noise level (5 mm to 0.4 m), mixed per window by the likelihood of
                            its innovations, so a clean track keeps its last step and a jittery one is smoothed
                            without being told the noise level; q fitted on the training split; the posterior
                            over the levels is an input of the dense layers
  model.still_filter        the bank also holds a standing hypothesis per noise level (a constant-position filter,
                            export.robot.runtime.still_kalman), so tracker noise around a standing or seated
                            person is not extrapolated as velocity; their weight is part of the posterior
  model.ar_filter           and correlated-noise hypotheses, moving and standing (export.robot.runtime.ar_kalman:
                            the tracker's error drifts as an AR(1) process), so a drifting error is not read as
                            slow walking
  model.slow_filter         and every walking hypothesis at the fitted process noise q and at q/10, for people who
                            keep a straighter course than q assumes; 27 hypotheses in all, one ar_kalman call
  model.scene_noise         the dense layers also read the scene's jitter (export.robot.features.scene_noise: the
                            median second difference of everyone's observed tracks in view), so that a fresh track
                            of 2 steps in a clean scene keeps its velocity and one in a noisy scene is smoothed
  model.smooth_inputs       the LSTM reads the filter's track (filtered positions and velocities) instead of the
                            raw positions and displacements, and the heading frame follows the filtered velocity
  noise.copies=2            train and val hold the clean windows plus 2 perturbed replicas (data_prep/noise.py),
                            each replica-scene with its own level: white noise sigma ~ U(0, 0.25 m), AR(1)
                            sigma ~ U(0, 0.15 m) over 1 s, missed detections p ~ U(0, 0.5), each of the
                            three off with probability 0.5 (noise.p_off), 35 % of the windows cut to 2..7
                            observed steps
  noise.clean_short_history 35 % of the clean copy's windows cut to 2..7 steps too (short and clean, as a
                            tracker's fresh tracks often are)
  noise.standing=0.2        one more replica of every train/val scene in which a fifth of its people stand still
                            (each at one of its own positions, the same frames in view; data_prep.noise.
                            standing_replica), only their windows kept, noise and short histories drawn as for a
                            replica: a person with two identical positions, or a lab recording's walkers, otherwise
                            teach the network that a still person is about to walk
  model.still_average       at inference: a window whose present heading has no direction (a person whose last
                            positions are identical, as annotators place a standing person) gets the mean of the
                            predictions for its scene turned by 0, 90, 180, 270 degrees: the heading frame falls
                            back to the world's x axis there, and what the network learnt to add for near-still
                            people then lands along world x; the same weights (inference only)
  model.ctx_clip=3.0        the standardised context features are clipped to +-3: a crowd unlike the training
                            scenes puts the cluster features far outside their training range (UNIV's test windows,
                            for the folds trained without UNIV: n_clusters beyond 3 sigma at 93 % of the steps, up
                            to 11 sigma; ETH/UCY for a model trained in the THÖR lab: up to 40 sigma), where the
                            network's response is anyone's guess (the context model only)
  train.speed_scale=2.0     every training window is scaled about its present position by a log-uniform factor in
                            [1/2, 2] (ctxjax/augment.speed_scale: positions, neighbours, the length features and the
                            scene's jitter), the same walk at another speed, so the network takes no speed prior from
                            its training sites: without it a model trained in the THÖR lab slows ETH/UCY's 1.2-1.6 m/s
                            walkers by 0.8-1.0 m over the 4.8 s clean and by 1.8-1.9 m under 0.10 m jitter (HOTEL,
                            ZARA1), far worse than its own filter front end
  train.epochs=3            each epoch is 3x the clean data, so 3 epochs take the time of 9 clean ones
  model.lstm_layers=2       two stacked LSTM layers instead of configs/ethucy.py's three: level or better on every val
                            (the ETH/UCY folds', the deployed model's own, the THÖR + THÖR-MAGNI model's) for a sixth
                            fewer instructions per robot tick

Chosen on val (python -m eval.robustness --split val --seeds 1, the ETH/UCY folds' val/ windows, the mean over
the 9 levels of the context-based ADE) step by step, each step a config of configs/robot_ablation/: the Kalman
base alone (kalman.py), single-noise replicas (kalman_p_off.py), the learned mix of last step and filter (mix.py),
the adaptive filter (adaptive.py), plus smoothed inputs (adaptive_smooth.py), plus clean short histories
(adaptive_smooth_short.py), plus the standing hypotheses (adaptive_still.py), plus the correlated-noise
hypotheses (adaptive_still_ar.py), plus the second process-noise level (adaptive_still_ar_slow.py), plus the scene
jitter input (adaptive_still_ar_slow_scene.py), plus the standing replica (adaptive_still_ar_slow_scene_standing.py),
plus the quarter-turn average of still windows (adaptive_still_ar_slow_scene_standing_average.py), plus the clip of
the context features (adaptive_still_ar_slow_scene_standing_average_clip.py), plus the speed scale (adaptive_still_ar_slow_scene_standing_average_clip_speed.py:
level on val, chosen for the cross-dataset check), minus one LSTM layer (this recipe: level or better on val, for a
robot's CPU). The same recipe trains the
deployed model on every dataset (configs/robot.py). The val ADE of every step
and the measured numbers: README "On a robot's own tracks".
"""
from configs.schema import Config, DataConfig, ModelConfig, NoiseConfig, TrainConfig

NOISE = NoiseConfig(copies=2, white_sigma_m=0.25, ar_sigma_m=0.15, ar_tau_s=1.0, p_missing=0.5, short_history=0.35,
                    p_off=0.5, clean_short_history=0.35, standing=0.2)
MODEL = ModelConfig(frame="heading", neighbours=8, nbr_interaction=True, nbr_hidden=64, decoder="lstm",
                    mirror_average=True, cv_base="adaptive", smooth_inputs=True, still_filter=True,
                    ar_filter=True, slow_filter=True, scene_noise=True, still_average=True, ctx_clip=3.0,
                    lstm_layers=2)
TRAIN = TrainConfig(augment="rotate", loss="ade", epochs=3, speed_scale=2.0)


def get_config() -> Config:
    return Config(data=DataConfig(source="eth_ucy", options={"fold": "eth"}, test_windows="standard"),
                  model=MODEL, train=TRAIN, noise=NOISE)
