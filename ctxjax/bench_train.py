"""Training throughput at 1 and 2 (forced CPU) devices: steps/s of the data-parallel train step.

    python -m ctxjax.bench_train                      # default model, batch 128, 1 and 2 devices
    python -m ctxjax.bench_train --batch-size 512 --devices 1 2 4

Each device count runs in its own subprocess (XLA_FLAGS=--xla_force_host_platform_device_count=N
must be set before jax starts, JAX_PLATFORMS=cpu). A step is timed as ctxjax.train.train runs it:
host batch -> device (split over the mesh) -> jitted step -> loss fetched to the host. The first
--warmup steps (compilation included) are not timed; the median of --repeats timed runs of --steps
steps is reported. Forced host devices share the machine's cores, so more devices need not be faster.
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


def worker(batch_size: int, steps: int, warmup: int, repeats: int) -> dict:
    """Time the train step on a mesh of all (forced) devices of this process; returns the measurements."""
    import jax

    from ctxjax import normalize, parallel
    from ctxjax.config import Config
    from ctxjax.train import Trainer, batch_slice
    from export.features import FEATURE_NAMES

    cfg = Config()
    t_obs, t_pred = cfg.data.t_obs, cfg.data.t_pred
    n_batches = 8
    arrays = synthetic_windows(n_batches * batch_size, t_obs, t_pred, len(FEATURE_NAMES))
    mesh = parallel.make_mesh()
    parallel.check_batch_size(batch_size, mesh)
    trainer = Trainer(cfg, t_obs, t_pred, len(FEATURE_NAMES), total_steps=warmup + steps * repeats, mesh=mesh)
    state = parallel.replicate(trainer.init_state(normalize.fit(arrays, cfg.model.residual_cv)), mesh)
    key = jax.random.PRNGKey(0)

    def run(first_step: int, n_steps: int):
        nonlocal state
        for step in range(first_step, first_step + n_steps):
            lo = (step % n_batches) * batch_size
            batch = parallel.put_batch(batch_slice(arrays, np.arange(lo, lo + batch_size), batch_size), mesh, batch_size)
            state, m = trainer.train_step(state, batch, parallel.replicate(jax.random.fold_in(key, step), mesh))
            loss = float(m["loss"])
            if not np.isfinite(loss):
                raise FloatingPointError(f"non-finite loss {loss} at step {step}")

    run(0, warmup)
    rates = []
    for r in range(repeats):
        t0 = time.perf_counter()
        run(warmup + r * steps, steps)
        rates.append(steps / (time.perf_counter() - t0))
    return {"devices": mesh.size, "batch_size": batch_size, "steps_per_s": rates,
            "device_kind": jax.devices()[0].device_kind, "jax": jax.__version__}


def measure(n_devices: int, args) -> dict:
    """Run the worker in a subprocess with n_devices forced CPU devices."""
    env = dict(os.environ, JAX_PLATFORMS="cpu",
               XLA_FLAGS=f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={n_devices}".strip())
    cmd = [sys.executable, "-m", "ctxjax.bench_train", "--worker", "--batch-size", str(args.batch_size),
           "--steps", str(args.steps), "--warmup", str(args.warmup), "--repeats", str(args.repeats)]
    r = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=args.timeout_s)
    if r.returncode != 0:
        raise RuntimeError(f"benchmark worker at {n_devices} device(s) failed ({r.returncode}):\n{r.stderr[-3000:]}")
    result = json.loads(r.stdout.strip().splitlines()[-1])
    if result["devices"] != n_devices:
        raise RuntimeError(f"asked for {n_devices} forced CPU devices, the worker saw {result['devices']}")
    return result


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


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0], epilog=__doc__.split("\n", 2)[2],
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--batch-size", type=int, default=128, help="global batch [agent-windows per step]")
    parser.add_argument("--devices", type=int, nargs="+", default=[1, 2], help="forced CPU device counts to compare")
    parser.add_argument("--steps", type=int, default=50, help="timed steps per repeat")
    parser.add_argument("--warmup", type=int, default=5, help="untimed steps first (compilation included)")
    parser.add_argument("--repeats", type=int, default=3, help="timed repeats; the median is reported")
    parser.add_argument("--timeout-s", type=float, default=600.0, help="limit per device count [s]")
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.worker:
        print(json.dumps(worker(args.batch_size, args.steps, args.warmup, args.repeats)))
        return 0
    bad = [d for d in args.devices if d < 1 or args.batch_size % d]
    if bad:
        parser.error(f"--batch-size {args.batch_size} must be divisible by every device count; not by {bad}")
    results = [measure(d, args) for d in args.devices]
    print(f"Training steps/s, default model (ctxjax.config.Config()), jax {results[0]['jax']}, "
          f"{results[0]['device_kind']} devices forced on {os.cpu_count()} CPU cores; "
          f"{args.warmup} warm-up steps excluded, median of {args.repeats} x {args.steps} steps:\n")
    print(to_markdown(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
