"""The one config object: frozen dataclasses, never mutated after start."""
from __future__ import annotations

import ast
import dataclasses
import importlib.util
import json
import math
import numbers
import re
import traceback
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, Optional, Tuple

# the model limits and choices are export.robot.runtime's (configs may import export, never the other way): a config
# beyond what export.robot.runtime.Model.load accepts would train a model the robot's runtime refuses, so it is refused
# on load. Re-exported here: configs.schema.MAX_STEPS is export.robot.runtime.MAX_STEPS.
from export.robot.runtime import CV_BASES, MAX_LAYERS, MAX_MODES, MAX_NEIGHBOURS, MAX_RATE_HZ, MAX_STEPS, MODEL_KINDS  # noqa: F401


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
    # the window label (the context head's target): "thesis" (per-frame DBSCAN structure score, one-step velocities) or
    # "robust" (share of people moving with someone, from line fits over the window's future; data_prep/label_rule.py)
    label_rule: str = "thesis"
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
    # filter over the valid observed steps (export.robot.runtime.cv_kalman; its two noise parameters are fitted on
    # the training split with the normalisation, norm kf_q / kf_r), which tracker jitter and holes do not derail;
    # "mix" = the two mixed (position and velocity) by a learned per-window gate in (0, 1); "adaptive" = a bank
    # of such filters over measurement-noise levels (export.robot.runtime.kalman_bank, r from a few mm to 0.4 m, q
    # fitted), mixed by their likelihood on the window's own history, the posterior also fed to the network
    cv_base: str = "last"
    # with cv_base "adaptive": the LSTM reads the filter bank's track (filtered positions and velocities) instead
    # of the raw positions and displacements, and the heading frame follows the filtered velocity, so tracker
    # jitter is not differentiated into the inputs; context features and neighbours stay raw
    smooth_inputs: bool = False
    # with cv_base "adaptive": the filter bank also holds standing hypotheses (a constant-position filter per noise
    # level, export.robot.runtime.still_kalman), so that the wander of tracker noise around a standing or seated
    # person is not extrapolated as velocity; their weight joins the posterior the network reads
    still_filter: bool = False
    # with still_filter: the bank also holds correlated-noise hypotheses (AR(1) drift of the tracker's error,
    # moving and standing, export.robot.runtime.ar_kalman), so that drift is not read as slow walking
    ar_filter: bool = False
    # with ar_filter: the bank's moving hypotheses also run at a tenth of the fitted process noise
    # (export.robot.runtime.KF_Q_FACTORS), for people who keep a straighter course than the fitted q assumes
    slow_filter: bool = False
    # the dense layers also read how jittery the other tracks in the scene are (export.robot.features.scene_noise,
    # data array scene_noise: one tracker sees them all), so that a fresh track of two or three steps in a clean
    # scene is told from one in a noisy scene, where its own history cannot tell
    scene_noise: bool = False
    frame: str = "world"  # "world", or "heading": inputs and outputs rotated to the present heading
    neighbours: int = 0  # k nearest other people at the present step fed to the model (0: none; <= data.k_neighbours)
    nbr_hidden: int = 32  # units of the two dense layers of the neighbour encoder
    # add to every neighbour's inputs its distance, the time of closest approach under constant velocity
    # (clipped to the horizon) and the distance then (export.robot.runtime.interaction)
    nbr_interaction: bool = False
    decoder: str = "dense"  # trajectory head: "dense" (one Dense(T_pred*2)) or "lstm" (an LSTM over the future steps)
    decoder_hidden: int = 64  # units of the LSTM decoder
    layer_norm: bool = False  # LayerNorm on the concatenated summary before the dense layers
    residual_gate: bool = False  # multiply the predicted offset by a learned per-window factor in (0, 1)
    # at inference (not in training): the mean of the prediction and the mirrored prediction of the mirrored
    # scene (y -> -y), which makes the predictor exactly reflection-equivariant; twice the network cost
    mirror_average: bool = False
    # at inference (not in training), with frame "heading": a window whose present heading has no direction (a
    # person whose last positions are identical: the frame falls back to the world's x axis) gets the mean of the
    # predictions for its scene turned by 0, 90, 180 and 270 degrees (each turned back), so that its prediction
    # does not depend on how the world's axes lie; other windows are unchanged (their frame turns with them).
    # Four times the network cost, for those windows only
    still_average: bool = False
    ensemble: int = 1  # independently initialised and trained networks whose predictions are averaged
    # several futures (0: one trajectory, today's head): a mixture density head of this many modes, each a
    # probability and, at every future step, a 2-D Gaussian (mean, Cholesky factor in the model's frame); trained
    # by winner-takes-all on the modes (train.nll_weight); the single prediction is the most likely mode's mean
    modes: int = 0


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
    # f > 1: every training window also scaled about its present position by a log-uniform factor in [1/f, f], the
    # same walk faster or slower (ctxjax/augment.speed_scale: no speed prior taken from the training sites); 1: off
    speed_scale: float = 1.0
    loss: str = "rmse"  # "rmse": root of the mean squared error over valid steps; "ade": mean Euclidean error
    loss_horizon: str = "full"  # "full": every future step; "final": the last step only
    loss_final_weight: float = 0.0  # "full" only: add this times the last step's error to the loss (0: off)
    ce_weight: float = 0.1  # weight of the context cross-entropy against the trajectory RMSE [1/m]
    # True: the context head learns from a stop-gradient of the summary: its cross-entropy trains the head alone, the
    # trajectory loss alone the rest of the network (the label then cannot pull the trajectory; same outputs at
    # inference, same file)
    ce_detach: bool = False
    # model.modes > 0: the winning mode's (closest mean) Gaussian negative log-likelihood [nats per step] enters the
    # loss with this weight, beside its trajectory error and the cross-entropy of the mode probabilities on the winner
    nll_weight: float = 0.1
    # model.modes > 0: the winner is the mode of the smallest ADE + winner_final_weight x FDE (0: ADE alone)
    winner_final_weight: float = 0.0
    # model.modes > 0: add this times the trajectory error of the most likely mode (0: off; see ctxjax/loss.py)
    top_mode_weight: float = 0.0
    # steps between checkpoints (and at every epoch end): the time the saves cost against the training a killed
    # run loses (at most this many steps); the measured cost of a save: README "Scaling"
    checkpoint_every: int = 1000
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
    noises is off with probability p_off (independently). With standing > 0 one more replica of each scene
    has that fraction of its people standing still (their windows only; data_prep.noise.standing_replica).
    Futures (targets) are never perturbed. The test split is never augmented.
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
    # fraction of the clean copy's windows (train and val, with copies > 0) cut to 2 .. T_obs-1 observed steps,
    # positions untouched: a tracker's fresh tracks are short and often clean, and short histories seen
    # only with noise teach the network to distrust every short history
    clean_short_history: float = 0.0
    # fraction of each train/val scene's people who stand still in one more replica (data_prep.noise.standing_replica):
    # the person's whole track at one of its positions, the others as recorded; only the standing people's windows
    # are kept, with a noise level and short histories drawn as for a replica. A network that has seen few
    # standing people (a lab's walkers) or standing people only with long histories otherwise reads a still
    # person as about to walk
    standing: float = 0.0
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

# data.source: the main job's own sources and data_prep.formats' NAMEs (tests/test_bad_input_audit.py checks both)
DATA_SOURCES = ("sim", "prepared", "shards", "tracks_csv", "multi",
                "eth_ucy", "thor", "magni", "trajnetpp", "generic", "jrdb", "atc", "mcap")
# the sources one entry of data.source "multi" (data.options["sources"]) may name
MULTI_ENTRY_SOURCES = tuple(s for s in DATA_SOURCES if s not in ("sim", "prepared", "shards", "multi"))
# the string choices of the config: checked here only (every reader takes a validated config)
CHOICES = {
    "data.test_windows": ("train", "standard"),
    "data.label_rule": ("thesis", "robust"),  # data_prep.label_rule.RULES
    "model.kind": MODEL_KINDS,
    "model.cv_base": CV_BASES,
    "model.frame": ("world", "heading"),
    "model.decoder": ("dense", "lstm"),
    "train.lr_schedule": ("constant", "cosine"),
    "train.loss_space": ("standardised", "metres"),
    "train.augment": ("none", "rotate"),
    "train.loss": ("rmse", "ade"),
    "train.loss_horizon": ("full", "final"),
}


class ConfigError(ValueError):
    """A config that cannot be used; one line naming the file (when there is one) and the field."""


# ----------------------------------------------------------------------------- validation


def _type_name(tp) -> str:
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Union:
        return " or ".join("None" if a is type(None) else _type_name(a) for a in args)
    if origin is tuple:
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a tuple of {_type_name(args[0])}"
        return f"a tuple of {len(args)} {' / '.join(sorted({_type_name(a) for a in args}))}"
    if origin is dict:
        return "a dict with str keys"
    return getattr(tp, "__name__", str(tp))


def _type_ok(value, tp) -> bool:
    if tp is Any:
        return True
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Union:
        return any(_type_ok(value, a) for a in args)
    if tp is type(None):
        return value is None
    if origin is tuple:
        if not isinstance(value, (tuple, list)):
            return False
        if len(args) == 2 and args[1] is Ellipsis:
            return all(_type_ok(v, args[0]) for v in value)
        return len(value) == len(args) and all(_type_ok(v, a) for v, a in zip(value, args))
    if origin is dict:
        return isinstance(value, dict) and all(isinstance(k, str) for k in value)
    if tp is bool:
        return isinstance(value, bool)
    if tp is int:
        return isinstance(value, numbers.Integral) and not isinstance(value, bool)
    if tp is float:  # an int is a float here (lr=1 is lr=1.0); NaN never is a valid setting
        return isinstance(value, numbers.Real) and not isinstance(value, bool) and not (
            isinstance(value, float) and math.isnan(value))
    if tp is str:
        return isinstance(value, str)
    return isinstance(value, tp)


def _got(value) -> str:
    return f"{type(value).__name__} {value!r}"


def _check_types(obj, prefix: str) -> None:
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value, tp = getattr(obj, f.name), hints[f.name]
        if not _type_ok(value, tp):
            what = _type_name(tp)
            if isinstance(value, float) and math.isnan(value):
                raise ConfigError(f"config {prefix}{f.name} must be a number, not NaN")
            raise ConfigError(f"config {prefix}{f.name} must be {what}, got {_got(value)}")


def _finite(v) -> bool:
    return math.isfinite(float(v))


class _Rules:
    """The checks of one section (or of the whole Config, prefix ""): "config <prefix><field> must be <what>, got <v>"."""

    def __init__(self, obj, prefix: str):
        self.obj, self.prefix = obj, prefix

    def need(self, ok, key, what, value=dataclasses.MISSING):
        if not ok:
            if value is dataclasses.MISSING:
                value = self.obj
                for part in key.split("."):
                    value = getattr(value, part)
            raise ConfigError(f"config {self.prefix}{key} must be {what}, got {value!r}")

    def positive(self, key):  # finite and > 0
        v = getattr(self.obj, key)
        self.need(_finite(v) and v > 0, key, "> 0" if _finite(v) else "finite and > 0")

    def non_negative(self, key):  # finite and >= 0
        v = getattr(self.obj, key)
        self.need(_finite(v) and v >= 0, key, ">= 0")

    def at_least(self, key, lo):
        self.need(getattr(self.obj, key) >= lo, key, f">= {lo}")

    def in_range(self, key, lo, hi, hi_open=False):
        v = getattr(self.obj, key)
        self.need(_finite(v) and lo <= v and (v < hi if hi_open else v <= hi), key,
                  f"in [{lo}, {hi}{')' if hi_open else ']'}")

    def choices(self, section: str):
        for field_name, options in CHOICES.items():
            sec, key = field_name.split(".")
            if sec == section:
                self.need(getattr(self.obj, key) in options, key, f"one of {list(options)}")


def _sim_rules(r: _Rules, s: SimConfig) -> None:
    r.at_least("n_scenes", 1)
    for key in ("duration_s", "rate_hz", "sim_dt_s", "area_m"):
        r.positive(key)
    r.at_least("n_people", 1)
    r.at_least("seed", 0)


def _multi_rules(r: _Rules, d: DataConfig) -> None:
    """data.source "multi": options {"sources": [{"source", "path", "options"}, ...]} (data_prep/load.py)."""
    entries = d.options.get("sources")
    r.need(isinstance(entries, (list, tuple)) and len(entries) > 0, "options", "{'sources': [{'source': ..., "
           "'path': ...}, ...]} with data.source 'multi'")
    for i, e in enumerate(entries):
        where = f"{r.prefix}options.sources[{i}]"
        if not isinstance(e, dict) or set(e) - {"source", "path", "options"} or "source" not in e or "path" not in e:
            got = f"keys {sorted(map(str, e))}" if isinstance(e, dict) else _got(e)
            raise ConfigError(f"config {where} needs 'source' and 'path' (and optional 'options'), got {got}")
        if e["source"] not in MULTI_ENTRY_SOURCES:
            raise ConfigError(f"config {where}.source must be one of {list(MULTI_ENTRY_SOURCES)}, got {e['source']!r}")
        if not isinstance(e.get("options", {}), dict):
            raise ConfigError(f"config {where}.options must be a dict, got {_got(e['options'])}")


def _data_rules(r: _Rules, d: DataConfig) -> None:
    r.choices("data")
    r.need(d.source in DATA_SOURCES, "source", f"one of {list(DATA_SOURCES)}")
    if d.source == "multi":
        _multi_rules(r, d)
    r.need(d.test_windows == "train" or (d.source == "eth_ucy" and bool(d.options.get("fold"))), "test_windows",
           "'train' unless data.source is 'eth_ucy' with an options fold (the leave-one-out layout)")
    r.positive("rate_hz")
    r.need(d.rate_hz <= MAX_RATE_HZ, "rate_hz", f"at most {MAX_RATE_HZ:g} Hz (what the runtime loads)")
    r.need(d.max_gap_s > 0, "max_gap_s", "> 0")
    for key in ("t_obs", "t_pred"):
        r.at_least(key, 1)
        r.need(getattr(d, key) <= MAX_STEPS, key, f"at most {MAX_STEPS} steps (what the runtime loads)")
    r.need(2 <= d.min_obs <= d.t_obs, "min_obs", f"in 2 .. data.t_obs ({d.t_obs})")
    r.at_least("stride", 1)
    r.need(all(_finite(x) and x > 0 for x in d.split), "split", "three fractions > 0 (train, val, test)")
    r.need(abs(sum(d.split) - 1.0) <= 1e-6, "split", "fractions that add up to 1")
    r.positive("dbscan_eps")
    r.at_least("dbscan_min_samples", 1)
    r.non_negative("cluster_vel_weight_s")
    r.in_range("k_neighbours", 0, MAX_NEIGHBOURS)
    r.at_least("seed", 0)


def _model_rules(r: _Rules, m: ModelConfig) -> None:
    r.choices("model")
    for key in ("lstm_hidden", "lstm_layers", "ctx_hidden", "nbr_hidden", "decoder_hidden", "ensemble"):
        r.at_least(key, 1)
    r.in_range("dropout", 0.0, 1.0, hi_open=True)
    r.need(m.ctx_clip is None or (_finite(m.ctx_clip) and m.ctx_clip > 0), "ctx_clip", "None or > 0")
    r.need(all(h >= 1 for h in m.dense_hidden), "dense_hidden", "layer sizes >= 1")
    r.need(m.lstm_layers <= MAX_LAYERS and len(m.dense_hidden) <= MAX_LAYERS, "lstm_layers" if
           m.lstm_layers > MAX_LAYERS else "dense_hidden", f"at most {MAX_LAYERS} layers (what the runtime loads)")
    r.in_range("neighbours", 0, MAX_NEIGHBOURS)
    r.need(not m.smooth_inputs or m.cv_base == "adaptive", "smooth_inputs", "False unless model.cv_base is 'adaptive'")
    r.need(not m.still_filter or m.cv_base == "adaptive", "still_filter", "False unless model.cv_base is 'adaptive'")
    r.need(not m.ar_filter or m.still_filter, "ar_filter", "False unless model.still_filter is True")
    r.need(not m.slow_filter or m.ar_filter, "slow_filter", "False unless model.ar_filter is True")
    r.in_range("modes", 0, MAX_MODES)
    # the mean of two mixtures (scene and mirror) or of M members is a mixture of 2K or M*K modes: not built yet
    r.need(not m.modes or not m.mirror_average, "mirror_average", "False when model.modes > 0")
    r.need(not m.still_average or m.frame == "heading", "still_average", "False unless model.frame is 'heading'")
    r.need(not m.modes or not m.still_average, "still_average", "False when model.modes > 0")
    r.need(not m.modes or m.ensemble == 1, "ensemble", "1 when model.modes > 0")
    r.need(not m.modes or not m.residual_gate, "residual_gate", "False when model.modes > 0")


def _train_rules(r: _Rules, t: TrainConfig) -> None:
    r.choices("train")
    r.positive("lr")
    r.in_range("lr_final", 0.0, 1.0)
    r.at_least("batch_size", 1)
    r.at_least("epochs", 1)
    r.in_range("ema_decay", 0.0, 1.0, hi_open=True)
    r.non_negative("loss_final_weight")
    r.need(not t.loss_final_weight or t.loss_horizon == "full", "loss_final_weight",
           "0 unless train.loss_horizon is 'full'")
    r.non_negative("ce_weight")
    r.non_negative("nll_weight")
    r.non_negative("winner_final_weight")
    r.non_negative("top_mode_weight")
    r.in_range("speed_scale", 1.0, 4.0)
    r.at_least("checkpoint_every", 1)
    r.at_least("seed", 0)
    r.at_least("num_processes", 0)
    r.need(t.process_id >= -1 and (t.num_processes == 0 or t.process_id < t.num_processes), "process_id",
           "-1 (from the environment) or in 0 .. train.num_processes - 1")


def _eval_rules(r: _Rules, e: EvalConfig) -> None:
    r.positive("miss_threshold_m")
    r.positive("iou_box_m")


def _noise_rules(r: _Rules, n: NoiseConfig) -> None:
    r.at_least("copies", 0)
    for key in ("white_sigma_m", "ar_sigma_m"):
        r.non_negative(key)
    r.positive("ar_tau_s")
    r.in_range("p_missing", 0.0, 1.0, hi_open=True)
    r.in_range("short_history", 0.0, 1.0)
    r.in_range("p_off", 0.0, 1.0)
    r.in_range("clean_short_history", 0.0, 1.0)
    r.in_range("standing", 0.0, 1.0)
    r.at_least("seed", 0)


_RULES = {SimConfig: _sim_rules, DataConfig: _data_rules, ModelConfig: _model_rules, TrainConfig: _train_rules,
          EvalConfig: _eval_rules, NoiseConfig: _noise_rules}
_NAMES = {cls: name for name, cls in _SECTIONS.items()}


def validate_section(section):
    """The rules of one section alone (types, ranges, choices, the rules between its own fields); returns it.

    For the readers that take one section (ctxjax.model.make_model, data_prep.load.prepare_raw): the same rules
    and messages as validate, which also checks the rules between sections."""
    cls = type(section)
    if cls not in _RULES:
        raise ConfigError(f"config section must be one of {[c.__name__ for c in _RULES]}, got {cls.__name__}")
    prefix = f"{_NAMES[cls]}."
    _check_types(section, prefix)
    _RULES[cls](_Rules(section, prefix), section)
    return section


def validate(cfg: Config) -> Config:
    """Raise ConfigError naming the field ("config train.lr must be > 0, got 0.0") unless every value of cfg
    has its declared type and a usable value; returns cfg. The one place of the config's rules: called on load
    (and after --set overrides), by the main job and by the Trainer before any work."""
    if not isinstance(cfg, Config):
        raise ConfigError(f"config must be a configs.schema.Config, got {type(cfg).__name__}")
    for name, cls in _SECTIONS.items():
        section = getattr(cfg, name)
        if not isinstance(section, cls):
            raise ConfigError(f"config {name} must be {cls.__name__}, got {type(section).__name__}")
        _check_types(section, f"{name}.")
    _check_types(cfg, "")
    for name in _SECTIONS:
        validate_section(getattr(cfg, name))

    # between sections
    r, d, m = _Rules(cfg, ""), cfg.data, cfg.model
    r.need(m.neighbours <= d.k_neighbours, "model.neighbours", f"in 0 .. data.k_neighbours ({d.k_neighbours})")
    r.need(d.source != "shards" or m.cv_base == "last", "model.cv_base",
           "'last' with data.source 'shards' (a Kalman base is fitted in memory; use data.source 'prepared')")
    r.need(len(cfg.models) > 0 and all(k in MODEL_KINDS for k in cfg.models) and len(set(cfg.models)) == len(cfg.models),
           "models", f"distinct model kinds from {list(MODEL_KINDS)}")
    return cfg


# ----------------------------------------------------------------------------- (de)serialisation and loading


def to_dict(cfg: Config) -> dict:
    return dataclasses.asdict(cfg)


def from_dict(d: dict) -> Config:
    """Inverse of to_dict; lists become tuples, unknown keys are an error; the result is validated."""
    if not isinstance(d, dict):
        raise ConfigError(f"config must be a JSON object of sections, got {type(d).__name__}")
    kwargs = {}
    for name, value in d.items():
        if name in _SECTIONS:
            cls = _SECTIONS[name]
            if not isinstance(value, dict):
                raise ConfigError(f"config section '{name}' must be an object, got {_got(value)}")
            known = [f.name for f in dataclasses.fields(cls)]
            unknown = [k for k in value if k not in known]
            if unknown:
                raise ConfigError(f"unknown field {unknown[0]!r} in section '{name}' ({cls.__name__})")
            kwargs[name] = cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in value.items()})
        elif name == "models":
            if not isinstance(value, list):
                raise ConfigError(f"config models must be a list of model kinds, got {_got(value)}")
            kwargs[name] = tuple(value)
        else:
            raise ConfigError(f"unknown section {name!r} (known: {[*_SECTIONS, 'models']})")
    return validate(Config(**kwargs))


def to_json(cfg: Config) -> str:
    return json.dumps(to_dict(cfg), indent=2, sort_keys=True)


def from_json(text: str) -> Config:
    try:
        d = json.loads(text)
    except ValueError as e:
        raise ConfigError(f"not valid JSON ({e})") from None
    return from_dict(d)


_UNKNOWN_KWARG = re.compile(r"^(?:(\w+)\.)?__init__\(\) got an unexpected keyword argument '(\w+)'")


def _where(e: BaseException, path: Path) -> str:
    """':<line>' of the deepest traceback frame in the config file, or ''."""
    line = ""
    try:
        target = path.resolve()
        for fr in traceback.extract_tb(e.__traceback__):
            if fr.filename and Path(fr.filename).resolve() == target and fr.lineno:
                line = f":{fr.lineno}"
    except (OSError, ValueError):
        pass
    return line


def _describe(e: BaseException, during: str) -> str:
    m = _UNKNOWN_KWARG.match(str(e)) if isinstance(e, TypeError) else None
    if m:
        cls = m.group(1)
        return f"unknown field {m.group(2)!r}" + (f" in {cls}" if cls else "")
    text = " ".join(str(e).split())
    return f"{during} raised {type(e).__name__}" + (f": {text}" if text else "")


def load(path: str | Path, overrides=()) -> Config:
    """Load and validate a config: a Python file defining get_config(), or a config.json; then apply the
    "SECTION.FIELD=VALUE" overrides (--set, apply_overrides) and validate again.

    Every problem (file missing or unreadable, syntax error, get_config() raising, an unknown field, a wrong
    type or value) raises ConfigError (FileNotFoundError for a missing file) with one line naming the file;
    a bad override, one line naming the field and the --set item."""
    cfg = _load_file(Path(path))
    return apply_overrides(cfg, overrides) if overrides else cfg


def _load_file(path: Path) -> Config:
    """load without overrides: the file's config, validated."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: config file not found")
    if path.suffix == ".json":
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as e:
            raise ConfigError(f"{path}: cannot read the config ({type(e).__name__}: {e})") from None
        try:
            return from_json(text)
        except ConfigError as e:
            raise ConfigError(f"{path}: {e}") from None
    if path.suffix != ".py":
        raise ConfigError(f"{path}: a config is a Python file (.py) defining get_config(), or a config.json")
    try:
        spec = importlib.util.spec_from_file_location(f"_ctxjax_config_{path.stem}", path)
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
    except SyntaxError as e:
        where = f":{e.lineno}" if e.lineno else ""
        if e.filename and Path(e.filename).resolve() != path.resolve():
            raise ConfigError(f"{path}: syntax error in {e.filename}{where}: {e.msg}") from None
        raise ConfigError(f"{path}{where}: syntax error: {e.msg}") from None
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the config ({type(e).__name__}: {e.strerror or e})") from None
    except Exception as e:  # whatever the file's own code raises while it is imported
        raise ConfigError(f"{path}{_where(e, path)}: {_describe(e, 'loading the file')}") from None
    get_config = getattr(module, "get_config", None)
    if not callable(get_config):
        raise ConfigError(f"{path}: a config file must define get_config()")
    try:
        cfg = get_config()
    except Exception as e:
        raise ConfigError(f"{path}{_where(e, path)}: {_describe(e, 'get_config()')}") from None
    if not isinstance(cfg, Config):
        raise ConfigError(f"{path}: get_config() must return configs.schema.Config, got {type(cfg).__name__}")
    try:
        return validate(cfg)
    except ConfigError as e:
        raise ConfigError(f"{path}: {e}") from None


# ----------------------------------------------------------------------------- command-line overrides (--set)

SET_HELP = ("override config fields after loading, each SECTION.FIELD=VALUE (FIELD=VALUE for models), e.g. "
            "--set train.seed=1 model.neighbours=4 model.dense_hidden=64,64 model.ctx_clip=None "
            "data.options.fold=hotel; the value is read as the field's type (bool: true/false; tuple: "
            "comma-separated, brackets optional; Optional: None; dict: JSON), and the result is validated")

_TRUE, _FALSE, _NONE = ("true", "yes", "on", "1"), ("false", "no", "off", "0"), ("none", "null")


def _unquote(text: str) -> str:
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    return text


def _literal(text: str):
    """A dict entry's value: JSON or a Python literal when it reads as one, else the text itself."""
    for parse in (json.loads, ast.literal_eval):
        try:
            return parse(text)
        except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError):
            pass
    return _unquote(text)


def _parse(text: str, tp, name: str):
    """text as a value of the type hint tp; ConfigError naming the field when it is not one."""
    text = text.strip()

    def bad(what):
        return ConfigError(f"config {name} must be {what}, got {text!r}")

    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is typing.Union:  # Optional[X]
        if type(None) in args and text.lower() in _NONE:
            return None
        rest = [a for a in args if a is not type(None)]
        if len(rest) == 1:
            try:
                return _parse(text, rest[0], name)
            except ConfigError:
                raise bad(_type_name(tp)) from None
        raise bad(_type_name(tp))
    if origin is tuple:
        inner = text[1:-1] if text[:1] + text[-1:] in ("()", "[]") else text
        items = [s.strip() for s in inner.split(",")]
        if items and not items[-1]:  # "64," and "" (the empty tuple)
            items = items[:-1]
        if len(args) == 2 and args[1] is Ellipsis:
            types = [args[0]] * len(items)
        else:
            if len(items) != len(args):
                raise bad(f"{_type_name(tp)} (comma-separated)")
            types = list(args)
        try:
            return tuple(_parse(s, t, name) for s, t in zip(items, types))
        except ConfigError:
            raise bad(f"{_type_name(tp)} (comma-separated)") from None
    if origin is dict:
        value = _literal(text)
        if not isinstance(value, dict):
            raise bad("a dict (JSON, e.g. {\"fold\": \"eth\"})")
        return value
    if tp is bool:
        if text.lower() in _TRUE:
            return True
        if text.lower() in _FALSE:
            return False
        raise bad("bool (true or false)")
    if tp is int:
        try:
            return int(text)
        except ValueError:
            raise bad("int") from None
    if tp is float:
        try:
            return float(text)
        except ValueError:
            raise bad("float") from None
    if tp is str:
        return _unquote(text)
    raise bad(_type_name(tp))


def _field_names(cls) -> list:
    return [f.name for f in dataclasses.fields(cls)]


def _override(cfg: Config, item: str) -> Config:
    key, eq, text = item.partition("=")
    key = key.strip()
    if not eq or not key:
        raise ConfigError(f"--set {item!r}: expected SECTION.FIELD=VALUE, e.g. train.seed=1")
    parts = key.split(".")
    if parts[0] not in _SECTIONS:
        if len(parts) == 1 and parts[0] in _field_names(Config):
            return dataclasses.replace(cfg, **{key: _parse(text, typing.get_type_hints(Config)[key], key)})
        raise ConfigError(f"--set {item}: unknown section {parts[0]!r} (known: {[*_SECTIONS, 'models']})")
    section_name, section = parts[0], getattr(cfg, parts[0])
    cls = type(section)
    if len(parts) < 2 or parts[1] not in _field_names(cls):
        what = f"unknown field {parts[1]!r}" if len(parts) > 1 else "no field named"
        raise ConfigError(f"--set {item}: {what} in section '{section_name}' ({cls.__name__}; fields: "
                          f"{', '.join(_field_names(cls))})")
    field_name, tp = parts[1], typing.get_type_hints(cls)[parts[1]]
    if len(parts) == 2:
        value = _parse(text, tp, key)
    elif typing.get_origin(tp) is dict:  # data.options.fold=hotel: one entry of a dict field
        value = {**getattr(section, field_name), ".".join(parts[2:]): _literal(text.strip())}
    else:
        raise ConfigError(f"--set {item}: {section_name}.{field_name} is {_type_name(tp)}, it has no entry "
                          f"{'.'.join(parts[2:])!r}")
    return dataclasses.replace(cfg, **{section_name: dataclasses.replace(section, **{field_name: value})})


def apply_overrides(cfg: Config, overrides=()) -> Config:
    """cfg with every "SECTION.FIELD=VALUE" of overrides applied in order (a later one wins), validated.

    The value is read as the field's declared type: int, float, str (quotes optional), bool (true/false,
    yes/no, 1/0), a tuple (comma-separated, brackets optional: "64,64" or "(64, 64)"; "" or "()" is empty),
    Optional (None/null), a dict (JSON or a Python literal); "data.options.KEY=VALUE" sets one entry of
    data.options (JSON if it reads as one, else the text). An unknown section or field, a value that is not
    of the field's type, or a result that validate refuses: ConfigError, one line naming the field."""
    overrides = list(overrides or ())
    if not overrides:
        return validate(cfg)
    for item in overrides:
        try:
            cfg = _override(cfg, str(item))
        except ConfigError as e:
            if str(e).startswith("--set"):
                raise
            raise ConfigError(f"{e} (--set {item})") from None
        except TypeError as e:  # dataclasses.replace of a field that is not init (none today)
            raise ConfigError(f"--set {item}: {e}") from None
    try:
        return validate(cfg)
    except ConfigError as e:
        raise ConfigError(f"{e} (after --set {' '.join(map(str, overrides))})") from None


def add_set_argument(parser) -> None:
    """Add --set SECTION.FIELD=VALUE ... to an argparse parser (args.set: a list of str, [] when not given);
    the same option and help text on every command that takes a --config; apply with load(path, args.set)."""
    parser.add_argument("--set", nargs="+", action="extend", default=[], metavar="SECTION.FIELD=VALUE", help=SET_HELP)
