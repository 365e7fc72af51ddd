"""The main job's work dir, known in one place: what eval.pipeline writes and the eval commands read.

    WORKDIR/
      config.json            the job's config (configs.schema.to_json)
      data/<split>.npz       the prepared splits (not written when data.source is "prepared" or "shards": the
                             job reads those in place, from data.path)
      data/prep_key.json     what data/ was prepared from (data_key); written last, dropped before data/ is
                             rewritten, so data/ is reused only when it is complete and of the same config
      data/raw_tracks.csv    simulated data only: the simulated tracks, and data/kinds.json their scene kinds
        data/kinds.json
      models/<kind>/         each model kind's training (checkpoints, metrics.jsonl)
      export/<kind>.npz      each model kind's export (numpy runtime, export/robot/runtime.py)
      eval/                  the main job's test tables (results.{csv,md}, label_vs_true_kind.{csv,md})
"""
from __future__ import annotations

import dataclasses
import json
from pathlib import Path

from eval.names import EXPORTS

CONFIG = "config.json"
DATA = "data"
PREP_KEY = "prep_key.json"
RAW_TRACKS = "raw_tracks.csv"
KINDS = "kinds.json"
MODELS = "models"
EXPORT = "export"
EVAL = "eval"


class WorkdirError(ValueError):
    """A work dir that lacks a file; the message is one line naming it."""


def config_path(workdir) -> Path:
    return Path(workdir) / CONFIG


def data_dir(workdir) -> Path:
    return Path(workdir) / DATA


def split_path(workdir, split: str) -> Path:
    return data_dir(workdir) / f"{split}.npz"


def prep_key_path(workdir) -> Path:
    return data_dir(workdir) / PREP_KEY


def raw_tracks_path(workdir) -> Path:
    return data_dir(workdir) / RAW_TRACKS


def kinds_path(workdir) -> Path:
    return data_dir(workdir) / KINDS


def model_dir(workdir, kind: str) -> Path:
    return Path(workdir) / MODELS / kind


def export_dir(workdir) -> Path:
    return Path(workdir) / EXPORT


def export_path(workdir, kind: str) -> Path:
    return export_dir(workdir) / f"{kind}.npz"


def eval_dir(workdir) -> Path:
    return Path(workdir) / EVAL


def data_key(cfg) -> str:
    """What the prepared data of a config (configs.schema.Config) depend on, as data/prep_key.json holds it."""
    parts = {"data": dataclasses.asdict(cfg.data)}
    if cfg.noise.copies:
        parts["noise"] = dataclasses.asdict(cfg.noise)
    if cfg.data.source == "sim":
        parts["sim"] = dataclasses.asdict(cfg.sim)
    return json.dumps(parts, sort_keys=True)


def read_prep_key(workdir):
    """data/prep_key.json of a work dir as a dict ({"data": ..., "sim": ..., "noise": ...}, see data_key); None
    when it is missing or unreadable (never prepared, or being rewritten)."""
    try:
        key = json.loads(prep_key_path(workdir).read_text())
    except (OSError, ValueError):
        return None
    return key if isinstance(key, dict) else None


def simulated_by(workdir, sim_cfg) -> bool:
    """Whether data/raw_tracks.csv and data/kinds.json of a work dir are there and were simulated with sim_cfg
    (configs.schema.SimConfig)."""
    key = read_prep_key(workdir)
    return (key is not None and key.get("sim") == dataclasses.asdict(sim_cfg) and kinds_path(workdir).is_file()
            and raw_tracks_path(workdir).is_file())


def locate(workdir, split: str | None = None) -> dict:
    """The files the eval commands read: {"config", <kind> (export/<kind>.npz, every kind of eval.names.EXPORTS)}
    and with split {"data"}: data/<split>.npz, or <data.path>/<split>.npz when the job read prepared data in place.
    WorkdirError naming the first one missing (the work dir itself, config.json, the split, an export)."""
    workdir = Path(workdir)
    if not workdir.is_dir():
        raise WorkdirError(f"{workdir}: work dir not found")
    cfg_path = config_path(workdir)
    if not cfg_path.is_file():
        raise WorkdirError(f"{cfg_path}: missing (not a ctxjax work dir?)")
    files = {"config": cfg_path}
    if split is not None:
        try:
            cfg = json.loads(cfg_path.read_text())
        except ValueError as e:
            raise WorkdirError(f"{cfg_path}: not valid JSON ({e})") from None
        data = split_path(workdir, split)
        src = cfg.get("data", {})
        if not data.is_file() and src.get("source") == "prepared" and src.get("path"):
            data = Path(src["path"]) / f"{split}.npz"  # the main job reads prepared data in place
        if not data.is_file():
            raise WorkdirError(f"{data}: missing (prepared {split} split)")
        files["data"] = data
    for kind in EXPORTS.values():
        path = export_path(workdir, kind)
        if not path.is_file():
            raise WorkdirError(f"{path}: missing (exported {kind} model)")
        files[kind] = path
    return files


def names(workdirs) -> list:
    """Section / folder names of work dirs: their basenames, made unique with their parents when needed, and then
    numbered (name, name_2, ...)."""
    paths = [Path(w).resolve() for w in workdirs]
    base = [p.name or "workdir" for p in paths]
    if len(set(base)) < len(base):
        base = ["_".join(p.parts[-2:]) for p in paths]
    seen, out = {}, []
    for n in base:
        seen[n] = seen.get(n, 0) + 1
        out.append(n if seen[n] == 1 else f"{n}_{seen[n]}")
    return out
