"""Held-out-scene selection folds: within each ETH/UCY leave-one-out fold, one training scene set aside.

The standard val/ files are cut from the same scenes as train/, so they measure how well a model
fits those scenes, not how it transfers to an unseen one -- which is what the test scene asks. This
builds, from the fold's own train/ and val/ files only (never its test/), a layout with the same
shape as the leave-one-out root, in which one more scene is left out:

    <out>/<fold>/train/   the fold's train/ files, without the held-out scene
    <out>/<fold>/val/     the fold's val/ files, without the held-out scene
    <out>/<fold>/test/    the held-out scene's train/ and val/ files of the fold

Each of the five scenes is held out exactly once (HELD_OUT), and every entry is a symbolic link to
the original file (the data is never copied). `python -m eval.benchmark --data <out>` then reports,
as its "test", the error on the held-out scenes: a selection criterion for cross-scene transfer that
the real test scenes never enter.

    python -m data_prep.inner_folds --data ../shared/data/eth_ucy --out runs/inner_folds
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
from pathlib import Path

FOLDS = ("eth", "hotel", "univ", "zara1", "zara2")
# the file-name prefixes of each scene in the shared leave-one-out files; zara3 (crowds_zara03, the
# ZARA place at another time) is a training-only scene in every fold and is never held out
SCENE_PREFIXES = {"eth": ("biwi_eth",), "hotel": ("biwi_hotel",), "univ": ("students001", "students003", "uni_examples"),
                  "zara1": ("crowds_zara01",), "zara2": ("crowds_zara02",), "zara3": ("crowds_zara03",)}
HELD_OUT = {"eth": "hotel", "hotel": "univ", "univ": "zara1", "zara1": "zara2", "zara2": "eth"}  # fold -> scene


class InnerFoldError(ValueError):
    """A leave-one-out root that cannot give the held-out-scene folds; the message names the path."""


def scene_of(name: str) -> str | None:
    """The scene of a leave-one-out file name (e.g. crowds_zara01_train.txt -> zara1); None if unknown."""
    for scene, prefixes in SCENE_PREFIXES.items():
        if any(name.startswith(p + "_") or name == p + ".txt" for p in prefixes):
            return scene
    return None


def plan(root: Path) -> dict:
    """{(fold, split): [source files]} for the held-out-scene layout of the leave-one-out `root`."""
    out = {}
    for fold in FOLDS:
        held = HELD_OUT[fold]
        tests = []
        for split in ("train", "val"):
            d = root / fold / split
            files = sorted(d.glob("*.txt")) if d.is_dir() else []
            if not files:
                raise InnerFoldError(f"{d}: no .txt files (expected the leave-one-out layout <root>/<fold>/{split}/)")
            unknown = [f.name for f in files if scene_of(f.name) is None]
            if unknown:
                raise InnerFoldError(f"{d / unknown[0]}: file name matches no ETH/UCY scene")
            out[(fold, split)] = [f for f in files if scene_of(f.name) != held]
            tests += [f for f in files if scene_of(f.name) == held]
            if not out[(fold, split)]:
                raise InnerFoldError(f"{d}: nothing left for {split}/ once scene {held} is held out")
        if not tests:
            raise InnerFoldError(f"{root / fold}: no train/ or val/ file of the scene to hold out ({held})")
        out[(fold, "test")] = tests
    return out


def build(root: str | Path, out: str | Path) -> Path:
    """Write the layout of the module docstring at `out` (atomically: a temporary folder renamed)."""
    root, out = Path(root).resolve(), Path(out)
    if out.exists():
        raise InnerFoldError(f"{out}: exists; remove it or choose another --out")
    layout = plan(root)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=out.name + ".", dir=out.parent))
    try:
        for (fold, split), files in layout.items():
            d = tmp / fold / split
            d.mkdir(parents=True)
            for f in files:
                os.symlink(f, d / f.name)
        tmp.rename(out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m data_prep.inner_folds", description=__doc__.split("\n\n")[0])
    parser.add_argument("--data", required=True, help="ETH/UCY leave-one-out root (<root>/<fold>/{train,val,test}/*.txt)")
    parser.add_argument("--out", default="runs/inner_folds", help="new folder for the held-out-scene layout (links)")
    args = parser.parse_args(argv)
    try:
        out = build(args.data, args.out)
    except InnerFoldError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for fold in FOLDS:
        print(f"{fold}: scene {HELD_OUT[fold]} held out -> {out / fold / 'test'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
