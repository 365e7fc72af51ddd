"""Perception noise: what a robot's people tracker does to the observed part of a trajectory.

One definition, used by training (noise augmentation, configs.schema.NoiseConfig) and by
`python -m eval.robustness` (the perturbation grid). A perturbation touches the OBSERVED part of a
window only; futures (targets, scores) always come from the clean tracks. Two stages:

1. Positions, on a scene's time grid (F frames, A agents), before the context features and the
   neighbours are computed, so that everything the network sees (its own history, the DBSCAN
   clustering of everyone in view, the neighbours) is perturbed as on the robot:
     - white noise: i.i.d. N(0, white_sigma_m^2) per axis and frame;
     - temporally correlated noise: per agent and axis a stationary AR(1) process
       e_f = phi e_{f-1} + sqrt(1 - phi^2) sigma w_f, phi = exp(-dt / ar_tau_s), e_0 ~ N(0, sigma^2)
       (stationary std ar_sigma_m, correlation time ar_tau_s);
   both add up where both are set.
2. The window's own history, after the windows are cut (the clustering still counts everyone, as
   the tracker's other tracks are unaffected):
     - missed detections: each observed step except the present one is missing with probability
       p_missing (a hole, masked), and so is the step before the window with the same probability;
     - short histories: only the last `history` observed steps (2 .. T_obs) are kept.
   A step whose previous step is missing has no backward displacement: its own-motion features (dx, dy,
   speed, heading; export.robot.features columns 0-4) become 0, exactly as export.robot.features.grid_features gives
   after a hole on the grid. The present step is always kept (a tracker that reports a track reports a
   position for it).

Beside the perception noise, training can add a standing replica of every scene (standing_replica,
configs.schema.NoiseConfig.standing): some of its people stand still there, perturbed like a replica. That is not
a tracker error but a scene the recordings hold too rarely: people who stand or sit in view of the robot.

Randomness: every function takes a numpy Generator; `Perturbation.for_scene(seed, *keys)` derives one
stream per (seed, replica, scene, ...) so that results do not depend on processing order.
The tracker-stream version for the online predictor (15 Hz, jitter, dropouts, id switches) is
data_prep/noise_stream.py.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OWN_MOTION = slice(0, 5)  # export.robot.features columns dx, dy, speed, cos_heading, sin_heading


@dataclass(frozen=True)
class Level:
    """One perturbation level (every field off by default)."""

    white_sigma_m: float = 0.0  # white position noise, per axis [m]
    ar_sigma_m: float = 0.0  # stationary std of the AR(1) position noise, per axis [m]
    ar_tau_s: float = 1.0  # AR(1) correlation time [s]
    p_missing: float = 0.0  # probability that an observed step (not the present one) is missing
    history: int = 0  # observed steps kept (2 .. T_obs); 0: all

    def is_clean(self) -> bool:
        return self == Level()


def check_level(level: Level, t_obs: int | None = None) -> None:
    """ValueError naming the field unless the level is physically meaningful."""
    for name in ("white_sigma_m", "ar_sigma_m"):
        v = getattr(level, name)
        if not (np.isfinite(v) and v >= 0):
            raise ValueError(f"noise: {name} must be a finite value >= 0, got {v}")
    if not (np.isfinite(level.ar_tau_s) and level.ar_tau_s > 0):
        raise ValueError(f"noise: ar_tau_s must be > 0, got {level.ar_tau_s}")
    if not 0 <= level.p_missing < 1:
        raise ValueError(f"noise: p_missing must be in [0, 1), got {level.p_missing}")
    if level.history and (level.history < 2 or (t_obs is not None and level.history > t_obs)):
        raise ValueError(f"noise: history must be 0 (all) or 2 .. T_obs, got {level.history}")


def position_noise(shape_FxA, rate_hz: float, level: Level, rng: np.random.Generator) -> np.ndarray:
    """(F, A, 2) float64 additive position noise of stage 1 (white + AR(1) along the frames)."""
    f, a = shape_FxA
    out = np.zeros((f, a, 2))
    if level.white_sigma_m > 0:
        out += rng.normal(0.0, level.white_sigma_m, (f, a, 2))
    if level.ar_sigma_m > 0 and f > 0:
        phi = float(np.exp(-1.0 / (rate_hz * level.ar_tau_s)))
        w = rng.normal(0.0, 1.0, (f, a, 2))
        e = np.empty((f, a, 2))
        e[0] = level.ar_sigma_m * w[0]
        innov = level.ar_sigma_m * np.sqrt(1.0 - phi * phi)
        for i in range(1, f):
            e[i] = phi * e[i - 1] + innov * w[i]
        out += e
    return out


def perturb_positions(xy, mask, rate_hz: float, level: Level, rng: np.random.Generator) -> np.ndarray:
    """xy (F, A, 2) (NaN where absent) plus stage-1 noise where mask is True; absent entries unchanged."""
    xy = np.asarray(xy, np.float64)
    if level.white_sigma_m <= 0 and level.ar_sigma_m <= 0:
        return xy
    noise = position_noise(mask.shape, rate_hz, level, rng)
    return np.where(np.asarray(mask, bool)[..., None], xy + noise, xy)


def history_mask(obs_mask, level: Level, rng: np.random.Generator, history=None):
    """(new obs_mask (N, T), prev_missing (N,)) of stage 2: missed detections and a short history.

    history: per-window observed steps kept ((N,) ints, 0 = all) overriding level.history. The present
    step stays True. prev_missing: the step before the window is missing (own-motion at step 0 -> 0)."""
    m = np.array(obs_mask, bool, copy=True)
    n, t = m.shape
    prev_missing = np.zeros(n, bool)
    if level.p_missing > 0:
        drop = rng.random((n, t)) < level.p_missing
        drop[:, -1] = False
        m &= ~drop
        prev_missing = rng.random(n) < level.p_missing
    keep = np.full(n, level.history, np.int64) if history is None else np.asarray(history, np.int64)
    cut = keep > 0
    if cut.any():
        steps = np.arange(t)[None, :]
        m &= ~(cut[:, None] & (steps < (t - keep)[:, None]))
        prev_missing |= cut & (keep < t)
    return m, prev_missing


def apply_history(w: dict, new_mask, prev_missing) -> dict:
    """Windows (prepare.scene_windows' dict) with obs_mask replaced by new_mask (a subset of it):
    removed steps zeroed, own-motion features zeroed where the previous step is now missing."""
    old = w["obs_mask"]
    new_mask = np.asarray(new_mask, bool) & old
    prev = np.concatenate([~np.asarray(prev_missing, bool)[:, None], new_mask[:, :-1]], axis=1)  # previous step kept
    ctx = np.array(w["ctx"], copy=True)
    lost_prev = new_mask & ~prev
    ctx[..., OWN_MOTION] = np.where(lost_prev[..., None], 0.0, ctx[..., OWN_MOTION])
    ctx = np.where(new_mask[..., None], ctx, 0.0).astype(np.float32)
    obs_xy = np.where(new_mask[..., None], w["obs_xy"], 0.0).astype(np.float32)
    return dict(w, obs_mask=new_mask, obs_xy=obs_xy, ctx=ctx)


class Perturbation:
    """A level with its random stream: `positions()` before the features, `windows()` after."""

    def __init__(self, level: Level, rng: np.random.Generator, short_history: float = 0.0):
        self.level = level
        self.rng = rng
        self.short_history = float(short_history)  # fraction of windows cut to 2 .. T_obs-1 steps (augmentation)

    @classmethod
    def for_scene(cls, level: Level, seed: int, *keys: int, short_history: float = 0.0) -> "Perturbation":
        return cls(level, np.random.default_rng([int(seed), *[int(k) for k in keys]]), short_history)

    def positions(self, xy, mask, rate_hz: float):
        return perturb_positions(xy, mask, rate_hz, self.level, self.rng)

    def windows(self, w: dict) -> dict:
        n, t = w["obs_mask"].shape
        history = None
        if self.short_history > 0 and n:
            cut = self.rng.random(n) < self.short_history
            history = np.where(cut, self.rng.integers(2, max(t, 3), n), self.level.history)
        if self.level.p_missing <= 0 and not self.level.history and history is None:
            return w
        new_mask, prev_missing = history_mask(w["obs_mask"], self.level, self.rng, history)
        return apply_history(w, new_mask, prev_missing)


def sample_level(noise_cfg, rng: np.random.Generator) -> Level:
    """A random augmentation level under configs.schema.NoiseConfig's maxima (uniform in each), each of
    the three noises switched off with probability noise_cfg.p_off."""
    white, ar, p = (float(rng.uniform(0, m)) for m in (noise_cfg.white_sigma_m, noise_cfg.ar_sigma_m,
                                                        noise_cfg.p_missing))
    if noise_cfg.p_off > 0:  # drawn after the levels, so that p_off = 0 keeps the streams of earlier configs
        off = rng.random(3) < noise_cfg.p_off
        white, ar, p = (0.0 if o else v for o, v in zip(off, (white, ar, p)))
    return Level(white_sigma_m=white, ar_sigma_m=ar, ar_tau_s=float(noise_cfg.ar_tau_s), p_missing=p)


def augmentation(noise_cfg, replica: int, scene: int) -> Perturbation:
    """The perturbation of replica r (1..copies) of scene s: its own stream and a level drawn from it."""
    rng = np.random.default_rng([int(noise_cfg.seed), int(replica), int(scene)])
    return Perturbation(sample_level(noise_cfg, rng), rng, noise_cfg.short_history)


def clean_copy(noise_cfg, scene: int):
    """The perturbation of the clean copy of scene s: None (the windows as they are) unless
    noise_cfg.clean_short_history > 0, then only that fraction of its windows cut to short histories."""
    if noise_cfg.clean_short_history <= 0:
        return None
    rng = np.random.default_rng([int(noise_cfg.seed), 0, int(scene)])  # replica 0: the clean copy's own stream
    return Perturbation(Level(), rng, noise_cfg.clean_short_history)


def standing_replica(noise_cfg, scene: int):
    """(pick, Perturbation) of the standing replica of scene s (configs.schema.NoiseConfig.standing), None when
    off: pick, the stream that chooses the standing people (data_prep.prepare.standing_rows), and a perturbation
    whose level and short histories are drawn as for a perturbed replica, on a stream of its own (replica
    copies + 1), so that the two do not depend on each other."""
    if noise_cfg is None or noise_cfg.standing <= 0 or not noise_cfg.copies:
        return None
    key = [int(noise_cfg.seed), int(noise_cfg.copies) + 1, int(scene)]
    rng = np.random.default_rng(key)
    return np.random.default_rng(key + [1]), Perturbation(sample_level(noise_cfg, rng), rng, noise_cfg.short_history)


def describe(level: Level) -> str:
    """A short name for tables and plots."""
    if level.is_clean():
        return "clean"
    parts = []
    if level.white_sigma_m:
        parts.append(f"white {level.white_sigma_m:g} m")
    if level.ar_sigma_m:
        parts.append(f"AR(1) {level.ar_sigma_m:g} m / {level.ar_tau_s:g} s")
    if level.p_missing:
        parts.append(f"missing p={level.p_missing:g}")
    if level.history:
        parts.append(f"history {level.history}")
    return ", ".join(parts)



def perturb_own(w: dict, level: Level, rate_hz: float, rng: np.random.Generator) -> dict:
    """Both stages on the windows' own observed positions only (each window its own short grid; the
    context features and neighbours are not recomputed): enough for a per-agent filter such as the
    Kalman baseline, which sees nothing else. The model's inputs need the scene: Perturbation."""
    obs_xy = np.asarray(w["obs_xy"], np.float64)
    m = np.asarray(w["obs_mask"], bool)
    noise = position_noise(m.T.shape, rate_hz, level, rng).transpose(1, 0, 2)  # (T, N) grid -> (N, T, 2)
    out = dict(w, obs_xy=np.where(m[..., None], obs_xy + noise, 0.0).astype(np.float32))
    if level.p_missing > 0 or level.history:
        new_mask, prev_missing = history_mask(m, level, rng)
        out = apply_history(out, new_mask, prev_missing)
    return out
