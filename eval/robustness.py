"""Robustness to perception noise: test windows perturbed as a people tracker would, baselines beside.

    python -m eval.robustness --data ../shared/data --model ethucy:robot=runs/robot_ethucy \\
        --model magni:robot=runs/robot/export --out runs/robustness

Datasets (test windows, exactly those of the clean protocol; only their observed part is perturbed;
--split val scores the validation windows instead, to choose a recipe there):
  ethucy  the standard (Social-GAN) test windows of every leave-one-out fold; AVG = mean of the 5 scenes
  magni   THÖR-MAGNI Scenario 5, tracklets joined per agent (configs/magni.py), its test run
  thor    THÖR (CLiFF-LHMP), both runs cut in time, the last 20 %

Levels (data_prep/noise.py): clean; white noise sigma 0.05, 0.10, 0.20 m per axis; AR(1) noise 0.10 m
over a 1 s correlation time; missed detections p = 0.2, 0.4; histories of 2 and 4 observed steps (--levels: a
subset, or the extra level "white 0.10 m, history 2", a fresh track in a jittery scene). Every
noisy level is averaged over --seeds noise seeds (default 3). Scores are against the clean futures.

Methods, all on the same windows in the same run:
  constant velocity (last step)       the last displacement (0 after a missed step), from the present point
  constant velocity (mean)            the mean displacement over the available observed steps
  Kalman filter                       export.robot.runtime.cv_kalman's present state extrapolated; its q, r fitted
                                      on the dataset's training split perturbed at the same level (so the
                                      baseline is tuned to the noise it meets; seed 1000 + level index)
  adaptive Kalman filter              shown beside the baselines, not one of them: export.robot.runtime.kalman_bank
                                      (cv_base "adaptive"), q fitted once on the clean training split, the
                                      noise level weighted per window by its likelihood (never told the level)
  ... with standing hypotheses        the same bank with a constant-position filter per noise level beside
                                      (model.still_filter; q fitted with them), also shown, not a baseline
  each --model's context-based and context-free network (the exported files, numpy runtime); a mixture model
                                      (model.modes K > 0) scores its most likely mode, plus a row "<model>, best
                                      of K": each window's closest mode, not compared with the baselines

--model DATASET:NAME=PATH: PATH is an export folder with context.npz / free.npz (one model for every
scene), or for ethucy a benchmark work dir with <fold>/export/*.npz (one model per fold).

Writes OUT/robustness.{md,csv} (md: AVG ADE/FDE per method and level, the same for the standing people alone
(whose true future moves less than 0.2 m/s: robots see people stand and sit, and tracker noise around them looks
like motion), then the models against the best baseline per level and the per-scene worst case; csv: every
dataset, scene, level, method, with the standing windows' scores in "ADE standing", "FDE standing") and
OUT/robustness.png (ADE and FDE against level, one panel pair per dataset).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from data_prep import noise
from data_prep.formats.eth_ucy import FOLDS
from eval import workdir as layout
from eval.names import BEST_OF, CV_LAST, CV_MEAN, KALMAN, KIND_NAMES

LEVELS = (
    ("clean", noise.Level()),
    ("white 0.05 m", noise.Level(white_sigma_m=0.05)),
    ("white 0.10 m", noise.Level(white_sigma_m=0.10)),
    ("white 0.20 m", noise.Level(white_sigma_m=0.20)),
    ("AR(1) 0.10 m, 1 s", noise.Level(ar_sigma_m=0.10, ar_tau_s=1.0)),
    ("missing p=0.2", noise.Level(p_missing=0.2)),
    ("missing p=0.4", noise.Level(p_missing=0.4)),
    ("history 2", noise.Level(history=2)),
    ("history 4", noise.Level(history=4)),
)
# levels beyond the grid, scored only when named (--levels): a tracker's fresh track in a jittery scene, where a
# model that trusts every 2-step history would extrapolate the jitter
EXTRA_LEVELS = (
    ("white 0.10 m, history 2", noise.Level(white_sigma_m=0.10, history=2)),
)
ALL_LEVELS = LEVELS + EXTRA_LEVELS
BASELINES = (CV_LAST, CV_MEAN, KALMAN)
# not a baseline of the comparison (it is the robot model's own front end, cv_base "adaptive"), shown beside
# them: the filter bank over noise levels with one q fitted on the clean training split, never told the level
ADAPTIVE = "adaptive Kalman filter (robot model's base)"
ADAPTIVE_STILL = "adaptive Kalman filter with standing hypotheses (model.still_filter)"
ADAPTIVE_AR = "adaptive Kalman filter with standing and correlated-noise hypotheses (model.ar_filter)"
ADAPTIVE_SLOW = "adaptive Kalman filter with standing, correlated-noise and low process-noise hypotheses (model.slow_filter)"
SHOWN = (ADAPTIVE, ADAPTIVE_STILL, ADAPTIVE_AR, ADAPTIVE_SLOW)  # shown beside the baselines, not counted among them
DATASETS = ("ethucy", "magni", "thor")
KF_SEED = 1000  # noise stream of the perturbed training split the Kalman baseline is fitted on


# ----------------------------------------------------------------------------------------- data


class Scene:
    """One scored scene: how to build its perturbed test windows and its (clean) training windows."""

    def __init__(self, dataset, name, test_fn, train, rate_hz):
        self.dataset, self.name, self.test_fn, self.train, self.rate_hz = dataset, name, test_fn, train, rate_hz


def _ethucy_scenes(root: Path, split: str = "test", label_rule: str = "thesis"):
    from configs.schema import DataConfig
    from data_prep import prepare as prep
    from data_prep.formats import eth_ucy
    from data_prep.load import read_raw
    from data_prep.resample import resample
    from data_prep.standard import standard_windows

    out = []
    for fold in FOLDS:
        cfg = DataConfig(source="eth_ucy", path=str(root / "eth_ucy"), options={"fold": fold}, test_windows="standard",
                         label_rule=label_rule)
        src = str((root / "eth_ucy").resolve())
        train_tracks = resample(read_raw(cfg, "train"), cfg.rate_hz, cfg.max_gap_s, src)
        train = prep.prepare_presplit({"train": train_tracks}, cfg, src)["train"][0]
        if split == "val":  # training-rule windows of the fold's val/ folder (for selection)
            val_tracks = resample(read_raw(cfg, "val"), cfg.rate_hz, cfg.max_gap_s, src)

            def test_fn(perturbation_of, val_tracks=val_tracks, cfg=cfg, src=src):
                return prep.perturbed_presplit(val_tracks, cfg, "val", perturbation_of, src)
        else:
            files = eth_ucy.list_files(cfg.path, fold, "test")
            tables = [eth_ucy.read_file(f) for f in files]

            def test_fn(perturbation_of, tables=tables, cfg=cfg, files=files):
                parts = [standard_windows(t, cfg.t_obs, cfg.t_pred, cfg.rate_hz, cfg, scene_index=i, source=str(f),
                                          perturb=perturbation_of(i)) for i, (t, f) in enumerate(zip(tables, files))]
                return {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}

        out.append(Scene("ethucy", fold, test_fn, train, cfg.rate_hz))
    return out


def _split_scene(dataset, name, cfg, split: str = "test"):
    from data_prep import prepare as prep
    from data_prep.load import read_raw
    from data_prep.resample import resample

    src = str(Path(cfg.path).resolve())
    tracks = resample(read_raw(cfg), cfg.rate_hz, cfg.max_gap_s, src)
    train = prep.prepare(tracks, cfg, src)["train"][0]

    def test_fn(perturbation_of):
        return prep.perturbed_split(tracks, cfg, split, perturbation_of, src)

    return Scene(dataset, name, test_fn, train, cfg.rate_hz)


def select_scenes(scenes: list, names: str) -> list:
    """The scenes named in the comma-separated `names` ("" or None: all), in their order; an unknown name is a
    ValueError naming the scenes there are."""
    want = [n.strip() for n in (names or "").split(",") if n.strip()]
    if not want:
        return scenes
    have = [s.name for s in scenes]
    unknown = [n for n in want if n not in have]
    if unknown:
        raise ValueError(f"--scenes: unknown {', '.join(unknown)} (scored here: {', '.join(have)})")
    return [s for s in scenes if s.name in want]


def load_scenes(dataset: str, root: Path, split: str = "test", label_rule: str = "thesis"):
    """The scored scenes of one dataset, on its test (or val) windows, labelled by data.label_rule label_rule."""
    from configs.schema import DataConfig

    if dataset == "ethucy":
        return _ethucy_scenes(root, split, label_rule)
    if dataset == "magni":
        cfg = DataConfig(source="magni", path=str(root / "thor_magni_sc5" / "Scenario_5.csv"), options={"ids": "agent"},
                         label_rule=label_rule)
        return [_split_scene("magni", "magni", cfg, split)]
    cfg = DataConfig(source="thor", path=str(root / "thor_cliff"), label_rule=label_rule)
    return [_split_scene("thor", "thor", cfg, split)]


# -------------------------------------------------------------------------------------- methods


def model_files(path: Path, scene: Scene):
    """{kind: file} of a --model PATH for a scene: a benchmark work dir's fold export (ETH/UCY) or a folder of exports."""
    per_fold = layout.export_dir(path / scene.name)
    folder = per_fold if scene.dataset == "ethucy" and per_fold.is_dir() else path
    files = {k: folder / f"{k}.npz" for k in KIND_NAMES if (folder / f"{k}.npz").is_file()}
    if not files:
        raise FileNotFoundError(f"{folder}: no context.npz or free.npz")
    return files


STANDING_MPS = 0.2  # [m/s] "standing": the true future's net speed (first to last valid step) below this


def standing(w: dict, rate_hz: float) -> np.ndarray:
    """(N,) bool: windows whose person stays put over the predicted horizon (net speed < STANDING_MPS), from the
    clean futures (the same windows at every level): the people a robot sees standing or seated, whose tracker
    noise a constant-velocity extrapolation turns into motion."""
    fut, m = np.asarray(w["fut_xy"], np.float64), np.asarray(w["fut_mask"], bool)
    n = np.arange(fut.shape[0])
    first, last = np.argmax(m, axis=1), m.shape[1] - 1 - np.argmax(m[:, ::-1], axis=1)
    steps = np.maximum(last - first, 1)
    speed = np.linalg.norm(fut[n, last] - fut[n, first], axis=-1) / steps * rate_hz
    return speed < STANDING_MPS


def _score(pred, w, select=None):
    from eval import metrics

    pred, fut, fm = np.asarray(pred, np.float64), w["fut_xy"], w["fut_mask"]
    if select is not None:
        pred, fut, fm = pred[select], fut[select], fm[select]
    m = metrics.finalize(metrics.trajectory_sums(pred, fut, fm, 2.0, 0.5))
    return m["ADE"], m["FDE"]


def _checked(pred, where):
    if not np.all(np.isfinite(pred)):
        raise FloatingPointError(f"{where}: non-finite predictions")
    return pred


def evaluate_scene(scene: Scene, models: dict, seeds: int, progress=None, levels=None):
    """Rows {dataset, scene, level, method, ADE, FDE, windows, kf_q, kf_r} of one scene at every level of `levels`
    (names of ALL_LEVELS; default LEVELS). A level's noise streams are keyed by its index in ALL_LEVELS, so a
    subset draws the same noise as the whole grid."""
    names = [n for n, _ in LEVELS] if levels is None else list(levels)
    from eval import baselines
    from eval.rollout import predict, predict_mixture
    from eval.uncertainty import best_of_k_ade_fde, most_likely
    from export.robot import runtime

    loaded = {}
    for label, path in models.items():
        for kind, f in model_files(path, scene).items():
            loaded[f"{label}: {KIND_NAMES[kind]}"] = runtime.Model.load(f)
    rows = []
    t_pred = scene.train["fut_xy"].shape[1]
    q_bank = baselines.fit_kalman_bank(scene.train)
    still_q = runtime.KF_STILL_Q
    q_still = baselines.fit_kalman_bank(scene.train, still_q)
    ar = runtime.ar_hypotheses(scene.rate_hz)
    q_ar = baselines.fit_kalman_bank(scene.train, still_q, ar)
    q_slow = baselines.fit_kalman_bank(scene.train, still_q, ar, runtime.KF_Q_FACTORS) * np.asarray(runtime.KF_Q_FACTORS)
    for li, (lname, level) in enumerate(ALL_LEVELS):
        if lname not in names:
            continue
        kf_train = scene.train if level.is_clean() else noise.perturb_own(
            scene.train, level, scene.rate_hz, np.random.default_rng([KF_SEED, li]))
        q, r = baselines.fit_kalman(kf_train)
        acc = {}
        n_seeds = 1 if level.is_clean() else seeds
        for seed in range(n_seeds):
            w = scene.test_fn(lambda i, seed=seed, level=level, li=li: noise.Perturbation.for_scene(level, seed, li, i))
            preds = {
                BASELINES[0]: baselines.constant_velocity(w["obs_xy"], w["obs_mask"], t_pred),
                BASELINES[1]: baselines.cv_mean_masked(w["obs_xy"], w["obs_mask"], t_pred),
                BASELINES[2]: baselines.kalman_cv(w["obs_xy"], w["obs_mask"], t_pred, q, r),
                ADAPTIVE: baselines.adaptive_kalman_cv(w["obs_xy"], w["obs_mask"], t_pred, q_bank),
                ADAPTIVE_STILL: baselines.adaptive_kalman_cv(w["obs_xy"], w["obs_mask"], t_pred, q_still,
                                                             still_q=still_q),
                ADAPTIVE_AR: baselines.adaptive_kalman_cv(w["obs_xy"], w["obs_mask"], t_pred, q_ar, still_q=still_q,
                                                          ar=ar),
                ADAPTIVE_SLOW: baselines.adaptive_kalman_cv(w["obs_xy"], w["obs_mask"], t_pred, q_slow,
                                                            still_q=still_q, ar=ar),
            }
            best_of = {}
            for name, model in loaded.items():
                where = f"{scene.dataset}/{scene.name} {lname} {name}"
                if model.model_cfg["modes"]:  # a mixture: its most likely mode, and the best of its K modes
                    weights, means, _ = predict_mixture(model, w)
                    preds[name] = _checked(most_likely(weights, means), where)
                    best = best_of_k_ade_fde(_checked(means, where), w["fut_xy"], w["fut_mask"])
                    best_of[f"{name}{BEST_OF}{model.model_cfg['modes']}"] = best
                else:
                    preds[name] = _checked(predict(model, w)[0], where)
            still = standing(w, scene.rate_hz)
            for name, p in preds.items():
                acc.setdefault(name, []).append(_score(p, w) + (_score(p, w, still) if still.any() else (np.nan,) * 2))
            for name, score in best_of.items():
                acc.setdefault(name, []).append(tuple(score) + (np.nan, np.nan))
            if progress is not None:
                progress.update(1)
        for name, vals in acc.items():
            ade, fde, ade_still, fde_still = np.mean(vals, axis=0)
            rows.append({"dataset": scene.dataset, "scene": scene.name, "level": lname, "method": name,
                         "ADE": float(ade), "FDE": float(fde), "windows": int(w["label"].shape[0]), "seeds": n_seeds,
                         "kf_q": q, "kf_r": r, "ADE standing": float(ade_still), "FDE standing": float(fde_still),
                         "windows standing": int(still.sum())})
    return rows


# ---------------------------------------------------------------------------------------- report


def averaged(df: pd.DataFrame) -> pd.DataFrame:
    """Per dataset, level and method: the mean over its scenes (ETH/UCY AVG; one scene elsewhere)."""
    g = df.groupby(["dataset", "level", "method"], sort=False)
    return g.agg(ADE=("ADE", "mean"), FDE=("FDE", "mean"), scenes=("scene", "nunique")).reset_index()


def versus_baselines(df: pd.DataFrame) -> pd.DataFrame:
    """Every model row against the best baseline of the same dataset and level (on the averaged scores,
    ADE and FDE each against its own best), plus the worst scene: the smallest per-scene gain."""
    avg = averaged(df)
    out = []
    for (dataset, level), grp in avg.groupby(["dataset", "level"], sort=False):
        base = grp[grp["method"].isin(BASELINES)]
        best_ade, best_fde = base["ADE"].min(), base["FDE"].min()
        per_scene = df[(df["dataset"] == dataset) & (df["level"] == level)]
        # a best-of-K row is an oracle choice among K futures, not a prediction to hold against one baseline's
        for _, r in grp[~grp["method"].isin(BASELINES) & ~grp["method"].str.contains(BEST_OF, regex=False)].iterrows():
            worst = []
            for _, sg in per_scene.groupby("scene", sort=False):
                b = sg[sg["method"].isin(BASELINES)]
                me = sg[sg["method"] == r["method"]].iloc[0]
                worst.append(min(1 - me["ADE"] / b["ADE"].min(), 1 - me["FDE"] / b["FDE"].min()))
            out.append({"dataset": dataset, "level": level, "method": r["method"],
                        "ADE gain": 1 - r["ADE"] / best_ade, "FDE gain": 1 - r["FDE"] / best_fde,
                        "best baseline ADE": base.loc[base["ADE"].idxmin(), "method"],
                        "worst scene gain": float(min(worst))})
    return pd.DataFrame(out)


def markdown(df: pd.DataFrame, seconds: float, seeds: int) -> str:
    from eval.tables import markdown as md_table

    avg = averaged(df)
    lines = [f"Robustness to perception noise (data_prep/noise.py), ADE/FDE [m] against the clean futures; "
             f"noisy levels averaged over {seeds} noise seeds; ETH/UCY = mean of the "
             f"{df.loc[df['dataset'] == 'ethucy', 'scene'].nunique()} leave-one-out scenes scored. "
             f"Wall time {seconds:.0f} s.", ""]
    levels = _levels_of(df)
    for dataset in avg["dataset"].unique():
        sub = avg[avg["dataset"] == dataset]
        n = df[(df["dataset"] == dataset) & (df["level"] == "clean")].groupby("scene")["windows"].first().sum()
        lines += [f"### {dataset} ({n} test windows)", ""]
        lines += [md_table(_level_rows(sub, levels)), ""]
        lines += _standing_table(df[df["dataset"] == dataset], levels, md_table)
    vs = versus_baselines(df)
    if len(vs):
        lines += ["### models against the best baseline of each level (gain = 1 - model / best baseline; "
                  "worst scene: the smallest per-scene gain, ADE or FDE)", ""]
        table = []
        for (dataset, method), g in vs.groupby(["dataset", "method"], sort=False):
            row = {"dataset": dataset, "method": method}
            for lv in levels:
                m = g[g["level"] == lv]
                if len(m):
                    r = m.iloc[0]
                    row[lv] = "{:+.0%}/{:+.0%} ({:+.0%})".format(r["ADE gain"], r["FDE gain"], r["worst scene gain"])
            table.append(row)
        lines += [md_table(pd.DataFrame(table)), ""]
    return "\n".join(lines)


def _levels_of(df: pd.DataFrame) -> list:
    """The levels scored in df, in the order of ALL_LEVELS."""
    scored = set(df["level"])
    return [name for name, _ in ALL_LEVELS if name in scored]


def _level_rows(avg: pd.DataFrame, levels: list, ade: str = "ADE", fde: str = "FDE") -> pd.DataFrame:
    """One row per method of avg (columns method, level, ade, fde): "ADE/FDE" at every level."""
    table = []
    for method in avg["method"].unique():
        row = {"method": method}
        for lv in levels:
            m = avg[(avg["method"] == method) & (avg["level"] == lv)]
            row[lv] = "{:.3f}/{:.3f}".format(m[ade].iloc[0], m[fde].iloc[0]) if len(m) else ""
        table.append(row)
    return pd.DataFrame(table)


def _standing_table(df: pd.DataFrame, levels: list, md_table) -> list:
    """md lines: ADE/FDE of the standing people alone (standing()), the mean over the scenes that have any."""
    if "ADE standing" not in df or not df["windows standing"].gt(0).any():
        return []
    sub = df[(df["windows standing"] > 0) & ~df["method"].str.contains(BEST_OF, regex=False)]
    avg = sub.groupby(["level", "method"], sort=False)[["ADE standing", "FDE standing"]].mean().reset_index()
    n = sub[sub["level"] == "clean"].groupby("scene")["windows standing"].first()
    return [f"standing people only (net speed over the predicted horizon < {STANDING_MPS:g} m/s; {int(n.sum())} "
            f"windows, mean of the {len(n)} scenes that have any):", "",
            md_table(_level_rows(avg, levels, "ADE standing", "FDE standing")), ""]


def plot(df: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    avg = averaged(df)
    datasets = list(avg["dataset"].unique())
    levels = _levels_of(df)
    fig, axes = plt.subplots(len(datasets), 2, figsize=(13, 3.6 * len(datasets)), squeeze=False)
    for i, dataset in enumerate(datasets):
        sub = avg[avg["dataset"] == dataset]
        for j, metric in enumerate(("ADE", "FDE")):
            ax = axes[i, j]
            for method in sub["method"].unique():
                m = sub[sub["method"] == method].set_index("level").reindex(levels)
                style = "--" if method in BASELINES else (":" if method in SHOWN or BEST_OF in method else "-")
                ax.plot(range(len(levels)), m[metric].to_numpy(), style, marker="o", label=method)
            ax.set_xticks(range(len(levels)))
            ax.set_xticklabels(levels, rotation=30, ha="right", fontsize=8)
            ax.set_yscale("log")  # the last-step extrapolation under jitter is far above the others
            ax.set_ylabel(f"{metric} [m], log scale")
            ax.set_title(f"{dataset}: {metric} against perception noise")
            ax.grid(alpha=0.3)
        axes[i, 1].legend(fontsize=7, loc="upper left")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def parse_model(spec: str):
    """"DATASET:NAME=PATH" -> (dataset, name, Path)."""
    head, sep, path = spec.partition("=")
    dataset, sep2, name = head.partition(":")
    if not sep or not sep2 or dataset not in DATASETS or not name or not path:
        raise ValueError(f"--model {spec!r}: expected DATASET:NAME=PATH with DATASET one of {', '.join(DATASETS)}")
    return dataset, name, Path(path)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.robustness", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--data", default="../shared/data", help="folder with eth_ucy/, thor_magni_sc5/, thor_cliff/")
    parser.add_argument("--model", action="append", default=[], metavar="DATASET:NAME=PATH",
                        help="models to score on a dataset (repeatable); a dataset is scored only when named")
    parser.add_argument("--datasets", default="", help="comma-separated datasets to score with baselines only too")
    parser.add_argument("--scenes", default="", help="comma-separated scenes to score (e.g. eth,hotel; default all); "
                                                     "a benchmark work dir then needs only those folds")
    parser.add_argument("--seeds", type=int, default=3, help="noise seeds per noisy level (default 3)")
    parser.add_argument("--split", choices=("test", "val"), default="test",
                        help="score the test windows (default) or, to choose a recipe, the val windows (ETH/UCY: the "
                             "folds' val/ folders in the training rules, not the standard windows)")
    parser.add_argument("--levels", default="", help="levels to score, separated by ';' (level names hold commas; "
                                                     "default: the grid above); beyond the grid: "
                                                     + "; ".join(n for n, _ in EXTRA_LEVELS))
    parser.add_argument("--out", default="runs/robustness", help="output folder")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    try:
        specs = [parse_model(s) for s in args.model]
        extra = [d.strip() for d in args.datasets.split(",") if d.strip()]
        bad = [d for d in extra if d not in DATASETS]
        if bad:
            raise ValueError(f"--datasets: unknown {bad} (one of {', '.join(DATASETS)})")
        if args.seeds < 1:
            raise ValueError("--seeds must be >= 1")
        known = [n for n, _ in ALL_LEVELS]
        levels = [lv.strip() for lv in args.levels.split(";") if lv.strip()] or [n for n, _ in LEVELS]
        bad = [lv for lv in levels if lv not in known]
        if bad:
            raise ValueError(f"--levels: unknown {bad} (one of {'; '.join(known)})")
        root = Path(args.data)
        if not root.is_dir():
            raise ValueError(f"{root}: data folder not found")
        datasets = list(dict.fromkeys([d for d, _, _ in specs] + extra))
        if not datasets:
            raise ValueError("nothing to score: give --model DATASET:NAME=PATH or --datasets")
        models = {d: {name: path for dd, name, path in specs if dd == d} for d in datasets}
        for _, name, path in specs:
            if not path.exists():
                raise ValueError(f"--model {name}: {path} not found")
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    t0 = time.time()
    from data_prep.tensors import TensorFileError
    from data_prep.tracks import TrackFileError
    from export.robot.runtime import ModelFileError

    rows = []
    try:
        scenes = select_scenes([s for d in datasets for s in load_scenes(d, root, args.split)], args.scenes)
        n_clean = sum(1 for n, lv in ALL_LEVELS if n in levels and lv.is_clean())
        total = len(scenes) * (n_clean + (len(levels) - n_clean) * args.seeds)
        with tqdm(total=total, desc="robustness", unit="level-seed", disable=args.no_progress) as bar:
            for scene in scenes:
                bar.set_postfix_str(f"{scene.dataset}/{scene.name}")
                rows += evaluate_scene(scene, models[scene.dataset], args.seeds, bar, levels)
    except (TrackFileError, TensorFileError, ModelFileError, FileNotFoundError, FloatingPointError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    from export.files import output_folder

    df = pd.DataFrame(rows)
    out = Path(args.out)
    try:
        with output_folder(out) as tmp:  # all or nothing; export.files.OutputError naming out when it cannot be written
            df.to_csv(tmp / "robustness.csv", index=False)
            df.insert(1, "split", args.split)
            md = markdown(df, time.time() - t0, args.seeds)
            if args.split == "val":
                md = "**Validation windows** (for choosing a recipe; report the test split).\n\n" + md
            (tmp / "robustness.md").write_text(md)
            plot(df, tmp / "robustness.png")
    except OSError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(md)
    print(f"wrote {out / 'robustness.md'}, {out / 'robustness.csv'} and {out / 'robustness.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
