"""Latency of one robot prediction tick, single core: numpy runtime vs jitted JAX vs PyTorch eager vs the matmul floor.

Run:  python -m eval.bench.runtime [--model PATH] [--people 1,10,20,50] [--ticks 200] [--profile N]

One tick = what the robot does every 0.4 s: the context features of the (T_obs + 1)-frame grid of the
N tracked people (`export.robot.features`, DBSCAN + validity indices per frame) and the network forward pass
for those N people. Without --model, an untrained plain network (configs.schema's ModelConfig defaults:
3 LSTM layers of 64, no model options) is built and exported to a temp dir (weight values do not matter for timing);
with --config FILE [--set ...], an untrained model of that config's model section and horizons. Columns, each median / p95
over --ticks ticks of synthetic walking people (groups of 1-3, full histories, on the model grid):

  numpy runtime     export.robot.runtime.Model.predict_tracks, the whole tick as it runs on the robot
  features          export.robot.features via Model.windows_from_tracks (the same code for every backend)
  numpy network     Model.predict on those windows (whatever precision the runtime uses; float64 today)
  JAX network       the Flax model's apply, jitted, CPU, float32, same weights and windows (incl. transfers)
  JAX total         features + JAX network, per tick
  torch network     torch.nn.LSTM(num_layers, batch_first) + nn.Linear, eager, float32, inference_mode
  torch total       features + torch network, per tick
  matmul floor      the same matrix products alone in numpy float64: per LSTM layer and step x@W and h@U
                    (gates fused, (D, 4H) and (H, 4H)), then the dense layers and heads; a bare loop
  robot tick        what the ROS 1 node does per tracker message, short of the transport:
                    export.robot.ros_messages.process_tracked_persons on a TrackedPersons dict (online.Predictor
                    update + predict: the grid resampling, the features, the network; then the three outputs
                    PredictedTrajectories, AgentPathArray, MarkerArray written as ROS 1 bytes by
                    export.robot.ros1_wire), each wrapped by ros1_wire.wire and serialised, as the node and
                    rospy's publish do (the heap settled first, ros_messages.settle_heap). For a mixture model
                    (modes K > 0) the predictor takes every mode (Model.predict_mixture) and the messages carry the modes, probabilities, covariances and
                    the 90 % ellipse markers. The other numpy columns compute a mixture model's modes too but
                    return only the most likely mean (and build no messages).

Every column's call for tick i runs in tick i (the order rotating), so load from elsewhere on the
machine hits all columns alike; the numpy columns each use their own Model instance, so a runtime
that keeps state between ticks sees each tick once, in order, as on the robot. Before timing, per N,
the outputs are compared with the numpy runtime on the benchmark windows (full histories): JAX <= 1e-5,
torch <= 1e-4 (torch's LSTM cannot hold its carry at masked steps, so torch is only checked and timed
on full histories); the robot tick's model predictions against predict_tracks <= 1e-6 m (its stream is
the same frames, one message per grid frame). A failed check makes the exit status 1.

Single core: the script re-executes itself with OMP_NUM_THREADS=OPENBLAS_NUM_THREADS=MKL_NUM_THREADS=1
and XLA_FLAGS=--xla_cpu_multi_thread_eigen=false intra_op_parallelism_threads=1 set before numpy, jax
or torch is imported, pins itself to one CPU (sched_setaffinity; --no-pin to skip) and calls
torch.set_num_threads(1). OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE are left as they are (they are set on
some machines here and slow a current numpy); the report says whether they were set and which BLAS
kernel numpy runs (threadpoolctl).

torch is optional (not a project dependency): without it the torch columns are skipped with a note.
"""
from __future__ import annotations

import os
import sys

SINGLE_CORE_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
XLA_SINGLE_CORE = ("--xla_cpu_multi_thread_eigen=false", "intra_op_parallelism_threads=1")
_REEXEC_MARK = "CTXJAX_BENCH_REEXEC"
OPENBLAS_CAVEAT_VARS = ("OPENBLAS_CORETYPE", "OPENBLAS_L2_SIZE")


def single_core_env(environ) -> dict | None:
    """The environment to re-run with so every library starts single-threaded, or None if already so."""
    env = dict(environ)
    for k, v in SINGLE_CORE_ENV.items():
        env[k] = v
    flags = env.get("XLA_FLAGS", "").split()
    env["XLA_FLAGS"] = " ".join(flags + [f for f in XLA_SINGLE_CORE if f not in flags])
    changed = any(environ.get(k) != env[k] for k in list(SINGLE_CORE_ENV) + ["XLA_FLAGS"])
    return env if changed else None


def _reexec_single_core() -> None:
    """Before numpy/jax/torch are imported: re-exec with the single-core environment, pinned to one CPU."""
    if "--no-pin" not in sys.argv and hasattr(os, "sched_setaffinity"):
        cpus = sorted(os.sched_getaffinity(0))
        if len(cpus) > 1:
            os.sched_setaffinity(0, {cpus[-1]})  # inherited by the exec'd process and all its threads
    env = single_core_env(os.environ)
    if env is None:
        return
    if os.environ.get(_REEXEC_MARK):
        raise SystemExit("eval.bench.runtime: could not set the single-core environment")
    env[_REEXEC_MARK] = "1"
    sys.stdout.flush()
    os.execve(sys.executable, [sys.executable, "-m", "eval.bench.runtime"] + sys.argv[1:], env)


if __name__ == "__main__":
    _reexec_single_core()

import argparse  # noqa: E402
import dataclasses  # noqa: E402
import gc  # noqa: E402
import io  # noqa: E402
import platform  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from configs import schema  # noqa: E402
from configs.schema import ModelConfig  # noqa: E402
from ctxjax.model import init_params, make_model  # noqa: E402
from ctxjax.model import predict as model_predict  # noqa: E402
from data_prep.normalize import STD_FLOOR, trajectory_inputs  # noqa: E402
from export.robot import clustering  # noqa: E402
from export.robot import features, online, ros1_wire, ros_messages, runtime  # noqa: E402

JAX_TOL = 1e-5  # the project's runtime-vs-JAX tolerance
TORCH_TOL = 1e-4
WARMUP = 5


# ------------------------------------------------------------------ synthetic people and model


def synthetic_walk(n_people: int, n_frames: int, rate_hz: float, seed: int = 0, area_m: float = 16.0) -> np.ndarray:
    """(n_frames, n_people, 2) positions [m]: groups of 1-3 people walking side by side at 0.7-1.5 m/s on
    straight lines reflected at the walls of a square area, with a little per-person jitter."""
    rng = np.random.default_rng(seed)
    group, sizes = [], []
    while len(group) < n_people:
        size = int(min(rng.integers(1, 4), n_people - len(group)))
        group += [len(sizes)] * size
        sizes.append(size)
    group = np.asarray(group)
    n_groups = len(sizes)
    start = rng.uniform(1.0, area_m - 1.0, (n_groups, 2))
    heading = rng.uniform(0, 2 * np.pi, n_groups)
    speed = rng.uniform(0.7, 1.5, n_groups)
    vel = speed[:, None] * np.stack([np.cos(heading), np.sin(heading)], -1)  # (G, 2)
    offset = rng.normal(0.0, 0.4, (n_people, 2))  # position within the group
    t = np.arange(n_frames) / rate_hz
    raw = start[group][None] + offset[None] + t[:, None, None] * vel[group][None]  # (F, A, 2)
    raw = raw + rng.normal(0.0, 0.03, raw.shape)
    folded = np.mod(raw, 2 * area_m)
    return np.where(folded > area_m, 2 * area_m - folded, folded)  # reflect at the walls


def tick_inputs(xy: np.ndarray, rate_hz: float, n_frames: int, n_ticks: int, t0_step: int = 100) -> list:
    """Flat (t, ids, x, y) of the last n_frames grid frames at each of n_ticks consecutive ticks."""
    n_people = xy.shape[1]
    ids = np.arange(n_people) + 1000
    out = []
    for k in range(n_ticks):
        block = xy[k:k + n_frames]  # (n_frames, A, 2)
        steps = (t0_step + k + np.arange(n_frames))[:, None].repeat(n_people, 1)
        out.append((steps.ravel() / rate_hz, np.tile(ids, n_frames), block[..., 0].ravel().copy(),
                    block[..., 1].ravel().copy()))
    return out


def synthetic_norm(t_obs: int, t_pred: int, rate_hz: float, eps: float, min_samples: int, vel_weight_s: float) -> dict:
    """Standardisation statistics of synthetic walking people (so untrained inputs are O(1) as in training)."""
    xy = synthetic_walk(20, 40, rate_hz, seed=123)
    mask = np.ones(xy.shape[:2], bool)
    feats = features.grid_features(xy, mask, 1.0 / rate_hz, eps, min_samples, vel_weight_s)[1:]  # (F-1, A, 10)
    flat = feats.reshape(-1, feats.shape[-1]).astype(np.float64)
    obs = np.stack([xy[1 + s:1 + s + t_obs] for s in range(xy.shape[0] - 1 - t_obs)])  # (W, T, A, 2)
    ctx = np.stack([feats[s:s + t_obs] for s in range(xy.shape[0] - 1 - t_obs)])
    obs = obs.transpose(0, 2, 1, 3).reshape(-1, t_obs, 2)
    ctx = ctx.transpose(0, 2, 1, 3).reshape(-1, t_obs, feats.shape[-1])
    traj = trajectory_inputs(obs, np.ones(obs.shape[:2], bool), ctx).reshape(-1, 4)

    def std(a):
        s = a.std(0)
        return np.where(s < STD_FLOOR, 1.0, s).astype(np.float32)

    steps = np.arange(1, t_pred + 1, dtype=np.float32)[:, None]
    return {"traj_mean": traj.mean(0).astype(np.float32), "traj_std": std(traj),
            "ctx_mean": flat.mean(0).astype(np.float32), "ctx_std": std(flat),
            "tgt_mean": np.zeros((t_pred, 2), np.float32), "tgt_std": np.repeat(0.1 * steps, 2, 1),
            "nbr_mean": np.zeros(4, np.float32), "nbr_std": np.array([3.0, 3.0, 0.3, 0.3], np.float32)}


def build_model(path, model_cfg: ModelConfig | None = None, t_obs: int | None = None, t_pred: int | None = None,
                seed: int = 0) -> Path:
    """Export an untrained model (default: the plain network and horizons of the schema's defaults) to `path`."""
    from configs.schema import Config
    from export.writer import export_model

    cfg = Config()
    data = dataclasses.replace(cfg.data, t_obs=t_obs or cfg.data.t_obs, t_pred=t_pred or cfg.data.t_pred)
    cfg = dataclasses.replace(cfg, data=data, model=model_cfg or cfg.model)
    norm = synthetic_norm(data.t_obs, data.t_pred, data.rate_hz, data.dbscan_eps, data.dbscan_min_samples,
                          data.cluster_vel_weight_s)
    if cfg.model.nbr_interaction:  # 3 more inputs per neighbour: distance, time and distance of closest approach
        norm["nbr_mean"] = np.zeros(7, np.float32)
        norm["nbr_std"] = np.concatenate([norm["nbr_std"], np.array([3.0, 2.0, 3.0], np.float32)])
    if cfg.model.cv_base != "last":  # the Kalman base's noise parameters, typical of the fitted ones
        norm["kf_q"] = np.array([1e-3], np.float32)
        norm["kf_r"] = (np.asarray(runtime.KF_BANK_R, np.float32) if cfg.model.cv_base == "adaptive"
                        else np.array([0.01], np.float32))
    if cfg.model.still_filter:  # the bank's standing hypotheses (data_prep.normalize.fit stores the same)
        norm["kf_still_q"] = np.array([runtime.KF_STILL_Q], np.float32)
    if cfg.model.ar_filter:  # its correlated-noise hypotheses
        norm["kf_ar"] = runtime.ar_hypotheses(data.rate_hz)
    if cfg.model.slow_filter:  # its moving hypotheses at several process-noise levels
        norm["kf_q"] = np.asarray(runtime.KF_Q_FACTORS, np.float32) * norm["kf_q"]
    if cfg.model.scene_noise:  # the scene's jitter: log of a few cm, log1p of some 50 second differences
        norm["scene_mean"] = np.array([-3.0, 4.0], np.float32)
        norm["scene_std"] = np.array([1.0, 1.0], np.float32)
    model = make_model(cfg.model, data.t_pred)
    params = init_params(model, jax.random.PRNGKey(seed), jax.tree.map(jnp.asarray, norm), data.t_obs,
                         len(features.FEATURE_NAMES))
    meta = {"rate_hz": data.rate_hz, "t_obs": data.t_obs, "t_pred": data.t_pred,
            "feature_names": list(features.FEATURE_NAMES), "context_classes": list(clustering.CONTEXT_CLASSES)}
    return export_model(path, cfg, params, norm, meta, training_data="untrained (eval.bench.runtime)")


# ------------------------------------------------------------------ the backends, from one model file


def _base_network(model: runtime.Model) -> bool:
    """True if the model uses none of the options beyond the base network (torch_network covers only that)."""
    c = model.model_cfg
    return (c["frame"] == "world" and not c["neighbours"] and c["decoder"] == "dense" and not c["layer_norm"]
            and not c["residual_gate"] and not c["mirror_average"] and c["ensemble"] == 1)


def _model_config(header: dict) -> ModelConfig:
    return ModelConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in header["model"].items()})


def _unflatten(flat: dict) -> dict:
    tree: dict = {}
    for name, value in flat.items():
        node = tree
        *parents, leaf = name.split("/")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return tree


def jax_network(model: runtime.Model):
    """fn(obs_xy, obs_mask, ctx, nbr, nbr_mask, scene=None) -> (pred, logits) numpy: the Flax model, jitted, on the
    model file's weights."""
    flax_model = make_model(_model_config(model.header), model.t_pred)
    params = jax.device_put(_unflatten({k: np.asarray(v, np.float32) for k, v in model.params.items()}))
    norm = jax.device_put({k: np.asarray(v, np.float32) for k, v in model.norm.items()})

    @jax.jit
    def apply(params, norm, obs_xy, obs_mask, ctx, nbr, nbr_mask, scene):  # the network's pass: the still average
        # (model.still_average, Trainer.predict) adds turned passes for still windows only, and the walkers timed
        # here are never still
        return model_predict(flax_model, params, norm, obs_xy, obs_mask, ctx, nbr, nbr_mask, scene)

    def fn(obs_xy, obs_mask, ctx, nbr, nbr_mask, scene=None):
        scene = np.asarray(scene, np.float32) if model.model_cfg["scene_noise"] else None
        pred, logits = apply(params, norm, np.asarray(obs_xy, np.float32), obs_mask, np.asarray(ctx, np.float32),
                             np.asarray(nbr, np.float32), nbr_mask, scene)
        return np.asarray(pred), np.asarray(logits)

    return fn


def torch_network(model: runtime.Model):
    """fn(obs_xy, obs_mask, ctx) -> (pred, logits) numpy: torch.nn.LSTM + nn.Linear eager, float32, the same
    weights; None if torch cannot be imported or the model uses an option written here only for the base
    network (heading frame, neighbours, LSTM decoder, layer norm). Full histories only (nn.LSTM has no
    masked steps)."""
    try:
        import torch
    except ImportError:
        return None
    if not _base_network(model):
        return None
    torch.set_num_threads(1)
    mcfg = model.header["model"]
    p = model.params
    layers, hidden = int(mcfg["lstm_layers"]), int(mcfg["lstm_hidden"])
    context = model.kind == "context"
    t_pred = model.t_pred

    def t32(a):
        return torch.tensor(np.asarray(a, np.float32))

    class TorchPredictor(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.lstm = torch.nn.LSTM(4, hidden, num_layers=layers, batch_first=True)
            for k in range(layers):
                cell = "lstm_{}/cell/".format(k)
                # flax Dense kernels are (in, out); torch weights are (out, in), gates stacked i, f, g, o
                getattr(self.lstm, f"weight_ih_l{k}").data = torch.cat([t32(p[cell + "i" + g + "/kernel"]).T for g in "ifgo"])
                getattr(self.lstm, f"weight_hh_l{k}").data = torch.cat([t32(p[cell + "h" + g + "/kernel"]).T for g in "ifgo"])
                getattr(self.lstm, f"bias_hh_l{k}").data = torch.cat([t32(p[cell + "h" + g + "/bias"]) for g in "ifgo"])
                getattr(self.lstm, f"bias_ih_l{k}").data = torch.zeros(4 * hidden)
            self.lstm.flatten_parameters()

            def linear(name):
                k = p[name + "/kernel"]
                lin = torch.nn.Linear(k.shape[0], k.shape[1])
                lin.weight.data = t32(k).T.contiguous()
                lin.bias.data = t32(p[name + "/bias"])
                return lin

            self.ctx_dense = linear("ctx_dense") if context else None
            self.dense = torch.nn.ModuleList([linear(f"dense_{i}") for i in range(len(mcfg["dense_hidden"]))])
            self.traj_head = linear("traj_head")
            self.ctx_head = linear("ctx_head") if context else None
            for name, v in model.norm.items():
                self.register_buffer(name, t32(v))
            self.register_buffer("steps", torch.arange(1, t_pred + 1, dtype=torch.float32)[None, :, None])

        def forward(self, obs_xy, obs_mask, ctx):
            mk = obs_mask[..., None]
            m = mk.to(obs_xy.dtype)
            obs_xy = torch.where(mk, obs_xy, 0.0)
            ctx = torch.where(mk, ctx, 0.0)
            last = obs_xy[:, -1, :]
            traj = torch.cat([(obs_xy - last[:, None, :]) * m, ctx[..., 0:2] * m], -1)
            h, _ = self.lstm((traj - self.traj_mean) / self.traj_std * m)
            z = h[:, -1, :]
            if context:
                c = ((ctx - self.ctx_mean) / self.ctx_std * m).reshape(ctx.shape[0], -1)
                c = torch.cat([c, m[..., 0]], -1)
                z = torch.cat([z, torch.relu(self.ctx_dense(c))], -1)
            for lin in self.dense:
                z = torch.relu(lin(z))
            out = self.traj_head(z).reshape(-1, t_pred, 2)
            base = last[:, None, :] + (self.steps * ctx[:, -1, None, 0:2] if mcfg["residual_cv"] else 0.0)
            pred = base + out * self.tgt_std + self.tgt_mean
            logits = self.ctx_head(z) if context else torch.zeros(pred.shape[0], 3)
            return pred, logits

    net = TorchPredictor().eval()

    def fn(obs_xy, obs_mask, ctx, nbr=None, nbr_mask=None, scene=None):  # the base network reads neither
        with torch.inference_mode():
            pred, logits = net(torch.from_numpy(np.asarray(obs_xy, np.float32)), torch.from_numpy(np.asarray(obs_mask)),
                               torch.from_numpy(np.asarray(ctx, np.float32)))
        return pred.numpy(), logits.numpy()

    return fn


def matmul_floor(model: runtime.Model, n: int):
    """fn() doing only the network's matrix products for n people, float64 numpy, into preallocated buffers:
    per LSTM layer and step x_s @ W (D, 4H) and h @ U (H, 4H), then the dense layers and the heads; repeated
    for every network pass (each member of an ensemble, twice with mirror averaging)."""
    mcfg = model.model_cfg
    passes = model.members * (2 if mcfg["mirror_average"] else 1)
    p = model.params if model.members == 1 else {k: v[0] for k, v in model.params.items()}  # one member's shapes
    rng = np.random.default_rng(0)
    t_obs = model.t_obs
    lstm = []
    for k in range(int(mcfg["lstm_layers"])):
        cell = "lstm_{}/cell/".format(k)
        w = np.ascontiguousarray(np.concatenate([p[cell + "i" + g + "/kernel"] for g in "ifgo"], 1))
        u = np.ascontiguousarray(np.concatenate([p[cell + "h" + g + "/kernel"] for g in "ifgo"], 1))
        xs = [rng.standard_normal((n, w.shape[0])) for _ in range(t_obs)]
        h = rng.standard_normal((n, u.shape[0]))
        lstm.append((w, u, xs, h, np.empty((n, w.shape[1])), np.empty((n, u.shape[1]))))
    names = (["ctx_dense"] if model.kind == "context" else []) + [f"dense_{i}" for i in range(len(mcfg["dense_hidden"]))]
    names += (["mix_head", "mode_head"] if mcfg["modes"] else ["traj_head"]) + (["ctx_head"] if model.kind == "context" else [])
    dense = []
    for name in names:
        kern = np.ascontiguousarray(p[name + "/kernel"])
        dense.append((rng.standard_normal((n, kern.shape[0])), kern, np.empty((n, kern.shape[1]))))

    def fn():
        for _ in range(passes):
            for w, u, xs, h, bx, bh in lstm:
                for x in xs:
                    np.matmul(x, w, out=bx)
                    np.matmul(h, u, out=bh)
            for a, kern, out in dense:
                np.matmul(a, kern, out=out)

    return fn


# ------------------------------------------------------------------ timing and checks


def time_interleaved(calls: dict, n: int) -> dict:
    """{name: (n,) seconds}; calls[name] = (fn, warmup_args, timed_args): fn(*args) for each warm-up args
    untimed (jit compilation, caches), then for timed_args[i] in tick i, every fn once per tick, the
    order of the fns rotating from tick to tick so a burst of load from elsewhere hits all columns alike."""
    for fn, warm, _ in calls.values():
        for args in warm:
            fn(*args)
    names = list(calls)
    out = {name: np.empty(n) for name in names}
    clock = time.perf_counter
    gc.collect()
    for i in range(n):
        for j in range(len(names)):
            name = names[(i + j) % len(names)]
            fn, _, timed = calls[name]
            args = timed[i]
            t0 = clock()
            fn(*args)
            out[name][i] = clock() - t0
    return out


ONLINE_TOL = 1e-6  # the online predictor against predict_tracks on grid updates (tests/test_online.py's TOL: float32
# network, BLAS rounding that depends on the batch's row count on some CPUs)


def tracked_persons(xy_frame: np.ndarray, t: float, frame_id: str = "odom") -> dict:
    """One spencer_tracking_msgs/TrackedPersons as the dict process_tracked_persons reads: the people of one grid
    frame (ids 1000 + index, as tick_inputs), facing +x, at stamp t [s]."""
    sec, nsec = ros_messages.stamp_to_sec_nanosec(t)
    still = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    return {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame_id}, "tracks": [
        {"track_id": 1000 + i, "is_occluded": False,
         "pose": {"pose": {"position": {"x": float(x), "y": float(y), "z": 0.0}, "orientation": still}}}
        for i, (x, y) in enumerate(np.asarray(xy_frame, np.float64).tolist())]}


def robot_tick_messages(xy: np.ndarray, rate_hz: float, n_frames: int, n_ticks: int, t0_step: int = 100):
    """(the TrackedPersons of the n_frames - 1 frames before the first tick, [the one message of each tick]): the
    stream whose window at tick k is tick_inputs' k-th (the same frames and stamps)."""
    msgs = [tracked_persons(xy[f], (t0_step + f) / rate_hz) for f in range(n_frames - 1 + n_ticks)]
    return msgs[:n_frames - 1], msgs[n_frames - 1:]


def robot_tick(model: runtime.Model, history: list):
    """fn(msg) -> ros_messages.Tick: process_tracked_persons on an online.Predictor of its own (fresh Model),
    first fed the history messages (untimed), the heap then settled (ros_messages.settle_heap) as the node does
    once it is set up, then every output written as ROS 1 bytes (ros1_wire.WRITERS) and serialised through
    ros1_wire.wire, as the node publishes them."""
    from eval import replay  # its ROS 1 message classes (mcap_ros1's genpy), generated once per process

    classes = {}
    for t in replay.TYPES.values():
        classes.update(replay.ros1_classes(t))
    predictor = online.Predictor(runtime.Model(model.header, model.params, model.norm, model.source))
    for msg in history:
        ros_messages.process_tracked_persons(predictor, msg)
    ros_messages.settle_heap()  # as the node does once it is set up

    data_classes = {name: classes[replay.TYPES[name]] for name in ros_messages.OUTPUTS}

    def fn(msg):
        tick = ros_messages.process_tracked_persons(predictor, msg, writers=ros1_wire.WRITERS)
        for name in ros_messages.OUTPUTS:
            ros1_wire.wire(data_classes[name], tick.outputs[name]).serialize(io.BytesIO())
        return tick

    return fn


def max_abs_diff(a, b) -> float:
    return float(np.max(np.abs(np.asarray(a, np.float64) - np.asarray(b, np.float64)))) if np.size(a) else 0.0


def bench_people(model: runtime.Model, n_people: int, n_ticks: int, jax_fn, torch_fn, seed: int = 0) -> dict:
    """Checks and per-tick timings [s] for n_people; {"checks": {...}, "times": {column: (n_ticks,) s}}."""
    xy = synthetic_walk(n_people, WARMUP + n_ticks + model.t_obs + 1, model.rate_hz, seed=seed + n_people)
    ticks = tick_inputs(xy, model.rate_hz, model.t_obs + 1, WARMUP + n_ticks)  # WARMUP ticks, then the timed ones
    windows = [model.windows_from_tracks(*tk) for tk in ticks]
    wins = [(w["obs_xy"], w["obs_mask"], w["ctx"], w["nbr"], w["nbr_mask"], w.get("scene_noise")) for w in windows]
    if not all(w["ids"].size == n_people and w["obs_mask"].all() for w in windows):
        raise RuntimeError(f"{n_people} people: the synthetic windows must be {n_people} full histories")

    checks = {}
    ref = model.predict(*wins[0])
    got = model.predict_tracks(*ticks[0])
    checks["numpy predict_tracks == predict(windows)"] = (
        max_abs_diff(np.stack([got[a]["xy"] for a in windows[0]["ids"].tolist()]), ref[0]), 0.0)
    checks["JAX vs numpy"] = (max(max_abs_diff(a, b) for a, b in zip(jax_fn(*wins[0]), ref)), JAX_TOL)
    if torch_fn is not None:
        checks["torch vs numpy"] = (max(max_abs_diff(a, b) for a, b in zip(torch_fn(*wins[0]), ref)), TORCH_TOL)
    history, msgs = robot_tick_messages(xy, model.rate_hz, model.t_obs + 1, WARMUP + n_ticks)
    tick = robot_tick(model, history)(msgs[0])
    on = tick.predictions
    if sorted(on) != sorted(got) or any(p.source != "model" for p in on.values()):
        raise RuntimeError(f"{n_people} people: the robot tick must predict every person by the model")
    checks["robot tick == predict_tracks"] = (max(max_abs_diff(on[a].xy, got[a]["xy"]) for a in got), ONLINE_TOL)

    # one fresh Model per column: a runtime that keeps state between ticks (e.g. a cache of per-frame
    # features) then sees the ticks in order, once each, as on the robot
    def fresh():
        return runtime.Model(model.header, model.params, model.norm, model.source)

    def split(fn, args):
        return fn, args[:WARMUP], args[WARMUP:]

    calls = {"numpy runtime": split(fresh().predict_tracks, ticks), "features": split(fresh().windows_from_tracks, ticks),
             "numpy network": split(fresh().predict, wins), "JAX network": split(jax_fn, wins)}
    if torch_fn is not None:
        calls["torch network"] = split(torch_fn, wins)
    calls["matmul floor"] = split(matmul_floor(model, n_people), [()] * (WARMUP + n_ticks))
    calls["robot tick"] = split(robot_tick(model, history), [(m,) for m in msgs])
    times = time_interleaved(calls, n_ticks)
    times["JAX total"] = times["features"] + times["JAX network"]
    if torch_fn is not None:
        times["torch total"] = times["features"] + times["torch network"]
    return {"checks": checks, "times": times}


COLUMNS = ("numpy runtime", "features", "numpy network", "JAX network", "JAX total", "torch network", "torch total",
           "matmul floor", "robot tick")


def stats_ms(seconds: np.ndarray) -> tuple:
    return float(np.median(seconds) * 1e3), float(np.percentile(seconds, 95) * 1e3)


def format_table(results: dict) -> str:
    """Markdown table: one row per N, each cell 'median / p95' in ms."""
    cols = [c for c in COLUMNS if any(c in r["times"] for r in results.values())]
    lines = ["| N | " + " | ".join(cols) + " |", "|---:|" + "---:|" * len(cols)]
    for n, r in results.items():
        cells = ["{:.3f} / {:.3f}".format(*stats_ms(r["times"][c])) if c in r["times"] else "–" for c in cols]
        lines.append(f"| {n} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def table_note(model: runtime.Model) -> str:
    """What the numpy runtime and robot tick columns hold for this model (the module docstring's columns)."""
    k = model.model_cfg["modes"]
    if k:
        head = (f"mixture model, {k} modes: numpy runtime = Model.predict_tracks (features + network, the modes "
                f"computed, the most likely mean returned); robot tick = online.Predictor update + predict with "
                f"every mode (Model.predict_mixture) + the three messages with the {k} modes, their "
                f"probabilities and covariances and the 90 % ellipse markers")
    else:
        head = ("single-trajectory model: numpy runtime = Model.predict_tracks (features + network); robot tick = "
                "online.Predictor update + predict + the three messages")
    return head + (" (ros_messages.process_tracked_persons writing ROS 1 bytes, export/robot/ros1_wire.py, then "
                   "serialised as rospy publishes them: the node's whole tick short of the transport).")


def checks_ok(results: dict) -> bool:
    return all(d <= tol for r in results.values() for d, tol in r["checks"].values())


def run(model_path, people, n_ticks: int, use_torch: bool = True, out=print) -> dict:
    """Load the model file, check every backend against the numpy runtime and time them for each N."""
    model = runtime.Model.load(model_path)
    jax_fn = jax_network(model)
    torch_fn = torch_network(model) if use_torch else None
    if use_torch and torch_fn is None:
        out("note: torch is not importable; the torch columns are skipped (pip install torch==2.13.0 to add them)"
            if _base_network(model) else "note: the torch columns cover the base network only; skipped for this model")
    results = {}
    for n in people:
        r = bench_people(model, n, n_ticks, jax_fn, torch_fn)
        results[n] = r
        for name, (d, tol) in r["checks"].items():
            out("check N={:<3d} {:<40s} max|diff| = {:.2e} (<= {:.0e}) {}".format(
                n, name, d, tol, "ok" if d <= tol else "FAILED"))
    return results


# ------------------------------------------------------------------ environment report and main


def environment_report() -> list:
    lines = ["python {} on {} ({}), numpy {}, jax {} ({})".format(
        platform.python_version(), platform.machine(), _cpu_name(), np.__version__, jax.__version__,
        ", ".join(str(d) for d in jax.devices()))]
    if hasattr(os, "sched_getaffinity"):
        lines.append("CPU affinity: {} of {} CPUs".format(sorted(os.sched_getaffinity(0)), os.cpu_count()))
    lines.append("threads: " + ", ".join(f"{k}={os.environ.get(k)}" for k in list(SINGLE_CORE_ENV) + ["XLA_FLAGS"]))
    caveat = {k: os.environ[k] for k in OPENBLAS_CAVEAT_VARS if k in os.environ}
    lines.append("OPENBLAS_CORETYPE / OPENBLAS_L2_SIZE: " + (
        "SET ({}); left as they are: numpy runs with them, which can slow a current numpy".format(
            ", ".join(f"{k}={v}" for k, v in caveat.items())) if caveat else "not set"))
    try:
        import threadpoolctl

        for lib in threadpoolctl.threadpool_info():
            lines.append("  BLAS/OpenMP: {internal_api} {version} kernel={arch} threads={num_threads} ({name})".format(
                arch=lib.get("architecture", "?"), name=Path(lib.get("filepath", "?")).name, **{
                    k: lib.get(k, "?") for k in ("internal_api", "version", "num_threads")}))
    except ImportError:
        lines.append("  threadpoolctl not installed: the BLAS kernel numpy uses is not reported")
    return lines


def _cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown CPU"


def profile_numpy(model: runtime.Model, n_people: int, n_ticks: int = 50, top: int = 25) -> None:
    """cProfile of n_ticks numpy runtime ticks at n_people, by cumulative then internal time."""
    import cProfile
    import pstats

    xy = synthetic_walk(n_people, n_ticks + model.t_obs + 1, model.rate_hz, seed=n_people)
    ticks = tick_inputs(xy, model.rate_hz, model.t_obs + 1, n_ticks)
    prof = cProfile.Profile()
    prof.enable()
    for tk in ticks:
        model.predict_tracks(*tk)
    prof.disable()
    st = pstats.Stats(prof, stream=sys.stdout).strip_dirs()
    print(f"\nprofile: {n_ticks} numpy runtime ticks at N={n_people}")
    st.sort_stats("cumulative").print_stats(top)
    st.sort_stats("tottime").print_stats(top)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m eval.bench.runtime", description=__doc__.split("\n")[0])
    src = ap.add_mutually_exclusive_group()
    src.add_argument("--model", help="exported model file (.npz); default: an untrained default-size context model")
    src.add_argument("--config", help="time an untrained model of this config's model section and horizons instead "
                                      "(weights drawn; the tick's time does not depend on their values), e.g. "
                                      "configs/ethucy_modes.py --set model.modes=6")
    schema.add_set_argument(ap)
    ap.add_argument("--people", default="1,10,20,50", help="comma-separated numbers of tracked people")
    ap.add_argument("--ticks", type=int, default=200, help="timed ticks per N")
    ap.add_argument("--no-torch", action="store_true", help="skip the torch columns")
    ap.add_argument("--no-pin", action="store_true", help="do not pin the process to one CPU")
    ap.add_argument("--profile", type=int, metavar="N", help="also cProfile the numpy runtime at N people")
    ap.add_argument("--budget-ms", type=float, default=10.0, help="target median numpy tick at 20 people [ms]")
    args = ap.parse_args(argv)
    try:
        people = [int(s) for s in args.people.split(",") if s.strip()]
    except ValueError:
        ap.error(f"--people must be comma-separated whole numbers, got {args.people!r}")
    if not people or min(people) < 1 or args.ticks < 1:
        ap.error("--people needs numbers >= 1 and --ticks a number >= 1")
    if args.set and not args.config:
        ap.error("--set needs --config")
    cfg = None
    if args.config:  # a config the schema refuses: its one line, before anything runs
        try:
            cfg = schema.load(args.config, args.set)
        except (ValueError, TypeError, OSError) as e:
            print(f"error: {e}", file=sys.stderr)
            return 2
    if args.model:  # a file the runtime refuses: its one line, before anything runs
        try:
            runtime.Model.load(args.model)
        except runtime.ModelFileError as e:
            print(f"error: {e}", file=sys.stderr)
            return 2

    for line in environment_report():
        print(line)
    with tempfile.TemporaryDirectory() as tmp:
        if args.model:
            path, what = args.model, args.model
        elif cfg is not None:
            path = build_model(Path(tmp) / "context.npz", cfg.model, cfg.data.t_obs, cfg.data.t_pred)
            what = f"untrained, the model of {args.config}" + (f" with --set {' '.join(args.set)}" if args.set else "")
        else:
            path, what = build_model(Path(tmp) / "context.npz"), "untrained default-size, built in a temp dir"
        model = runtime.Model.load(path)
        m = model.header["model"]
        print("model: {} ({}), {} LSTM layers x {}, ctx {}, dense {}, T_obs {}, T_pred {}, {} Hz, {}".format(
            what, model.kind, m["lstm_layers"],
            m["lstm_hidden"], m["ctx_hidden"], m["dense_hidden"], model.t_obs, model.t_pred, model.rate_hz,
            "{} modes (mixture)".format(model.model_cfg["modes"]) if model.model_cfg["modes"] else "one trajectory"))
        results = run(path, people, args.ticks, use_torch=not args.no_torch)
        if not args.no_torch:
            try:
                import torch

                print(f"torch {torch.__version__}, threads {torch.get_num_threads()}")
            except ImportError:
                pass
        print(f"\nper-tick latency [ms], median / p95 over {args.ticks} ticks, one core:\n")
        print(format_table(results))
        print("\n" + table_note(model))
        if 20 in results:
            t = results[20]["times"]
            med = stats_ms(t["numpy runtime"])[0]
            print("\nnumpy runtime at N=20: {:.2f} ms median, budget {:.1f} ms: {}".format(
                med, args.budget_ms, "met" if med < args.budget_ms else "OVER BUDGET"))
            print("robot tick at N=20: {:.2f} ms median (the node's whole tick{})".format(
                stats_ms(t["robot tick"])[0], ", with the mixture outputs" if model.model_cfg["modes"] else ""))
            if "torch total" in t:
                tt, tn, nn_ = stats_ms(t["torch total"])[0], stats_ms(t["torch network"])[0], stats_ms(t["numpy network"])[0]
                print("vs PyTorch eager at N=20 (medians): network {:.2f} vs {:.2f} ms: numpy {} (the features are the "
                      "same code in both); whole tick: numpy runtime {:.2f} vs features + torch network {:.2f} ms".format(
                          nn_, tn, "not slower" if nn_ <= tn else "SLOWER", med, tt))
        if args.profile:
            profile_numpy(model, args.profile)
    if not checks_ok(results):
        print("numerical checks FAILED")
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
