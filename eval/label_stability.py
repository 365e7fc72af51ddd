"""How stable the context label rules are under tracker jitter, and how they spread over real scenes.

    python -m eval.label_stability --datasets sim,ethucy,magni,thor --rule thesis,robust --sigma 0.1 --seeds 3 \
        --out runs/label_stability

The label of a window (chaotic / mixed / structured; data.label_rule, data_prep/label_rule.py: "thesis", DBSCAN
structure scores of the future frames with one-step velocities; "robust", the share of people moving with
someone, from line fits over the window's whole future) is computed from everyone present in its future. Here
every position of every track (past and future, everyone in the scene) gets white noise of --sigma metres per
axis on the 2.5 Hz grid, as a people tracker's jitter, and the windows are prepared again with each rule: they
are the same windows in the same order (noise moves positions, not masks), so each label compares with its
clean label one to one.

Sources: sim, the simulated test split of --config (its true scene kinds known: the label's agreement with
them is reported clean and noisy); ethucy, the test/ folder of every leave-one-out fold (each scene once);
magni, THÖR-MAGNI Scenario 5 (tracklets joined per agent); thor, THÖR (both runs whole).

Per source and rule (rows side by side): windows, the class fractions clean and noisy, the fraction of windows
whose label flips (mean over --seeds), and for sim the agreement with the true kinds. Writes
OUT/label_stability.{md,csv}, OUT/label_stability.png (class fractions clean and noisy per source and rule) and
OUT/label_scenes.png (one scene per source -- sim: a mixed test scene, ethucy: crowds_zara01, magni, thor: its
first run -- its people at their present positions coloured by the window's clean label, x-y and x over time,
with the label clean and under noise seed 0 as strips over time, each rule side by side; the busiest
PLOT_SPAN_S seconds) -- all or nothing.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

SOURCES = ("sim", "ethucy", "magni", "thor")


def jittered(tracks: pd.DataFrame, sigma: float, seed: int) -> pd.DataFrame:
    """The tracks with white noise of sigma [m] per axis on every position (seeded)."""
    rng = np.random.default_rng([int(seed), 7])
    out = tracks.copy()
    noise = rng.normal(0.0, sigma, (len(out), 2))
    out["x"] = out["x"].to_numpy(np.float64) + noise[:, 0]
    out["y"] = out["y"].to_numpy(np.float64) + noise[:, 1]
    return out


def compare(clean: np.ndarray, noisy: list, kind: np.ndarray | None = None) -> dict:
    """Fractions of a source's labels: {"windows", "clean <class>", "noisy <class>", "flipped", and with the true
    kinds "agree clean", "agree noisy"}; windows without a label (-1) are left out."""
    from export.robot.clustering import CONTEXT_CLASSES

    ok = clean >= 0
    for n in noisy:
        ok &= n >= 0
    c = clean[ok]
    row = {"windows": int(ok.sum())}
    for k, name in enumerate(CONTEXT_CLASSES):
        row[f"clean {name}"] = float(np.mean(c == k)) if c.size else float("nan")
        row[f"noisy {name}"] = float(np.mean([np.mean(n[ok] == k) for n in noisy])) if c.size else float("nan")
    row["flipped"] = float(np.mean([np.mean(n[ok] != c) for n in noisy])) if c.size else float("nan")
    if kind is not None and (kind[ok] >= 0).any():
        known = kind[ok] >= 0
        row["agree clean"] = float(np.mean(c[known] == kind[ok][known]))
        row["agree noisy"] = float(np.mean([np.mean(n[ok][known] == kind[ok][known]) for n in noisy]))
    return row


PLOT_SPAN_S = 60.0  # [s] of each scene in label_scenes.png (the span with the most agent-windows)
PLOT_SCENE = {"sim": None, "ethucy": "zara1", "magni": "magni", "thor": "thor"}  # the unit plotted per source
COLOURS = ("tab:red", "tab:orange", "tab:green")  # chaotic, mixed, structured
PLOT_KEYS = ("label", "kind", "scene", "t_last")


def _with_rule(data_cfg, rule: str):
    import dataclasses

    return dataclasses.replace(data_cfg, label_rule=rule)


def _sim(cfg):
    """(test tracks, windows function (tracks, rule) -> the test split's arrays, scene names) of the config's
    simulator."""
    from data_prep import prepare as prep
    from data_prep.simulate import simulate

    tracks, kinds = simulate(cfg.sim)

    def windows(t, rule):
        a, meta = prep.prepare(t, _with_rule(cfg.data, rule), "simulated", kinds)["test"]
        return a, meta["scenes"]

    return tracks, windows


def _real(source: str, root: Path):
    """[(name, tracks, windows function (tracks, rule) -> (arrays, scene names))] of a real dataset (its scenes on
    the 2.5 Hz grid)."""
    from configs.schema import DataConfig
    from data_prep import prepare as prep
    from data_prep.formats.eth_ucy import FOLDS
    from data_prep.load import read_raw
    from data_prep.resample import resample

    if source == "ethucy":
        cfgs = [(f, DataConfig(source="eth_ucy", path=str(root / "eth_ucy"), options={"fold": f}), "test") for f in FOLDS]
    elif source == "magni":
        cfgs = [("magni", DataConfig(source="magni", path=str(root / "thor_magni_sc5" / "Scenario_5.csv"),
                                     options={"ids": "agent"}), None)]
    else:
        cfgs = [("thor", DataConfig(source="thor", path=str(root / "thor_cliff")), None)]
    out = []
    for name, cfg, split in cfgs:
        src = str(Path(cfg.path).resolve())
        tracks = resample(read_raw(cfg, split), cfg.rate_hz, cfg.max_gap_s, src)

        def windows(t, rule, cfg=cfg, src=src):
            a, meta = prep.prepare_presplit({"test": t}, _with_rule(cfg, rule), src)["test"]
            return a, meta["scenes"]

        out.append((name, tracks, windows))
    return out


def _plot_scene(source: str, a: dict, scenes: list) -> int | None:
    """The scene index of a unit's windows a that label_scenes.png shows: sim, the first test scene of true kind
    mixed (else the first); a real unit, its first scene."""
    if a["label"].shape[0] == 0:
        return None
    if source == "sim":
        mixed = np.unique(a["scene"][a["kind"] == 1])
        return int(mixed[0]) if mixed.size else int(a["scene"][0])
    return int(a["scene"][0])


def evaluate(sources: list, root: Path, cfg, sigma: float, seeds: int, rules=("thesis", "robust"),
             progress: bool = False):
    """(table: a row per source unit and rule, {(source, unit): {"scene": name, rule: {"clean": windows of the
    plotted scene (PLOT_KEYS and the present position xy), "noisy": its labels under noise seed 0}}})."""
    units = []
    for s in sources:
        if s == "sim":
            tracks, fn = _sim(cfg)
            units.append(("sim", "simulated", tracks, fn))
        else:
            units += [(s, name, tracks, fn) for name, tracks, fn in _real(s, root)]
    rows, shown = [], {}
    bar = tqdm(total=len(units) * len(rules) * (1 + seeds), desc="label stability", unit="prepare",
               disable=not progress)
    for source, name, tracks, fn in units:
        noisy_tracks = [jittered(tracks, sigma, seed) for seed in range(seeds)]
        plot_here = PLOT_SCENE.get(source, None) in (None, name) and source not in {k[0] for k in shown}
        for rule in rules:
            clean, scenes = fn(tracks, rule)
            bar.update()
            noisy = []
            for t in noisy_tracks:
                noisy.append(fn(t, rule)[0]["label"])
                bar.update()
            kind = clean["kind"] if (clean["kind"] >= 0).any() else None
            rows.append({"source": source, "scene": name, "rule": rule, "sigma_m": sigma, "seeds": seeds,
                         **compare(clean["label"], noisy, kind)})
            si = _plot_scene(source, clean, scenes) if plot_here else None
            if si is not None:
                sel = clean["scene"] == si
                entry = shown.setdefault((source, name), {"scene": scenes[si]})
                entry[rule] = {"clean": {**{k: clean[k][sel] for k in PLOT_KEYS}, "xy": clean["obs_xy"][sel, -1]},
                               "noisy": noisy[0][sel]}
    bar.close()
    return pd.DataFrame(rows), shown


def markdown(df: pd.DataFrame, seconds: float) -> str:
    from export.robot.clustering import CONTEXT_CLASSES

    cols = ["source", "scene", "rule", "windows", *[f"clean {c}" for c in CONTEXT_CLASSES],
            *[f"noisy {c}" for c in CONTEXT_CLASSES], "flipped"] + [c for c in ("agree clean", "agree noisy") if c in df]
    sigma, seeds = df["sigma_m"].iloc[0], df["seeds"].iloc[0]
    lines = [f"Context labels clean and with white noise sigma = {sigma:g} m per axis on every position ({seeds} "
             f"seeds), per label rule (data.label_rule): class fractions, the fraction of windows whose label flips, "
             f"and (simulated data) the agreement with the true scene kind. {seconds:.0f} s.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        cells = [str(r[c]) if c in ("source", "scene", "rule", "windows") else
                 ("" if pd.isna(r.get(c)) else f"{r[c]:.3f}") for c in cols]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def plot(df: pd.DataFrame, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from export.robot.clustering import CONTEXT_CLASSES

    fig, ax = plt.subplots(figsize=(max(6.0, 1.3 * len(df)), 4.6))
    x = np.arange(len(df))
    for state, off in (("clean", -0.2), ("noisy", 0.2)):
        bottom = np.zeros(len(df))
        for c, colour in zip(CONTEXT_CLASSES, COLOURS):
            v = df[f"{state} {c}"].to_numpy()
            ax.bar(x + off, v, 0.38, bottom=bottom, color=colour, alpha=1.0 if state == "clean" else 0.55,
                   label=f"{c} ({state})")
            bottom += v
    ax.set_xticks(x)
    ax.set_xticklabels([f"{s}/{n}\n{r}" if s != n else f"{s}\n{r}" for s, n, r in zip(df["source"], df["scene"], df["rule"])],
                       rotation=30, ha="right", fontsize=7)
    ax.set_ylabel("fraction of windows")
    ax.set_title(f"Context labels: clean (left bar) and with {df['sigma_m'].iloc[0]:g} m jitter (right bar)")
    ax.legend(fontsize=7, ncol=6, loc="upper center", bbox_to_anchor=(0.5, -0.3))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _busiest(t: np.ndarray, span: float) -> tuple:
    """(t0, t0 + span): the span of times t holding the most entries (starting at one of them)."""
    ts = np.sort(t)
    if ts.size == 0:
        return 0.0, span
    n = np.searchsorted(ts, ts + span, side="left") - np.arange(ts.size)
    t0 = float(ts[int(np.argmax(n))])
    return t0, t0 + span


def plot_scenes(shown: dict, rules, sigma: float, path: Path) -> None:
    """label_scenes.png: a row per shown scene; per rule an x-y panel (people at their present positions
    coloured by the window's clean label) and an x-over-time panel with the window's label as two strips over
    time, clean and under noise seed 0."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import transforms
    from matplotlib.patches import Patch

    from export.robot.clustering import CONTEXT_CLASSES

    colours = np.array(COLOURS + ("lightgrey",))  # index -1 (no label) -> grey
    n_rows = max(len(shown), 1)
    fig, axes = plt.subplots(n_rows, 2 * len(rules), figsize=(4.6 * 2 * len(rules), 4.2 * n_rows), squeeze=False)
    for r, ((source, unit), entry) in enumerate(shown.items()):
        for j, rule in enumerate(rules):
            ax_xy, ax_t = axes[r, 2 * j], axes[r, 2 * j + 1]
            if rule not in entry:
                ax_xy.set_axis_off()
                ax_t.set_axis_off()
                continue
            w, noisy = entry[rule]["clean"], entry[rule]["noisy"]
            t0, t1 = _busiest(w["t_last"], PLOT_SPAN_S)
            sel = (w["t_last"] >= t0) & (w["t_last"] < t1)
            lab, nlab, t, xy = w["label"][sel], noisy[sel], w["t_last"][sel] - t0, w["xy"][sel]
            flip = float(np.mean(lab != nlab)) if lab.size else float("nan")
            ax_xy.scatter(xy[:, 0], xy[:, 1], c=colours[lab], s=5, lw=0)
            ax_xy.set_aspect("equal", adjustable="datalim")
            ax_xy.set_title(f"{source}/{entry['scene']}, rule {rule}: x-y", fontsize=9)
            ax_xy.set_xlabel("x [m]")
            ax_xy.set_ylabel("y [m]")
            ax_t.scatter(t, xy[:, 0], c=colours[lab], s=5, lw=0)
            ax_t.set_xlabel(f"time [s] from {t0:.1f} s")
            ax_t.set_ylabel("x [m]")
            ax_t.set_title(f"{source}/{entry['scene']}, rule {rule}: over time (flipped here {flip:.1%})", fontsize=9,
                           pad=22)
            tt, first = np.unique(t, return_index=True)
            band = transforms.blended_transform_factory(ax_t.transData, ax_t.transAxes)
            for y, labels, name in ((1.02, lab[first], "clean"), (1.06, nlab[first], f"{sigma:g} m")):
                ax_t.scatter(tt, np.full(tt.shape, y), c=colours[labels], s=9, marker="s", lw=0, transform=band,
                             clip_on=False)
                ax_t.text(1.01, y, name, transform=ax_t.transAxes, fontsize=6, va="center")
    fig.legend(handles=[Patch(color=c, label=n) for c, n in zip(COLOURS, CONTEXT_CLASSES)] +
               [Patch(color="lightgrey", label="no label")], loc="lower center", ncol=4, fontsize=9)
    fig.suptitle("People at their present positions coloured by the window's label (clean tracks); strips over "
                 f"the time panels: the label clean and with {sigma:g} m jitter (seed 0)", fontsize=10)
    fig.tight_layout(rect=(0, 0.03, 1, 0.97))
    fig.savefig(path, dpi=100)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.label_stability", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--datasets", default="sim,ethucy", help="comma-separated, of: " + ", ".join(SOURCES))
    parser.add_argument("--config", default="configs/default.py", help="config of the simulated data (sim)")
    parser.add_argument("--data", default="../shared/data", help="folder with eth_ucy/, thor_magni_sc5/, thor_cliff/")
    parser.add_argument("--rule", default="thesis,robust", help="comma-separated label rules, of: thesis, robust "
                        "(data.label_rule; default both)")
    parser.add_argument("--sigma", type=float, default=0.1, help="white noise per axis [m] (default 0.1)")
    parser.add_argument("--seeds", type=int, default=3, help="noise seeds (default 3)")
    parser.add_argument("--out", default="runs/label_stability", help="output folder")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    from configs import schema as config_lib

    from data_prep.label_rule import RULES

    sources = [d.strip() for d in args.datasets.split(",") if d.strip()]
    bad = [d for d in sources if d not in SOURCES]
    rules = list(dict.fromkeys(r.strip() for r in args.rule.split(",") if r.strip()))
    bad_rules = [r for r in rules if r not in RULES]
    root = Path(args.data)
    problem = (f"--datasets: unknown {bad} (one of {', '.join(SOURCES)})" if bad or not sources else
               f"--rule: unknown {bad_rules} (one of {', '.join(RULES)})" if bad_rules or not rules else
               "--sigma must be > 0" if not args.sigma > 0 else "--seeds must be >= 1" if args.seeds < 1 else
               f"{root}: data folder not found" if any(s != "sim" for s in sources) and not root.is_dir() else None)
    if problem:
        print(f"error: {problem}", file=sys.stderr)
        return 2
    from data_prep.tracks import TrackFileError
    from eval.tables import publish

    t0 = time.time()
    try:
        cfg = config_lib.load(args.config) if "sim" in sources else None
        df, shown = evaluate(sources, root, cfg, args.sigma, args.seeds, rules, progress=not args.no_progress)
    except (TrackFileError, FileNotFoundError, ValueError) as e:  # ConfigError is a ValueError naming the field
        print(f"error: {e}", file=sys.stderr)
        return 2
    md = markdown(df, time.time() - t0)
    return publish(Path(args.out), df, md, "label_stability",
                   {"label_stability.png": lambda path: plot(df, path),
                    "label_scenes.png": lambda path: plot_scenes(shown, rules, args.sigma, path)})


if __name__ == "__main__":
    sys.exit(main())
