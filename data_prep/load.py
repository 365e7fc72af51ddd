"""Raw input of any supported kind -> prepared splits: convert, resample, window."""
from __future__ import annotations

from pathlib import Path

from ctxjax.config import DataConfig
from data_prep import formats
from data_prep import prepare as prep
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


def prepare_raw(cfg: DataConfig, progress: bool = False, log=print) -> dict:
    """{split: (arrays, meta)} from raw input: converted, resampled to cfg.rate_hz, windowed."""
    source = str(Path(cfg.path).resolve())
    if cfg.test_windows not in ("train", "standard"):
        raise ValueError(f"data.test_windows must be 'train' or 'standard', got {cfg.test_windows!r}")
    if cfg.test_windows == "standard" and not presplit(cfg):
        raise ValueError("data.test_windows='standard' needs source='eth_ucy' with options.fold and the leave-one-out root")
    if presplit(cfg):
        tables = {s: resample(read_raw(cfg, s), cfg.rate_hz, cfg.max_gap_s, source) for s in prep.SPLITS}
        for s, t in tables.items():
            log(f"{s}: {_describe(t)}")
        splits = prep.prepare_presplit(tables, cfg, source, progress=progress)
        if cfg.test_windows == "standard":
            from data_prep.standard import standard_split

            splits["test"] = standard_split(cfg.path, cfg.options["fold"], "test", cfg,
                                            fps=float(cfg.options.get("fps", 25.0)))
        return splits
    tracks = resample(read_raw(cfg), cfg.rate_hz, cfg.max_gap_s, source)
    log(_describe(tracks))
    return prep.prepare(tracks, cfg, source, progress=progress)


def _describe(tracks) -> str:
    span = tracks.groupby("scene")["t"].agg(lambda t: t.max() - t.min()).sum()
    return (f"{tracks['scene'].nunique()} scenes, {tracks.groupby('scene')['id'].nunique().sum()} tracks, "
            f"{len(tracks)} rows, {span:.1f} s of scene time")
