"""Evaluation report of trained work dirs: markdown + CSV tables and PNG figures, from the exports.

    python -m eval.report WORKDIR [WORKDIR ...] [--out DIR] [--split test] [--no-progress]
    python -m eval.report --ablation NAME=DIR[,DIR...] [NAME=DIR[,DIR...] ...] --out DIR   (eval/ablation.py)

For every work dir (the main job's layout: config.json, data/<split>.npz, export/{context,free}.npz)
the prepared split is predicted by both exported models through the numpy runtime (no JAX, no
retraining) and by three baselines, and scored with eval.metrics (thresholds from the eval section
of the work dir's config.json):

  models       constant velocity (last step), constant velocity (mean), least-squares line,
               context-free, context-based. The last-step baseline uses the last observed
               displacement (0 when the previous step is padded); the mean and least-squares
               baselines use only each window's valid observed steps (on full histories they are
               exactly eval.baselines.cv_mean / ls_line).
  tables       metrics (ADE, FDE, miss rate, MaxDist, IoU, context accuracy), error by horizon,
               context head vs label (3x3, windows with label -1 left out) and, on simulated data
               (kind >= 0), label rule vs true scene kind and context head vs true scene kind.
  figures      trajectories.png (good / median / bad case by the context-based model's FDE,
               percentiles 10 / 50 / 90), horizon.png (mean error vs seconds ahead),
               confusion.png (annotated heatmaps of the 3x3 tables).

Writes DIR/report.md (opening with the headline numbers), one CSV per table and the PNGs. DIR
defaults to WORKDIR/report for one work dir and is required for several; then every work dir gets
a section and a sub-folder DIR/<name>/, and report.md adds combined ADE and FDE tables (one row
per model, one column per work dir, and their mean). A work dir without its prepared split, its
config.json or an export is refused with one line naming the missing file (exit 2); nothing is
written then.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from configs.schema import EvalConfig
from data_prep import tensors
from eval import baselines, evaluate, metrics
from eval import workdir as layout
from eval.baselines import cv_mean_masked, ls_line_masked
from eval.names import COLORS, CTX, CV_LAST, CV_MEAN, EXPORTS, FREE, LS, REPORT_MODELS
from eval.rollout import predict
from eval.tables import markdown
from export.robot import runtime

CASES = (("good", 10), ("median", 50), ("bad", 90))  # trajectory cases: context-based FDE percentile
METRIC_COLUMNS = {  # evaluate.evaluate's column -> report column; lower is better unless listed in HIGHER
    "ADE": "ADE [m]",
    "FDE": "FDE [m]",
    "miss_rate": "miss rate",
    "MaxDist": "MaxDist [m]",
    "IoU": "IoU",
    "ctx_acc": "context acc.",
}
HIGHER = ("IoU",)
METRIC_BOLD = {c: ("max" if k in HIGHER else "min") for k, c in METRIC_COLUMNS.items() if k != "ctx_acc"}  # best in bold


class ReportError(ValueError):
    """A work dir that cannot be reported on; the message is one line naming the file."""


# ---------------------------------------------------------------- loading


def locate(workdir: Path, split: str) -> dict:
    """The files a report needs (eval.workdir.locate): {"config", "data", <kind>...}; ReportError naming the first
    missing one."""
    try:
        return layout.locate(workdir, split)
    except layout.WorkdirError as e:
        raise ReportError(str(e)) from None


def eval_config(cfg_path: Path) -> EvalConfig:
    section = json.loads(cfg_path.read_text()).get("eval", {})
    known = {f.name for f in dataclasses.fields(EvalConfig)}
    return EvalConfig(**{k: v for k, v in section.items() if k in known})


def _check_model(model, meta: dict, data_path: Path) -> None:
    for key in ("t_obs", "t_pred"):
        if int(model.header[key]) != int(meta[key]):
            raise ReportError(f"{model.source}: {key}={model.header[key]}, but {data_path} has {meta[key]}")
    if list(model.header["feature_names"]) != list(meta["feature_names"]):
        raise ReportError(f"{model.source}: context features differ from those of {data_path}")
    if abs(float(model.header["rate_hz"]) - float(meta["rate_hz"])) > 1e-6:
        raise ReportError(f"{model.source}: rate {model.header['rate_hz']} Hz, but {data_path} is at {meta['rate_hz']} Hz")


# ---------------------------------------------------------------- evaluation


@dataclasses.dataclass
class Result:
    """Everything one work dir's section needs."""

    name: str
    workdir: Path
    split: str
    files: dict
    arrays: dict
    meta: dict
    eval_cfg: EvalConfig
    preds: dict  # model -> (N, P, 2)
    logits: np.ndarray  # (N, 3) of the context-based model
    headers: dict  # kind -> export header
    metrics: pd.DataFrame = None
    metrics_full: pd.DataFrame = None  # the same on full-history windows only (None when no history is padded)
    horizon: pd.DataFrame = None
    horizon_counts: np.ndarray = None
    confusions: dict = dataclasses.field(default_factory=dict)  # table name -> (DataFrame, title, caption)
    cases: list = dataclasses.field(default_factory=list)


def load(files: dict) -> tuple:
    """(arrays, meta, {kind: Model}) of located files; ReportError on unreadable or mismatched ones."""
    try:
        arrays, meta = tensors.load(files["data"])
        models = {kind: runtime.Model.load(files[kind]) for kind in EXPORTS.values()}
    except (tensors.TensorFileError, runtime.ModelFileError) as e:
        raise ReportError(str(e).splitlines()[0]) from None
    if arrays["label"].shape[0] == 0:
        raise ReportError(f"{files['data']}: no agent-windows")
    for m in models.values():
        _check_model(m, meta, files["data"])
    return arrays, meta, models


def confusion_frame(rows, cols, row_names, col_names, corner: str) -> pd.DataFrame:
    """3x3 counts, rows = `rows` classes, columns = `cols` classes (entries with a negative row class skipped)."""
    cm = metrics.context_confusion(cols, rows, len(row_names))
    df = pd.DataFrame(cm, index=pd.Index(list(row_names), name=corner), columns=list(col_names))
    return df


def metric_table(arrays: dict, preds: dict, logits, cfg: EvalConfig) -> pd.DataFrame:
    table = evaluate.evaluate(arrays, {m: (preds[m], logits if m == CTX else None) for m in REPORT_MODELS}, cfg)
    return table.rename(columns=METRIC_COLUMNS)[["model", *METRIC_COLUMNS.values(), "windows"]]


def score(res: Result) -> None:
    a, meta, cfg = res.arrays, res.meta, res.eval_cfg
    res.metrics = metric_table(a, res.preds, res.logits, cfg)
    full = a["obs_mask"].all(axis=1)
    if full.any() and not full.all():
        res.metrics_full = metric_table({k: v[full] for k, v in a.items()}, {m: p[full] for m, p in res.preds.items()},
                                        res.logits[full], cfg)

    rate = float(meta["rate_hz"])
    rows, counts = [], None
    for m in REPORT_MODELS:
        s, c = metrics.by_horizon(res.preds[m], a["fut_xy"], a["fut_mask"])
        counts = c
        rows.append([m, *np.where(c > 0, s / np.maximum(c, 1), np.nan)])
    cols = [f"{(k + 1) / rate:.1f} s" for k in range(a["fut_xy"].shape[1])]
    res.horizon = pd.DataFrame(rows, columns=["model", *cols])
    res.horizon_counts = np.asarray(counts)

    classes = list(meta["context_classes"])
    head = np.argmax(res.logits, axis=-1)
    label = a["label"]
    n_lab = int((label >= 0).sum())
    acc = float(res.metrics.loc[res.metrics["model"] == CTX, "context acc."].iloc[0])
    res.confusions["context_confusion"] = (
        confusion_frame(label, head, classes, classes, "label \\ context head"),
        f"context head vs label (acc. {acc:.3f}, {n_lab} windows)",
        f"Rows: the context label of the window (the label rule on the future frames); columns: the context-based "
        f"model's predicted class. {n_lab} labelled windows; {int((label < 0).sum())} with label -1 (no one "
        f"present in the future frames) are left out.",
    )
    kind = a["kind"]
    if (kind >= 0).any():
        kinds = list(meta["kinds"])
        ok = (kind >= 0) & (label >= 0)
        res.confusions["label_vs_kind"] = (
            confusion_frame(kind[ok], label[ok], kinds, classes, "true kind \\ label"),
            f"label rule vs true scene kind ({int(ok.sum())} windows)",
            f"Rows: the true kind of the simulated scene; columns: the context label rule. {int(ok.sum())} windows "
            f"with a known kind and a defined label.",
        )
        ok = kind >= 0
        agree = float(np.mean(head[ok] == kind[ok]))
        res.confusions["head_vs_kind"] = (
            confusion_frame(kind[ok], head[ok], kinds, classes, "true kind \\ context head"),
            f"context head vs true scene kind (agreement {agree:.3f}, {int(ok.sum())} windows)",
            "Rows: the true kind of the simulated scene; columns: the context-based model's predicted class; "
            "every window with a known kind.",
        )
    res.cases = pick_cases(res)


def pick_cases(res: Result) -> list:
    """[(case, percentile, window index, error, error name)] by the context-based model's FDE."""
    a = res.arrays
    err = metrics.errors(res.preds[CTX], a["fut_xy"])
    final = a["fut_mask"][:, -1]
    if final.any():
        cand, values, what = np.nonzero(final)[0], err[final, -1], "FDE"
    else:  # no window with a known final step: per-window ADE
        m = a["fut_mask"]
        cand = np.nonzero(m.any(axis=1))[0]
        values = (np.where(m, err, 0).sum(1) / np.maximum(m.sum(1), 1))[cand]
        what = "ADE"
    out = []
    for case, q in CASES:
        target = np.percentile(values, q)
        i = int(np.argmin(np.abs(values - target)))
        out.append((case, q, int(cand[i]), float(values[i]), what))
    return out


def run_all(workdirs: list, split: str, progress: bool) -> list:
    names = layout.names(workdirs)
    located = [(Path(w), n, locate(Path(w), split)) for w, n in zip(workdirs, names)]  # refuse early
    loaded = [(w, n, f, *load(f)) for w, n, f in located]  # all read before anything is written
    total = sum(2 * a["label"].shape[0] for _, _, _, a, _, _ in loaded)
    results = []
    with tqdm(total=total, desc="evaluate", unit="window", disable=not progress, file=sys.stderr) as bar:
        for wd, name, files, arrays, meta, models in loaded:
            bar.set_postfix_str(name)
            t_pred = int(meta["t_pred"])
            preds = {
                CV_LAST: baselines.constant_velocity(arrays["obs_xy"], arrays["obs_mask"], t_pred),
                CV_MEAN: cv_mean_masked(arrays["obs_xy"], arrays["obs_mask"], t_pred),
                LS: ls_line_masked(arrays["obs_xy"], arrays["obs_mask"], t_pred),
            }
            logits = None
            for model_name, kind in EXPORTS.items():
                preds[model_name], lg = predict(models[kind], arrays, bar)
                if kind == "context":
                    logits = lg
            res = Result(name, wd, split, files, arrays, meta, eval_config(files["config"]), preds, logits,
                         {k: m.header for k, m in models.items()})
            score(res)
            results.append(res)
    return results


# ---------------------------------------------------------------- figures (matplotlib, Agg canvas, no display)


def _figure(figsize, layout="constrained"):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout=layout)
    FigureCanvasAgg(fig)
    return fig


def horizon_plot(res: Result, path: Path) -> None:
    rate = float(res.meta["rate_hz"])
    t_pred = res.horizon.shape[1] - 1
    x = np.arange(1, t_pred + 1) / rate
    fig = _figure((7.0, 4.5))
    ax = fig.add_subplot()
    for _, row in res.horizon.iterrows():
        m = row["model"]
        ax.plot(x, row.to_numpy()[1:].astype(float), marker="o", ms=3.5, lw=1.8 if m in EXPORTS else 1.3,
                color=COLORS[m], ls="-" if m in EXPORTS else "--", label=m)
    ax.set_xlabel("seconds ahead [s]")
    ax.set_ylabel("mean error [m]")
    ax.set_xlim(0, x[-1] + 0.5 / rate)
    ax.set_ylim(bottom=0)
    ax.grid(alpha=0.3)
    ax.legend(frameon=False)
    ax.set_title(f"{res.name}: error by horizon ({res.split} split, {res.arrays['label'].shape[0]} windows)")
    fig.savefig(path, dpi=120)


def confusion_plot(res: Result, path: Path) -> None:
    panels = list(res.confusions.values())
    fig = _figure((4.6 * len(panels), 4.4))
    axes = fig.subplots(1, len(panels), squeeze=False)[0]
    for ax, (df, title, _) in zip(axes, panels):
        cm = df.to_numpy().astype(float)
        frac = cm / np.maximum(cm.sum(axis=1, keepdims=True), 1)
        ax.imshow(frac, cmap="Blues", vmin=0, vmax=1)
        for i in range(cm.shape[0]):
            for j in range(cm.shape[1]):
                pct = f"{100 * frac[i, j]:.0f} %" if cm[i].sum() else "–"  # an empty row has no share
                ax.text(j, i, f"{int(cm[i, j])}\n{pct}", ha="center", va="center", fontsize=10,
                        color="white" if frac[i, j] > 0.6 else "black")
        rows, cols = df.index.name.split(" \\ ")
        ax.set_xticks(range(cm.shape[1]), list(df.columns))
        ax.set_yticks(range(cm.shape[0]), list(df.index), rotation=90, va="center")
        ax.set_xlabel(cols)
        ax.set_ylabel(rows)
        ax.set_title(title.replace(" (", "\n("), fontsize=10)
    fig.suptitle(f"{res.name}: context ({res.split} split; cells: count and % of the row)", fontsize=11)
    fig.savefig(path, dpi=120)


def _case_title(res: Result, case: str, q: int, i: int, err: float, what: str) -> str:
    a, meta = res.arrays, res.meta
    classes = list(meta["context_classes"])
    lab = classes[a["label"][i]] if a["label"][i] >= 0 else "undefined"
    head = classes[int(np.argmax(res.logits[i]))]
    scenes = meta.get("scenes", [])
    scene = scenes[a["scene"][i]] if 0 <= a["scene"][i] < len(scenes) else str(a["scene"][i])
    kind = f", true kind {meta['kinds'][a['kind'][i]]}" if a["kind"][i] >= 0 else ""
    return (f"{case}: context-based {what} {err:.2f} m (p{q})\n{scene}, agent {a['agent_id'][i]}, t = {a['t_last'][i]:.1f} s\n"
            f"context: label {lab}, predicted {head}{kind}")


def trajectory_plot(res: Result, path: Path) -> None:
    a = res.arrays
    # square panels of equal-aspect axes: a fixed layout (constrained layout lets their titles overlap)
    fig = _figure((5.2 * len(res.cases), 6.8), layout=None)
    axes = fig.subplots(1, len(res.cases), squeeze=False)[0]
    fig.subplots_adjust(left=0.05, right=0.99, top=0.83, bottom=0.17, wspace=0.25)
    key = a["scene"].astype(np.int64) * (1 << 32) + np.round(a["t_last"] * float(res.meta["rate_hz"])).astype(np.int64)
    for ax, (case, q, i, err, what) in zip(axes, res.cases):
        om, fm = a["obs_mask"][i], a["fut_mask"][i]
        hist = a["obs_xy"][i][om]
        last = a["obs_xy"][i, -1]
        others = np.nonzero((key == key[i]) & (a["agent_id"] != a["agent_id"][i]))[0]
        for j, o in enumerate(others):
            oxy = a["obs_xy"][o][a["obs_mask"][o]]
            ax.plot(oxy[:, 0], oxy[:, 1], color="0.65", lw=1.0, zorder=1,
                    label=f"other people ({len(others)})" if j == 0 else None)
            ax.plot(*oxy[-1], "o", color="0.65", ms=4, zorder=1)
        fut = np.vstack([last, a["fut_xy"][i][fm]])
        pts = [hist, fut]
        for m in REPORT_MODELS:
            p = np.vstack([last, res.preds[m][i]])
            pts.append(p)
            ax.plot(p[:, 0], p[:, 1], color=COLORS[m], lw=2.0 if m in EXPORTS else 1.4,
                    ls="-" if m in EXPORTS else "--", marker=".", ms=4, zorder=3, label=m)
        ax.plot(fut[:, 0], fut[:, 1], color="tab:green", lw=2.6, marker="o", ms=3.5, zorder=4, label="true future")
        ax.plot(hist[:, 0], hist[:, 1], color="black", lw=2.6, marker="o", ms=3.5, zorder=5, label="observed")
        ax.plot(*last, "o", color="black", ms=7, zorder=6)
        allp = np.vstack(pts)
        lo, hi = allp.min(axis=0), allp.max(axis=0)
        centre, half = (lo + hi) / 2, max(0.6 * float(np.max(hi - lo)) + 0.5, 1.5)  # zoomed on this window
        ax.set_xlim(centre[0] - half, centre[0] + half)
        ax.set_ylim(centre[1] - half, centre[1] + half)
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(_case_title(res, case, q, i, err, what), fontsize=9.5)
    handles, labels = {}, {}
    for ax in axes:
        for hd, lb in zip(*ax.get_legend_handles_labels()):
            key_lb = lb.split(" (")[0] if lb.startswith("other people") else lb
            if key_lb not in handles:
                handles[key_lb], labels[key_lb] = hd, ("other people present" if key_lb == "other people" else lb)
    order = [k for k in ("observed", "true future", *REPORT_MODELS, "other people") if k in handles]
    fig.legend([handles[k] for k in order], [labels[k] for k in order], loc="lower center", ncol=4,
               frameon=False, fontsize=9)
    fig.suptitle(f"{res.name}: predicted vs true trajectories ({res.split} split)", fontsize=11, y=0.985)
    fig.savefig(path, dpi=110)


# ---------------------------------------------------------------- markdown and CSV


def md_table(df: pd.DataFrame, index: bool = False, bold: dict | None = None) -> str:
    """GitHub markdown (eval.tables.markdown), non-finite values as "–"; bold = {column: "min" | "max"}."""
    return markdown(df, index=index, bold=bold, nonfinite="–")


def _pct(new: float, ref: float) -> str:
    return f"{100.0 * (new - ref) / ref:+.1f} %".replace("-", "−") if ref else "n/a"


def headline(names_scores: dict, where: str) -> str:
    """names_scores: {model: (ADE, FDE)} -> one sentence on the best model (by ADE) vs constant velocity."""
    best = min(names_scores, key=lambda m: (names_scores[m][0], names_scores[m][1]))
    cv_a, cv_f = names_scores[CV_LAST]
    if best == CV_LAST:
        other = min((m for m in names_scores if m != CV_LAST), key=lambda m: names_scores[m][0])
        a, f = names_scores[other]
        return (f"{where}: constant velocity (last step) is the best model, ADE {cv_a:.3f} m / FDE {cv_f:.3f} m; "
                f"the best other model, {other}, reaches {a:.3f} m / {f:.3f} m ({_pct(a, cv_a)} / {_pct(f, cv_f)}).")
    a, f = names_scores[best]
    return (f"{where}: the best model, {best}, reaches ADE {a:.3f} m / FDE {f:.3f} m against constant velocity "
            f"(last step) {cv_a:.3f} m / {cv_f:.3f} m ({_pct(a, cv_a)} / {_pct(f, cv_f)}).")


def _ade_fde(res: Result) -> dict:
    t = res.metrics.set_index("model")
    return {m: (float(t.loc[m, "ADE [m]"]), float(t.loc[m, "FDE [m]"])) for m in REPORT_MODELS}


def _where(res: Result) -> str:
    return f"**{res.name}, {res.split} split** ({res.arrays['label'].shape[0]} agent-windows)"


def section(res: Result, out: Path, rel: str, level: int, lead: str = "") -> str:
    """Write the work dir's CSVs and PNGs under out/rel; return its markdown (links relative to out)."""
    d = out / rel if rel else out
    d.mkdir(parents=True, exist_ok=True)

    def link(fname):
        return f"{rel}/{fname}" if rel else fname

    a, meta, cfg = res.arrays, res.meta, res.eval_cfg
    h = "#" * level
    n = a["label"].shape[0]
    padded = int((~a["obs_mask"].all(axis=1)).sum())
    final = int(a["fut_mask"][:, -1].sum())
    t_obs, t_pred, rate = int(meta["t_obs"]), int(meta["t_pred"]), float(meta["rate_hz"])
    n_scenes = len(np.unique(a["scene"]))
    lines = [
        f"{h} {res.name}",
        "",
        *([lead, ""] if lead else []),
        f"Work dir `{res.workdir}`; data `{res.files['data']}` (source: {meta.get('source', '?')}), {res.split} split: "
        f"{n} agent-windows in {n_scenes} scene{'' if n_scenes == 1 else 's'}, {t_obs} observed + {t_pred} predicted steps at "
        f"{rate:g} Hz ({t_obs / rate:.1f} s + {t_pred / rate:.1f} s). Models: `{res.files['context']}` and "
        f"`{res.files['free']}` (numpy runtime, trained on {res.headers['context'].get('training_data', '?')}).",
        "",
    ]

    res.metrics.to_csv(d / "metrics.csv", index=False)
    lines += [
        f"{h}# Metrics",
        "",
        f"ADE over every valid future step, FDE and miss rate (final error > {cfg.miss_threshold_m:g} m) over the "
        f"{final} windows whose final step is known, MaxDist the largest error per window, IoU of {cfg.iou_box_m:g} m "
        f"boxes (thresholds from config.json), context accuracy over the {int((a['label'] >= 0).sum())} labelled "
        f"windows; best value in bold. CSV: [metrics.csv]({link('metrics.csv')})",
        "",
        md_table(res.metrics, bold=METRIC_BOLD),
        "",
        f"History: {padded} of {n} windows ({100.0 * padded / n:.1f} %) have fewer than {t_obs} observed steps "
        f"(padded). {CV_LAST} extrapolates the last observed displacement (standing still when the step before the "
        f"present is padded); {CV_MEAN} and {LS} use only each window's valid observed steps (on full histories they are "
        f"the usual {t_obs}-step baselines; with 2 valid steps both reduce to constant velocity).",
        "",
    ]
    if res.metrics_full is not None:
        res.metrics_full.to_csv(d / "metrics_full_history.csv", index=False)
        n_full = int(res.metrics_full["windows"].iloc[0])
        lines += [
            f"The same on the {n_full} windows with a full {t_obs}-step history only (every baseline on its usual "
            f"input). CSV: [metrics_full_history.csv]({link('metrics_full_history.csv')})",
            "",
            md_table(res.metrics_full, bold=METRIC_BOLD),
            "",
        ]

    res.horizon.to_csv(d / "horizon.csv", index=False)
    horizon_plot(res, d / "horizon.png")
    counts = res.horizon_counts
    lines += [
        f"{h}# Error by horizon",
        "",
        f"Mean error [m] at each future step (seconds ahead = step / {rate:g} Hz) over the windows where that step "
        f"is known ({int(counts[0])} at {1 / rate:.1f} s … {int(counts[-1])} at {t_pred / rate:.1f} s). "
        f"CSV: [horizon.csv]({link('horizon.csv')})",
        "",
        md_table(res.horizon, bold={c: "min" for c in res.horizon.columns[1:]}),
        "",
        f"![error by horizon]({link('horizon.png')})",
        "",
    ]

    lines += [f"{h}# Context", ""]
    for key, (df, title, caption) in res.confusions.items():
        df.to_csv(d / f"{key}.csv")
        lines += [f"{title[0].upper()}{title[1:]}. {caption} CSV: [{key}.csv]({link(key + '.csv')})", "",
                  md_table(df, index=True), ""]
    confusion_plot(res, d / "confusion.png")
    lines += [f"![context confusion matrices]({link('confusion.png')})", ""]

    trajectory_plot(res, d / "trajectories.png")
    case_txt = "; ".join(f"{case}: {what} {err:.2f} m (p{q}), window {i}" for case, q, i, err, what in res.cases)
    lines += [
        f"{h}# Example trajectories",
        "",
        f"A good, a median and a bad case by the context-based model's {res.cases[0][4]} (percentiles 10 / 50 / 90 of "
        f"the windows with a known final step): {case_txt}. Black: observed history; green: true future; coloured: "
        f"every model's prediction; grey: the other people present at that moment (observed positions of the other "
        f"agent-windows with the same scene and present time, dot = present).",
        "",
        f"![example trajectories]({link('trajectories.png')})",
        "",
    ]
    return "\n".join(lines)


def combined_tables(results: list) -> dict:
    """{"combined_ade": df, "combined_fde": df}: one row per model, one column per work dir, and their mean."""
    out = {}
    for key, col in (("combined_ade", "ADE [m]"), ("combined_fde", "FDE [m]")):
        rows = []
        for m in REPORT_MODELS:
            vals = [float(r.metrics.set_index("model").loc[m, col]) for r in results]
            rows.append({"model": m, **{r.name: v for r, v in zip(results, vals)}, "mean": float(np.mean(vals))})
        out[key] = pd.DataFrame(rows)
    return out


def write_report(results: list, out: Path) -> Path:
    """Write report.md and its CSVs and figures into out, all or nothing: rendered in a temporary folder beside it,
    then moved in (export.files.output_folder; OutputError naming out when it cannot be written)."""
    from export.files import output_folder

    with output_folder(out) as tmp:
        _write_report(results, tmp)
    return out / "report.md"


def _write_report(results: list, out: Path) -> Path:
    if len(results) == 1:
        res = results[0]
        body = [headline(_ade_fde(res), _where(res)), "", section(res, out, "", 2)]
    else:
        comb = combined_tables(results)
        means = {m: (float(comb["combined_ade"].set_index("model").loc[m, "mean"]),
                     float(comb["combined_fde"].set_index("model").loc[m, "mean"])) for m in REPORT_MODELS}
        split = results[0].split
        where = (f"**{len(results)} work dirs ({', '.join(r.name for r in results)}), {split} split, mean of the work "
                 f"dirs**")
        wins = [r.name for r in results if min(_ade_fde(r)[m][0] for m in (FREE, CTX)) < _ade_fde(r)[CV_LAST][0]]
        head = headline(means, where) + (
            f" A network beats constant velocity (last step) on ADE in {len(wins)} of {len(results)}"
            + (f" ({', '.join(wins)})." if wins else "."))
        body = [head, ""]
        body += ["## Combined", "",
                 "ADE and FDE [m] of every model on every work dir and their unweighted mean; best value per column "
                 "in bold.", ""]
        for key, df in comb.items():
            df.to_csv(out / f"{key}.csv", index=False)
            body += [f"{'ADE' if key.endswith('ade') else 'FDE'} [m]. CSV: [{key}.csv]({key}.csv)", "",
                     md_table(df, bold={c: "min" for c in df.columns[1:]}), ""]
        for res in results:
            body += [section(res, out, res.name, 2, lead=headline(_ade_fde(res), _where(res))), ""]
    path = out / "report.md"
    path.write_text("\n".join(body).rstrip() + "\n")
    return path


# ---------------------------------------------------------------- CLI


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.report", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("workdirs", nargs="*", metavar="WORKDIR", help="trained work dir(s) of the main job")
    parser.add_argument("--out", help="output folder (default WORKDIR/report for one work dir; required for several "
                                      "and with --ablation)")
    parser.add_argument("--split", default="test", choices=("train", "val", "test"))
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")
    parser.add_argument("--ablation", nargs="+", metavar="NAME=DIR[,DIR...]",
                        help="instead of work dirs: an ablation table over ETH/UCY benchmark runs (python -m "
                             "eval.benchmark work dirs), one NAME per configuration, one DIR per seed (eval/ablation.py)")
    args = parser.parse_args(argv)
    if args.ablation:
        from eval import ablation

        if args.workdirs or not args.out:
            parser.error("--ablation takes no WORKDIR and needs --out")
        try:
            runs = dict(ablation.parse_spec(s) for s in args.ablation)
            md, csv = ablation.write(runs, Path(args.out))
        except (ablation.AblationError, OSError) as e:  # OSError: export.files.OutputError, one line naming --out
            print(f"error: {e}", file=sys.stderr)
            return 2
        print(md.read_text())
        print(f"wrote {md} and {csv}")
        return 0
    if not args.workdirs:
        parser.error("give at least one WORKDIR (or --ablation)")
    if args.out is None and len(args.workdirs) > 1:
        parser.error("--out is required with several work dirs")
    out = Path(args.out) if args.out else Path(args.workdirs[0]) / "report"
    try:
        results = run_all(args.workdirs, args.split, progress=not args.no_progress)
    except ReportError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    try:
        path = write_report(results, out)
    except OSError as e:  # export.files.OutputError: "<out>: cannot write (<cause>)"; nothing of the report is left
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path.read_text().split("\n\n", 1)[0])
    print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
