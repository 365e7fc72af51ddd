"""The standard (Social-GAN) ETH/UCY benchmark windows, in the project's tensor format.

Reproduces sgan/data/trajectories.py ``TrajectoryDataset`` (obs_len 8, pred_len 12, skip 1,
min_ped 1) file by file:

* ``frames`` = the sorted unique annotated frames of the file; a window is 20 consecutive entries of
  that list (``frames[idx: idx + 20]``, idx = 0, 1, ...), not 20 steps of a time grid: a window may
  span a frame at which nobody was annotated.
* a person enters the window only if it has a row at every one of its 20 frames;
* a window is kept only if more than min_ped = 1 (i.e. >= 2) people enter it;
* positions are rounded to 4 decimals (sgan's ``np.around(curr_ped_seq, decimals=4)``; the UCY files
  carry up to ~15 digits, so this moves points by up to 5e-5 m). The rounding is applied to the
  table before anything else, so ctx and labels are computed from the same rounded positions.

Agent-windows come out in Social-GAN's order: by window start, then by person id. On the shared
leave-one-out test files this gives eth 181, hotel 1053, univ 24334 (students001 + students003),
zara1 2253, zara2 5833 agent-windows (tests/test_eth_ucy.py).

Social-GAN tests "present in all 20 frames" as ``index(last frame) - index(first frame) + 1 == 20``
and crashes when a person passes it with a row missing in between; here such a person is left out
(the shared files have no such track, so the counts are unaffected).

Context features (``ctx``), neighbours (``nbr``) and window labels are those of data_prep/prepare.py: computed by
export.robot.features on the file's time grid (t = frame / fps on the rate_hz grid, everyone present at a
grid frame, backward differences) and looked up at each window's frames; the label is the structure
score of everyone present over the window's 12 future frames (by data.label_rule, data_prep/label_rule.py).
obs_mask and fut_mask are all True; kind is -1. With ``features=False`` ctx and nbr are zero (nbr_mask False),
label -1 (label_score 0) and no grid is built.

Positions are relative to the file's origin (data_prep/prepare.py: (0, 0) for a file within 1 km of
(0, 0), as every ETH/UCY file; else the rounded centre of its positions), subtracted in float64 after
the rounding; meta["scene_origins"] holds it per file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from configs.schema import DataConfig
from data_prep import label_rule
from data_prep import prepare as prep
from data_prep.formats import eth_ucy
from data_prep.prepare import KINDS, _empty_windows, scene_grid, scene_origin, window_neighbours
from data_prep.tracks import TrackFileError
from export.robot import clustering
from export.robot import features as feat

MIN_AGENTS = 2  # Social-GAN: num_peds_considered > min_ped with min_ped = 1


def sgan_presence(tracks: pd.DataFrame):
    """(times (U,) sorted unique times, ids (A,) sorted, xy (U, A, 2) NaN where absent, mask (U, A)); more
    than prepare.MAX_WHOLE_CELLS cells (U x A) is refused."""
    times, fi = np.unique(tracks["t"].to_numpy(np.float64), return_inverse=True)
    ids, ai = np.unique(tracks["id"].to_numpy(np.int64), return_inverse=True)
    if times.size * ids.size > prep.MAX_WHOLE_CELLS:
        raise TrackFileError(f"scene {tracks['scene'].iloc[0]}: {times.size} annotated frames x {ids.size} people "
                             f"is too large for the Social-GAN presence matrix ({prep.MAX_WHOLE_CELLS} cells at most)")
    fi, ai = fi.reshape(-1), ai.reshape(-1)
    if np.unique(fi * len(ids) + ai).size != fi.size:
        raise TrackFileError(f"scene {tracks['scene'].iloc[0]}: duplicated (t, id) rows")
    xy = np.full((times.size, ids.size, 2), np.nan)
    mask = np.zeros((times.size, ids.size), bool)
    xy[fi, ai, 0] = tracks["x"].to_numpy(np.float64)
    xy[fi, ai, 1] = tracks["y"].to_numpy(np.float64)
    mask[fi, ai] = True
    return times, ids, xy, mask


def sgan_select(mask, seq_len: int, min_agents: int = MIN_AGENTS):
    """(starts (N,), agents (N,)) of Social-GAN's agent-windows on a presence matrix (U frames, A)."""
    n_frames = mask.shape[0]
    if n_frames < seq_len:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    c = np.concatenate([np.zeros((1, mask.shape[1]), np.int64), np.cumsum(mask, axis=0)])
    full = (c[seq_len:] - c[:-seq_len]) == seq_len  # (U - seq_len + 1, A): present in all frames
    full &= (full.sum(axis=1) >= min_agents)[:, None]
    starts, agents = np.nonzero(full)  # row-major: by start, then by (sorted) id
    return starts, agents


def standard_origin(tracks: pd.DataFrame, decimals: int | None = 4) -> tuple:
    """The origin (ox, oy) [m] of one file's standard windows: prepare.scene_origin of its rounded positions."""
    x, y = (tracks[c].to_numpy(np.float64) for c in ("x", "y"))
    return scene_origin(x, y) if decimals is None else scene_origin(np.around(x, decimals), np.around(y, decimals))


def standard_windows(tracks: pd.DataFrame, t_obs: int = 8, t_pred: int = 12, rate_hz: float = 2.5,
                     data_cfg: DataConfig | None = None, features: bool = True, *,
                     scene_index: int = 0, min_agents: int = MIN_AGENTS, decimals: int | None = 4,
                     source: str = "eth_ucy", perturb=None) -> dict:
    """Social-GAN agent-windows of one scene (one file's raw-track table) as scene_windows' dict + scene, kind.

    data_cfg gives the clustering parameters (dbscan_eps, dbscan_min_samples, cluster_vel_weight_s);
    t_obs, t_pred, rate_hz are the window and grid; features=False leaves ctx 0 and label -1;
    decimals: Social-GAN's rounding of positions (None: none). Positions relative to standard_origin.
    perturb (data_prep.noise.Perturbation, needs features=True): the windows are those of the clean
    tracks; their observed positions, context features and neighbours come from the perturbed grid, and
    then lose steps of their history; futures and labels stay clean.
    """
    if perturb is not None and not features:
        raise ValueError("standard_windows: perturb needs features=True (the perturbed grid)")
    cfg = data_cfg or DataConfig()
    if tracks["scene"].nunique() != 1:
        raise TrackFileError(f"{source}: standard_windows takes one scene, got {tracks['scene'].nunique()}")
    seq_len = t_obs + t_pred
    origin = standard_origin(tracks, decimals)
    if decimals is not None:
        tracks = tracks.assign(x=np.around(tracks["x"].to_numpy(np.float64), decimals),
                               y=np.around(tracks["y"].to_numpy(np.float64), decimals))
    if origin != (0.0, 0.0):  # float64, before any float32 (prepare.scene_origin)
        tracks = tracks.assign(x=tracks["x"].to_numpy(np.float64) - origin[0],
                               y=tracks["y"].to_numpy(np.float64) - origin[1])
    times, ids, xy, mask = sgan_presence(tracks)
    starts, agents = sgan_select(mask, seq_len, min_agents)
    n_feat = len(feat.FEATURE_NAMES)
    if starts.size == 0:
        out = _empty_windows(t_obs, t_pred, n_feat, cfg.k_neighbours)
    else:
        frames = starts[:, None] + np.arange(seq_len)  # (N, 20) indices into the unique frames
        a = agents[:, None]
        obs, fut = frames[:, :t_obs], frames[:, t_obs:]
        n = starts.size
        out = {
            "obs_xy": xy[obs, a].astype(np.float32),
            "obs_mask": np.ones((n, t_obs), bool),
            "ctx": np.zeros((n, t_obs, n_feat), np.float32),
            "fut_xy": xy[fut, a].astype(np.float32),
            "fut_mask": np.ones((n, t_pred), bool),
            "nbr": np.zeros((n, cfg.k_neighbours, 4), np.float32),
            "nbr_mask": np.zeros((n, cfg.k_neighbours), bool),
            "scene_noise": np.zeros((n, 2), np.float32),
            "label": np.full(n, -1, np.int32),
            "label_score": np.zeros(n, np.float32),
            "agent_id": ids[agents].astype(np.int64),
            "t_last": times[starts + t_obs - 1].astype(np.float64),
        }
        if features:
            (out["ctx"], out["label"], out["label_score"], out["nbr"], out["nbr_mask"], out["scene_noise"],
             noisy_obs) = _grid_context(tracks, times, ids, obs, fut, agents, rate_hz, cfg, source, perturb)
            if perturb is not None:
                out["obs_xy"] = noisy_obs
                out = perturb.windows(out)
    n = out["label"].shape[0]
    out["scene"] = np.full(n, scene_index, np.int32)
    out["kind"] = np.full(n, -1, np.int32)
    return out


def _grid_context(tracks, times, ids, obs, fut, agents, rate_hz, cfg, source, perturb=None):
    """ctx (N, T_obs, F), (label, label_score) (N,), (nbr, nbr_mask), scene_noise (N, 2) and the observed positions
    (N, T_obs, 2)
    from the scene's time grid (perturbed by perturb.positions when given; the label from the clean one),
    as prepare.scene_windows (neighbours: everyone on the grid at the present step)."""
    clean_xy, gmask, gids, gtimes = scene_grid(tracks, rate_hz, source)
    gxy = clean_xy if perturb is None else perturb.positions(clean_xy, gmask, rate_hz)
    assert np.array_equal(gids, ids)
    g = np.round((times - gtimes[0]) * rate_hz).astype(np.int64)  # unique frame -> grid frame
    dt = 1.0 / rate_hz
    clus = dict(eps=cfg.dbscan_eps, min_samples=cfg.dbscan_min_samples, vel_weight_s=cfg.cluster_vel_weight_s)
    feats = feat.grid_features(gxy, gmask, dt, **clus)  # (F, A, n_features)
    ctx = feats[g[obs], agents[:, None]].astype(np.float32)
    # label: structure score of everyone present over the future frames (the grid frames of the
    # window's 12 future annotated frames; the same as scene_windows' block when they are consecutive)
    if prep._label_rule(cfg) == "robust":
        fut_u, back = np.unique(g[fut], axis=0, return_inverse=True)  # one label per window, not per agent
        score_u, label_u = label_rule.window_labels(clean_xy, gmask, fut_u, dt)
        score, label = score_u[back.reshape(-1)], label_u[back.reshape(-1)]
    else:
        score_sum, score_n = feat.structure_scores(clean_xy, gmask, dt, **clus)
        n_people = score_n[g[fut]].sum(axis=1)
        total = score_sum[g[fut]].sum(axis=1)
        score = np.where(n_people > 0, total / np.maximum(n_people, 1), 0.0)
        label = np.where(n_people > 0, clustering.context_class(score), -1)
    nbr, nbr_mask = window_neighbours(gxy, gmask, feats, g[obs[:, -1]], agents, cfg.k_neighbours)
    scene_noise = feat.scene_noise(gxy, gmask, g[obs[:, -1]], obs.shape[1])
    obs_xy = gxy[g[obs], agents[:, None]].astype(np.float32)
    return ctx, label.astype(np.int32), score.astype(np.float32), nbr, nbr_mask, scene_noise, obs_xy


def standard_split(root, fold: str, split: str = "test", data_cfg: DataConfig | None = None, fps: float = 25.0,
                   features: bool = True) -> tuple[dict, dict]:
    """Standard windows of every file of <root>/<fold>/<split>/ -> (arrays, meta) for tensors.save.

    Windows, horizons and grid rate come from data_cfg (t_obs, t_pred, rate_hz; the protocol is
    8 / 12 / 2.5 Hz, the defaults); each file is one scene (meta["scenes"] = file stems).
    """
    cfg = data_cfg or DataConfig()
    files = eth_ucy.list_files(root, fold, split)
    source = f"{Path(root).resolve()} [{fold}/{split}]"
    parts, scenes, origins = [], [], []
    for i, path in enumerate(files):
        tracks = eth_ucy.read_file(path, fps)
        scenes.append(tracks["scene"].iloc[0])
        origins.append(list(standard_origin(tracks)))
        parts.append(standard_windows(tracks, cfg.t_obs, cfg.t_pred, cfg.rate_hz, cfg, features=features,
                                      scene_index=i, source=f"{path}"))
    arrays = {k: np.concatenate([w[k] for w in parts]) for k in parts[0]}
    if arrays["label"].shape[0] == 0:
        raise TrackFileError(f"{source}: no standard agent-window of {cfg.t_obs}+{cfg.t_pred} frames")
    meta = {
        "rate_hz": cfg.rate_hz,
        "t_obs": cfg.t_obs,
        "t_pred": cfg.t_pred,
        "k_neighbours": cfg.k_neighbours,
        "feature_names": list(feat.FEATURE_NAMES),
        "context_classes": list(clustering.CONTEXT_CLASSES),
        "kinds": list(KINDS),
        "scenes": scenes,
        "scene_origins": origins,
        "source": source,
        "split": split,
        "split_by": "leave-one-out",
        "fold": fold,
        "fps": fps,
        "window_mode": "standard",
        "features": bool(features),
        "prep": {k: (list(v) if isinstance(v, tuple) else v) for k, v in vars(cfg).items()},
    }
    return arrays, meta
