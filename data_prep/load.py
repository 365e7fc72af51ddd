"""Raw input of any supported kind -> prepared splits: convert, resample, window."""
from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from configs.schema import DataConfig, validate_section
from data_prep import formats
from data_prep import prepare as prep
from data_prep.formats import eth_ucy
from data_prep.resample import resample
from data_prep.tracks import TrackFileError, read_tracks_csv


def read_raw(cfg: DataConfig, split: str | None = None):
    """The raw-track table of cfg.source at cfg.path (split selects the ETH/UCY fold folder)."""
    if cfg.source == "tracks_csv":
        return read_tracks_csv(cfg.path)
    module = formats.get(cfg.source)
    options = dict(cfg.options)
    if split is not None:
        options["split"] = split
    if cfg.source == "atc":  # resampled chunk by chunk while reading: memory stays bounded (data_prep/formats/atc.py)
        options.update(rate_hz=cfg.rate_hz, max_gap_s=cfg.max_gap_s)
    if not Path(cfg.path).exists():
        raise TrackFileError(f"{cfg.path}: not found")
    return module.read(Path(cfg.path), **options)


def presplit(cfg: DataConfig) -> bool:
    """True when the input comes split already (the ETH/UCY leave-one-out layout with a fold)."""
    return cfg.source == "eth_ucy" and bool(cfg.options.get("fold")) and Path(cfg.path).is_dir()


def eth_ucy_all(root, split: str) -> list[Path]:
    """Every distinct recording part of one split ("train" or "val") over all leave-one-out folds: the
    first (train) or last (val) part of each of the 8 ETH/UCY recordings, once each (by file name)."""
    files = {}
    for fold in eth_ucy.FOLDS:
        for f in eth_ucy.list_files(root, fold, split):
            files.setdefault(f.name, f)
    return [files[k] for k in sorted(files)]


def prepare_multi(cfg: DataConfig, progress: bool = False, log=print, noise_cfg=None) -> dict:
    """source "multi": options {"sources": [{"source", "path", "options"}, ...]} prepared one by one with
    this config's windows (training rules), their splits concatenated (scenes named "<i>:<scene>").

    An eth_ucy entry with options {"fold": "all"} (path: the leave-one-out root) gives train and val only:
    the train and val parts of every recording (eth_ucy_all); the other entries give all three splits
    by their own rules (a single recording cut in time). When no entry gives a test split, val is
    also scored as test (meta test_is_val). meta scene_origins: the sources' scene origins in the same order
    (data_prep/prepare.py: positions are stored relative to them)."""
    validate_section(cfg)  # the entries' keys and sources: ConfigError naming data.options.sources[i]
    entries = cfg.options["sources"]
    collected = {s: [] for s in prep.SPLITS}
    names = {s: [] for s in prep.SPLITS}  # each split's scene list (a presplit source has one per split)
    origins = {s: [] for s in prep.SPLITS}
    for i, e in enumerate(entries):
        sub = dataclasses.replace(cfg, source=e["source"], path=str(e["path"]), options=dict(e.get("options", {})),
                                  test_windows="train")
        if sub.source == "eth_ucy" and sub.options.get("fold") == "all":
            src = str(Path(sub.path).resolve())
            fps = float(sub.options.get("fps", 25.0))
            tables = {s: resample(eth_ucy.read_files(eth_ucy_all(sub.path, s), fps, sub.path), cfg.rate_hz,
                                  cfg.max_gap_s, src) for s in ("train", "val")}
            splits = prep.prepare_presplit(tables, sub, src, progress=progress, noise_cfg=noise_cfg)
        else:
            splits = prepare_raw(sub, progress=progress, log=log, noise_cfg=noise_cfg)
        for split, (arrays, meta) in splits.items():  # scene indices index that split's meta scenes
            scenes = meta["scenes"]
            scene_origins = meta.get("scene_origins") or [[0.0, 0.0]] * len(scenes)  # absent: stored as they are
            collected[split].append(dict(arrays, scene=arrays["scene"] + len(names[split])))
            names[split] += [f"{i}:{sc}" for sc in scenes]
            origins[split] += [list(o) for o in scene_origins]
        log(f"source {i} ({e['source']}): " + ", ".join(f"{s} {a['label'].shape[0]}" for s, (a, _) in splits.items()))
    test_is_val = not collected["test"]
    if test_is_val:  # e.g. ETH/UCY fold "all" alone: scored on val, said in the metadata and the log
        log("data.source='multi': no source gives a test split; the val split is scored as test")
        collected["test"], names["test"], origins["test"] = collected["val"], names["val"], origins["val"]
    out = {}
    for split in prep.SPLITS:
        if not collected[split]:
            raise ValueError(f"data.source='multi': no source gives a '{split}' split")
        arrays = {k: np.concatenate([a[k] for a in collected[split]]) for k in collected[split][0]}
        meta = prep.split_meta(cfg, "multi: " + ", ".join(str(e["path"]) for e in entries), split, names[split],
                               "per source", origins[split])
        out[split] = (arrays, dict(meta, test_is_val=test_is_val))
    return prep.with_noise_meta(out, noise_cfg)


def prepare_raw(cfg: DataConfig, progress: bool = False, log=print, noise_cfg=None) -> dict:
    """{split: (arrays, meta)} from raw input: converted, resampled to cfg.rate_hz, windowed; with
    noise_cfg (configs.schema.NoiseConfig) copies > 0, train and val also hold perturbed replicas. ConfigError
    naming the field unless cfg passes configs.schema's rules of the data section."""
    validate_section(cfg)
    if cfg.source == "multi":
        return prepare_multi(cfg, progress, log, noise_cfg)
    source = str(Path(cfg.path).resolve())
    if cfg.test_windows == "standard" and not presplit(cfg):  # the config allows it (eth_ucy with a fold): the path
        raise TrackFileError(f"{cfg.path}: not a folder; data.test_windows 'standard' reads the ETH/UCY leave-one-out "
                             f"root (<root>/<fold>/test/*.txt)")
    if presplit(cfg):
        tables = {s: resample(read_raw(cfg, s), cfg.rate_hz, cfg.max_gap_s, source) for s in prep.SPLITS}
        for s, t in tables.items():
            log(f"{s}: {_describe(t)}")
        splits = prep.prepare_presplit(tables, cfg, source, progress=progress, noise_cfg=noise_cfg)
        if cfg.test_windows == "standard":
            from data_prep.standard import standard_split

            splits["test"] = standard_split(cfg.path, cfg.options["fold"], "test", cfg,
                                            fps=float(cfg.options.get("fps", 25.0)))
        return prep.with_noise_meta(splits, noise_cfg)
    tracks = resample(read_raw(cfg), cfg.rate_hz, cfg.max_gap_s, source)
    log(_describe(tracks))
    return prep.prepare(tracks, cfg, source, progress=progress, noise_cfg=noise_cfg)


def _describe(tracks) -> str:
    span = tracks.groupby("scene")["t"].agg(lambda t: t.max() - t.min()).sum()
    return (f"{tracks['scene'].nunique()} scenes, {tracks.groupby('scene')['id'].nunique().sum()} tracks, "
            f"{len(tracks)} rows, {span:.1f} s of scene time")
