"""The one config object: frozen dataclasses, never mutated after start."""
from __future__ import annotations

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
    # with cv_base "adaptive": the LSTM reads the filter bank's track (filtered positions and velocities) instead
    # of the raw positions and displacements, and the heading frame follows the filtered velocity, so tracker
    # jitter is not differentiated into the inputs; context features and neighbours stay raw
    smooth_inputs: bool = False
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
    # steps between checkpoints (and at every epoch end); a save takes ~0.4 s here, so 1000 steps (~20 s of
    # training) costs ~2 % and a killed run loses at most that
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
    # fraction of the clean copy's windows (train and val, with copies > 0) cut to 2 .. T_obs-1 observed steps,
    # positions untouched: a tracker's fresh tracks are short and often clean, and short histories seen
    # only with noise teach the network to distrust every short history
    clean_short_history: float = 0.0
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

# the string choices of the config (ctxjax/model.py, ctxjax/train.py, data_prep/load.py check them again where used)
MODEL_KINDS = ("context", "free")
CV_BASES = ("last", "kalman", "mix", "adaptive")  # export.runtime.CV_BASES (not imported: config stays light)
# data.source: the main job's own sources and data_prep.formats' NAMEs (tests/test_bad_input_audit.py checks both)
DATA_SOURCES = ("sim", "prepared", "shards", "tracks_csv", "multi",
                "eth_ucy", "thor", "magni", "trajnetpp", "generic", "jrdb", "atc", "mcap")
# what export.runtime.Model.load accepts (its MAX_STEPS, MAX_RATE_HZ, MAX_NEIGHBOURS, MAX_LAYERS): a config beyond
# them would train a model the robot's runtime refuses, so it is refused on load
MAX_STEPS = 10000
MAX_RATE_HZ = 1000.0
MAX_NEIGHBOURS = 1000
MAX_LAYERS = 100
CHOICES = {
    "data.test_windows": ("train", "standard"),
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


def validate(cfg: Config) -> Config:
    """Raise ConfigError naming the field ("config train.lr must be > 0, got 0.0") unless every value of cfg
    has its declared type and a usable value; returns cfg. Called on load and by the main job before any work."""
    if not isinstance(cfg, Config):
        raise ConfigError(f"config must be a configs.schema.Config, got {type(cfg).__name__}")
    for name, cls in _SECTIONS.items():
        section = getattr(cfg, name)
        if not isinstance(section, cls):
            raise ConfigError(f"config {name} must be {cls.__name__}, got {type(section).__name__}")
        _check_types(section, f"{name}.")
    _check_types(cfg, "")

    def need(ok, field_name, what):
        if not ok:
            sec, _, key = field_name.partition(".")
            value = getattr(getattr(cfg, sec), key) if key else getattr(cfg, sec)
            raise ConfigError(f"config {field_name} must be {what}, got {value!r}")

    def positive(field_name):  # finite and > 0
        sec, key = field_name.split(".")
        v = getattr(getattr(cfg, sec), key)
        need(_finite(v) and v > 0, field_name, "> 0" if _finite(v) else "finite and > 0")

    def at_least(field_name, lo):
        sec, key = field_name.split(".")
        need(getattr(getattr(cfg, sec), key) >= lo, field_name, f">= {lo}")

    def in_range(field_name, lo, hi, hi_open=False):
        sec, key = field_name.split(".")
        v = getattr(getattr(cfg, sec), key)
        need(_finite(v) and lo <= v and (v < hi if hi_open else v <= hi), field_name,
             f"in [{lo}, {hi}{')' if hi_open else ']'}")

    for field_name, choices in CHOICES.items():
        sec, key = field_name.split(".")
        need(getattr(getattr(cfg, sec), key) in choices, field_name, f"one of {list(choices)}")

    d, m, t, n = cfg.data, cfg.model, cfg.train, cfg.noise
    at_least("sim.n_scenes", 1)
    for key in ("duration_s", "rate_hz", "sim_dt_s", "area_m"):
        positive(f"sim.{key}")
    at_least("sim.n_people", 1)
    at_least("sim.seed", 0)

    need(d.source in DATA_SOURCES, "data.source", f"one of {list(DATA_SOURCES)}")
    positive("data.rate_hz")
    need(d.rate_hz <= MAX_RATE_HZ, "data.rate_hz", f"at most {MAX_RATE_HZ:g} Hz (what the runtime loads)")
    need(d.max_gap_s > 0, "data.max_gap_s", "> 0")
    for key in ("t_obs", "t_pred"):
        at_least(f"data.{key}", 1)
        need(getattr(d, key) <= MAX_STEPS, f"data.{key}", f"at most {MAX_STEPS} steps (what the runtime loads)")
    need(2 <= d.min_obs <= d.t_obs, "data.min_obs", f"in 2 .. data.t_obs ({d.t_obs})")
    at_least("data.stride", 1)
    need(all(_finite(x) and x > 0 for x in d.split), "data.split", "three fractions > 0 (train, val, test)")
    need(abs(sum(d.split) - 1.0) <= 1e-6, "data.split", "fractions that add up to 1")
    positive("data.dbscan_eps")
    at_least("data.dbscan_min_samples", 1)
    need(_finite(d.cluster_vel_weight_s) and d.cluster_vel_weight_s >= 0, "data.cluster_vel_weight_s", ">= 0")
    in_range("data.k_neighbours", 0, MAX_NEIGHBOURS)
    at_least("data.seed", 0)

    for key in ("lstm_hidden", "lstm_layers", "ctx_hidden", "nbr_hidden", "decoder_hidden", "ensemble"):
        at_least(f"model.{key}", 1)
    in_range("model.dropout", 0.0, 1.0, hi_open=True)
    need(m.ctx_clip is None or (_finite(m.ctx_clip) and m.ctx_clip > 0), "model.ctx_clip", "None or > 0")
    need(all(h >= 1 for h in m.dense_hidden), "model.dense_hidden", "layer sizes >= 1")
    need(m.lstm_layers <= MAX_LAYERS and len(m.dense_hidden) <= MAX_LAYERS, "model.lstm_layers" if
         m.lstm_layers > MAX_LAYERS else "model.dense_hidden", f"at most {MAX_LAYERS} layers (what the runtime loads)")
    need(0 <= m.neighbours <= d.k_neighbours, "model.neighbours", f"in 0 .. data.k_neighbours ({d.k_neighbours})")

    positive("train.lr")
    in_range("train.lr_final", 0.0, 1.0)
    at_least("train.batch_size", 1)
    at_least("train.epochs", 1)
    in_range("train.ema_decay", 0.0, 1.0, hi_open=True)
    need(_finite(t.loss_final_weight) and t.loss_final_weight >= 0, "train.loss_final_weight", ">= 0")
    need(not t.loss_final_weight or t.loss_horizon == "full", "train.loss_final_weight",
         "0 unless train.loss_horizon is 'full'")
    need(_finite(t.ce_weight) and t.ce_weight >= 0, "train.ce_weight", ">= 0")
    at_least("train.checkpoint_every", 1)
    at_least("train.seed", 0)
    at_least("train.num_processes", 0)
    need(t.process_id >= -1 and (t.num_processes == 0 or t.process_id < t.num_processes), "train.process_id",
         "-1 (from the environment) or in 0 .. train.num_processes - 1")

    positive("eval.miss_threshold_m")
    positive("eval.iou_box_m")

    at_least("noise.copies", 0)
    for key in ("white_sigma_m", "ar_sigma_m"):
        need(_finite(getattr(n, key)) and getattr(n, key) >= 0, f"noise.{key}", ">= 0")
    positive("noise.ar_tau_s")
    in_range("noise.p_missing", 0.0, 1.0, hi_open=True)
    in_range("noise.short_history", 0.0, 1.0)
    in_range("noise.p_off", 0.0, 1.0)
    at_least("noise.seed", 0)

    need(len(cfg.models) > 0 and all(k in MODEL_KINDS for k in cfg.models) and len(set(cfg.models)) == len(cfg.models),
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


def load(path: str | Path) -> Config:
    """Load and validate a config: a Python file defining get_config(), or a config.json.

    Every problem (file missing or unreadable, syntax error, get_config() raising, an unknown field, a wrong
    type or value) raises ConfigError (FileNotFoundError for a missing file) with one line naming the file."""
    path = Path(path)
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
