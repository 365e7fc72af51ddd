"""How stable the context label rule is under tracker jitter, and how it spreads over real scenes.

    python -m eval.label_stability --datasets sim,ethucy,magni,thor --sigma 0.1 --seeds 3 --out runs/label_stability

The label of a window (chaotic / mixed / structured; data_prep/prepare.py, export.robot.clustering.context_class)
is computed from the DBSCAN structure scores of the frames of its future. Here every position of every track
(past and future, everyone in the scene) gets white noise of --sigma metres per axis on the 2.5 Hz grid, as a
people tracker's jitter, and the windows are prepared again: they are the same windows in the same order
(noise moves positions, not masks), so each label compares with its clean label one to one.

Sources: sim, the simulated test split of --config (its true scene kinds known: the label's agreement with
them is reported clean and noisy); ethucy, the test/ folder of every leave-one-out fold (each scene once);
magni, THÖR-MAGNI Scenario 5 (tracklets joined per agent); thor, THÖR (both runs whole).

Per source: windows, the class fractions clean and noisy, the fraction of windows whose label flips (mean
over --seeds), and for sim the agreement with the true kinds. Writes OUT/label_stability.{md,csv} and
OUT/label_stability.png (class fractions clean and noisy per source) -- all or nothing.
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


def _sim(cfg):
    """(test tracks, label function) of the config's simulator."""
    from data_prep import prepare as prep
    from data_prep.simulate import simulate

    tracks, kinds = simulate(cfg.sim)

    def labels(t):
        a = prep.prepare(t, cfg.data, "simulated", kinds)["test"][0]
        return a["label"], a["kind"]

    return tracks, labels


def _real(source: str, root: Path):
    """[(name, tracks, label function)] of a real dataset (its scenes on the 2.5 Hz grid)."""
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

        def labels(t, cfg=cfg, src=src):
            return prep.prepare_presplit({"test": t}, cfg, src)["test"][0]["label"], None

        out.append((name, tracks, labels))
    return out


def evaluate(sources: list, root: Path, cfg, sigma: float, seeds: int, progress: bool = False) -> pd.DataFrame:
    units = []
    for s in sources:
        if s == "sim":
            tracks, fn = _sim(cfg)
            units.append(("sim", "simulated", tracks, fn))
        else:
            units += [(s, name, tracks, fn) for name, tracks, fn in _real(s, root)]
    rows = []
    for source, name, tracks, fn in tqdm(units, desc="label stability", unit="scene set", disable=not progress):
        clean, kind = fn(tracks)
        noisy = [fn(jittered(tracks, sigma, seed))[0] for seed in range(seeds)]
        rows.append({"source": source, "scene": name, "sigma_m": sigma, "seeds": seeds, **compare(clean, noisy, kind)})
    return pd.DataFrame(rows)


def markdown(df: pd.DataFrame, seconds: float) -> str:
    from export.robot.clustering import CONTEXT_CLASSES

    cols = ["source", "scene", "windows", *[f"clean {c}" for c in CONTEXT_CLASSES],
            *[f"noisy {c}" for c in CONTEXT_CLASSES], "flipped"] + [c for c in ("agree clean", "agree noisy") if c in df]
    sigma, seeds = df["sigma_m"].iloc[0], df["seeds"].iloc[0]
    lines = [f"Context labels clean and with white noise sigma = {sigma:g} m per axis on every position ({seeds} "
             f"seeds): class fractions, the fraction of windows whose label flips, and (simulated data) the "
             f"agreement with the true scene kind. {seconds:.0f} s.", "",
             "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for _, r in df.iterrows():
        cells = [str(r[c]) if c in ("source", "scene", "windows") else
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
    colours = ("tab:red", "tab:orange", "tab:green")
    for j, (state, off) in enumerate((("clean", -0.2), ("noisy", 0.2))):
        bottom = np.zeros(len(df))
        for c, colour in zip(CONTEXT_CLASSES, colours):
            v = df[f"{state} {c}"].to_numpy()
            ax.bar(x + off, v, 0.38, bottom=bottom, color=colour, alpha=1.0 if state == "clean" else 0.55,
                   label=f"{c} ({state})")
            bottom += v
    ax.set_xticks(x)
    ax.set_xticklabels([f"{s}/{n}" if s != n else s for s, n in zip(df["source"], df["scene"])], rotation=20, ha="right")
    ax.set_ylabel("fraction of windows")
    ax.set_title(f"Context labels: clean (left bar) and with {df['sigma_m'].iloc[0]:g} m jitter (right bar)")
    ax.legend(fontsize=7, ncol=6, loc="upper center", bbox_to_anchor=(0.5, -0.22))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.label_stability", description=__doc__.splitlines()[0],
                                     formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    parser.add_argument("--datasets", default="sim,ethucy", help="comma-separated, of: " + ", ".join(SOURCES))
    parser.add_argument("--config", default="configs/default.py", help="config of the simulated data (sim)")
    parser.add_argument("--data", default="../shared/data", help="folder with eth_ucy/, thor_magni_sc5/, thor_cliff/")
    parser.add_argument("--sigma", type=float, default=0.1, help="white noise per axis [m] (default 0.1)")
    parser.add_argument("--seeds", type=int, default=3, help="noise seeds (default 3)")
    parser.add_argument("--out", default="runs/label_stability", help="output folder")
    parser.add_argument("--no-progress", action="store_true")
    args = parser.parse_args(argv)
    from configs import schema as config_lib

    sources = [d.strip() for d in args.datasets.split(",") if d.strip()]
    bad = [d for d in sources if d not in SOURCES]
    root = Path(args.data)
    problem = (f"--datasets: unknown {bad} (one of {', '.join(SOURCES)})" if bad or not sources else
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
        df = evaluate(sources, root, cfg, args.sigma, args.seeds, progress=not args.no_progress)
    except (TrackFileError, FileNotFoundError, ValueError) as e:  # ConfigError is a ValueError naming the field
        print(f"error: {e}", file=sys.stderr)
        return 2
    md = markdown(df, time.time() - t0)
    return publish(Path(args.out), df, md, "label_stability", {"label_stability.png": lambda path: plot(df, path)})


if __name__ == "__main__":
    sys.exit(main())
