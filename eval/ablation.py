"""Ablation table over ETH/UCY benchmark runs: one row per configuration, mean and spread over seeds.

    python -m eval.report --ablation "full=runs/a_s0,runs/a_s1,runs/a_s2" "no neighbours=runs/b_s0,..." --out DIR

Each run is a work dir of `python -m eval.benchmark` (its benchmark.csv: per-scene "ADE/FDE" of every
model measured in that run). For every configuration NAME=DIR[,DIR...] (one DIR per seed) the table
gets a row per network it trained ("NAME: context-based", "NAME: context-free"), each cell the mean
over the seeds and, with several seeds, the half-range (max - min) / 2 of the AVG; constant velocity
comes first (from the first run: it is the same in every run, which is checked). Column "val AVG":
the validation ADE/FDE of the selected checkpoints (mean over folds and seeds, from each fold's
models/<kind>/metrics.jsonl), what configurations are chosen by. Writes
DIR/ablation.md and DIR/ablation.csv (one row per model and configuration; ADE and FDE columns per
scene and AVG, seeds, and the AVG's min and max).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd

from ctxjax.checkpoints import CheckpointError, read_metrics
from data_prep.formats.eth_ucy import FOLDS
from eval import workdir as layout
from eval.names import CV, EXPORTS, NETWORKS


class AblationError(ValueError):
    """A run that cannot enter the table; the message names the file and the problem."""


def parse_spec(spec: str) -> tuple[str, list[Path]]:
    """'NAME=DIR[,DIR...]' -> (NAME, [DIR, ...])."""
    name, sep, dirs = spec.partition("=")
    if not sep or not name.strip() or not dirs.strip():
        raise AblationError(f"{spec!r}: expected NAME=DIR[,DIR...]")
    return name.strip(), [Path(d.strip()) for d in dirs.split(",") if d.strip()]


def read_run(bench_dir: Path) -> dict:
    """{model: {fold: (ADE, FDE)}} from bench_dir/benchmark.csv (models measured in that run only)."""
    path = bench_dir / "benchmark.csv"
    if not path.is_file():
        raise AblationError(f"{path}: not found (run python -m eval.benchmark --workdir {bench_dir} first)")
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    missing = [f for f in FOLDS if f not in df.columns]
    if missing:
        raise AblationError(f"{path}: folds {missing} missing; the ablation needs all 5 scenes")
    out = {}
    for _, row in df.iterrows():
        if row["model"] not in (CV, *NETWORKS):
            continue
        try:
            out[row["model"]] = {f: tuple(float(v) for v in row[f].split("/")) for f in FOLDS}
        except ValueError:
            raise AblationError(f"{path}: row {row['model']!r} has a cell that is not ADE/FDE") from None
    if CV not in out:
        raise AblationError(f"{path}: no '{CV}' row")
    return out


def read_val(bench_dir: Path, net: str):
    """(ADE, FDE) on val of the selected checkpoint, mean over the folds, from each fold's
    models/<kind>/metrics.jsonl (the record with the lowest finite val_ade); None if a fold lacks it.

    Read with ctxjax.checkpoints.read_metrics, as the training reads it: a last line cut short (no final
    newline) is dropped with a warning; any other line that is not a record, or a record without numeric
    val_ade / val_fde, is an AblationError naming the file (and the line)."""
    kind = EXPORTS[net]
    out = []
    for f in FOLDS:
        path = layout.model_dir(bench_dir / f, kind) / "metrics.jsonl"
        if not path.is_file():
            return None
        try:  # the training's own reader: a last line cut short (a run killed while appending) is dropped
            records = read_metrics(path)
        except CheckpointError as e:
            raise AblationError(str(e)) from None
        if not records:
            return None
        for r in records:
            if not all(isinstance(r.get(k), (int, float)) and not isinstance(r.get(k), bool)
                       for k in ("val_ade", "val_fde")):
                raise AblationError(f"{path}: the record of step {r['step']} has no numeric val_ade and val_fde")
        finite = [r for r in records if np.isfinite(r["val_ade"]) and np.isfinite(r["val_fde"])]
        if not finite:  # the training refuses such a run; a file edited by hand, say
            raise AblationError(f"{path}: no record with a finite val_ade and val_fde")
        best = min(finite, key=lambda r: r["val_ade"])
        out.append((best["val_ade"], best["val_fde"]))
    return np.mean(out, axis=0)


def _cell(values: np.ndarray) -> str:
    return "{:.3f}/{:.3f}".format(*values)


def ablation_table(runs: dict) -> pd.DataFrame:
    """runs {name: [bench dirs]} -> the table (columns model, seeds, per-fold cells, AVG, AVG ADE/FDE ranges)."""
    first = None
    rows = []
    for name, dirs in runs.items():
        per_seed = [read_run(d) for d in dirs]
        for d, r in zip(dirs, per_seed):
            cv = np.array([r[CV][f] for f in FOLDS])
            if first is None:
                first = (d, cv)
                rows.append(dict(_row(CV, [cv]), **{"val AVG": ""}))
            elif np.max(np.abs(cv - first[1])) > 1e-3:
                raise AblationError(f"{d / 'benchmark.csv'}: constant velocity differs from {first[0]}'s: "
                                    "not the same test windows")
        for net in NETWORKS:
            have = [r for r in per_seed if net in r]
            if not have:
                continue
            if len(have) != len(per_seed):
                raise AblationError(f"{name}: '{net}' is in some of its runs only")
            row = _row(f"{name}: {net}", [np.array([r[net][f] for f in FOLDS]) for r in have])
            vals = [read_val(d, net) for d in dirs]
            row["val AVG"] = _cell(np.mean(vals, axis=0)) if all(v is not None for v in vals) else ""
            rows.append(row)
    return pd.DataFrame(rows)


def _row(model: str, seeds: list) -> dict:
    s = np.stack(seeds)  # (S, 5 folds, 2)
    mean = s.mean(0)
    avg = s.mean(1)  # (S, 2) AVG of each seed
    row = {"model": model, "seeds": len(seeds)}
    for i, f in enumerate(FOLDS):
        row[f] = _cell(mean[i])
    row["AVG"] = _cell(avg.mean(0))
    if len(seeds) > 1:
        half = (avg.max(0) - avg.min(0)) / 2
        row["AVG"] += " ± {:.3f}/{:.3f}".format(*half)
    row["AVG ADE min"], row["AVG ADE max"] = float(avg[:, 0].min()), float(avg[:, 0].max())
    row["AVG FDE min"], row["AVG FDE max"] = float(avg[:, 1].min()), float(avg[:, 1].max())
    return row


def write(runs: dict, out: Path) -> tuple[Path, Path]:
    """Build the table and write DIR/ablation.{md,csv}, all or nothing (export.files.output_folder:
    nothing is written if a run is refused, and an out that cannot be written is an OutputError naming it)."""
    from export.files import output_folder
    from eval.tables import markdown

    df = ablation_table(runs)
    shown = df.drop(columns=[c for c in df.columns if c.startswith("AVG ") and c != "AVG"])
    lines = ["# Ablation (ETH/UCY leave-one-out, standard windows, ADE/FDE [m])", "",
             "Each cell: mean over the seeds; AVG = mean of the 5 scenes, ± half the range over the seeds.",
             "Runs: " + "; ".join(f"{n} = {', '.join(str(d) for d in ds)}" for n, ds in runs.items()), "",
             markdown(shown), ""]
    with output_folder(out) as tmp:
        df.to_csv(tmp / "ablation.csv", index=False)
        (tmp / "ablation.md").write_text("\n".join(lines))
    return out / "ablation.md", out / "ablation.csv"
