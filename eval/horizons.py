"""Longer horizons (the thesis's Tables 6.1-6.7): constant velocity, context-free and context-based
at 5, 7.5 and 10 s, with models trained at 5 s.

    python -m eval.horizons WORKDIR [WORKDIR ...] --out DIR [--horizons 5,7.5,10] [--no-progress]

A WORKDIR is a trained work dir of the main job (config.json, export/context.npz, export/free.npz).
Its models were trained to predict the config's t_pred steps (12 at 2.5 Hz = 4.8 s, the "5 s" of
the thesis). A horizon h [s] is cut at round(h * rate_hz) steps of the model rate (Python's round,
ties to even): at 2.5 Hz 5 s -> 12 steps (4.8 s, exactly the trained horizon, so no rollout),
7.5 s -> 19 steps (7.6 s), 10 s -> 25 steps (10.0 s); tables give both the requested and the actual
seconds.

Rollout. The autoregressive rollout of the exported numpy model (export/runtime.py) is the only
way a model trained at 5 s predicts 10 s: predict t_pred steps, append the predictions to every
agent's history, recompute that agent's inputs and predict again, until the longest horizon is
covered (at 2.5 Hz: 12 + 12 + 1 of 12 steps). All agent-windows with the same scene and present
time (a "group": everyone the predictor sees at that moment -- present then, with >= min_obs
observed steps and at least one known future step within the longest horizon) are rolled out
jointly, because their inputs depend on each other. At every stage each agent's window is the last
t_obs steps of its track (observed steps keep the prepared inputs; predicted steps are present),
and for the predicted frames
  - positions are the predictions, displacements (dx, dy, speed, heading) their backward
    differences (the first predicted step's from the last observed position),
  - the cluster features (DBSCAN and its indices, export.features.grid_features) are computed per
    frame over the predicted positions and velocities of everyone of the group -- so the context
    of predicted frames comes from predicted positions only (nobody who is not in the group, and
    nobody who would enter the scene later),
  - the k nearest neighbours (models with neighbours) are export.runtime.neighbours over the
    group at the new present step.
These are exactly the inputs export.runtime.Model.windows_from_tracks builds from raw tracks in
which the predicted positions follow the observed ones (bitwise, with the observed positions as
the float32 prepared windows hold them; tests/test_horizons.py).

Test windows. The work dir's test split is prepared again from the same source with t_pred = the
longest horizon (dataclasses.replace on the data config of config.json; the simulated default data
from the work dir's data/raw_tracks.csv when it was written by the same simulator config, else
simulated again; other sources through data_prep.load.prepare_raw; never written to disk, so
WORKDIR/data is left alone, whatever its format version). A window needs t_obs + the longest
horizon frames of scene time, so the test split here has fewer windows than the work dir's. ETH/UCY:
the standard (Social-GAN) test windows exist for 8 + 12 steps only, so every horizon here uses the
training-rule windows (test_windows="train": partial histories allowed, masked) of the fold's
test/ folder; the 5 s column is therefore not the benchmark table's number (python -m
eval.benchmark). Each horizon is evaluated on the windows whose future is known at every step up to
it (fut_mask), with eval.metrics: ADE the mean error over those steps, FDE the error at the last
one; the counts are in the table. The windows thin out with the horizon (long known futures belong
to long tracks), so two columns are not on the same windows. A horizon without such a window gives
"n/a", never a number: e.g. THÖR-MAGNI's 8-s tracklets (19 points each on the 2.5 Hz grid, so no
present step with 19 known future steps; --ids agent joins an agent's tracklets into long tracks).

Outputs in DIR (written only when every work dir was evaluated; nothing half-written):
  horizons.md   one table per work dir (rows constant velocity, context-free, context-based, their
                difference, windows; columns ADE / FDE per horizon) and the thesis comparison
                (Tables 6.4-6.7): the thesis's numbers cited in ../shared/REFERENCE.md §1 beside
                ours, with a note on which are comparable (none) and which cells cannot be filled
  horizons.csv  one row per work dir, model and horizon (and the cited rows, kind "cited")
  horizons.png  ADE vs horizon (every step up to the longest), one panel per work dir
A missing work dir, config or export is refused with one line naming it (exit 2).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path

import numpy as np

from export import features, runtime

CV = "constant velocity"
FREE = "context-free"
CTX = "context-based"
MODELS = (CV, FREE, CTX)
EXPORTS = {FREE: "free", CTX: "context"}  # model name -> export/<kind>.npz
COLORS = {CV: "tab:orange", FREE: "tab:blue", CTX: "tab:red"}
DEFAULT_HORIZONS_S = (5.0, 7.5, 10.0)  # the thesis's prediction windows [s]
BATCH = 4096  # windows per runtime call

# The thesis's own numbers as far as ../shared/REFERENCE.md §1 gives them (the thesis itself is not
# available offline). Nothing else of its Tables 6.1-6.7 is known here.
THESIS_CITED = (
    {"dataset": "ETH-UNIV", "fold": "eth", "horizon_s": 5.0, "model": "not stated", "ADE": 0.521, "FDE": 0.528},
)
THESIS_NOTE = (
    "Comparability: none of the cited thesis numbers is comparable with ours. REFERENCE.md §1 gives them only as an "
    "example and says they are not comparable with any benchmark: the thesis sums the error over the predicted steps "
    "instead of averaging it (its ADE), pads tracks with the last or a zero position and counts the padding in loss "
    "and metrics, runs DBSCAN once per file on start positions (its context is constant per file), keeps the speed "
    "feature constant per track, and cuts 5 s windows of 35 poses at a claimed 7.5 Hz (ours: 12 steps at 2.5 Hz = "
    "4.8 s). Ours: ADE is the mean error over the known future steps, only windows whose future is known up to the "
    "horizon count, features use backward differences only, and ETH/UCY models are trained leave-one-out on the "
    "other four scenes. ETH-UNIV is put beside our eth fold (biwi_eth), the usual name of that scene (ETH's other "
    "scene is ETH-Hotel); REFERENCE.md does not say which model or which table the number comes from."
)
THESIS_MISSING = (
    "Cells that cannot be filled: REFERENCE.md gives no other number of the thesis, so its Tables 6.1-6.3 "
    "(context-free vs context-based at 5, 7.5 and 10 s) and every other cell of Tables 6.4-6.7 (other datasets, "
    "7.5 s and 10 s) have no cited row; the thesis's own data (JackRabbot, ATC) is not in ../shared/data, so those "
    "datasets have no measured row either."
)


class HorizonError(ValueError):
    """A work dir that cannot be evaluated; the message is one line naming the file or the problem."""


# ---------------------------------------------------------------- horizons


def horizon_steps(horizons_s, rate_hz: float) -> list:
    """Steps of each horizon [s] at rate_hz: round(h * rate_hz) (ties to even); distinct, >= 1, in the given order."""
    steps = [int(round(float(h) * float(rate_hz))) for h in horizons_s]
    for h, n in zip(horizons_s, steps):
        if n < 1:
            raise HorizonError(f"horizon {h:g} s is shorter than one step at {rate_hz:g} Hz")
    if len(set(steps)) < len(steps):
        raise HorizonError(f"horizons {list(horizons_s)} s give repeated step counts {steps} at {rate_hz:g} Hz")
    return steps


def parse_horizons(text: str) -> list:
    """'5,7.5,10' -> [5.0, 7.5, 10.0] (positive, finite)."""
    try:
        values = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise HorizonError(f"--horizons {text!r}: not a comma-separated list of seconds") from None
    if not values or not all(math.isfinite(v) and v > 0 for v in values):
        raise HorizonError(f"--horizons {text!r}: give positive seconds, e.g. 5,7.5,10")
    return values


# ---------------------------------------------------------------- rollout


def group_slots(scene_N, t_last_N, agent_N, rate_hz: float):
    """Joint-rollout groups: (group_N, slot_N, size_G). A group is every window with the same scene and present
    step; slot = rank of the agent id inside its group (0 .. size-1)."""
    frame_N = np.round(np.asarray(t_last_N, np.float64) * rate_hz).astype(np.int64)
    _, group_N = np.unique(np.stack([np.asarray(scene_N, np.int64), frame_N], axis=1), axis=0, return_inverse=True)
    group_N = group_N.reshape(-1)
    agent_N = np.asarray(agent_N, np.int64)
    order = np.lexsort((agent_N, group_N))
    size_G = np.bincount(group_N)
    first_G = np.concatenate([[0], np.cumsum(size_G)[:-1]])
    slot_N = np.empty(group_N.shape[0], np.int64)
    slot_N[order] = np.arange(group_N.shape[0]) - first_G[group_N[order]]
    g, a = group_N[order], agent_N[order]
    if np.any((g[1:] == g[:-1]) & (a[1:] == a[:-1])):
        raise HorizonError("two windows of one agent share a scene and present time; cannot roll them out jointly")
    return group_N, slot_N, size_G


def block_features(xy_NxBx2, group_N, slot_N, size_G, dt: float, clustering: dict):
    """Context features (N, B-1, F) float32 of frames 1 .. B-1 of a block of B consecutive frames of every window
    (frame 0 is the one before, for the displacements): export.features.grid_features over everyone of each group,
    on one stacked grid in which group g holds frames g*B .. g*B+B-1 and slot s its agent s."""
    n, b = xy_NxBx2.shape[:2]
    frame_NxB = group_N[:, None] * b + np.arange(b)[None, :]
    grid_xy = np.zeros((size_G.shape[0] * b, int(size_G.max()), 2), np.float64)
    grid_mask = np.zeros(grid_xy.shape[:2], bool)
    grid_xy[frame_NxB, slot_N[:, None]] = xy_NxBx2
    grid_mask[frame_NxB, slot_N[:, None]] = True
    feats = features.grid_features(grid_xy, grid_mask, dt, eps=clustering["eps"], min_samples=clustering["min_samples"],
                                   vel_weight_s=clustering["vel_weight_s"])  # (G*B, S, F); frame g*B: unused
    return feats[frame_NxB[:, 1:], slot_N[:, None]]


def group_neighbours(xy_Nx2, disp_Nx2, group_N, slot_N, size_G, k: int):
    """(nbr (N, k, 4), nbr_mask (N, k)) at one frame: export.runtime.neighbours over everyone of each group."""
    n = xy_Nx2.shape[0]
    nbr, nbr_mask = np.zeros((n, k, 4), np.float64), np.zeros((n, k), bool)
    if k == 0 or n == 0:
        return nbr, nbr_mask
    order = np.argsort(group_N, kind="stable")
    for rows in np.split(order, np.cumsum(size_G)[:-1]):
        s = slot_N[rows]
        xy_A, disp_A = np.zeros((s.size, 2)), np.zeros((s.size, 2), np.float32)
        xy_A[s], disp_A[s] = xy_Nx2[rows], disp_Nx2[rows]
        nbr[rows], nbr_mask[rows] = runtime.neighbours(xy_A, np.ones(s.size, bool), disp_A, s, k)
    return nbr, nbr_mask


def _predict(model, window: dict, bar=None):
    """model.predict_windows in chunks of BATCH windows -> (N, T_pred, 2) float64."""
    out = []
    n = window["obs_xy"].shape[0]
    for lo in range(0, n, BATCH):
        out.append(model.predict_windows({k: v[lo:lo + BATCH] for k, v in window.items()})[0])
        if bar is not None:
            bar.update(out[-1].shape[0])
    return np.concatenate(out) if out else np.zeros((0, model.t_pred, 2))


def n_stages(model, n_steps: int) -> int:
    """Runtime calls of a rollout to n_steps: ceil(n_steps / t_pred)."""
    return -(-int(n_steps) // model.t_pred)


def rollout(model, w: dict, n_steps: int, bar=None):
    """(N, n_steps, 2) float64 predictions of an exported model (export.runtime.Model), autoregressively.

    w: prepared windows (obs_xy, obs_mask, ctx, nbr, nbr_mask, scene, t_last, agent_id; e.g. a test split). The
    first stage is model.predict_windows(w) itself; later stages follow the module docstring (groups of the same
    scene and present time, rolled out jointly).
    """
    t_obs, t_pred, k = model.t_obs, model.t_pred, model.k_neighbours
    n = w["obs_xy"].shape[0]
    stage0 = {key: w[key] for key in ("obs_xy", "obs_mask", "ctx", "nbr", "nbr_mask")}
    pred = _predict(model, stage0, bar)
    if n_steps <= t_pred or n == 0:
        return pred[:, :n_steps]
    group_N, slot_N, size_G = group_slots(w["scene"], w["t_last"], w["agent_id"], model.rate_hz)
    # each agent's track: T_obs observed steps, then n_steps predicted ones
    xy = np.zeros((n, t_obs + n_steps, 2), np.float64)
    mask = np.zeros((n, t_obs + n_steps), bool)
    ctx = np.zeros((n, t_obs + n_steps, w["ctx"].shape[2]), np.float32)
    xy[:, :t_obs] = w["obs_xy"]
    mask[:, :t_obs] = w["obs_mask"]
    ctx[:, :t_obs] = w["ctx"]
    done = 0  # predicted steps so far
    while True:
        take = min(t_pred, n_steps - done)
        lo = t_obs + done  # track index of the first new step
        xy[:, lo:lo + take] = pred[:, :take]
        mask[:, lo:lo + take] = True
        done += take
        if done == n_steps:
            return xy[:, t_obs:]
        ctx[:, lo:lo + take] = block_features(xy[:, lo - 1:lo + take], group_N, slot_N, size_G, 1.0 / model.rate_hz,
                                              model.clustering)
        win = slice(done, done + t_obs)  # the last T_obs steps; present = the last predicted one
        nbr, nbr_mask = group_neighbours(xy[:, done + t_obs - 1], ctx[:, done + t_obs - 1, 0:2], group_N, slot_N,
                                         size_G, k)
        pred = _predict(model, {"obs_xy": xy[:, win], "obs_mask": mask[:, win], "ctx": ctx[:, win], "nbr": nbr,
                                "nbr_mask": nbr_mask}, bar)


# ---------------------------------------------------------------- work dirs


def locate(workdir: Path) -> dict:
    """{"config", "context", "free"} paths of a work dir; HorizonError naming the first missing one."""
    if not workdir.is_dir():
        raise HorizonError(f"{workdir}: work dir not found")
    files = {"config": workdir / "config.json"}
    files.update({kind: workdir / "export" / f"{kind}.npz" for kind in EXPORTS.values()})
    for what, path in files.items():
        if not path.is_file():
            raise HorizonError(f"{path}: missing ({'not a ctxjax work dir?' if what == 'config' else f'exported {what} model'})")
    return files


def load_workdir(workdir: Path):
    """(Config, {kind: Model}) of a work dir, checked against each other."""
    from configs.schema import from_json

    files = locate(workdir)
    try:
        cfg = from_json(files["config"].read_text())
    except ValueError as e:
        raise HorizonError(f"{files['config']}: {str(e).splitlines()[0]}") from None
    try:
        models = {kind: runtime.Model.load(files[kind]) for kind in EXPORTS.values()}
    except runtime.ModelFileError as e:
        raise HorizonError(str(e).splitlines()[0]) from None
    for m in models.values():
        for key, want in (("t_obs", cfg.data.t_obs), ("t_pred", cfg.data.t_pred)):
            if int(m.header[key]) != int(want):
                raise HorizonError(f"{m.source}: {key}={m.header[key]}, but {files['config']} has {want}")
        if abs(m.rate_hz - cfg.data.rate_hz) > 1e-6:
            raise HorizonError(f"{m.source}: rate {m.rate_hz:g} Hz, but {files['config']} has {cfg.data.rate_hz:g} Hz")
        if list(m.header["feature_names"]) != list(features.FEATURE_NAMES):
            raise HorizonError(f"{m.source}: context features {m.header['feature_names']} are not this code's")
    return cfg, models


def _sim_tracks(cfg, workdir: Path):
    """(tracks, kinds) of simulated data: the work dir's raw_tracks.csv when the same simulator config wrote it."""
    from data_prep.tracks import read_tracks_csv

    data = workdir / "data"
    try:
        key = json.loads((data / "prep_key.json").read_text())
        same = key.get("sim") == dataclasses.asdict(cfg.sim) and (data / "kinds.json").is_file()
    except (OSError, ValueError):
        same = False
    if same and (data / "raw_tracks.csv").is_file():
        return read_tracks_csv(data / "raw_tracks.csv"), json.loads((data / "kinds.json").read_text())
    from data_prep.simulate import simulate

    return simulate(cfg.sim)


def long_test_split(cfg, workdir: Path, n_steps: int, progress: bool = False):
    """(arrays, meta) of the work dir's test split prepared again with n_steps future steps (training-rule windows)."""
    from data_prep import prepare as prep
    from data_prep.load import prepare_raw
    from data_prep.tensors import TensorFileError
    from data_prep.tracks import TrackFileError

    data_cfg = dataclasses.replace(cfg.data, t_pred=int(n_steps), test_windows="train")
    try:
        if cfg.data.source == "sim":
            tracks, kinds = _sim_tracks(cfg, workdir)
            splits = prep.prepare(tracks, data_cfg, "simulated", kinds, progress=progress)
        elif cfg.data.source in ("prepared", "shards"):
            raise HorizonError(f"{workdir / 'config.json'}: data.source {cfg.data.source!r} holds windows of "
                               f"{cfg.data.t_pred} future steps only; windows of {n_steps} need the raw tracks "
                               f"(a source that data_prep reads)")
        else:
            splits = prepare_raw(data_cfg, progress=progress, log=lambda m: None)
    except (TrackFileError, TensorFileError, FileNotFoundError) as e:
        raise HorizonError(str(e).splitlines()[0]) from None
    return splits["test"]


def describe(cfg) -> str:
    """The data of a work dir in words."""
    d = cfg.data
    if d.source == "sim":
        return "simulated default data (test scenes)"
    if d.source == "eth_ucy" and d.options.get("fold"):
        return f"ETH/UCY, fold {d.options['fold']} (its test/ folder, training-rule windows)"
    if d.source == "magni":
        return f"THÖR-MAGNI ({Path(d.path).name}, ids {d.options.get('ids', 'tracklet')})"
    return f"{d.source} ({d.path})"


def na_reason(cfg, seconds: float) -> str:
    """Why a horizon has no window."""
    if cfg.data.source == "magni" and cfg.data.options.get("ids", "tracklet") == "tracklet":
        return "n/a (tracklets are 8 s)"
    return f"n/a (no test window with a known {seconds:.1f} s future)"


# ---------------------------------------------------------------- scoring


def score(arrays: dict, preds: dict, n_steps: int) -> dict:
    """{model: (ADE (n,), FDE (n,))} at every horizon 1 .. n_steps, with the windows (n,) and full-history windows (n,):
    at horizon h the windows whose future is known at steps 1 .. h (NaN where there is none)."""
    from eval import metrics

    fut, fut_mask = arrays["fut_xy"], arrays["fut_mask"]
    known_NxH = np.cumprod(fut_mask[:, :n_steps], axis=1).astype(bool)  # known at every step up to h
    full = arrays["obs_mask"].all(axis=1)
    out = {"windows": known_NxH.sum(axis=0), "full_history": (known_NxH & full[:, None]).sum(axis=0)}
    for name, pred in preds.items():
        ade, fde = np.full(n_steps, np.nan), np.full(n_steps, np.nan)
        for h in range(1, n_steps + 1):
            sel = known_NxH[:, h - 1]
            if sel.any():
                s, c = metrics.ade(pred[sel, :h], fut[sel, :h], fut_mask[sel, :h])
                ade[h - 1] = s / c
                s, c = metrics.fde(pred[sel, :h], fut[sel, :h], fut_mask[sel, :h])
                fde[h - 1] = s / c
        out[name] = (ade, fde)
    return out


@dataclasses.dataclass
class Result:
    """One work dir's evaluation."""

    name: str
    workdir: Path
    cfg: object  # configs.schema.Config
    rate_hz: float
    t_pred: int  # the trained horizon [steps]
    horizons_s: list
    steps: list
    scores: dict  # score()'s dict
    n_test: int  # test windows prepared with the longest horizon


def _names(workdirs) -> list:
    """Section names: the work dirs' basenames, with their parent where two are alike."""
    paths = [Path(w).resolve() for w in workdirs]
    names = [p.name for p in paths]
    if len(set(names)) < len(names):
        names = ["_".join(p.parts[-2:]) for p in paths]
    return [n if names.count(n) == 1 else f"{n}_{i}" for i, n in enumerate(names)]


def evaluate_all(workdirs: list, horizons_s: list, progress: bool = True) -> list:
    """[Result] of every work dir (all loaded and checked before the first is evaluated)."""
    from tqdm.auto import tqdm

    from eval import baselines

    loaded = []
    for wd in workdirs:
        cfg, models = load_workdir(Path(wd))
        loaded.append((Path(wd), cfg, models, horizon_steps(horizons_s, cfg.data.rate_hz)))
    results = []
    for (wd, cfg, models, steps), name in zip(loaded, _names(workdirs)):
        longest = max(steps)
        if progress:
            print(f"{name}: preparing the test split with {longest}-step futures", file=sys.stderr, flush=True)
        arrays, _ = long_test_split(cfg, wd, longest, progress)
        n = int(arrays["label"].shape[0])
        total = n * sum(n_stages(m, longest) for m in models.values())
        preds = {CV: baselines.constant_velocity(arrays["obs_xy"], arrays["obs_mask"], longest)}
        with tqdm(total=total, desc=f"{name}: rollout", unit="window", disable=not progress, file=sys.stderr) as bar:
            for model_name, kind in EXPORTS.items():
                try:
                    preds[model_name] = rollout(models[kind], arrays, longest, bar)
                except ValueError as e:  # e.g. a model with more neighbours than the prepared data holds
                    raise HorizonError(str(e).splitlines()[0]) from None
        results.append(Result(name, wd, cfg, float(cfg.data.rate_hz), int(cfg.data.t_pred), list(horizons_s), steps,
                              score(arrays, preds, longest), n))
    return results


# ---------------------------------------------------------------- tables and figure


def _pair(ade: float, fde: float) -> str:
    return f"{ade:.3f} / {fde:.3f}"


def _signed(v: float) -> str:
    return f"{v:+.3f}".replace("-", "−")


def column(h_s: float, n_steps: int, rate: float) -> str:
    return f"{h_s:g} s ({n_steps} steps = {n_steps / rate:.1f} s)"


def result_rows(res: Result) -> list:
    """CSV rows of one work dir: one per model and horizon."""
    rows = []
    for h_s, n_steps in zip(res.horizons_s, res.steps):
        i = n_steps - 1
        n = int(res.scores["windows"][i])
        for m in MODELS:
            ade, fde = res.scores[m][0][i], res.scores[m][1][i]
            rows.append({"kind": "measured", "name": res.name, "workdir": str(res.workdir), "data": describe(res.cfg),
                         "model": m, "horizon_s": h_s, "steps": n_steps, "seconds": round(n_steps / res.rate_hz, 6),
                         "rollout_stages": -(-n_steps // res.t_pred), "ADE": ade, "FDE": fde, "windows": n,
                         "windows_full_history": int(res.scores["full_history"][i]),
                         "note": "" if n else na_reason(res.cfg, n_steps / res.rate_hz)})
    return rows


def cited_rows() -> list:
    return [{"kind": "cited", "name": "thesis", "workdir": "", "data": c["dataset"], "model": c["model"],
             "horizon_s": c["horizon_s"], "steps": "", "seconds": c["horizon_s"], "rollout_stages": "", "ADE": c["ADE"],
             "FDE": c["FDE"], "windows": "", "windows_full_history": "",
             "note": "cited from ../shared/REFERENCE.md §1; not comparable"} for c in THESIS_CITED]


def md_table(header: list, rows: list) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(lines)


def result_table(res: Result) -> str:
    """Markdown: rows CV, context-free, context-based, their difference and the window counts; one column per horizon."""
    cols = [column(h, n, res.rate_hz) for h, n in zip(res.horizons_s, res.steps)]
    rows = []
    for m in MODELS:
        cells = []
        for n_steps in res.steps:
            ade, fde = res.scores[m][0][n_steps - 1], res.scores[m][1][n_steps - 1]
            cells.append(_pair(ade, fde) if np.isfinite(ade) else na_reason(res.cfg, n_steps / res.rate_hz))
        rows.append([m, *cells])
    diff, counts = [], []
    for n_steps in res.steps:
        i = n_steps - 1
        a = res.scores[CTX][0][i] - res.scores[FREE][0][i]
        f = res.scores[CTX][1][i] - res.scores[FREE][1][i]
        diff.append(f"{_signed(a)} / {_signed(f)}" if np.isfinite(a) else "–")
        counts.append(f"{int(res.scores['windows'][i])} ({int(res.scores['full_history'][i])})")
    rows += [["context-based − context-free", *diff], ["agent-windows (with full history)", *counts]]
    return md_table(["ADE / FDE [m]", *cols], rows)


def _stages_text(res: Result) -> str:
    parts = []
    for h, n in zip(res.horizons_s, res.steps):
        k = -(-n // res.t_pred)
        how = "the trained horizon, no rollout" if n == res.t_pred else f"{k} runtime call{'s' if k > 1 else ''}"
        parts.append(f"{h:g} s: {how}")
    return "; ".join(parts)


def section(res: Result) -> str:
    d = res.cfg.data
    longest = max(res.steps)
    lines = [
        f"### {res.name}",
        "",
        f"Work dir `{res.workdir}`: {describe(res.cfg)}; models trained to {res.t_pred} steps "
        f"({res.t_pred / res.rate_hz:.1f} s) at {res.rate_hz:g} Hz, {d.t_obs} observed steps. Test split prepared "
        f"again with {longest}-step futures: {res.n_test} agent-windows; each horizon counts the windows whose future "
        f"is known up to it. Rollout: {_stages_text(res)}.",
        "",
    ]
    if d.source == "eth_ucy" and d.test_windows == "standard":
        lines += ["The work dir's own test split is the standard Social-GAN windows (8 + 12 steps only); every "
                  "column here is on the training-rule windows of the same test/ folder, so the 5 s column is not "
                  "the benchmark's number.", ""]
    if d.source == "magni" and d.options.get("ids", "tracklet") == "tracklet":
        lines += ["THÖR-MAGNI tracklets are 8 s (20 samples; 19 on the 2.5 Hz grid, their times being 0.01 s off "
                  "it): a window with a known 5 s future has at most 7 observed steps, and none has 7.5 s or 10 s.",
                  ""]
    lines += [result_table(res), ""]
    return "\n".join(lines)


def thesis_section(results: list) -> str:
    rows = []
    for c in THESIS_CITED:
        rows.append([f"{c['dataset']} (cited, thesis)", f"{c['horizon_s']:g} s", f"model {c['model']}",
                     _pair(c["ADE"], c["FDE"]), "–"])
        for res in results:
            d = res.cfg.data
            if d.source != "eth_ucy" or d.options.get("fold") != c["fold"]:
                continue
            h = int(round(c["horizon_s"] * res.rate_hz))
            if h - 1 >= len(res.scores["windows"]):
                continue
            for m in MODELS:
                rows.append([f"{res.name} (ours)", f"{h / res.rate_hz:.1f} s", m,
                             _pair(res.scores[m][0][h - 1], res.scores[m][1][h - 1]),
                             str(int(res.scores["windows"][h - 1]))])
    found = len(rows) > len(THESIS_CITED)
    lines = ["## Thesis comparison (Tables 6.4-6.7)", "",
             "The thesis's numbers as cited in ../shared/REFERENCE.md §1 beside ours on the same scene"
             + ("." if found else " (no work dir of the eth fold was given, so only the cited row)."), "",
             md_table(["data", "horizon", "model", "ADE / FDE [m]", "windows"], rows), "",
             THESIS_NOTE, "", THESIS_MISSING, ""]
    return "\n".join(lines)


def markdown(results: list) -> str:
    lines = ["# Longer horizons (the thesis's Tables 6.1-6.3 and 6.4-6.7)", "",
             "ADE / FDE [m] of constant velocity, the context-free and the context-based model at each horizon; models "
             "trained at 5 s, longer horizons by autoregressive rollout of the exported model (context features of "
             "predicted frames from predicted positions; eval/horizons.py). Each horizon is scored on the windows "
             "whose future is known up to it (count in the last row; in brackets those with a full observed history); "
             "the windows thin out with the horizon, so two columns are not on the same windows and a curve in "
             "horizons.png can bend down.",
             "", "## Context-free vs context-based (Tables 6.1-6.3)", ""]
    for res in results:
        lines.append(section(res))
    lines.append(thesis_section(results))
    return "\n".join(lines).rstrip() + "\n"


def figure(results: list, path: Path) -> None:
    """ADE vs horizon (every step up to the longest) of the three models, one panel per work dir."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    ncols = min(len(results), 3)
    nrows = -(-len(results) // ncols)
    fig = Figure(figsize=(5.0 * ncols, 3.9 * nrows), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    for ax, res in zip(axes, results):
        x = np.arange(1, len(res.scores["windows"]) + 1) / res.rate_hz
        for m in MODELS:
            ade = res.scores[m][0]
            ax.plot(x, ade, color=COLORS[m], lw=1.8 if m in EXPORTS else 1.3, ls="-" if m in EXPORTS else "--", label=m)
            pts = np.array(res.steps) - 1
            ax.plot(x[pts], ade[pts], "o", color=COLORS[m], ms=5)
        ax.axvline(res.t_pred / res.rate_hz, color="0.5", lw=0.8, ls=":")
        ax.text(res.t_pred / res.rate_hz, 0.98, " trained horizon", transform=ax.get_xaxis_transform(), fontsize=8,
                va="top", color="0.35")
        ax.set_xlabel("horizon [s]")
        ax.set_ylabel("ADE [m]")
        ax.set_xlim(0, x[-1] + 0.5 / res.rate_hz)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
        ax.set_title(f"{res.name} ({res.n_test} test windows)", fontsize=10)
        ax.legend(frameon=False, fontsize=8, loc="upper left")
    for ax in axes[len(results):]:
        ax.set_visible(False)
    fig.suptitle("ADE vs horizon; trained at 5 s,\nlonger horizons by rollout (dots: the tabled horizons)", fontsize=10)
    fig.savefig(path, dpi=110)


def write(results: list, out: Path) -> dict:
    """Write horizons.md, horizons.csv and horizons.png into out, all or nothing: rendered in a temporary folder
    beside it, then moved in (data_prep.tracks.output_folder; OutputError naming out when it cannot be written)."""
    import pandas as pd

    from data_prep.tracks import output_folder

    with output_folder(out) as tmp:
        md = markdown(results)
        (tmp / "horizons.md").write_text(md)
        rows = [r for res in results for r in result_rows(res)] + cited_rows()
        pd.DataFrame(rows).to_csv(tmp / "horizons.csv", index=False)
        figure(results, tmp / "horizons.png")
    return {name: out / name for name in ("horizons.md", "horizons.csv", "horizons.png")}


# ---------------------------------------------------------------- CLI


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.horizons", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("workdirs", nargs="+", metavar="WORKDIR", help="trained work dir(s) of the main job")
    parser.add_argument("--out", required=True, help="output folder for horizons.{md,csv,png}")
    parser.add_argument("--horizons", default=",".join(f"{h:g}" for h in DEFAULT_HORIZONS_S),
                        help="prediction horizons in seconds, comma-separated (default: %(default)s)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bars")
    args = parser.parse_args(argv)
    try:
        results = evaluate_all(args.workdirs, parse_horizons(args.horizons), progress=not args.no_progress)
    except HorizonError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        paths = write(results, Path(args.out))  # all or nothing
    except OSError as e:  # data_prep.tracks.OutputError: "<out>: cannot write (<cause>)"
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(paths["horizons.md"].read_text())
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
