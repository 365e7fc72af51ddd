"""The main job: data (simulate or read) -> prepare -> train each model -> evaluate -> export."""
from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import numpy as np

from configs.schema import Config, to_json, validate
from ctxjax.train import NonFinitePredictionError, Trainer, train
from data_prep import formats, shards, tensors
from data_prep import prepare as prep
from data_prep.load import prepare_raw
from data_prep.tracks import write_tracks_csv
from export.files import atomic_write
from eval import baselines, evaluate, tables
from eval import workdir as layout
from eval.names import CV, KIND_NAMES
from export.writer import export_model


def check_splits(splits: dict, names: dict, values: bool = True) -> None:
    """TensorFileError naming the split's file (names[split]) unless every split has windows and, with
    values, usable values (data_prep.tensors.check_values; tensors.load has checked the .npz files already)."""
    for split in prep.SPLITS:
        arrays, meta = splits[split]
        n = int(arrays["label"].shape[0])
        if n == 0:
            raise tensors.TensorFileError(f"{names[split]}: the {split} split has 0 agent-windows "
                                          f"(training, model selection and the test table each need some)")
        if values:
            tensors.check_values(arrays, meta, str(names[split]))


def load_data(cfg: Config, workdir: Path, log=print, progress: bool = False) -> tuple[dict, str]:
    """{split: (arrays, meta)} and a description of the training data; every split checked (check_splits)
    before it is used or written."""
    if cfg.data.source == "prepared":
        splits = prep.load_prepared(cfg.data.path)
        check_splits(splits, {s: Path(cfg.data.path) / f"{s}.npz" for s in prep.SPLITS}, values=False)
        return splits, str(Path(cfg.data.path).resolve())
    if cfg.data.source == "shards":  # python -m data_prep shard: train read lazily, val and test into memory
        splits = shards.load_sharded(cfg.data.path)
        check_splits(splits, {s: Path(cfg.data.path) / s for s in prep.SPLITS})
        return splits, str(Path(cfg.data.path).resolve())
    data_dir, key_path = layout.data_dir(workdir), layout.prep_key_path(workdir)
    if key_path.exists() and key_path.read_text() == layout.data_key(cfg) and all(
        layout.split_path(workdir, s).exists() for s in prep.SPLITS
    ):
        log(f"data: reusing {data_dir}")
        source = "simulated" if cfg.data.source == "sim" else cfg.data.path
        splits = prep.load_prepared(data_dir)
        check_splits(splits, {s: layout.split_path(workdir, s) for s in prep.SPLITS}, values=False)
        return splits, source
    kinds = None
    if key_path.is_file():  # the folder is rewritten below: never reused half-rewritten by a run killed meanwhile
        key_path.unlink(missing_ok=True)
    if cfg.data.source == "sim":
        from data_prep.simulate import simulate

        t0 = time.time()
        tracks, kinds = simulate(cfg.sim, progress=progress)
        text = prep.kinds_to_json(kinds)
        write_tracks_csv(tracks, layout.raw_tracks_path(workdir),
                         extra={layout.kinds_path(workdir): lambda tmp: Path(tmp).write_text(text)})
        source = "simulated"
        log(f"data: simulated {tracks['scene'].nunique()} scenes, {tracks.groupby('scene')['id'].nunique().sum()} tracks "
            f"in {time.time() - t0:.1f} s -> {layout.raw_tracks_path(workdir)}")
        t0 = time.time()
        splits = prep.prepare(tracks, cfg.data, source, kinds, progress=progress, noise_cfg=cfg.noise)
    else:
        known = ["tracks_csv", "multi", *formats.available()]
        if cfg.data.source not in known:  # a valid source (configs.schema) whose converter does not import here
            raise ValueError(f"data.source {cfg.data.source!r}: its converter does not import here (missing a "
                             f"dependency?); usable: {known}")
        source = str(Path(cfg.data.path).resolve())
        t0 = time.time()
        splits = prepare_raw(cfg.data, progress=progress, log=log, noise_cfg=cfg.noise)
    check_splits(splits, {s: f"{source} ({s} split)" for s in prep.SPLITS})
    prep.write_prepared(data_dir, splits)  # all splits or none (export.files.output_folder)
    key = layout.data_key(cfg)
    atomic_write(key_path, lambda tmp: Path(tmp).write_text(key))  # last: the data are complete
    log(f"data: prepared in {time.time() - t0:.1f} s -> {data_dir}\n" + prep.summary(splits))
    return splits, source


def prepare(cfg: Config, workdir: str | Path, log=print, progress: bool = False) -> tuple[dict, str]:
    """The work dir's data prepared (or reused) and the config written: run()'s first step, and the benchmark's
    preparation task. Returns load_data's (splits, source)."""
    validate(cfg)  # configs.schema: every rule of the config, the noise section's included
    workdir = Path(workdir)
    splits, source = load_data(cfg, workdir, log, progress)
    text = to_json(cfg)
    atomic_write(layout.config_path(workdir), lambda tmp: Path(tmp).write_text(text))
    return splits, source


def train_model(cfg: Config, kind: str, splits: dict, workdir: Path, progress: bool = False, log=None):
    """(config of the kind, trained state) of one model of the work dir (ctxjax.train.train: resumes, or restores
    a finished training)."""
    kcfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, kind=kind))
    state = train(kcfg, splits["train"][0], splits["val"][0], layout.model_dir(workdir, kind), progress=progress,
                  log=log)
    return kcfg, state


def train_kind(cfg: Config, workdir: str | Path, kind: str, log=None) -> float:
    """Train one model of the work dir on its prepared data (prepare() first), as run() trains it; run() then
    restores it instead of training. Returns the best val ADE."""
    validate(cfg)
    workdir = Path(workdir)
    splits, _ = load_data(cfg, workdir, log=lambda m: None)
    return float(train_model(cfg, kind, splits, workdir, log=log)[1]["best_val_ade"])


def run(cfg: Config, workdir: str | Path, progress: bool = True, log=print, train_log=None) -> dict:
    """Run the whole job in workdir (resumable); returns {"table", "exports", "agreement"}.

    The config is validated and the data checked before anything is written; the models are exported and
    the table written only once every model has trained and predicted finite values on the test split.
    train_log: where the trainings' own lines go (ctxjax.train.train's log; default stderr)."""
    workdir = Path(workdir)
    splits, source = prepare(cfg, workdir, log, progress)
    meta, te = splits["train"][1], splits["test"][0]
    t_pred = meta["t_pred"]

    predictions = {CV: (baselines.constant_velocity(te["obs_xy"], te["obs_mask"], t_pred), None)}
    trained = {}
    for kind in cfg.models:
        t0 = time.time()
        kcfg, state = train_model(cfg, kind, splits, workdir, progress, train_log)
        log(f"train {kind}: best val ADE {float(state['best_val_ade']):.3f} m at step {int(state['best_step'])} "
            f"({time.time() - t0:.1f} s)")
        trainer = Trainer(kcfg, meta["t_obs"], t_pred, te["ctx"].shape[2])
        pred, logits = trainer.predict(state["best_params"], state["norm"], te)
        predictions[KIND_NAMES[kind]] = (pred, logits if kind == "context" else None)
        trained[kind] = (kcfg, state)
    for name, (pred, _) in predictions.items():  # finite inputs (checked) but not finite outputs: refuse, not NaN rows
        bad = ~np.isfinite(pred).all(axis=-1) & te["fut_mask"]
        if bad.any():
            raise NonFinitePredictionError(
                f"{name} model: non-finite predictions for {int(bad.any(axis=1).sum())} of {bad.shape[0]} test "
                f"windows (first: window {int(np.argwhere(bad)[0][0])}); nothing exported")
    exports = {kind: export_model(layout.export_path(workdir, kind), kcfg, state["best_params"], state["norm"], meta,
                                  training_data=source)
               for kind, (kcfg, state) in trained.items()}

    table = evaluate.evaluate(te, predictions, cfg.eval)
    out = layout.eval_dir(workdir)
    tables.write_table(table, out / "results")
    result = {"table": table, "exports": exports, "agreement": None}
    if (te["kind"] >= 0).any():
        classes = meta["context_classes"]
        ok = te["kind"] >= 0
        agree = evaluate.confusion_table(te["kind"][ok], np.maximum(te["label"][ok], 0), meta["kinds"], classes,
                                         "true", "label")
        tables.write_table(agree, out / "label_vs_true_kind", index=True)
        result["agreement"] = agree
    return result
