"""Training: jit-compiled pure train step, orbax checkpoints with automatic resume, JSON-lines metrics."""
from __future__ import annotations

import dataclasses
import functools
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm.auto import tqdm

from ctxjax import checkpoints, parallel
from ctxjax import loss as loss_lib
from ctxjax.augment import rotate_reflect, speed_scale
from configs.schema import Config, TrainConfig, validate
from ctxjax.model import init_params, make_model, member_keys
from ctxjax.model import predict as model_predict
from export.robot import geometry  # model.still_average's quarter turns, one definition
from data_prep import normalize, shards
from export.files import atomic_write, output_error

BATCH_KEYS = ("obs_xy", "obs_mask", "ctx", "fut_xy", "fut_mask", "label")
OPTIONAL_KEYS = ("nbr", "nbr_mask", "scene_noise")  # neighbours, scene jitter (data_prep/tensors.py); batched when present


class NonFiniteLossError(FloatingPointError):
    pass


class NonFinitePredictionError(NonFiniteLossError):
    """The model's predictions are not finite (no epoch gave a finite val ADE, or NaN test predictions)."""


def make_optimizer(cfg: Config, total_steps: int):
    """Adam at cfg.train.lr; with the cosine schedule the rate decays to lr_final * lr at total_steps.

    The decay matters: at a constant rate the validation error wanders from epoch to epoch and the
    short horizons stay noisier than constant velocity.
    """
    t = cfg.train  # validated: lr_schedule is "constant" or "cosine"
    if t.lr_schedule == "constant":
        return optax.adam(t.lr)
    return optax.adam(optax.cosine_decay_schedule(t.lr, max(total_steps, 1), alpha=t.lr_final))


LR_TABLE_MIN = 1 << 16  # the rate table's least length: every run of up to 65 535 steps shares one compiled step


def lr_table(cfg: Config, total_steps: int) -> np.ndarray:
    """make_optimizer's rate at every step 0 .. L-1 (float32; L = LR_TABLE_MIN, or the next power of two above the
    run length), which the compiled train step reads at its step count (the last entry beyond L-1); a constant rate
    is compiled into the step (one unused entry).

    The rate is a table, not computed in the step, so that the step is compiled once for every run length: with
    the length a constant of the step (as optax's schedule has it), each fold of a benchmark and each test
    training compiled its own. The table is computed by optax's schedule, with the run length a constant, in one
    small jitted function: bitwise the rates the step computed itself (tested; a length traced in the step
    rounds the rate differently at about a quarter of the steps, and changes every trained number)."""
    t = cfg.train
    if t.lr_schedule == "constant":
        return np.zeros(1, np.float32)
    total = max(int(total_steps), 1)
    return _cosine_table(float(t.lr), float(t.lr_final), total, max(LR_TABLE_MIN, 1 << total.bit_length()))


@functools.lru_cache(maxsize=64)
def _cosine_table(lr: float, lr_final: float, total: int, length: int) -> np.ndarray:
    schedule = optax.cosine_decay_schedule(lr, total, alpha=lr_final)
    table = np.asarray(jax.jit(jax.vmap(schedule))(jnp.arange(length, dtype=jnp.int32)))
    table.setflags(write=False)
    return table


def _table_optimizer(cfg: Config, table):
    """make_optimizer with the cosine rate read from `table` (traced) at the step count: the same optimiser state."""
    if cfg.train.lr_schedule == "constant":
        return optax.adam(cfg.train.lr)
    return optax.adam(lambda count: table[jnp.minimum(count, table.shape[0] - 1)])


def batch_slice(arrays: dict, idx: np.ndarray, size: int) -> dict:
    """Rows idx padded to `size` rows (pad rows have weight 0 and all-False masks except the present step)."""
    n = idx.shape[0]
    pad = size - n
    out = {}
    for k in BATCH_KEYS + tuple(k for k in OPTIONAL_KEYS if k in arrays):
        a = arrays[k][idx]
        if pad:
            fill = np.zeros((pad,) + a.shape[1:], a.dtype)
            if k == "obs_mask":
                fill[:, -1] = True  # keeps the "present step is valid" invariant; weight 0 hides the row
            a = np.concatenate([a, fill])
        out[k] = a
    out["weight"] = np.concatenate([np.ones(n, np.float32), np.zeros(pad, np.float32)])
    return out


def epoch_order(n: int, seed: int, epoch: int) -> np.ndarray:
    """The shuffled order of one epoch: a function of (seed, epoch) only, so a resumed run sees the same batches."""
    return np.random.default_rng([seed, epoch]).permutation(n)


PASS_THROUGH = ("best_params", "best_val_ade", "best_step")  # parts of the state that no train step changes


def _step_key(cfg: Config, t_pred: int, mesh) -> tuple:
    """What the compiled train step and predictor depend on: the model, the loss and optimiser settings, the
    horizon and the mesh; not the run length or a cosine schedule's rates (they come from lr_table, an input of
    the step), the seed, the epochs or the batch size (the batch shape is the input's) or the data."""
    run_only = dict(batch_size=0, epochs=0, checkpoint_every=0, seed=0, coordinator_address="", num_processes=0,
                    process_id=-1)
    if cfg.train.lr_schedule == "cosine":
        run_only.update(lr=0.0, lr_final=0.0)
    return (cfg.model, dataclasses.replace(cfg.train, **run_only), t_pred, mesh)


@functools.lru_cache(maxsize=32)
def _compiled(key: tuple):
    """(jitted train step (state, batch, key, lr_table), model) for one _step_key, built once per process: every
    Trainer of the same configuration reuses the compilation, whatever its run length."""
    model_cfg, train_cfg, t_pred, mesh = key
    cfg = Config(model=model_cfg, train=train_cfg)
    model = make_model(model_cfg, t_pred)
    use_ctx = model_cfg.kind == "context"
    ce_weight = train_cfg.ce_weight
    ce_detach = train_cfg.ce_detach
    # the Trainer validated the config (configs.schema.validate: the choices and ranges of these fields)
    loss_space = train_cfg.loss_space
    loss_kind, loss_horizon = train_cfg.loss, train_cfg.loss_horizon
    final_weight = train_cfg.loss_final_weight
    nll_weight = train_cfg.nll_weight
    mode_terms = dict(winner_final_weight=train_cfg.winner_final_weight, top_mode_weight=train_cfg.top_mode_weight)
    ema_decay = train_cfg.ema_decay
    augment = train_cfg.augment
    max_scale = train_cfg.speed_scale

    def loss_fn(params, norm, batch, key):
        if augment == "rotate":
            key, k_aug = jax.random.split(key)
            batch = rotate_reflect(batch, k_aug)
        if max_scale > 1.0:
            key, k_scale = jax.random.split(key)
            batch = speed_scale(batch, k_scale, max_scale)
        out = model.apply(
            {"params": params}, norm, batch["obs_xy"], batch["obs_mask"], batch["ctx"], batch.get("nbr"),
            batch.get("nbr_mask"), train=True, rngs={"dropout": key}, with_mixture=True, scene=batch.get("scene_noise"),
            detach_ctx_head=ce_detach,
        )
        scale = norm["tgt_std"] if loss_space == "standardised" else None
        trajectory = dict(step_scale=scale, kind=loss_kind, horizon=loss_horizon, final_weight=final_weight)
        if model_cfg.modes:
            return loss_lib.mixture_loss(out[2], out[1], batch, ce_weight, use_ctx, nll_weight, **mode_terms,
                                         **trajectory)
        return loss_lib.total_loss(out[0], out[1], batch, ce_weight, use_ctx, **trajectory)

    members = model_cfg.ensemble

    def ensemble_loss(params, norm, batch, key):
        """The sum of the members' own losses (so each member's gradient is its own); parts averaged."""
        losses, parts = jax.vmap(loss_fn, in_axes=(0, None, None, 0))(params, norm, batch, member_keys(key, members))
        return jnp.sum(losses), jax.tree.map(jnp.mean, parts)

    objective = loss_fn if members == 1 else ensemble_loss

    def train_step(state, batch, key, table):
        """Pure: (state, batch, key, lr_table) -> (state, metrics); the reported loss is the members' mean."""
        tx = _table_optimizer(cfg, table)
        (loss, parts), grads = jax.value_and_grad(objective, has_aux=True)(state["params"], state["norm"], batch, key)
        updates, opt_state = tx.update(grads, state["opt_state"], state["params"])
        params = optax.apply_updates(state["params"], updates)
        new = dict(state, params=params, opt_state=opt_state, step=state["step"] + 1)
        if ema_decay:
            d = ema_weight(ema_decay, state["step"])
            new["ema_params"] = jax.tree.map(lambda e, p: d * e + (1.0 - d) * p, state["ema_params"], params)
        return new, {"loss": loss / members, **parts}

    repl, rows = parallel.replicated(mesh), parallel.batch_sharding(mesh)
    step = jax.jit(train_step, donate_argnums=0, in_shardings=(repl, rows, repl, repl), out_shardings=(repl, repl))
    return step, model


@functools.lru_cache(maxsize=32)
def _compiled_predict(model):
    """The jitted predictor of a model (shared by every Trainer of it, whatever its run length)."""
    return jax.jit(lambda params, norm, obs_xy, obs_mask, ctx, nbr=None, nbr_mask=None, scene=None: model_predict(
        model, params, norm, obs_xy, obs_mask, ctx, nbr, nbr_mask, scene, with_still=True))


@functools.lru_cache(maxsize=32)
def _compiled_init(model, lr_schedule: str, t_obs: int, n_features: int, ema: bool):
    """The initial training state jitted, once per model, optimiser kind and input shape: eagerly, init_params,
    the optimiser's zeros and the weight copies are hundreds of small compilations (one per primitive and leaf
    shape); jitted they give bitwise the same weights (tested) and every leaf its own buffer (the step donates
    "params"). Adam's initial state does not depend on the rate or the run length: one compilation serves every
    run length (tested against the trainer's own optimiser)."""
    tx = make_optimizer(Config(train=TrainConfig(lr_schedule=lr_schedule)), 1)

    def init(key, norm):
        params = init_params(model, key, norm, t_obs, n_features)
        state = {
            "params": params,
            "opt_state": tx.init(params),
            "step": jnp.zeros((), jnp.int32),
            "norm": norm,
            "best_params": jax.tree.map(jnp.copy, params),
            "best_val_ade": jnp.asarray(np.inf, jnp.float32),
            "best_step": jnp.asarray(-1, jnp.int32),
        }
        if ema:
            state["ema_params"] = jax.tree.map(jnp.copy, params)
        return state

    return jax.jit(init)


class Trainer:
    """Holds the jitted functions of one model; all state lives in the `state` pytree.

    The train step runs data-parallel on `mesh` (default: all devices, ctxjax/parallel.py): state and
    key replicated, batch rows split over the devices; with one device it is the plain jitted step.
    The jitted functions are shared by every Trainer of the same configuration and mesh, whatever its run length
    (_compiled: the train step, which reads the rate from the trainer's lr_table; _compiled_predict;
    _compiled_init), so a job, a benchmark or a test session compiles each once.
    """

    def __init__(self, cfg: Config, t_obs: int, t_pred: int, n_features: int, total_steps: int = 1, mesh=None):
        self.cfg = validate(cfg)  # ConfigError naming the field: the config's rules are configs.schema's
        self.mesh = parallel.make_mesh() if mesh is None else mesh
        self.t_obs, self.t_pred, self.n_features = t_obs, t_pred, n_features
        self.compiled_step, self.model = _compiled(_step_key(cfg, t_pred, self.mesh))
        self.total_steps = total_steps
        self.tx = make_optimizer(cfg, total_steps)  # what the step applies (its rate read from lr_table)
        self.predict_fn = _compiled_predict(self.model)

    @functools.cached_property
    def lr_table(self):
        """lr_table of this trainer's run length on the mesh, made at the first step (a trainer that only
        predicts never computes it)."""
        return parallel.replicate(jnp.asarray(lr_table(self.cfg, self.total_steps)), self.mesh)

    def train_step(self, state, batch, key):
        """(state, metrics) after one step of this trainer's run length: the compiled step with its rate table.

        The selected weights and their score (PASS_THROUGH) do not enter the compiled step: a step does not
        change them, and each array of its input costs dispatch time (the step's 269 arrays took 5 ms of
        host time per step; about a quarter of them are best_params)."""
        new, metrics = self.compiled_step({k: v for k, v in state.items() if k not in PASS_THROUGH}, batch, key,
                                          self.lr_table)
        return {k: new.get(k, v) for k, v in state.items()}, metrics

    def init_state(self, norm: dict, key=None) -> dict:
        """The initial state; its weights from `key` (default: the config's seed, as training does)."""
        if key is None:
            key = jax.random.fold_in(jax.random.PRNGKey(self.cfg.train.seed), 0)
        norm = jax.tree.map(jnp.asarray, norm)
        init = _compiled_init(self.model, self.cfg.train.lr_schedule, self.t_obs, self.n_features,
                              bool(self.cfg.train.ema_decay))
        return init(key, norm)

    def eval_params(self, state):
        """The weights that are validated, selected and exported: the moving average when train.ema_decay > 0."""
        return state["ema_params"] if self.cfg.train.ema_decay else state["params"]

    def predict(self, params, norm, arrays: dict, batch_size: int = 1024):
        """(pred (N,P,2), logits (N,3)) as numpy, in fixed-size batches (one compilation). model.still_average: the
        windows whose heading has no direction get the mean over quarter turns (geometry.quarter_turns), their turned
        inputs run in the same batches, so the other windows cost nothing more (as in the robot runtime)."""
        pred, logits, still = self._predict_plain(params, norm, arrays, batch_size)
        idx = np.nonzero(still)[0] if self.model.cfg.still_average else np.zeros(0, int)
        if idx.size:
            sub = {k: arrays[k][idx] for k in BATCH_KEYS + OPTIONAL_KEYS if k in arrays}
            xy3, ctx3, nbr3 = geometry.quarter_turns(sub["obs_xy"], sub["ctx"], sub.get("nbr"))
            turned = {k: np.concatenate([v] * 3) for k, v in sub.items()}  # masks, labels, scene jitter: invariant
            turned.update(obs_xy=xy3, ctx=ctx3, **({} if nbr3 is None else {"nbr": nbr3}))
            tp, tl, _ = self._predict_plain(params, norm, turned, batch_size)
            pred[idx] = geometry.quarter_mean(pred[idx], tp)
            logits[idx] = geometry.quarter_mean(logits[idx], tl, vector=False)
        return pred, logits

    def _predict_plain(self, params, norm, arrays: dict, batch_size: int):
        """(pred, logits, heading undefined (N,)) of the (mirror-averaged) network, without the still average."""
        n = arrays["label"].shape[0]
        preds, logits, still = [], [], []
        for lo in range(0, n, batch_size):
            b = batch_slice(arrays, np.arange(lo, min(lo + batch_size, n)), batch_size)
            p, lg, st = self.predict_fn(params, norm, b["obs_xy"], b["obs_mask"], b["ctx"], b.get("nbr"),
                                        b.get("nbr_mask"), b.get("scene_noise") if self.model.cfg.scene_noise else None)
            k = min(batch_size, n - lo)
            preds.append(np.asarray(p)[:k])
            logits.append(np.asarray(lg)[:k])
            still.append(np.asarray(st)[:k])
        if not preds:
            return np.zeros((0, self.t_pred, 2), np.float32), np.zeros((0, 3), np.float32), np.zeros(0, bool)
        return np.concatenate(preds), np.concatenate(logits), np.concatenate(still)


def ema_weight(decay: float, step):
    """The weight of the old average at `step` (0-based): decay, lower during the first steps."""
    return jnp.minimum(decay, (1.0 + step) / (10.0 + step))


def _val_metrics(trainer: Trainer, state, val: dict) -> dict:
    pred, logits = trainer.predict(trainer.eval_params(state), state["norm"], val)
    err = np.linalg.norm(pred - val["fut_xy"], axis=-1)
    m = val["fut_mask"]
    out = {"val_ade": float(np.sum(err * m) / max(m.sum(), 1))}
    final = m[:, -1]
    out["val_fde"] = float(np.sum(err[:, -1] * final) / max(final.sum(), 1))
    if trainer.cfg.model.kind == "context":
        ok = val["label"] >= 0
        out["val_ctx_acc"] = float(np.mean(np.argmax(logits[ok], -1) == val["label"][ok])) if ok.any() else float("nan")
    return out


def train(cfg: Config, train_arrays: dict, val_arrays: dict, workdir: str | Path, stop_at_step: int | None = None,
          progress: bool = True, log=None) -> dict:
    """Train one model (cfg.model.kind) in workdir, resuming from its latest checkpoint if there is one.

    Returns the final state (with best_params selected on val ADE). stop_at_step ends the run early
    after writing a checkpoint there, exactly as an interrupted run would leave it. The work dir is
    locked for the run (a second training in it is refused); a resumed run logs what it does (one line;
    `log`, default stderr): where it resumes and up to which step, with more epochs than the run that
    wrote the checkpoint also how the learning-rate schedule changes. Unreadable checkpoints, metrics
    and locks: ctxjax/checkpoints.py (CheckpointError naming the file).
    """
    log = log or checkpoints.warn
    validate(cfg)  # before the work dir is made: ConfigError naming the field
    workdir = Path(workdir)
    try:
        workdir.mkdir(parents=True, exist_ok=True)
    except OSError as e:  # a file, no permission: one line naming it
        raise output_error(workdir, e) from None
    t_obs, t_pred, n_feat = train_arrays["obs_xy"].shape[1], train_arrays["fut_xy"].shape[1], train_arrays["ctx"].shape[2]
    n = train_arrays["label"].shape[0]
    bs = cfg.train.batch_size
    steps_per_epoch = n // bs
    if steps_per_epoch == 0:
        raise ValueError(f"training split has {n} agent-windows, fewer than one batch (train.batch_size {bs})")
    if not np.asarray(val_arrays["fut_mask"]).any():  # else val ADE is 0 / 0 and no checkpoint is selected on it
        raise ValueError(f"validation split has {val_arrays['label'].shape[0]} agent-windows and no known future "
                         f"position (fut_mask all False); a model cannot be selected on it")
    if not isinstance(train_arrays, shards.ShardedSplit) and not np.asarray(train_arrays["fut_mask"]).any():
        raise ValueError("training split has no known future position (fut_mask all False): nothing to learn")
    total = steps_per_epoch * cfg.train.epochs
    parallel.maybe_initialize_distributed(cfg)
    primary = jax.process_index() == 0  # writes metrics and config, holds the lock (orbax coordinates the checkpoint)
    lock = checkpoints.WorkDirLock(workdir).acquire() if primary else None
    ckpts = None
    try:
        trainer = Trainer(cfg, t_obs, t_pred, n_feat, total_steps=total)
        mesh = trainer.mesh
        rows = parallel.process_rows(bs, mesh)  # this process's part of every global batch
        norm = (normalize.fit_streaming(train_arrays, cfg.model) if isinstance(train_arrays, shards.ShardedSplit)
                else normalize.fit_for(train_arrays, cfg.model, cfg.data.rate_hz))  # a sharded split: in chunks, never whole
        state = parallel.replicate(trainer.init_state(norm), mesh)

        ckpts = checkpoints.Checkpoints(workdir, primary=primary, log=log)
        metrics_path = workdir / "metrics.jsonl"
        start = 0
        # restores onto this mesh, whatever it was saved on; an unreadable latest step falls back to the one before
        restored = ckpts.restore(parallel.abstract_replicated(state, mesh), cfg)
        if restored is not None:
            state = restored
            start = int(state["step"])
            plan = checkpoints.resume_plan(workdir, cfg, start, steps_per_epoch, total)
            if primary:
                for line in plan:
                    log(line)
                checkpoints.trim_metrics(metrics_path, start, log)
        elif primary:
            atomic_write(metrics_path, lambda tmp: Path(tmp).write_text(""))
        if primary:
            text = json.dumps(dataclasses.asdict(cfg), indent=2, sort_keys=True)
            atomic_write(workdir / "config.json", lambda tmp: Path(tmp).write_text(text))
        state, step = _train_loop(cfg, trainer, state, ckpts, train_arrays, val_arrays, workdir, start, total,
                                  steps_per_epoch, rows, primary, stop_at_step, progress)
    finally:
        if ckpts is not None:
            ckpts.close()
        if lock is not None:
            lock.release()
    if step >= total and not np.isfinite(float(state["best_val_ade"])):  # best_params would be the initial weights
        raise NonFinitePredictionError(
            f"no epoch of the {cfg.model.kind} model gave a finite val ADE (last: {_last_val_ade(metrics_path)}) "
            f"in {workdir}; the weights were never selected, nothing to export")
    return state


SYNC_EVERY = 16  # steps whose metrics are fetched (and checked finite) together; between, dispatch runs ahead


def _train_loop(cfg, trainer, state, ckpts, train_arrays, val_arrays, workdir, start, total, steps_per_epoch, rows,
                primary, stop_at_step, progress):
    """Steps start .. total (or stop_at_step): validation and a metrics record at every epoch end, checkpoints at
    epoch ends, every checkpoint_every steps and at the last step; returns (state, step reached)."""
    mesh = trainer.mesh
    n, bs = train_arrays["label"].shape[0], cfg.train.batch_size
    metrics_path = workdir / "metrics.jsonl"
    dropout_key = jax.random.fold_in(jax.random.PRNGKey(cfg.train.seed), 1)
    t0 = time.time()
    run_sums = {"loss": 0.0, "rmse": 0.0, "ce": 0.0, "n": 0}
    pending = []  # (step, epoch, metrics still on the device) of steps dispatched but not yet checked

    def check_pending():
        """Fetch the pending steps' metrics (waits for them), stop at the first non-finite loss, sum them in order."""
        fetched = jax.device_get([m for _, _, m in pending])
        for (s, ep, _), m in zip(pending, fetched):
            loss = float(m["loss"])
            if not np.isfinite(loss):
                raise NonFiniteLossError(
                    f"non-finite loss ({loss}) at step {s} (epoch {ep}) of the {cfg.model.kind} model in {workdir}; "
                    f"last checkpoint: step {ckpts.latest_step()}"
                )
            for k in ("loss", "rmse", "ce"):
                run_sums[k] += float(m[k])
            run_sums["n"] += 1
        pending.clear()

    bar = tqdm(total=total, initial=start, desc=f"train {cfg.model.kind}", unit="step", disable=not progress, leave=False)
    step, order, order_epoch = start, None, -1
    try:
        while step < total:
            epoch, pos = divmod(step, steps_per_epoch)
            if epoch != order_epoch:  # once per epoch (about 1 ms for 50k windows: a step's dispatch time)
                order, order_epoch = epoch_order(n, cfg.train.seed, epoch), epoch
            idx = order[pos * bs:(pos + 1) * bs]
            batch = parallel.put_batch(batch_slice(train_arrays, idx[rows], rows.stop - rows.start), mesh, bs)
            key = parallel.replicate(jax.random.fold_in(dropout_key, step), mesh)
            # dispatched, not awaited: the host builds the next batches while the device computes this step
            state, m = trainer.train_step(state, batch, key)
            pending.append((step, epoch, m))
            step += 1
            bar.update(1)
            epoch_end = step % steps_per_epoch == 0
            save = epoch_end or step % cfg.train.checkpoint_every == 0 or step == total or step == stop_at_step
            if len(pending) >= SYNC_EVERY or save:  # never validate or save a state after an unchecked step
                check_pending()
            if epoch_end:
                val = _val_metrics(trainer, parallel.local_copy(state), val_arrays)  # on this host's replica
                record = {"step": step, "epoch": step // steps_per_epoch, **val}
                record.update({f"train_{k}": run_sums[k] / max(run_sums["n"], 1) for k in ("loss", "rmse", "ce")})
                record["time_s"] = round(time.time() - t0, 2)
                run_sums = {"loss": 0.0, "rmse": 0.0, "ce": 0.0, "n": 0}
                if record["val_ade"] < float(state["best_val_ade"]):
                    state = dict(state, best_params=jax.tree.map(jnp.copy, trainer.eval_params(state)),
                                 **parallel.replicate({"best_val_ade": np.asarray(record["val_ade"], np.float32),
                                                       "best_step": np.asarray(step, np.int32)}, mesh))
                if primary:
                    with metrics_path.open("a") as f:
                        f.write(json.dumps(record) + "\n")
                bar.set_postfix(val_ade=f"{record['val_ade']:.3f}")
            if save:
                ckpts.save(step, state)
            if stop_at_step is not None and step >= stop_at_step:
                break
    finally:
        bar.close()
    return state, step


def _last_val_ade(metrics_path: Path) -> str:
    """The last logged val ADE of metrics.jsonl, as text ("none" if no epoch was logged)."""
    try:
        records = checkpoints.read_metrics(metrics_path, log=lambda msg: None)
        return str(records[-1]["val_ade"]) if records else "none"
    except (OSError, ValueError, KeyError):
        return "unknown"
