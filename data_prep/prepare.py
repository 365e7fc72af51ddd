"""Raw-track table -> per-scene time grid -> context features -> agent-windows -> splits on disk."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from ctxjax.config import DataConfig
from data_prep import noise, tensors
from data_prep.tracks import TrackFileError, validate_tracks
from export import features, runtime

SPLITS = ("train", "val", "test")
KINDS = ("chaotic", "mixed", "structured")  # true scene kinds of simulated data, same order as the classes


def scene_grid(df: pd.DataFrame, rate_hz: float, source: str):
    """One scene's tracks on the common grid: (xy (F, A, 2) with NaN where absent, mask (F, A), ids (A,), times (F,))."""
    try:
        return runtime.grid_from_tracks(
            df["t"].to_numpy(), df["id"].to_numpy(), df["x"].to_numpy(), df["y"].to_numpy(), rate_hz,
            source=f"{source}: scene {df['scene'].iloc[0]}",
        )
    except ValueError as e:
        raise TrackFileError(str(e)) from None


def scene_windows(xy, mask, ids, times, cfg: DataConfig, frame_lo: int = 0, frame_hi: int | None = None,
                  perturb=None):
    """All agent-windows of one scene whose frames lie in [frame_lo, frame_hi).

    A window starting at frame s observes frames s .. s+T_obs-1 and predicts the next T_pred.
    An agent enters a window if it is present at the present frame s+T_obs-1, has at least
    cfg.min_obs observed steps and at least one known future step (on the clean tracks).
    perturb (data_prep.noise.Perturbation): observed positions, context features and neighbours come
    from the perturbed grid and then lose steps of their history; futures and labels stay clean.
    """
    n_frames = xy.shape[0]
    frame_hi = n_frames if frame_hi is None else frame_hi
    t_obs, t_pred = cfg.t_obs, cfg.t_pred
    dt = 1.0 / cfg.rate_hz
    clus = dict(eps=cfg.dbscan_eps, min_samples=cfg.dbscan_min_samples, vel_weight_s=cfg.cluster_vel_weight_s)
    oxy = xy if perturb is None else perturb.positions(xy, mask, cfg.rate_hz)  # what the tracker reports
    feats = features.grid_features(oxy, mask, dt, **clus)  # (F, A, n_features)
    score_sum, score_n = features.structure_scores(xy, mask, dt, **clus)  # (F,), (F,): the label, a target
    starts = np.arange(frame_lo, frame_hi - (t_obs + t_pred) + 1, max(cfg.stride, 1))
    empty = _empty_windows(t_obs, t_pred, feats.shape[-1], cfg.k_neighbours)
    if starts.size == 0:
        return empty
    obs_f = starts[:, None] + np.arange(t_obs)  # (S, T_obs)
    fut_f = starts[:, None] + t_obs + np.arange(t_pred)  # (S, T_pred)
    obs_m = mask[obs_f]  # (S, T_obs, A)
    fut_m = mask[fut_f]  # (S, T_pred, A)
    keep = obs_m[:, -1] & (obs_m.sum(1) >= cfg.min_obs) & fut_m.any(1)  # (S, A)
    s_idx, a_idx = np.nonzero(keep)
    if s_idx.size == 0:
        return empty
    # window label: structure score of everyone present over the future frames
    csum = np.concatenate([[0.0], np.cumsum(score_sum)])
    cn = np.concatenate([[0], np.cumsum(score_n)])
    lo, hi = starts + t_obs, starts + t_obs + t_pred
    n_people = cn[hi] - cn[lo]
    score = np.where(n_people > 0, (csum[hi] - csum[lo]) / np.maximum(n_people, 1), 0.0)
    label = np.where(n_people > 0, features.context_class(score), -1)
    o = obs_f[s_idx]  # (N, T_obs)
    p = fut_f[s_idx]
    a = a_idx[:, None]
    nbr, nbr_mask = window_neighbours(oxy, mask, feats, o[:, -1], a_idx, cfg.k_neighbours)
    w = {
        "obs_xy": np.nan_to_num(oxy[o, a]).astype(np.float32),
        "obs_mask": mask[o, a],
        "ctx": feats[o, a].astype(np.float32),
        "fut_xy": np.nan_to_num(xy[p, a]).astype(np.float32),
        "fut_mask": mask[p, a],
        "nbr": nbr,
        "nbr_mask": nbr_mask,
        "label": label[s_idx].astype(np.int32),
        "label_score": score[s_idx].astype(np.float32),
        "agent_id": ids[a_idx].astype(np.int64),
        "t_last": times[starts[s_idx] + t_obs - 1].astype(np.float64),
    }
    return w if perturb is None else perturb.windows(w)


def window_neighbours(xy, mask, feats, frame_N, agent_N, k):
    """(nbr (N, k, 4) float32, nbr_mask (N, k)) of agent_N at grid frame frame_N: export.runtime.neighbours
    on each frame, with the frame's backward displacements (feats' dx, dy) -- what the robot computes."""
    n = frame_N.shape[0]
    nbr = np.zeros((n, k, 4), np.float32)
    nbr_mask = np.zeros((n, k), bool)
    if n == 0 or k == 0:
        return nbr, nbr_mask
    order = np.argsort(frame_N, kind="stable")
    frames, starts = np.unique(frame_N[order], return_index=True)
    for f, rows in zip(frames, np.split(order, starts[1:])):
        v, vm = runtime.neighbours(np.nan_to_num(xy[f]), mask[f], feats[f, :, 0:2], agent_N[rows], k)
        nbr[rows], nbr_mask[rows] = v, vm
    return nbr, nbr_mask


def _empty_windows(t_obs, t_pred, n_feat, k=0):
    return {
        "obs_xy": np.zeros((0, t_obs, 2), np.float32),
        "obs_mask": np.zeros((0, t_obs), bool),
        "ctx": np.zeros((0, t_obs, n_feat), np.float32),
        "fut_xy": np.zeros((0, t_pred, 2), np.float32),
        "fut_mask": np.zeros((0, t_pred), bool),
        "nbr": np.zeros((0, k, 4), np.float32),
        "nbr_mask": np.zeros((0, k), bool),
        "label": np.zeros((0,), np.int32),
        "label_score": np.zeros((0,), np.float32),
        "agent_id": np.zeros((0,), np.int64),
        "t_last": np.zeros((0,), np.float64),
    }


def split_scenes(scenes, kinds: dict, fractions, seed: int) -> dict:
    """Scene -> split, stratified by true kind (one group when kinds are unknown); seeded."""
    rng = np.random.default_rng(seed)
    groups = {}
    for s in sorted(scenes):
        groups.setdefault(kinds.get(s, "unknown"), []).append(s)
    out = {}
    for _, members in sorted(groups.items()):
        members = [members[i] for i in rng.permutation(len(members))]
        n = len(members)
        n_val = int(round(n * fractions[1]))
        n_test = int(round(n * fractions[2]))
        n_train = n - n_val - n_test
        for i, s in enumerate(members):
            out[s] = "train" if i < n_train else ("val" if i < n_train + n_val else "test")
    return out


def split_meta(cfg: DataConfig, source: str, split: str, scenes, split_by: str) -> dict:
    """The metadata of one prepared split."""
    return {
        "rate_hz": cfg.rate_hz,
        "t_obs": cfg.t_obs,
        "t_pred": cfg.t_pred,
        "k_neighbours": cfg.k_neighbours,
        "feature_names": list(features.FEATURE_NAMES),
        "context_classes": list(features.CONTEXT_CLASSES),
        "kinds": list(KINDS),
        "scenes": list(scenes),
        "source": source,
        "split": split,
        "split_by": split_by,
        "window_mode": "train",
        "prep": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
    }


def with_noise_meta(splits: dict, noise_cfg) -> dict:
    """Record the augmentation (ctxjax.config.NoiseConfig) in every split's metadata."""
    if noise_cfg is None or not noise_cfg.copies:
        return splits
    info = dict(vars(noise_cfg), splits=list(AUGMENTED_SPLITS))
    return {s: (a, dict(m, noise_augmentation=info)) for s, (a, m) in splits.items()}


def _concat(parts: list, cfg: DataConfig, source: str, split: str) -> dict:
    if not parts:
        raise TrackFileError(f"{source}: split '{split}' has no scenes")
    arrays = {k: np.concatenate([w[k] for w in parts]) for k in parts[0]}
    if arrays["label"].shape[0] == 0:
        raise TrackFileError(
            f"{source}: split '{split}' has no agent-window of {cfg.t_obs}+{cfg.t_pred} steps at {cfg.rate_hz} Hz"
        )
    return arrays


AUGMENTED_SPLITS = ("train", "val")  # the splits noise augmentation adds perturbed replicas to


def augment_replicas(noise_cfg):
    """replicas(split, scene) for _scene_blocks: the clean windows (in train and val with
    noise_cfg.clean_short_history of them cut short, data_prep.noise.clean_copy), plus noise_cfg.copies
    perturbed replicas (data_prep.noise.augmentation) in the train and val splits; None when augmentation
    is off."""
    copies = noise_cfg.copies if noise_cfg is not None else 0
    if not copies:
        return None

    def replicas(split, scene):
        if split not in AUGMENTED_SPLITS:
            return [None]
        return [noise.clean_copy(noise_cfg, scene)] + [noise.augmentation(noise_cfg, r, scene)
                                                        for r in range(1, copies + 1)]

    return replicas


def _scene_blocks(tracks, cfg, source, progress, blocks_of, replicas=None, scene_offset: int = 0, only=None):
    """Windows of every scene: {split: [window dicts]}; blocks_of(name, n_frames) -> [(split, lo, hi)].

    replicas(split, scene_offset + scene index) -> [Perturbation or None, ...]: one set of windows per
    entry (None: clean); default: the clean windows once. only: the splits to build (default all)."""
    parts = {s: [] for s in SPLITS}
    scenes = sorted(tracks["scene"].unique())
    groups = tracks.groupby("scene", sort=True)
    for si, (name, df) in enumerate(tqdm(groups, total=len(scenes), desc="prepare", unit="scene", disable=not progress,
                                         leave=False)):
        blocks = [b for b in blocks_of(name, None) if only is None or b[0] in only]
        if not blocks:
            continue
        xy, mask, ids, times = scene_grid(df, cfg.rate_hz, source)
        for split, lo, hi in blocks_of(name, xy.shape[0]):
            if only is not None and split not in only:
                continue
            for perturb in ([None] if replicas is None else replicas(split, scene_offset + si)):
                w = scene_windows(xy, mask, ids, times, cfg, lo, hi, perturb)
                w["scene"] = np.full(w["label"].shape[0], si, np.int32)
                parts[split].append(w)
    return parts, scenes


def split_blocks(tracks: pd.DataFrame, cfg: DataConfig, kinds: dict):
    """(blocks_of(name, n_frames) -> [(split, lo, hi)], by_time) of prepare()'s split rule.

    Scenes are assigned whole to train / val / test (stratified by kind). If that leaves a split
    empty (e.g. one long recording), every scene is instead cut in time into three consecutive
    blocks by the same fractions, and windows never straddle two blocks. n_frames None: the splits only."""
    assign = split_scenes(sorted(tracks["scene"].unique()), kinds, cfg.split, cfg.seed)
    by_time = len(set(assign.values())) < 3

    def blocks_of(name, n_frames):
        if not by_time:
            return [(assign[name], 0, n_frames)]
        if n_frames is None:
            return [(split, 0, 0) for split in SPLITS]
        edges = np.round(np.cumsum([0.0, *cfg.split]) / sum(cfg.split) * n_frames).astype(int)
        return [(split, edges[i], edges[i + 1]) for i, split in enumerate(SPLITS)]

    return blocks_of, by_time


def prepare(tracks: pd.DataFrame, cfg: DataConfig, source: str, kinds: dict | None = None,
            progress: bool = False, noise_cfg=None) -> dict:
    """Build every split: {split: (arrays, meta)} (split rule: split_blocks); with noise_cfg.copies > 0
    train and val also hold perturbed replicas (augment_replicas)."""
    tracks = validate_tracks(tracks, source)
    kinds = kinds or {}
    blocks_of, by_time = split_blocks(tracks, cfg, kinds)
    parts, scenes = _scene_blocks(tracks, cfg, source, progress, blocks_of, augment_replicas(noise_cfg))
    out = {}
    for split in SPLITS:
        arrays = _concat(parts[split], cfg, source, split)
        arrays["kind"] = np.array([KINDS.index(kinds[scenes[i]]) if scenes[i] in kinds else -1 for i in arrays["scene"]],
                                  np.int32)
        out[split] = (arrays, split_meta(cfg, source, split, scenes, "time" if by_time else "scene"))
    return with_noise_meta(out, noise_cfg)


def perturbed_split(tracks: pd.DataFrame, cfg: DataConfig, split: str, perturbation_of, source: str = "tracks",
                    kinds: dict | None = None) -> dict:
    """The windows of one split of prepare() (same split rule, same windows and order) with every scene
    perturbed by perturbation_of(scene index) (a data_prep.noise.Perturbation); futures stay clean."""
    tracks = validate_tracks(tracks, source)
    blocks_of, _ = split_blocks(tracks, cfg, kinds or {})
    parts, _ = _scene_blocks(tracks, cfg, source, False, blocks_of, lambda sp, si: [perturbation_of(si)], only=(split,))
    return _concat(parts[split], cfg, source, split)


def perturbed_presplit(tracks: pd.DataFrame, cfg: DataConfig, split: str, perturbation_of, source: str = "tracks"):
    """prepare_presplit()'s windows of one split's tracks (every scene whole), perturbed as perturbed_split."""
    tracks = validate_tracks(tracks, source)
    parts, _ = _scene_blocks(tracks, cfg, source, False, lambda name, n: [(split, 0, n)],
                             lambda sp, si: [perturbation_of(si)])
    return _concat(parts[split], cfg, source, split)


def prepare_presplit(tracks_by_split: dict, cfg: DataConfig, source: str, progress: bool = False,
                     noise_cfg=None) -> dict:
    """Like prepare(), for data that comes already split (e.g. the ETH/UCY leave-one-out folders)."""
    out = {}
    for i, split in enumerate(s for s in SPLITS if s in tracks_by_split):
        tracks = validate_tracks(tracks_by_split[split], f"{source} [{split}]")
        parts, scenes = _scene_blocks(tracks, cfg, source, progress, lambda name, n, split=split: [(split, 0, n)],
                                      augment_replicas(noise_cfg), scene_offset=1000 * i)
        arrays = _concat(parts[split], cfg, source, split)
        arrays["kind"] = np.full(arrays["label"].shape[0], -1, np.int32)
        out[split] = (arrays, split_meta(cfg, source, split, scenes, "given"))
    return with_noise_meta(out, noise_cfg)


def write_prepared(out_dir: str | Path, splits: dict) -> dict:
    """Write {split}.npz for every split into out_dir; returns {split: path}."""
    out_dir = Path(out_dir)
    paths = {}
    for split, (arrays, meta) in splits.items():
        paths[split] = out_dir / f"{split}.npz"
        tensors.save(paths[split], arrays, meta)
    return paths


def load_prepared(data_dir: str | Path) -> dict:
    """{split: (arrays, meta)} from a prepared dir; all splits must agree on rate, horizons and features."""
    data_dir = Path(data_dir)
    out = {s: tensors.load(data_dir / f"{s}.npz") for s in SPLITS}
    ref = out["train"][1]
    for split, (_, meta) in out.items():
        for key in ("rate_hz", "t_obs", "t_pred", "k_neighbours", "feature_names"):
            if meta[key] != ref[key]:
                raise tensors.TensorFileError(f"{data_dir / (split + '.npz')}: {key}={meta[key]} differs from train's {ref[key]}")
    return out


def summary(splits: dict) -> str:
    """One line per split: windows, agents, scenes, label counts."""
    lines = []
    for split, (a, meta) in splits.items():
        counts = np.bincount(a["label"][a["label"] >= 0], minlength=3)
        labels = ", ".join(f"{c} {n}" for c, n in zip(meta["context_classes"], counts))
        agents = len(np.unique(a["scene"].astype(np.int64) * (1 << 40) + a["agent_id"]))
        lines.append(
            f"{split:5s}: {a['label'].shape[0]:6d} agent-windows of {agents} agents in {len(np.unique(a['scene']))} scenes, "
            f"labels: {labels}"
        )
    return "\n".join(lines)


def kinds_to_json(kinds: dict) -> str:
    return json.dumps(kinds, indent=1, sort_keys=True)
