"""Training throughput: steps/s of the jitted train step, at 1 and 2 (forced CPU) devices or against PyTorch.

    python -m eval.bench.train                      # default model, batch 128, 1 and 2 devices
    python -m eval.bench.train --batch-size 512 --devices 1 2 4
    python -m eval.bench.train --torch              # JAX vs PyTorch eager, default + configs/ethucy.py, 1 and 2 threads

Each measurement runs in its own subprocess (XLA_FLAGS=--xla_force_host_platform_device_count=N
must be set before jax starts, JAX_PLATFORMS=cpu). A step is timed as ctxjax.train.train runs it:
host batch -> device (split over the mesh) -> jitted step, the losses fetched to the host every
ctxjax.train.SYNC_EVERY steps (so batch building and dispatch overlap the device, as in training).
The first --warmup steps (compilation included) are not timed; the median of --repeats timed runs
of --steps steps is reported. Forced host devices share the machine's cores, so more devices need not be faster.

--torch (needs the optional CPU build of torch: pip install torch==2.13.0) runs the same network in
PyTorch eager (eval/bench/torch_twin.py: built from the JAX model's initial weights, the same masks,
loss and Adam schedule) on the same batches, one device, at each --threads count: the subprocess is
pinned to that many cores (sched_setaffinity), torch.set_num_threads(n), and XLA's thread pool for
n = 1 is turned off. JAX and torch subprocesses alternate for --rounds rounds, so both see the same
machine load. First it checks that the two agree on one step (dropout and augmentation off, same
weights and batch): the loss before and after one Adam step, and every gradient.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

import numpy as np
from tqdm.auto import tqdm


def synthetic_windows(n: int, t_obs: int, t_pred: int, n_features: int, seed: int = 0) -> dict:
    """n fully observed random-walk windows with random features and context labels (the prepared-data keys)."""
    rng = np.random.default_rng(seed)
    steps_NxTx2 = rng.normal(0.0, 0.5, (n, t_obs + t_pred, 2)).astype(np.float32)
    xy_NxTx2 = np.cumsum(steps_NxTx2, axis=1)
    ctx_NxTxF = rng.normal(0.0, 1.0, (n, t_obs, n_features)).astype(np.float32)
    ctx_NxTxF[..., 0:2] = steps_NxTx2[:, :t_obs]  # (dx, dy): the model's displacement inputs
    return {
        "obs_xy": xy_NxTx2[:, :t_obs], "obs_mask": np.ones((n, t_obs), bool), "ctx": ctx_NxTxF,
        "fut_xy": xy_NxTx2[:, t_obs:], "fut_mask": np.ones((n, t_pred), bool),
        "label": rng.integers(0, 3, n).astype(np.int32),
    }


N_BATCHES = 8  # distinct batches cycled through


def bench_config(name: str):
    """Config() for "default", else the config file's."""
    from configs import schema as config_lib

    return config_lib.Config() if name == "default" else config_lib.load(name)


def bench_arrays(cfg, batch_size: int) -> dict:
    """The synthetic windows of a benchmark: N_BATCHES batches, with random neighbours when the model reads them."""
    from export.robot.features import FEATURE_NAMES

    arrays = synthetic_windows(N_BATCHES * batch_size, cfg.data.t_obs, cfg.data.t_pred, len(FEATURE_NAMES))
    if cfg.model.neighbours:
        rng = np.random.default_rng(1)
        n, k = arrays["label"].shape[0], cfg.data.k_neighbours
        arrays["nbr"] = rng.normal(0.0, 1.0, (n, k, 4)).astype(np.float32)
        arrays["nbr_mask"] = rng.random((n, k)) < 0.7
    return arrays


def timed_rates(one_step, batch_size: int, steps: int, warmup: int, repeats: int, sync_every: int = 1) -> list:
    """steps/s of `repeats` timed runs of `steps` calls one_step(step, first row) -> loss, after `warmup` untimed
    calls. The losses are fetched to the host every `sync_every` steps and at the end of a run, as
    ctxjax.train.train does (ctxjax.train.SYNC_EVERY; torch's eager step is synchronous anyway); a non-finite
    loss stops the benchmark."""
    def check(pending):
        for step, loss in pending:
            loss = float(loss)
            if not np.isfinite(loss):
                raise FloatingPointError(f"non-finite loss {loss} at step {step}")
        pending.clear()

    def run(first_step: int, n_steps: int):
        pending = []
        for step in range(first_step, first_step + n_steps):
            pending.append((step, one_step(step, (step % N_BATCHES) * batch_size)))
            if len(pending) >= sync_every:
                check(pending)
        check(pending)

    run(0, warmup)
    rates = []
    for r in range(repeats):
        t0 = time.perf_counter()
        run(warmup + r * steps, steps)
        rates.append(steps / (time.perf_counter() - t0))
    return rates


def worker(batch_size: int, steps: int, warmup: int, repeats: int, config: str = "default") -> dict:
    """Time the train step on a mesh of all (forced) devices of this process; returns the measurements."""
    import jax

    from ctxjax import parallel
    from data_prep import normalize
    from ctxjax.train import SYNC_EVERY, Trainer, batch_slice
    from export.robot.features import FEATURE_NAMES

    cfg = bench_config(config)
    t_obs, t_pred = cfg.data.t_obs, cfg.data.t_pred
    arrays = bench_arrays(cfg, batch_size)
    mesh = parallel.make_mesh()
    parallel.check_batch_size(batch_size, mesh)
    trainer = Trainer(cfg, t_obs, t_pred, len(FEATURE_NAMES), total_steps=warmup + steps * repeats, mesh=mesh)
    state = parallel.replicate(trainer.init_state(normalize.fit_for(arrays, cfg.model, cfg.data.rate_hz)), mesh)
    key = jax.random.PRNGKey(0)

    def one_step(step: int, lo: int) -> float:
        nonlocal state
        batch = parallel.put_batch(batch_slice(arrays, np.arange(lo, lo + batch_size), batch_size), mesh, batch_size)
        state, m = trainer.train_step(state, batch, parallel.replicate(jax.random.fold_in(key, step), mesh))
        return m["loss"]

    rates = timed_rates(one_step, batch_size, steps, warmup, repeats, SYNC_EVERY)
    return {"framework": "jax", "devices": mesh.size, "batch_size": batch_size, "steps_per_s": rates,
            "device_kind": jax.devices()[0].device_kind, "jax": jax.__version__}


def torch_worker(batch_size: int, steps: int, warmup: int, repeats: int, config: str, threads: int) -> dict:
    """Time the PyTorch eager twin's train step (eval/bench/torch_twin.py) on the JAX worker's batches."""
    import jax
    import torch

    from data_prep import normalize
    from eval.bench.torch_twin import TorchTrainer, to_torch
    from ctxjax.train import Trainer, batch_slice
    from export.robot.features import FEATURE_NAMES

    torch.set_num_threads(threads)
    cfg = bench_config(config)
    arrays = bench_arrays(cfg, batch_size)
    total = warmup + steps * repeats
    jax_trainer = Trainer(cfg, cfg.data.t_obs, cfg.data.t_pred, len(FEATURE_NAMES), total_steps=total)
    # the JAX model's initial weights, copied
    state = jax_trainer.init_state(normalize.fit_for(arrays, cfg.model, cfg.data.rate_hz))
    trainer = TorchTrainer(cfg, jax.tree.map(np.asarray, state["params"]), jax.tree.map(np.asarray, state["norm"]),
                           cfg.data.t_pred, total, seed=cfg.train.seed)

    def one_step(step: int, lo: int) -> float:
        return trainer.train_step(to_torch(batch_slice(arrays, np.arange(lo, lo + batch_size), batch_size)))

    rates = timed_rates(one_step, batch_size, steps, warmup, repeats)
    return {"framework": "torch", "devices": 1, "batch_size": batch_size, "steps_per_s": rates,
            "torch": torch.__version__, "threads": torch.get_num_threads()}


def agreement(config: str, batch_size: int) -> dict:
    """JAX and the PyTorch twin on one batch, same weights, dropout and augmentation off: the losses before
    and after one Adam step and the largest gradient difference relative to each gradient's largest entry."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    import torch

    from ctxjax import loss as loss_lib
    from data_prep import normalize
    from eval.bench.torch_twin import TorchTrainer, to_torch
    from ctxjax.train import Trainer, batch_slice
    from export.robot.features import FEATURE_NAMES

    cfg = bench_config(config)
    cfg = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, dropout=0.0),
                              train=dataclasses.replace(cfg.train, augment="none"))
    arrays = bench_arrays(cfg, batch_size)
    rng = np.random.default_rng(2)  # holes in the histories and futures, and padded rows: the masks matter
    arrays["obs_mask"][:, :-1] &= rng.random(arrays["obs_mask"][:, :-1].shape) < 0.8
    arrays["fut_mask"] &= rng.random(arrays["fut_mask"].shape) < 0.9
    jt = Trainer(cfg, cfg.data.t_obs, cfg.data.t_pred, len(FEATURE_NAMES), total_steps=10)
    state = jt.init_state(normalize.fit_for(arrays, cfg.model, cfg.data.rate_hz))
    tt = TorchTrainer(cfg, jax.tree.map(np.asarray, state["params"]), jax.tree.map(np.asarray, state["norm"]),
                      cfg.data.t_pred, 10)
    host = batch_slice(arrays, np.arange(batch_size - 7), batch_size)  # 7 padded rows
    batch = jax.tree.map(jnp.asarray, host)

    def jax_loss(params):
        pred, logits = jt.model.apply({"params": params}, state["norm"], batch["obs_xy"], batch["obs_mask"],
                                      batch["ctx"], batch.get("nbr"), batch.get("nbr_mask"), train=True)
        scale = state["norm"]["tgt_std"] if cfg.train.loss_space == "standardised" else None
        return loss_lib.total_loss(pred, logits, batch, cfg.train.ce_weight, cfg.model.kind == "context",
                                   step_scale=scale, kind=cfg.train.loss)[0]

    loss_j, grads_j = jax.value_and_grad(jax_loss)(state["params"])
    tb = to_torch(host)
    loss_t = tt.loss(tb)
    tt.opt.zero_grad(set_to_none=True)
    loss_t.backward()
    grads_t = tt.model.flax_grads()
    grad_err = max(jax.tree.leaves(jax.tree.map(
        lambda a, b: float(np.max(np.abs(np.asarray(a) - b)) / max(float(np.max(np.abs(b))), 1e-12)), grads_j, grads_t)))
    state, _ = jt.train_step(state, batch, jax.random.PRNGKey(0))
    tt.train_step(tb)
    with torch.no_grad():
        after_t = float(tt.loss(tb))
    return {"config": config, "loss_jax": float(loss_j), "loss_torch": float(loss_t.detach()),
            "after_jax": float(jax_loss(state["params"])), "after_torch": after_t, "grad_rel_err": grad_err}


def _subprocess(args, extra: list, env: dict, what: str) -> dict:
    cmd = [sys.executable, "-m", "eval.bench.train", "--batch-size", str(args.batch_size), "--steps", str(args.steps),
           "--warmup", str(args.warmup), "--repeats", str(args.repeats), *extra]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout_s)
    if r.returncode != 0:
        raise RuntimeError(f"benchmark worker ({what}) failed ({r.returncode}):\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def _cpu_env(n_devices: int = 1, threads: int | None = None) -> dict:
    flags = os.environ.get("XLA_FLAGS", "") + f" --xla_force_host_platform_device_count={n_devices}"
    if threads == 1:  # XLA's intra-op thread pool off: one compute thread, as torch.set_num_threads(1)
        flags += " --xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1"
    return dict(os.environ, JAX_PLATFORMS="cpu", XLA_FLAGS=flags.strip())


def measure(n_devices: int, args) -> dict:
    """Run the worker in a subprocess with n_devices forced CPU devices."""
    result = _subprocess(args, ["--worker", "--config", args.config[0]], _cpu_env(n_devices), f"{n_devices} device(s)")
    if result["devices"] != n_devices:
        raise RuntimeError(f"asked for {n_devices} forced CPU devices, the worker saw {result['devices']}")
    return result


def measure_pinned(framework: str, config: str, threads: int, args) -> dict:
    """One framework's worker pinned to `threads` cores."""
    extra = ["--worker", "--framework", framework, "--config", config, "--threads", str(threads)]
    return _subprocess(args, extra, _cpu_env(1, threads), f"{framework}, {config}, {threads} thread(s)")


def to_markdown(results: list) -> str:
    """The table: one row per device count, speed-up relative to the first row."""
    base = statistics.median(results[0]["steps_per_s"])
    lines = ["| devices | global batch | per-device batch | steps/s (median) | steps/s (min–max) | windows/s | vs 1st row |",
             "|---|---|---|---|---|---|---|"]
    for r in results:
        med = statistics.median(r["steps_per_s"])
        lines.append(f"| {r['devices']} | {r['batch_size']} | {r['batch_size'] // r['devices']} | {med:.1f} | "
                     f"{min(r['steps_per_s']):.1f}–{max(r['steps_per_s']):.1f} | {med * r['batch_size']:.0f} | "
                     f"{med / base:.2f}× |")
    return "\n".join(lines)


def torch_markdown(rows: dict, batch_size: int) -> str:
    """JAX vs torch: one row per (config, threads), medians over every round's timed repeats."""
    lines = ["| network | threads | JAX steps/s | PyTorch eager steps/s | JAX windows/s | PyTorch windows/s | JAX / PyTorch |",
             "|---|---|---|---|---|---|---|"]
    for (config, threads), by in rows.items():
        j, t = statistics.median(by["jax"]), statistics.median(by["torch"])
        lines.append(f"| {config} | {threads} | {j:.1f} | {t:.1f} | {j * batch_size:.0f} | {t * batch_size:.0f} | "
                     f"{j / t:.2f}× |")
    return "\n".join(lines)


AGREE_TOL = 1e-5  # relative, float32: the loss before and after one step, and every gradient


def run_torch(args) -> int:
    try:
        import torch  # noqa: F401  (only to say clearly that it is missing)
    except ImportError:
        print("--torch needs PyTorch (not a project dependency): pip install torch==2.13.0", file=sys.stderr)
        return 2
    print(f"Agreement, one step, same weights and batch (dropout and augmentation off), tolerance {AGREE_TOL:g}:\n")
    bad = []
    for config in args.config:
        a = _subprocess(args, ["--worker", "--agree", "--config", config], _cpu_env(), f"agreement, {config}")
        rel = max(abs(a["loss_jax"] - a["loss_torch"]) / abs(a["loss_jax"]),
                  abs(a["after_jax"] - a["after_torch"]) / abs(a["after_jax"]))
        print(f"- {config}: loss JAX {a['loss_jax']:.7f} / PyTorch {a['loss_torch']:.7f}; after one Adam step "
              f"{a['after_jax']:.7f} / {a['after_torch']:.7f}; largest relative gradient difference {a['grad_rel_err']:.1e}")
        if rel > AGREE_TOL or a["grad_rel_err"] > AGREE_TOL:
            bad.append(config)
    if bad:
        print(f"JAX and PyTorch disagree beyond {AGREE_TOL:g} on {', '.join(bad)}: the comparison is void", file=sys.stderr)
        return 1
    rows = {(c, n): {"jax": [], "torch": []} for c in args.config for n in args.threads}
    steps = tqdm(total=len(rows) * 2 * args.rounds, desc="bench_train --torch", unit="run", file=sys.stderr)
    versions = {}
    for _ in range(args.rounds):  # alternate the frameworks, so that both see the same machine load
        for (config, threads), by in rows.items():
            for framework in ("jax", "torch"):
                r = measure_pinned(framework, config, threads, args)
                by[framework] += r["steps_per_s"]
                versions[framework] = r.get("jax") or r.get("torch")
                steps.update()
    steps.close()
    print(f"\nTraining steps/s at batch {args.batch_size}, jitted JAX {versions['jax']} (one CPU device) vs PyTorch "
          f"{versions['torch']} eager, each pinned to the given number of cores of {os.cpu_count()}; "
          f"{args.warmup} warm-up steps excluded, median of {args.rounds} rounds x {args.repeats} x {args.steps} steps:\n")
    print(torch_markdown(rows, args.batch_size))
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python -m eval.bench.train", description=__doc__.splitlines()[0], epilog=__doc__.split("\n", 2)[2],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-size", type=int, default=128, help="global batch [agent-windows per step]")
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2], help="forced CPU device counts to compare")
    parser.add_argument("--steps", type=int, default=50, help="timed steps per repeat")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps first (compilation included)")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats; the median is reported")
    parser.add_argument("--timeout-s", type=float, default=600.0, help="limit per subprocess [s]")
    parser.add_argument("--torch", action="store_true", help="compare with PyTorch eager (needs torch==2.13.0)")
    parser.add_argument("--config", nargs="+", default=None,
                        help="networks: 'default' (Config()) or config files (default: 'default'; with --torch "
                             "'default configs/ethucy.py')")
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2], help="--torch: thread (core) counts")
    parser.add_argument("--rounds", type=int, default=2, help="--torch: alternating JAX/PyTorch rounds")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--framework", default="jax", help=argparse.SUPPRESS)
    parser.add_argument("--agree", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.config is None:
        args.config = ["default", "configs/ethucy.py"] if args.torch else ["default"]
    if args.worker:
        if args.framework != "jax" or args.agree or args.threads != [1, 2]:
            os.sched_setaffinity(0, sorted(os.sched_getaffinity(0))[:args.threads[0]])
        if args.agree:
            result = agreement(args.config[0], args.batch_size)
        elif args.framework == "torch":
            result = torch_worker(args.batch_size, args.steps, args.warmup, args.repeats, args.config[0], args.threads[0])
        else:
            result = worker(args.batch_size, args.steps, args.warmup, args.repeats, args.config[0])
        print(json.dumps(result))
        return 0
    if args.torch:
        bad = [n for n in args.threads if not 1 <= n <= len(os.sched_getaffinity(0))]
        if bad:
            parser.error(f"--threads must be between 1 and the {len(os.sched_getaffinity(0))} usable cores; not {bad}")
        return run_torch(args)
    bad = [d for d in args.devices if d < 1 or args.batch_size % d]
    if bad:
        parser.error(f"--batch-size {args.batch_size} must be divisible by every device count; not by {bad}")
    results = [measure(d, args) for d in args.devices]
    print(f"Training steps/s, network {args.config[0]}, jax {results[0]['jax']}, "
          f"{results[0]['device_kind']} devices forced on {os.cpu_count()} CPU cores; "
          f"{args.warmup} warm-up steps excluded, median of {args.repeats} x {args.steps} steps:\n")
    print(to_markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
