"""Choose the online recalibration's settings (prior weight, history, ACI step) on val streams.

Which settings keep the regions' coverage nearest the nominal levels on a scene the model has not seen.

    python -m eval.calibration --model ethucy:K20=runs/ethucy_k20 --label-rule robust --recalibrate --out runs/cal
    python -m eval.recal_select --ranks runs/cal/ranks.npz --out runs/recal_select

A test scene is new to the model and to its val prior, and a robot's scene is too. So each val recording of a fold
(eth, hotel, zara01 ... in the fold's val/ folder, the training scenes' held-out part) is played as a stream of its
own: its prior is made of the fold's other val recordings' ranks (eval/recalibration.prior_points), and its windows
are recalibrated online in the order of their clock (eval/recalibration.levels_online, every candidate). A
candidate's val score is the mean over those streams of |coverage - a| at a = 0.5 and 0.9 (the issue's 45-55 % and
87-93 % targets), all horizon steps pooled; its band share the fraction of streams inside both bands. Streams of
fewer than 50 windows are left out (their coverage is noise).

Candidates: prior weight 10 / 25 / 100 / 400 windows x history 500 ranks per step / all x ACI step per clock 0 (off)
/ 0.003 / 0.01 / 0.03 / 0.1 / 0.3 (eval/recalibration.levels_online; about 10 min for two ranks.npz of K = 20 on 2
cores). The chosen one is the lowest val score over all methods in the file; the test
scenes' coverage is shown beside it for the chosen one, the shipped one (eval/recalibration.py's defaults, the
robot's), the one before (100 windows, every rank, no ACI) and the best of each family, never used to choose.

Writes OUT/recal_select.{md,csv} (every candidate's val score per method, the test coverage of the shown ones) and
OUT/recal_select.png (val score against the ACI step, one line per prior weight and history).
"""
from __future__ import annotations

import argparse
import itertools
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from eval import recalibration as recal

TARGETS = {0.5: 0.05, 0.9: 0.03}  # nominal level: half-width of the band (45-55 %, 87-93 %)
PRIOR_GRID = (10.0, 25.0, 100.0, 400.0)
HISTORY_GRID = (None, 500)
GAMMA_GRID = (0.0, 0.003, 0.01, 0.03, 0.1, 0.3)  # per clock (levels_online)
MIN_WINDOWS = 50
SHIPPED = (recal.PRIOR_WINDOWS, recal.HISTORY, recal.GAMMA)  # eval.calibration's "recalibrated online", the robot's
BEFORE = (100.0, None, 0.0)  # the online estimate before this choice (every known rank, no ACI)
RATE_HZ = 2.5


def load(path: Path) -> dict:
    """{(scene, method): {field: array}} of a ranks.npz (eval.calibration --recalibrate)."""
    out = {}
    with np.load(path) as z:
        for key in z.files:
            scene, method, field = key.split("|")
            out.setdefault((scene, method), {})[field] = z[key]
    return out


def coverage(ranks, mask, levels_NxPxL, levels) -> np.ndarray:
    """(L,) the share of valid (window, step) ranks inside the region of their level."""
    inside = ranks[..., None] <= levels_NxPxL
    m = mask[..., None]
    return (inside & m).sum(axis=(0, 1)) / max(int(mask.sum()), 1)


def val_streams(d: dict) -> list:
    """[(recording, ranks, mask, clock, prior)]: each val recording with MIN_WINDOWS windows or more, its prior from
    the fold's other val recordings."""
    rec = d["val_recording"]
    out = []
    for g in np.unique(rec):
        sel = rec == g
        if sel.sum() < MIN_WINDOWS or (~sel).sum() == 0:
            continue
        prior = recal.prior_points(d["val_rank"][~sel], d["val_mask"][~sel])
        out.append((int(g), d["val_rank"][sel], d["val_mask"][sel], d["val_clock"][sel], prior))
    return out


def stream_coverage(ranks, mask, clock, prior, cand) -> np.ndarray:
    w, h, g = cand
    lv = recal.levels_online(ranks, mask, clock, RATE_HZ, list(TARGETS), prior, prior_windows=w, history=h, gamma=g)
    return coverage(ranks, mask, lv, list(TARGETS))


def deviation(cov) -> float:
    return float(np.mean([abs(c - a) for c, a in zip(cov, TARGETS)]))


def in_band(cov) -> bool:
    return all(abs(c - a) <= tol for c, (a, tol) in zip(cov, TARGETS.items()))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.recal_select", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--ranks", action="append", required=True, metavar="NPZ",
                        help="ranks.npz of eval.calibration --recalibrate (repeatable: the methods of every file count)")
    parser.add_argument("--out", default="runs/recal_select", help="output folder")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    t0 = time.time()
    data = {}
    try:
        for i, f in enumerate(args.ranks):
            for (scene, method), d in load(Path(f)).items():
                missing = [k for k in ("val_rank", "val_mask", "val_clock", "val_recording", "test_rank", "test_mask",
                                       "test_clock") if k not in d]
                if missing:
                    raise ValueError(f"{f}: {scene} {method}: no {', '.join(missing)}")
                data[(f"{method} [{i}]" if len(args.ranks) > 1 else method, scene)] = d
    except (OSError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    cands = list(itertools.product(PRIOR_GRID, HISTORY_GRID, GAMMA_GRID))
    streams = {k: val_streams(d) for k, d in data.items()}
    methods = sorted({m for m, _ in data})
    rows = []
    todo = [(c, m) for c in cands for m in methods]
    for cand, method in tqdm(todo, desc="val streams", unit="candidate", disable=args.no_progress):
        covs = [stream_coverage(r, mk, ck, pr, cand) for (m, _), ss in streams.items() if m == method
                for _, r, mk, ck, pr in ss]
        rows.append({"method": method, "prior windows": cand[0], "history": cand[1] or "all", "gamma": cand[2],
                     "streams": len(covs), "val score": float(np.mean([deviation(c) for c in covs])),
                     "val in band": float(np.mean([in_band(c) for c in covs])),
                     **{f"val cover@{a:g}": float(np.mean([c[i] for c in covs])) for i, a in enumerate(TARGETS)}})
    df = pd.DataFrame(rows)
    overall = df.groupby(["prior windows", "history", "gamma"], sort=False)["val score"].mean()
    chosen = overall.idxmin()
    key = lambda c: (c[0], c[1] or "all", c[2])  # noqa: E731
    shown = {"chosen on val": chosen}
    for name, c in (("shipped", key(SHIPPED)), ("before", key(BEFORE)),
                    ("best without ACI", overall[[k for k in overall.index if k[2] == 0]].idxmin()),
                    ("best with all history", overall[[k for k in overall.index if k[1] == "all"]].idxmin())):
        if c not in shown.values():
            shown[name] = c
    test_rows = []
    priors = {k: recal.prior_points(d["val_rank"], d["val_mask"]) for k, d in data.items()}  # a test scene's prior
    for name, c in tqdm(list(shown.items()), desc="test scenes", unit="candidate", disable=args.no_progress):
        cand = (c[0], None if c[1] == "all" else int(c[1]), c[2])
        for (method, scene), d in data.items():
            cov = stream_coverage(d["test_rank"], d["test_mask"], d["test_clock"], priors[(method, scene)], cand)
            test_rows.append({"candidate": name, "prior windows": c[0], "history": c[1], "gamma": c[2],
                              "method": method, "scene": scene, "cover@0.5": float(cov[0]), "cover@0.9": float(cov[1]),
                              "in band": in_band(cov)})
    tdf = pd.DataFrame(test_rows)
    md = markdown(df, overall, chosen, tdf, time.time() - t0)
    from eval.tables import publish

    return publish(Path(args.out), pd.concat([df.assign(split="val"), tdf.assign(split="test")], ignore_index=True),
                   md, "recal_select", {"recal_select.png": lambda path: plot(df, path)})


def markdown(df, overall, chosen, tdf, seconds) -> str:
    lines = [f"Online recalibration chosen on val streams (each val recording a stream, its prior the fold's other "
             f"val recordings; score = mean |coverage - a| over a = 0.5, 0.9 and the streams). {seconds:.0f} s.", "",
             "| prior windows | history | gamma | val score (all methods) | "
             + " | ".join(f"{m}: score / in band" for m in sorted(df["method"].unique())) + " |",
             "|" + "---|" * (4 + df["method"].nunique())]
    for k, v in overall.sort_values().items():
        sub = df[(df["prior windows"] == k[0]) & (df["history"] == k[1]) & (df["gamma"] == k[2])].set_index("method")
        cells = [f"{sub.loc[m, 'val score']:.4f} / {sub.loc[m, 'val in band']:.2f}" for m in sorted(df["method"].unique())]
        bold = "**" if k == chosen else ""
        lines.append(f"| {bold}{k[0]:g}{bold} | {k[1]} | {k[2]:g} | {bold}{v:.4f}{bold} | " + " | ".join(cells) + " |")
    lines += ["", "Test scenes (50 % / 90 % coverage; not used to choose):", ""]
    scenes = list(dict.fromkeys(tdf["scene"]))
    lines += ["| candidate | method | " + " | ".join(scenes) + " | in band |", "|" + "---|" * (3 + len(scenes))]
    for (cand, method), g in tdf.groupby(["candidate", "method"], sort=False):
        g = g.set_index("scene")
        first = g.iloc[0]
        name = f"{cand} ({first['prior windows']:g}, {first['history']}, {first['gamma']:g})"
        lines.append(f"| {name} | {method} | " + " | ".join(
            f"{g.loc[s, 'cover@0.5']:.2f} / {g.loc[s, 'cover@0.9']:.2f}" for s in scenes)
            + f" | {int(g['in band'].sum())}/{len(g)} |")
    return "\n".join(lines) + "\n"


def plot(df, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    mean = df.groupby(["prior windows", "history", "gamma"], sort=False)["val score"].mean().reset_index()
    fig, ax = plt.subplots(figsize=(6.5, 4.5))
    gammas = sorted(mean["gamma"].unique())
    x = np.arange(len(gammas))
    priors = sorted(mean["prior windows"].unique())
    styles = dict(zip(list(dict.fromkeys(mean["history"])), ("-", "--", ":", "-.")))
    for (w, h), g in mean.groupby(["prior windows", "history"], sort=False):
        g = g.set_index("gamma").loc[gammas]
        ax.plot(x, g["val score"], marker="o", ms=4, color=f"C{priors.index(w)}", ls=styles.get(h, "-"),
                label=f"prior {w:g} windows, history {h}")  # colour: prior weight, line style: history
    ax.set_xticks(x, [f"{v:g}" for v in gammas])
    ax.set_xlabel("ACI step gamma (0: off)")
    ax.set_ylabel("val streams: mean |coverage - nominal| (50 %, 90 %)")
    ax.set_title("Online recalibration on val streams (lower is better)", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    sys.exit(main())
