"""Subprocess side of tests/test_parallel.py and tests/test_distributed.py (not a test module).

Runs in a fresh interpreter, so that XLA_FLAGS (forced CPU device count) and jax.distributed
(JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID) take effect before jax starts.

    python tests/_train_worker.py --data DIR --workdir DIR --out OUT.npz [--stop-at N] [--compare-steps K]

writes OUT.npz: the state returned by ctxjax.train.train (this process's replica, keys "state/<path>"),
the process and device counts, and with --compare-steps the per-step losses and final parameters of
K direct train steps on a mesh of all devices ("all/...") and on a mesh of the first device ("one/...").
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
WORKER_TIMEOUT_S = 420  # generous: two JAX processes compiling on 2 busy cores


def launch(args: list, log_path: Path, env: dict | None = None):
    """Start this script in a fresh interpreter with extra environment variables, output to log_path."""
    import os
    import subprocess

    env = dict(env or {})
    # not this process's distributed settings; but its compilation cache and compiler flags (tests/conftest.py)
    full_env = {k: v for k, v in os.environ.items()
                if k != "XLA_FLAGS" and not (k.startswith("JAX_") and "CACHE" not in k)}
    full_env["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {env.pop('XLA_FLAGS', '')}".strip()
    full_env.update(env)
    with open(log_path, "w") as log:
        proc = subprocess.Popen([sys.executable, __file__, *map(str, args)], env=full_env, cwd=ROOT,
                                stdout=log, stderr=subprocess.STDOUT)
    proc.log_path = log_path
    return proc


def finish(procs: list, timeout_s: float = WORKER_TIMEOUT_S) -> None:
    """Wait for all processes; on an error or a timeout kill them all and fail the test with the log."""
    import time

    import pytest

    deadline = time.monotonic() + timeout_s
    while any(p.poll() is None for p in procs):
        failed = [i for i, p in enumerate(procs) if p.poll() not in (None, 0)]
        running = [i for i, p in enumerate(procs) if p.poll() is None]
        late = time.monotonic() > deadline
        if failed or late:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                p.wait()
            i = failed[0] if failed else running[0]
            why = f"exited with {procs[i].returncode}" if failed else f"still running after {timeout_s:.0f} s"
            pytest.fail(f"worker {i} of {len(procs)} {why}; its output:\n{Path(procs[i].log_path).read_text()[-3000:]}")
        time.sleep(0.2)
    for i, p in enumerate(procs):
        if p.returncode != 0:
            pytest.fail(f"worker {i} of {len(procs)} exited with {p.returncode}; its output:\n"
                        f"{Path(p.log_path).read_text()[-3000:]}")


def flat(tree, prefix: str) -> dict:
    """{prefix/<key path>: numpy array} of a pytree of (replicated) arrays."""
    import jax
    import numpy as np

    from ctxjax import parallel

    leaves = jax.tree_util.tree_flatten_with_path(parallel.local_copy(tree))[0]
    return {prefix + jax.tree_util.keystr(path): np.asarray(x) for path, x in leaves}


def compare_steps(cfg, arrays: dict, n_steps: int) -> dict:
    """Losses and parameters of n_steps train steps on all devices and on one device, same batches and keys."""
    import jax
    import numpy as np

    from ctxjax import parallel
    from data_prep import normalize
    from ctxjax.train import Trainer, batch_slice

    t_obs, t_pred, n_feat = arrays["obs_xy"].shape[1], arrays["fut_xy"].shape[1], arrays["ctx"].shape[2]
    bs = cfg.train.batch_size
    norm = normalize.fit(arrays, cfg.model.residual_cv)
    out = {"odd_batch_error": np.asarray("")}
    try:
        parallel.check_batch_size(bs + 1, parallel.make_mesh())
    except ValueError as e:
        out["odd_batch_error"] = np.asarray(str(e))
    total = (arrays["label"].shape[0] // bs) * cfg.train.epochs  # train()'s run length on these arrays
    for name, mesh in (("all", parallel.make_mesh()), ("one", parallel.make_mesh(jax.devices()[:1]))):
        trainer = Trainer(cfg, t_obs, t_pred, n_feat, total_steps=total, mesh=mesh)
        state = parallel.replicate(trainer.init_state(norm), mesh)
        losses = []
        for i in range(n_steps):
            batch = parallel.put_batch(batch_slice(arrays, np.arange(i * bs, (i + 1) * bs), bs), mesh, bs)
            key = parallel.replicate(jax.random.PRNGKey(100 + i), mesh)
            if i == 0:
                out[f"{name}/batch_devices"] = np.asarray(len(batch["obs_xy"].sharding.device_set))
                hlo = trainer.compiled_step.lower(state, batch, key, trainer.lr_table).compile().as_text()
                out[f"{name}/has_all_reduce"] = np.asarray("all-reduce" in hlo)
            state, m = trainer.train_step(state, batch, key)
            losses.append(float(m["loss"]))
        out[f"{name}/losses"] = np.asarray(losses)
        out.update(flat(state["params"], f"{name}/params"))
    return out


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--data", required=True, help="prepared data dir (data_prep.prepare.write_prepared)")
    parser.add_argument("--workdir", required=True, help="training work dir (shared by all processes)")
    parser.add_argument("--out", required=True, help="npz to write")
    parser.add_argument("--config", default=str(ROOT / "configs" / "smoke.py"))
    parser.add_argument("--stop-at", type=int, default=None, help="stop_at_step of train()")
    parser.add_argument("--compare-steps", type=int, default=0, help="also run this many direct steps on all / one device")
    args = parser.parse_args(argv)

    import jax
    import numpy as np

    from configs import schema as config_lib
    from ctxjax.train import train
    from data_prep.prepare import load_prepared

    cfg = config_lib.load(args.config)
    splits = load_prepared(args.data)
    state = train(cfg, splits["train"][0], splits["val"][0], args.workdir, stop_at_step=args.stop_at, progress=False)
    out = flat(state, "state")
    out["process_count"] = np.asarray(jax.process_count())
    out["device_count"] = np.asarray(jax.device_count())
    if args.compare_steps:
        out.update(compare_steps(cfg, splits["train"][0], args.compare_steps))
    np.savez(args.out, **out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
