"""Calibration of predicted uncertainty: coverage, sharpness and NLL per scene and context class, reliability diagram.

    python -m eval.calibration --data ../shared/data --datasets ethucy,magni,thor --out runs/calibration
    python -m eval.calibration --model ethucy:K6=runs/ethucy_k6 --out runs/calibration_k6

The test windows (--split val: the validation windows) of eval.robustness (clean; ETH/UCY: the standard windows of every leave-one-out fold,
THÖR-MAGNI: its test run, THÖR: the last 20 %), each scene's method fitted on that scene's training split
only. Methods: the constant-velocity Gaussian (eval/uncertainty.py: the last-step constant velocity with a
per-step 2-D covariance in the heading frame, fitted on train, its spread growing with the horizon), and each
--model's networks with a mixture head (model.modes > 0; the exported files, numpy runtime; a benchmark work
dir's per-fold exports for ETH/UCY, as in eval.robustness).

Per scene and method, and per context class of the window's label (chaotic / mixed / structured), over all
horizon steps: ADE/FDE of the most likely mode, best-of-K ADE/FDE (minADE/minFDE; K = the method's modes), NLL [nats per step, positions in metres], the fraction of true positions
inside the predicted 50 / 90 / 95 % regions, and the mean area of the 90 % region [m^2]. The csv has the
coverage per horizon step too.

--recalibrate adds, per method, its regions recalibrated (eval/recalibration.py): "recalibrated on val" takes the
levels at which the method's regions held 50 / 90 / 95 % of the scene's val windows (at most VAL_WINDOWS of
them, a seeded draw), per horizon step; "recalibrated online" starts from those and takes in, window by window
in the order of their clock, the outcomes of the scene's earlier windows that are already known when it is
predicted (the latest ones, with adaptive conformal inference: eval/recalibration.levels_online; what a robot
comparing its predictions with its tracks can do). The trajectories and the density
stay the method's; only the level whose region is reported changes (NLL "–").

Writes OUT/calibration.{md,csv} (with --recalibrate also OUT/ranks.npz: every method's test and val ranks, masks
and clocks per scene, what `python -m eval.recal_select` chooses the online estimate on) and OUT/reliability.png
(observed against nominal coverage, one line per scene, all horizons pooled; the diagonal is perfect
calibration), and with --model OUT/modes.png: per scene the EXAMPLES windows of the first model's context-based
network (else its context-free one) where its two most likely modes end furthest apart (each with probability
>= 0.15), every mode drawn with its probability and the 90 % ellipses of the most likely mode -- all or nothing.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from eval import uncertainty as unc

CV_GAUSSIAN = "constant-velocity Gaussian (fitted on train)"
DATASETS = ("ethucy", "magni", "thor")


WANTED = tuple(sorted(set(unc.LEVELS) | set(unc.DIAGRAM_LEVELS)))  # the levels whose regions are computed


def score(weights, means, covs, w: dict, levels=unc.LEVELS, per_agent=None, density: bool = True) -> dict:
    """The calibration metrics of one prediction on windows w: {"ADE", "FDE", "minADE", "minFDE", "NLL", "cover@a"
    per level, "area@0.9", "per_step": {a: (P,) coverage}, "levels": diagram coverage}, every value already
    divided. per_agent: unc.coverage_per_agent of these windows at WANTED (computed here when None). density
    False: regions that are not the density's own (recalibrated), NLL NaN and not computed."""
    from eval import metrics

    fut, mask = w["fut_xy"], w["fut_mask"]
    ml = unc.most_likely(weights, means)
    best = {f"min{k}": v for k, v in unc.best_of_k(means, fut, mask).items()}
    out = metrics.finalize({"ADE": metrics.ade(ml, fut, mask), "FDE": metrics.fde(ml, fut, mask), **best})
    out["NLL"] = float("nan")
    if density:
        s, c = unc.nll(weights, means, covs, fut, mask)
        out["NLL"] = s / c if c else float("nan")
    wanted = WANTED  # levels must be among them
    if per_agent is None:
        per_agent = unc.coverage_per_agent(weights, means, covs, fut, levels=wanted)
    cov = unc.summed(per_agent, mask)
    total = max(int(cov["count"].sum()), 1)
    by_level = {a: float(cov["covered"][i].sum() / total) for i, a in enumerate(wanted)}
    for a in levels:
        out[f"cover@{a:g}"] = by_level[a]
    i90 = wanted.index(0.9)
    out["area@0.9"] = float(cov["area"][i90].sum() / total)
    out["per_step"] = {a: cov["covered"][i] / np.maximum(cov["count"], 1) for i, a in enumerate(wanted) if a in levels}
    out["diagram"] = {a: by_level[a] for a in unc.DIAGRAM_LEVELS}
    return out


EXAMPLES = 2  # windows per scene in modes.png
MIN_EXAMPLE_WEIGHT = 0.15  # both modes of an example window are at least this likely


def pick_examples(wt, mu, n: int = EXAMPLES) -> np.ndarray:
    """Indices of the n windows whose two most likely modes end furthest apart, both with weight >=
    MIN_EXAMPLE_WEIGHT (fewer if fewer qualify): the windows where one mean trajectory would mislead most."""
    order = np.argsort(-wt, axis=1)
    rows = np.arange(wt.shape[0])
    a, b = order[:, 0], order[:, 1] if wt.shape[1] > 1 else order[:, 0]
    gap = np.linalg.norm(mu[rows, a, -1] - mu[rows, b, -1], axis=-1)
    gap = np.where(wt[rows, b] >= MIN_EXAMPLE_WEIGHT, gap, -np.inf)
    best = np.argsort(-gap, kind="stable")[:n]
    return best[np.isfinite(gap[best])]


ON_VAL, ONLINE = "recalibrated on val", "recalibrated online"  # eval/recalibration.py's two estimates
VAL_WINDOWS = 4000  # val windows per scene whose ranks make the recalibration prior (a seeded draw; fewer: all)


def _val_windows(val_scene, n: int = VAL_WINDOWS, seed: int = 0) -> dict:
    """The clean val windows of a scene, at most n of them (a seeded draw, in their order)."""
    w = val_scene.test_fn(lambda i: None)
    total = w["fut_xy"].shape[0]
    if total <= n:
        return w
    keep = np.sort(np.random.default_rng(seed).choice(total, n, replace=False))
    return {k: v[keep] for k, v in w.items()}


def clock(w: dict, rate_hz: float, t_pred: int) -> np.ndarray:
    """(N,) [s] the windows' prediction times on one clock: each recording's t_last, the recordings of a scene
    one after the other (all of a recording's outcomes known before the next one starts)."""
    t = np.asarray(w["t_last"], np.float64)
    span = float(t.max() - t.min()) + (t_pred + 1) / rate_hz + 1.0
    return np.asarray(w["scene"], np.float64) * span + (t - t.min())


RANK_FIELDS = ("test_rank", "test_mask", "test_clock", "val_rank", "val_mask", "val_clock", "val_recording")


def ranks_key(scene, method: str, field: str) -> str:
    """The ranks.npz key of one scene's method's field (RANK_FIELDS): "dataset/scene|method|field"."""
    return f"{scene.dataset}/{scene.name}|{method}|{field}"


def evaluate_scene(scene, models: dict | None = None, examples: list | None = None, val_scene=None,
                   ranks: dict | None = None) -> list:
    """Rows of one scene (eval.robustness.Scene): every method, for all windows and per context class; models
    {label: path} as eval.robustness's (a file per kind, or a benchmark work dir), each kind with modes > 0.
    examples, a list: the scene's modes.png windows are appended to it (dicts of one window each). val_scene (the
    same scene's val windows): every method also as "<method>, recalibrated on val" and ", recalibrated online"
    (eval/recalibration.py; the regions at the recalibrated levels, NLL not defined). ranks, a dict (with
    val_scene): every method's test and val ranks are added to it (ranks_key; what eval.recal_select chooses the
    online estimate on)."""
    from eval.names import KIND_NAMES
    from eval.robustness import model_files
    from eval.rollout import predict_mixture
    from export.robot import runtime
    from export.robot.clustering import CONTEXT_CLASSES

    w = scene.test_fn(lambda i: None)
    tr = scene.train
    cov_local = unc.fit_cv_gaussian(tr["obs_xy"], tr["obs_mask"], tr["fut_xy"], tr["fut_mask"])
    methods = {CV_GAUSSIAN: unc.cv_gaussian(w["obs_xy"], w["obs_mask"], cov_local)}
    if val_scene is not None:
        from eval import recalibration as recal

        wv = _val_windows(val_scene)
        val_methods = {CV_GAUSSIAN: lambda: unc.cv_gaussian(wv["obs_xy"], wv["obs_mask"], cov_local)}
        t_clock = clock(w, scene.rate_hz, w["fut_xy"].shape[1])
        v_clock = clock(wv, scene.rate_hz, wv["fut_xy"].shape[1])
    for label, path in (models or {}).items():
        for kind, f in model_files(path, scene).items():
            model = runtime.Model.load(f)
            if not model.model_cfg["modes"]:
                raise ValueError(f"{f}: one trajectory (modes 0); calibration needs a mixture head (model.modes > 0)")
            methods[f"{label}: {KIND_NAMES[kind]}"] = predict_mixture(model, w)
            if val_scene is not None:
                val_methods[f"{label}: {KIND_NAMES[kind]}"] = lambda model=model: predict_mixture(model, wv)
    shown = [n for n in methods if n.endswith(KIND_NAMES["context"])] + [n for n in methods if n != CV_GAUSSIAN]
    if examples is not None and shown:
        wt, mu, cv = methods[shown[0]]
        for i in pick_examples(wt, mu).tolist():
            examples.append({"scene": f"{scene.dataset}/{scene.name}", "method": shown[0], "window": i,
                             "obs": w["obs_xy"][i][w["obs_mask"][i]], "fut": w["fut_xy"][i][w["fut_mask"][i]],
                             "weights": wt[i], "means": mu[i], "covs": cv[i]})
    rows = []
    for name, (wt, mu, cv) in methods.items():
        # once; each group sums its part
        per_agent = unc.coverage_per_agent(wt, mu, cv, w["fut_xy"], levels=WANTED, ranks=val_scene is not None)
        variants = [(name, per_agent)]
        if val_scene is not None:
            vw, vm, vc = val_methods[name]()
            val_rank = unc.coverage_per_agent(vw, vm, vc, wv["fut_xy"], levels=WANTED, ranks=True)["rank"]
            prior = recal.prior_points(val_rank, wv["fut_mask"])
            if ranks is not None:
                ranks.update({ranks_key(scene, name, k): v for k, v in (
                    ("test_rank", per_agent["rank"]), ("test_mask", w["fut_mask"]), ("test_clock", t_clock),
                    ("val_rank", val_rank), ("val_mask", wv["fut_mask"]), ("val_clock", v_clock),
                    ("val_recording", wv["scene"]))})
            n = w["fut_xy"].shape[0]
            variants += [(f"{name}, {ON_VAL}", recal.recalibrated(per_agent, recal.levels_on_val(prior, WANTED, n))),
                         (f"{name}, {ONLINE}", recal.recalibrated(per_agent, recal.levels_online(
                             per_agent["rank"], w["fut_mask"], t_clock, scene.rate_hz, WANTED, prior)))]
        groups = [("all", np.ones(w["label"].shape[0], bool))]
        groups += [(c, w["label"] == k) for k, c in enumerate(CONTEXT_CLASSES)]
        for (method, regions), (group, sel) in ((v, g) for v in variants for g in groups):
            if not sel.any():
                continue
            part = {k: w[k][sel] for k in ("fut_xy", "fut_mask")}
            r = score(wt[sel], mu[sel], cv[sel], part, density=method == name,  # recalibrated: not one density's
                      per_agent={"inside": regions["inside"][sel], "area": regions["area"][sel], "levels": WANTED})
            row = {"dataset": scene.dataset, "scene": scene.name, "method": method, "context": group,
                   "windows": int(sel.sum())}
            row.update({k: v for k, v in r.items() if k not in ("per_step", "diagram")})
            for a, per in r["per_step"].items():
                row.update({f"cover@{a:g} step {t + 1}": float(x) for t, x in enumerate(per)})
            row.update({f"diagram@{a:g}": v for a, v in r["diagram"].items()})
            rows.append(row)
    return rows


def markdown(df: pd.DataFrame, seconds: float, split: str = "test", label_rule: str = "thesis") -> str:
    cols = ["dataset", "scene", "method", "context", "windows", "ADE", "FDE", "minADE", "minFDE", "NLL", "cover@0.5", "cover@0.9",
            "cover@0.95", "area@0.9"]
    lines = [f"Calibration on the clean {split} windows (all horizon steps pooled; coverage = fraction of true positions "
             f"inside the predicted region; area in m^2; NLL in nats per step; context classes of the "
             f"{label_rule!r} label rule). {seconds:.0f} s.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        cells = [str(r[c]) if c in ("dataset", "scene", "method", "context", "windows")
                 else "–" if np.isnan(r[c]) else f"{r[c]:.3f}" for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(df: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D

    nominal = np.array(unc.DIAGRAM_LEVELS)
    rows = df[df["context"] == "all"]
    variant = rows["method"].map(lambda m: next((v for v in (ON_VAL, ONLINE) if m.endswith(", " + v)), "as predicted"))
    base = [m.removesuffix(", " + v) for m, v in zip(rows["method"], variant)]
    panels = [v for v in ("as predicted", ON_VAL, ONLINE) if (variant == v).any()]
    # a colour per scene and a line style per method (one colour cycle for every line repeats after 10 lines)
    scenes = list(dict.fromkeys(f"{d}/{s}" for d, s in zip(rows["dataset"], rows["scene"])))
    methods = list(dict.fromkeys(base))
    colour = {s: plt.get_cmap("tab10")(i % 10) for i, s in enumerate(scenes)}
    style = {m: (("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"))[i % 4] for i, m in enumerate(methods)}
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 5.5), squeeze=False)
    for ax, v in zip(axes[0], panels):
        ax.plot([0, 1], [0, 1], color="0.3", lw=1, ls=(0, (1, 3)))
        for (_, r), m, rv in zip(rows.iterrows(), base, variant):
            if rv != v:
                continue
            ls, mk = style[m]
            ax.plot(nominal, [r[f"diagram@{a:g}"] for a in nominal], ls=ls, marker=mk, ms=3.5, lw=1.2,
                    color=colour[f"{r['dataset']}/{r['scene']}"])
        ax.set_xlabel("nominal coverage of the predicted region")
        ax.set_ylabel("observed fraction of true positions inside")
        ax.set_title(f"Reliability, {v} (clean windows, all horizons)", fontsize=9)
        ax.grid(alpha=0.3)
    handles = [Line2D([], [], color=colour[s], lw=2, label=s) for s in scenes]
    handles += [Line2D([], [], color="0.4", ls=style[m][0], marker=style[m][1], ms=3.5, label=m) for m in methods]
    handles.append(Line2D([], [], color="0.3", lw=1, ls=(0, (1, 3)), label="calibrated (diagonal)"))
    axes[0][0].legend(handles=handles, fontsize=6, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def ellipse(mean, cov, radius: float, n: int = 48) -> np.ndarray:
    """(n + 1, 2) closed outline of {x: (x - mean)^T cov^-1 (x - mean) = radius^2}: the RViz markers' ellipse
    (export.robot.ros_messages.ellipse_points), n segments."""
    from export.robot.ros_messages import ellipse_points

    return ellipse_points(mean, cov, radius, n)


def modes_plot(examples: list, path: Path) -> None:
    """modes.png: one panel per example window (module docstring)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    radius = float(np.sqrt(unc.chi2_radius2(0.9)))
    cols = min(4, len(examples))
    rows = -(-len(examples) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 4.2 * rows), squeeze=False)
    for ax in axes.ravel()[len(examples):]:
        ax.axis("off")
    for ax, ex in zip(axes.ravel(), examples):
        wt, mu, cv = ex["weights"], ex["means"], ex["covs"]
        top = int(np.argmax(wt))
        for k in np.argsort(wt):  # the likeliest drawn last, on top
            start = ex["obs"][-1:] if len(ex["obs"]) else mu[k, :1]
            line = np.concatenate([start, mu[k]])
            if k == top:
                ax.plot(line[:, 0], line[:, 1], "-", color="tab:red", lw=2.2, label=f"most likely ({wt[k]:.2f})")
                for t in range(mu.shape[1]):
                    e = ellipse(mu[k, t], cv[k, t], radius)
                    ax.plot(e[:, 0], e[:, 1], "-", color="tab:red", lw=0.7, alpha=0.6)
            else:
                ax.plot(line[:, 0], line[:, 1], "-", color="tab:blue", lw=0.5 + 3.0 * wt[k],
                        alpha=float(np.clip(0.25 + 2.0 * wt[k], 0.25, 0.9)))
        ax.plot([], [], "-", color="tab:blue", lw=1.0, label=f"other modes ({len(wt) - 1}; width ~ probability)")
        ax.plot(ex["obs"][:, 0], ex["obs"][:, 1], "k.-", lw=1.5, label="observed")
        fut = np.concatenate([ex["obs"][-1:], ex["fut"]]) if len(ex["obs"]) else ex["fut"]
        ax.plot(fut[:, 0], fut[:, 1], "g.--", lw=1.5, label="true future")
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
        ax.set_title(f"{ex['scene']} window {ex['window']}\n{ex['method']}", fontsize=8)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.legend(fontsize=6, loc="best")
    fig.suptitle("Predicted modes; red: the most likely mode with its 90 % ellipse at every step", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.calibration", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--data", default="../shared/data", help="folder with eth_ucy/, thor_magni_sc5/, thor_cliff/")
    parser.add_argument("--datasets", default="ethucy", help="comma-separated, of: " + ", ".join(DATASETS))
    parser.add_argument("--model", action="append", default=[], metavar="DATASET:NAME=PATH",
                        help="mixture models to score on a dataset (repeatable; their dataset is scored too)")
    parser.add_argument("--split", default="test", choices=("test", "val"),
                        help="score the test windows (default) or the validation windows (to choose on)")
    from data_prep.label_rule import RULES

    parser.add_argument("--label-rule", default="thesis", choices=RULES,
                        help="the context label the per-class rows split the windows by (data.label_rule; the "
                             "models' own, for a per-class comparison)")
    parser.add_argument("--scenes", default="", help="comma-separated scenes to score (e.g. eth,hotel; default all); "
                                                     "a benchmark work dir then needs only those folds")
    parser.add_argument("--recalibrate", action="store_true",
                        help="also score every method's regions recalibrated on the scene's val windows and online, "
                             "from the outcomes already known (eval/recalibration.py); test split only")
    parser.add_argument("--out", default="runs/calibration", help="output folder")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    datasets = [d.strip() for d in args.datasets.split(",") if d.strip()]
    from eval.robustness import parse_model

    try:
        specs = [parse_model(m) for m in args.model]
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    datasets += [d for d, _, _ in specs if d not in datasets]
    bad = [d for d in datasets if d not in DATASETS]
    root = Path(args.data)
    if bad or not datasets or not root.is_dir():
        print(f"error: --datasets: unknown {bad} (one of {', '.join(DATASETS)})" if bad or not datasets
              else f"error: {root}: data folder not found", file=sys.stderr)
        return 2
    from data_prep.tensors import TensorFileError
    from data_prep.tracks import TrackFileError
    from eval.robustness import load_scenes, select_scenes
    from eval.tables import publish

    t0 = time.time()
    rows, examples = [], []
    try:
        if args.recalibrate and args.split != "test":
            raise ValueError("--recalibrate scores the test windows (the val windows are its prior); drop --split val")
        scenes = select_scenes([s for d in datasets for s in load_scenes(d, root, args.split, args.label_rule)],
                               args.scenes)
        val, ranks = {}, {}
        if args.recalibrate:
            val = {(s.dataset, s.name): s for s in select_scenes(
                [s for d in datasets for s in load_scenes(d, root, "val", args.label_rule)], args.scenes)}
        for scene in tqdm(scenes, desc="calibration", unit="scene", disable=args.no_progress):
            rows += evaluate_scene(scene, {n: p for d, n, p in specs if d == scene.dataset}, examples,
                                   val.get((scene.dataset, scene.name)), ranks)
    except (TrackFileError, TensorFileError, FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    df = pd.DataFrame(rows)
    md = markdown(df, time.time() - t0, args.split, args.label_rule)
    figures = {"reliability.png": lambda path: plot(df, path)}
    if examples:
        figures["modes.png"] = lambda path: modes_plot(examples, path)
    if ranks:
        figures["ranks.npz"] = lambda path: np.savez_compressed(path, **ranks)
    return publish(Path(args.out), df, md, "calibration", figures)


if __name__ == "__main__":
    sys.exit(main())
