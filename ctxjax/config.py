"""The one config object: frozen dataclasses, never mutated after start."""
from __future__ import annotations

import dataclasses
import importlib.util
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional, Tuple


@dataclass(frozen=True)
class SimConfig:
    """Seeded crowd simulator (the embedded default data)."""

    n_scenes: int = 90  # scenes, split evenly over the kinds chaotic / mixed / structured
    duration_s: float = 60.0  # length of each scene [s]
    rate_hz: float = 2.5  # rate of the written tracks [Hz]
    sim_dt_s: float = 0.1  # integration step of the social-force model [s]
    area_m: float = 16.0  # side of the square walking area [m]
    n_people: int = 14  # people present at any time (others enter as people leave)
    seed: int = 0  # simulator seed


@dataclass(frozen=True)
class DataConfig:
    """Raw tracks -> padded context tensors."""

    # "sim" (simulate), "prepared" (dir of .npz), "shards" (dir of python -m data_prep shard; train read lazily),
    # "tracks_csv" (raw-track table), or a converter name
    # (python -m data_prep --help lists them: eth_ucy, thor, magni, trajnetpp, generic, jrdb, atc, mcap)
    source: str = "sim"
    path: str = ""  # input file or folder for "tracks_csv" / a converter; the dir for "prepared" / "shards"
    options: Dict[str, Any] = field(default_factory=dict)  # converter options by name, e.g. {"fold": "eth"}
    max_gap_s: float = 1.0  # resampling: a track is split where samples are further apart than this [s]
    test_windows: str = "train"  # test-split windows: "train" rules, or "standard" (Social-GAN ETH/UCY loader)
    rate_hz: float = 2.5  # model rate [Hz]; 2.5 Hz = 0.4 s per step
    t_obs: int = 8  # observed steps (8 = 3.2 s at 2.5 Hz)
    t_pred: int = 12  # predicted steps (12 = 4.8 s at 2.5 Hz)
    min_obs: int = 2  # fewest observed steps an agent needs (>= 2: one velocity)
    stride: int = 1  # window stride [steps]
    split: Tuple[float, float, float] = (0.6, 0.2, 0.2)  # train / val / test fractions of scenes
    dbscan_eps: float = 1.0  # DBSCAN radius in clustering space [m]
    dbscan_min_samples: int = 2  # DBSCAN core-point count (the point itself included)
    cluster_vel_weight_s: float = 1.0  # velocity weight in clustering space [s]; 0 = positions only
    k_neighbours: int = 8  # nearest other people at the present step stored with every window (arrays nbr, nbr_mask)
    seed: int = 0  # split seed


@dataclass(frozen=True)
class ModelConfig:
    """Two-headed LSTM (context-based) or its context-free twin."""

    kind: str = "context"  # "context" (trajectory + context heads) or "free" (no context)
    lstm_hidden: int = 64  # units per LSTM layer
    lstm_layers: int = 3  # stacked LSTM layers
    dropout: float = 0.2  # dropout after each LSTM layer (training only)
    ctx_hidden: int = 32  # units of the dense layer on the context features
    ctx_clip: Optional[float] = None  # clip the standardised context features to +-this (None: no clip)
    dense_hidden: Tuple[int, ...] = (128, 128, 64)  # the dense layers after concatenation
    residual_cv: bool = True  # predict an offset from the constant-velocity extrapolation
    # where that extrapolation starts and with what velocity: "last" = the present position and the last
    # displacement (0 after a missed step); "kalman" = the present state of a constant-velocity Kalman
    # filter over the valid observed steps (export.runtime.cv_kalman; its two noise parameters are fitted on
    # the training split with the normalisation, norm kf_q / kf_r), which tracker jitter and holes do not derail;
    # "mix" = the two mixed (position and velocity) by a learned per-window gate in (0, 1); "adaptive" = a bank
    # of such filters over measurement-noise levels (export.runtime.kalman_bank, r from a few mm to 0.4 m, q
    # fitted), mixed by their likelihood on the window's own history, the posterior also fed to the network
    cv_base: str = "last"
    frame: str = "world"  # "world", or "heading": inputs and outputs rotated to the present heading
    neighbours: int = 0  # k nearest other people at the present step fed to the model (0: none; <= data.k_neighbours)
    nbr_hidden: int = 32  # units of the two dense layers of the neighbour encoder
    # add to every neighbour's inputs its distance, the time of closest approach under constant velocity
    # (clipped to the horizon) and the distance then (export.runtime.interaction)
    nbr_interaction: bool = False
    decoder: str = "dense"  # trajectory head: "dense" (one Dense(T_pred*2)) or "lstm" (an LSTM over the future steps)
    decoder_hidden: int = 64  # units of the LSTM decoder
    layer_norm: bool = False  # LayerNorm on the concatenated summary before the dense layers
    residual_gate: bool = False  # multiply the predicted offset by a learned per-window factor in (0, 1)
    # at inference (not in training): the mean of the prediction and the mirrored prediction of the mirrored
    # scene (y -> -y), which makes the predictor exactly reflection-equivariant; twice the network cost
    mirror_average: bool = False
    ensemble: int = 1  # independently initialised and trained networks whose predictions are averaged


@dataclass(frozen=True)
class TrainConfig:
    """Optimisation, checkpoints, logging."""

    lr: float = 1e-3  # Adam learning rate (peak, with a schedule)
    lr_schedule: str = "cosine"  # "constant", or "cosine": decay from lr to lr_final * lr over the run
    lr_final: float = 0.01  # final learning rate as a fraction of lr (cosine only)
    batch_size: int = 128  # agent-windows per step
    epochs: int = 6  # passes over the training split
    # exponential moving average of the weights (0: off); when on, validation, checkpoint selection and
    # export use the averaged weights. Effective decay min(ema_decay, (1 + step) / (10 + step)) (warm-up)
    ema_decay: float = 0.0
    # trajectory RMSE in "standardised" per-step target units (near and far horizon weigh alike), or in "metres"
    loss_space: str = "standardised"
    augment: str = "none"  # "rotate": random rotation + reflection of every training window (ctxjax/augment.py)
    loss: str = "rmse"  # "rmse": root of the mean squared error over valid steps; "ade": mean Euclidean error
    loss_horizon: str = "full"  # "full": every future step; "final": the last step only
    loss_final_weight: float = 0.0  # "full" only: add this times the last step's error to the loss (0: off)
    ce_weight: float = 0.1  # weight of the context cross-entropy against the trajectory RMSE [1/m]
    checkpoint_every: int = 200  # steps between checkpoints (and at every epoch end)
    seed: int = 0  # parameter init, dropout and shuffling all derive from this key
    # multi-host data parallelism (ctxjax/parallel.py); unset fields fall back to the environment variables
    coordinator_address: str = ""  # host:port of process 0 ("": $JAX_COORDINATOR_ADDRESS, else single process)
    num_processes: int = 0  # processes of a multi-host run (0: $JAX_NUM_PROCESSES, else 1)
    process_id: int = -1  # index of this process, 0 .. num_processes - 1 (-1: $JAX_PROCESS_ID, else 0)


@dataclass(frozen=True)
class NoiseConfig:
    """Perception-noise augmentation of the training and validation windows (data_prep/noise.py).

    With copies > 0 the prepared train and val splits hold the clean windows plus `copies` perturbed
    replicas of them; each replica of a scene draws its own level: white sigma ~ U(0, white_sigma_m),
    AR(1) sigma ~ U(0, ar_sigma_m) with correlation time ar_tau_s, missing probability ~ U(0, p_missing),
    and a fraction short_history of its windows cut to 2 .. T_obs-1 observed steps; each of the three
    noises is off with probability p_off (independently). Futures (targets)
    are never perturbed. The test split is never augmented.
    """

    copies: int = 0  # perturbed replicas of train and val added to the clean windows (0: off)
    white_sigma_m: float = 0.0  # largest white position noise, per axis [m]
    ar_sigma_m: float = 0.0  # largest stationary sigma of the temporally correlated (AR(1)) noise, per axis [m]
    ar_tau_s: float = 1.0  # correlation time of the AR(1) noise [s]
    p_missing: float = 0.0  # largest probability that an observed step (not the present one) is a missed detection
    short_history: float = 0.0  # fraction of a replica's windows whose history is cut to 2 .. T_obs-1 steps
    # probability that each of the three (white, AR(1), missing) is off in a replica-scene, independently, so
    # that replicas also hold one kind of noise alone, or clean positions with short histories only
    p_off: float = 0.0
    seed: int = 0  # noise seed (replica r of scene s uses the stream (seed, r, s))


@dataclass(frozen=True)
class EvalConfig:
    """Metrics."""

    miss_threshold_m: float = 2.0  # final error above this is a miss [m]
    iou_box_m: float = 0.5  # side of the square box around every predicted / true point [m]


@dataclass(frozen=True)
class Config:
    """Everything one run needs; written to the work dir as config.json."""

    sim: SimConfig = field(default_factory=SimConfig)
    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    noise: NoiseConfig = field(default_factory=NoiseConfig)
    models: Tuple[str, ...] = ("context", "free")  # model kinds the main job trains


_SECTIONS = {"sim": SimConfig, "data": DataConfig, "model": ModelConfig, "train": TrainConfig, "eval": EvalConfig,
             "noise": NoiseConfig}


def to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(d: dict) -> Config:
    """Inverse of to_dict; lists become tuples, unknown keys are an error."""
    kwargs = {}
    for name, value in d.items():
        if name in _SECTIONS:
            cls = _SECTIONS[name]
            known = {f.name for f in dataclasses.fields(cls)}
            unknown = set(value) - known
            if unknown:
                raise ValueError(f"unknown config keys in [{name}]: {sorted(unknown)}")
            kwargs[name] = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
        elif name == "models":
            kwargs[name] = tuple(value)
        else:
            raise ValueError(f"unknown config section: {name}")
    return Config(**kwargs)


def to_json(cfg: Config) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)


def from_json(text: str) -> Config:
    return from_dict(json.loads(text))


def load(path: str | Path) -> Config:
    """Load a config: a Python file defining get_config(), or a config.json."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: config file not found")
    if path.suffix == ".json":
        return from_json(path.read_text())
    spec = importlib.util.spec_from_file_location(f"_ctxjax_config_{path.stem}", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not hasattr(module, "get_config"):
        raise ValueError(f"{path}: a config file must define get_config()")
    cfg = module.get_config()
    if not isinstance(cfg, Config):
        raise ValueError(f"{path}: get_config() must return ctxjax.config.Config")
    return cfg
