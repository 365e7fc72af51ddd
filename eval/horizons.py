"""Longer horizons (the thesis's Tables 6.1-6.7): constant velocity, context-free and context-based
at 5, 7.5 and 10 s, with models trained at 5 s.

    python -m eval.horizons WORKDIR [WORKDIR ...] --out DIR [--horizons 5,7.5,10] [--no-progress]

A WORKDIR is a trained work dir of the main job (config.json, export/context.npz, export/free.npz).
Its models were trained to predict the config's t_pred steps (12 at 2.5 Hz = 4.8 s, the "5 s" of
the thesis). A horizon h [s] is cut at round(h * rate_hz) steps of the model rate (Python's round,
ties to even): at 2.5 Hz 5 s -> 12 steps (4.8 s, exactly the trained horizon, so no rollout),
7.5 s -> 19 steps (7.6 s), 10 s -> 25 steps (10.0 s); tables give both the requested and the actual
seconds.

Rollout. The autoregressive rollout of the exported numpy model (eval/rollout.py) is the only
way a model trained at 5 s predicts 10 s: predict t_pred steps, append the predictions to every
agent's history, recompute the inputs of everyone at the same scene and present time (jointly,
with the cluster features of predicted frames from predicted positions) and predict again, until
the longest horizon is covered (at 2.5 Hz: 12 + 12 + 1 of 12 steps).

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
                (Tables 6.1-6.7): every number of those tables as ../shared/REFERENCE.md §1 quotes
                them, beside ours (same model and horizon; 6.5-6.7 on the same scene), with a note
                on comparability (none: other data, split and protocol)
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

from eval import workdir as layout
from eval.names import COLORS, CTX, CV, EXPORTS, FREE, HORIZON_MODELS
from eval.rollout import n_stages, rollout
from eval.tables import markdown_rows
from export.robot import features, runtime

DEFAULT_HORIZONS_S = (5.0, 7.5, 10.0)  # the thesis's prediction windows [s]

# The thesis's Tables 6.1-6.7 as ../shared/REFERENCE.md §1 quotes them, as printed (strings: no digit added or
# dropped). Its own metrics: ADE summed over the steps, MR inverted. "fold": the ETH/UCY fold of ours beside it.
_ATC, _ETH, _ZARA = ("ATC", None), ("ETH-UNIV", "eth"), ("UCY-ZARA01", "zara1")


def _thesis(table, data, horizon_s, model, ade="", fde="", mr="", maxdist="", iou="", note="", cited=False):
    return {"table": table, "dataset": data[0], "fold": data[1], "horizon_s": horizon_s, "model": model, "ADE": ade,
            "FDE": fde, "MR": mr, "MaxDist": maxdist, "IoU": iou, "note": note, "cited_there": cited}


THESIS_CITED = (
    _thesis("6.1", _ATC, 5.0, FREE, "4.456", "6.323", "0.651", "13.04", "0.443"),
    _thesis("6.1", _ATC, 5.0, CTX, "4.074", "6.002", "0.683", "13.14", "0.489"),
    _thesis("6.2", _ATC, 7.5, FREE, "10.45", "13.01", "0.443", "31.07", "0.321"),
    _thesis("6.2", _ATC, 7.5, CTX, "11.03", "12.92", "0.422", "26.03", "0.309"),
    _thesis("6.3", _ATC, 10.0, FREE, "16.89", "22.34", "0.278", "47.32", "0.175"),
    _thesis("6.3", _ATC, 10.0, CTX, "16.77", "23.04", "0.269", "45.89", "0.182"),
    _thesis("6.4", _ATC, 10.0, CTX, note="as Table 6.3"),
    _thesis("6.4", _ATC, 10.0, "CLiFF-LHMP", "8.826", "17.441", cited=True),
    _thesis("6.5", _ETH, 5.0, CTX, "0.521", "0.528", "0.977", "5.111", "0.787"),
    _thesis("6.5", _ETH, 5.0, "VLSTN", "0.031", "0.072", cited=True),
    _thesis("6.5", _ETH, 5.0, "SRNN", "0.015", "0.033", cited=True),
    _thesis("6.5", _ETH, 5.0, "MESRNN", "0.013", "0.026", cited=True),
    _thesis("6.5", _ETH, 5.0, "SATTN", "0.33", "3.92", cited=True),
    _thesis("6.5", _ETH, 5.0, "Trajectron++", "0.41", "1.07", cited=True),
    _thesis("6.6", _ZARA, 5.0, CTX, "0.507", "0.518", "0.978", "5.110", "0.788"),
    _thesis("6.6", _ZARA, 5.0, "VLSTN", "0.059", "0.157", cited=True),
    _thesis("6.6", _ZARA, 5.0, "SRNN", "0.022", "0.056", cited=True),
    _thesis("6.6", _ZARA, 5.0, "MESRNN", "0.007", "0.016", cited=True),
    _thesis("6.6", _ZARA, 5.0, "SATTN", "0.20", "0.52", cited=True),
    _thesis("6.6", _ZARA, 5.0, "Trajectron++", "0.30", "0.77", cited=True),
    _thesis("6.7", _ZARA, 5.0, CTX, note="as Table 6.6 (MR and IoU printed swapped)"),
    _thesis("6.7", _ZARA, 5.0, "LSTM", "0.410", "0.880", cited=True),
    _thesis("6.7", _ZARA, 5.0, "S-LSTM", "0.470", "1.00", cited=True),
)
THESIS_NOTE = (
    "Comparability: none -- other data, split and protocol (../shared/REFERENCE.md §1: trained on JRDB, 5 s windows of "
    "35 poses at a claimed 7.5 Hz, ATC not resampled, padding counted, ADE summed over the steps, MR inverted); the "
    "thesis's numbers are quoted as printed, ours are means over the known future steps of our own test splits."
)
THESIS_MISSING = (
    "ATC (Tables 6.1-6.4) is not in ../shared/data, so no row of ours is on the thesis's data there: Tables 6.1-6.3 "
    "put every given work dir beside it at the same horizon and model. ETH-UNIV is put beside our eth fold (biwi_eth, "
    "the usual name of that scene), UCY-ZARA01 beside zara1; the thesis's ETH/UCY tables have no context-free row "
    "and no 7.5 or 10 s column."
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


# ---------------------------------------------------------------- work dirs


def load_workdir(workdir: Path):
    """(Config, {kind: Model}) of a work dir, checked against each other."""
    from configs.schema import from_json

    try:
        files = layout.locate(workdir)
    except layout.WorkdirError as e:
        raise HorizonError(str(e)) from None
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
    if layout.simulated_by(workdir, cfg.sim):
        from data_prep.tracks import read_tracks_csv

        return read_tracks_csv(layout.raw_tracks_path(workdir)), json.loads(layout.kinds_path(workdir).read_text())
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
            raise HorizonError(f"{layout.config_path(workdir)}: data.source {cfg.data.source!r} holds windows of "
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


def evaluate_all(workdirs: list, horizons_s: list, progress: bool = True) -> list:
    """[Result] of every work dir (all loaded and checked before the first is evaluated)."""
    from tqdm.auto import tqdm

    from eval import baselines

    loaded = []
    for wd in workdirs:
        cfg, models = load_workdir(Path(wd))
        loaded.append((Path(wd), cfg, models, horizon_steps(horizons_s, cfg.data.rate_hz)))
    results = []
    for (wd, cfg, models, steps), name in zip(loaded, layout.names(workdirs)):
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
        for m in HORIZON_MODELS:
            ade, fde = res.scores[m][0][i], res.scores[m][1][i]
            rows.append({"kind": "measured", "name": res.name, "workdir": str(res.workdir), "data": describe(res.cfg),
                         "model": m, "horizon_s": h_s, "steps": n_steps, "seconds": round(n_steps / res.rate_hz, 6),
                         "rollout_stages": -(-n_steps // res.t_pred), "ADE": ade, "FDE": fde, "windows": n,
                         "windows_full_history": int(res.scores["full_history"][i]),
                         "note": "" if n else na_reason(res.cfg, n_steps / res.rate_hz)})
    return rows


def cited_rows() -> list:
    rows = []
    for c in THESIS_CITED:
        where = "cited in the thesis's Table" if c["cited_there"] else "the thesis's Table"
        rows.append({"kind": "cited", "name": "thesis", "workdir": "", "data": c["dataset"], "model": c["model"],
                     "horizon_s": c["horizon_s"], "steps": "", "seconds": c["horizon_s"], "rollout_stages": "",
                     "ADE": c["ADE"], "FDE": c["FDE"], "windows": "", "windows_full_history": "",
                     "note": f"{where} {c['table']}{', ' + c['note'] if c['note'] else ''}, from "
                             f"../shared/REFERENCE.md §1 (its metrics); not comparable",
                     "table": c["table"], "MR": c["MR"], "MaxDist": c["MaxDist"], "IoU": c["IoU"]})
    return rows


def result_table(res: Result) -> str:
    """Markdown: rows CV, context-free, context-based, their difference and the window counts; one column per horizon."""
    cols = [column(h, n, res.rate_hz) for h, n in zip(res.horizons_s, res.steps)]
    rows = []
    for m in HORIZON_MODELS:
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
    return markdown_rows(["ADE / FDE [m]", *cols], rows)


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


def _ours(res: Result, model: str, horizon_s: float) -> str:
    """ADE / FDE of one of our models at horizon_s (round(h * rate) steps), or why there is none."""
    h = int(round(horizon_s * res.rate_hz))
    if h > len(res.scores["windows"]):
        return f"not run (longest {len(res.scores['windows']) / res.rate_hz:.1f} s)"
    ade, fde = res.scores[model][0][h - 1], res.scores[model][1][h - 1]
    return _pair(ade, fde) if np.isfinite(ade) else na_reason(res.cfg, h / res.rate_hz)


def _thesis_cells(c: dict) -> list:
    if c["note"]:
        return [c["note"], "–"]
    metrics = " / ".join(c[k] for k in ("MR", "MaxDist", "IoU") if c[k])
    return [f"{c['ADE']} / {c['FDE']}", metrics or "–"]


def thesis_section(results: list) -> str:
    own = [c for c in THESIS_CITED if c["table"] in ("6.1", "6.2", "6.3")]
    head = ["table", "horizon", "model", "thesis, ATC: ADE / FDE", "thesis: MR / MaxDist / IoU",
            *[f"{res.name} (ours): ADE / FDE" for res in results]]
    rows = [[c["table"], f"{c['horizon_s']:g} s", c["model"], *_thesis_cells(c),
             *[_ours(res, c["model"], c["horizon_s"]) for res in results]] for c in own]
    against = []
    for c in THESIS_CITED:
        if c in own:
            continue
        first = [c["table"], f"{c['dataset']}, {c['horizon_s']:g} s", f"{c['model']} (cited there)" if c["cited_there"]
                 else c["model"], *_thesis_cells(c)]
        if c["cited_there"]:
            against.append([*first, "", "", ""])
            continue
        mine = [res for res in results if c["fold"] and res.cfg.data.source == "eth_ucy"
                and res.cfg.data.options.get("fold") == c["fold"]]
        if not mine:
            why = "no ATC data here" if c["fold"] is None else f"no work dir of the {c['fold']} fold given"
            against.append([*first, why, "–", "–"])
        for k, res in enumerate(mine):
            h = int(round(c["horizon_s"] * res.rate_hz))
            n = str(int(res.scores["windows"][h - 1])) if h <= len(res.scores["windows"]) else "–"
            against.append([*(first if k == 0 else ["", "", "", "", ""]), f"{res.name}, {h / res.rate_hz:.1f} s",
                            _ours(res, c["model"], c["horizon_s"]), n])
    lines = ["## Thesis comparison (Tables 6.1-6.7)", "",
             THESIS_NOTE, "",
             "Tables 6.1-6.3 (context-free vs context-based at 5, 7.5 and 10 s): the thesis's numbers as "
             "../shared/REFERENCE.md §1 quotes them, beside ours at the same horizon (round(h x rate) steps, e.g. "
             "5 s = 12 steps = 4.8 s at 2.5 Hz) and model on every work dir given.", "",
             markdown_rows(head, rows), "",
             "Tables 6.4-6.7 (the thesis's context-based model and the methods it cites): beside ours on the same "
             "scene.", "",
             markdown_rows(["table", "thesis: data, horizon", "model", "thesis: ADE / FDE", "thesis: MR / MaxDist / IoU",
                            "ours: work dir, horizon", "ours: ADE / FDE", "ours: windows"], against), "",
             THESIS_MISSING, ""]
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
        for m in HORIZON_MODELS:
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
    beside it, then moved in (export.files.output_folder; OutputError naming out when it cannot be written)."""
    import pandas as pd

    from export.files import output_folder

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
    except OSError as e:  # export.files.OutputError: "<out>: cannot write (<cause>)"
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(paths["horizons.md"].read_text())
    print("wrote " + ", ".join(str(p) for p in paths.values()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
