"""The robot runtime under an old numpy: parity with JAX, run as a script (not collected by pytest).

    python tests/old_numpy_parity.py [--numpy 1.24.4]

The robot runs export/robot/runtime.py + export/robot/features.py under ROS Noetic (Python 3.8, an old numpy). This
script installs an old numpy wheel into a temporary folder (`pip install --target`), builds a small
context and a small context-free model and a context model with every option of
configs.schema.ModelConfig on (heading frame, neighbours, LSTM decoder, layer norm, gate, adaptive Kalman base, smoothed inputs) here (JAX, a
few Adam steps on the smoke data), saves the model files, windows (including padded histories), raw
tracks and the JAX predictions to a temp dir, then
runs `python -I -S` with sys.path = [old numpy folder, a folder holding only copies of runtime.py and
features.py] + the standard library: the old numpy is the one imported and nothing else of the project
(nor the venv's site-packages) is importable. (-I alone would ignore PYTHONPATH, so the two folders are
put on sys.path by the child's first line.) The child proves its numpy version, predicts on the windows
and from the raw tracks, and the results must equal the JAX predictions to 1e-5 (contexts equal).

Prints one PASS/FAIL line per model; exit status 1 on any failure. numpy 1.24.4 is the newest 1.x line
whose wheels exist for this Python (cp311) and still before numpy 2; 1.23.5 is tried if it cannot be had.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-5
NUMPY_VERSIONS = ("1.24.4", "1.23.5")  # the first that installs is used; the report names it
CHILD_TIMEOUT_S = 120
MODELS = {"context": {"kind": "context"}, "free": {"kind": "free"},  # the smoke models, and one with every option
          "options": {"kind": "context", "frame": "heading", "neighbours": 3, "decoder": "lstm", "decoder_hidden": 8,
                      "nbr_hidden": 8, "layer_norm": True, "residual_gate": True, "mirror_average": True,
                      "ensemble": 2, "nbr_interaction": True, "cv_base": "adaptive", "smooth_inputs": True,
                      "still_filter": True, "ar_filter": True, "slow_filter": True, "scene_noise": True},
          "modes": {"kind": "context", "frame": "heading", "neighbours": 3, "decoder": "lstm", "decoder_hidden": 8,
                    "nbr_hidden": 8, "modes": 4}}  # a mixture head: its most likely mode

CHILD = r'''
import sys
sys.path[:0] = [sys.argv[1], sys.argv[2]]  # old numpy, then the copied runtime files
import importlib.util, json
import numpy as np
import runtime
data_dir, expect = sys.argv[3], sys.argv[4]
for name in ("ctxjax", "export", "data_prep", "jax", "flax"):
    assert importlib.util.find_spec(name) is None, name + " is importable in the old-numpy child"
assert np.__version__ == expect, (np.__version__, expect)
assert np.__file__.startswith(sys.argv[1]) and runtime.features.__file__.startswith(sys.argv[2])
out = {"numpy": np.__version__, "numpy_file": np.__file__, "python": sys.version.split()[0]}
for kind in ("context", "free", "options", "modes"):
    m = runtime.Model.load(data_dir + "/" + kind + ".npz")
    w = np.load(data_dir + "/" + kind + "_windows.npz")
    pred, logits = m.predict(w["obs_xy"], w["obs_mask"], w["ctx"], w["nbr"], w["nbr_mask"], w["scene_noise"])
    r = {"windows": int(pred.shape[0]), "padded": int((~w["obs_mask"]).any(1).sum()),
         "pred_diff": float(np.max(np.abs(pred - w["pred"]))), "logits_diff": float(np.max(np.abs(logits - w["logits"])))}
    q = np.load(data_dir + "/" + kind + "_tracks.npz")
    n_q, agents, diff, ctx_bad = 0, 0, 0.0, 0
    while "t_%d" % n_q in q.files:
        i = n_q
        got = m.predict_tracks(q["t_%d" % i], q["id_%d" % i], q["x_%d" % i], q["y_%d" % i])
        for j, a in enumerate(q["agents_%d" % i].tolist()):
            diff = max(diff, float(np.max(np.abs(got[a]["xy"] - q["pred_%d" % i][j]))))
            if m.kind == "context":
                ctx_bad += int(got[a]["context"] != str(q["context_%d" % i][j]))
            agents += 1
        n_q += 1
    r.update(queries=n_q, agents=agents, tracks_diff=diff, context_mismatches=ctx_bad)
    out[kind] = r
print("RESULT " + json.dumps(out))
'''


def install_old_numpy(target: Path, versions=NUMPY_VERSIONS) -> str:
    """pip install the first of `versions` that has a wheel for this Python into target; the version installed."""
    errors = []
    for version in versions:
        r = subprocess.run([sys.executable, "-m", "pip", "install", "-q", "--disable-pip-version-check",
                            "--target", str(target), f"numpy=={version}", "--only-binary=:all:", "--no-deps"],
                           capture_output=True, text=True)
        if r.returncode == 0:
            if version != versions[0]:
                print(f"note: numpy {versions[0]} could not be installed ({errors[0]}); using {version}")
            return version
        errors.append(f"numpy=={version}: " + (r.stderr.strip().splitlines() or ["pip failed"])[-1])
        shutil.rmtree(target, ignore_errors=True)
    raise SystemExit("FAIL: no old numpy wheel could be installed: " + "; ".join(errors))


def build(data_dir: Path) -> dict:
    """Both small models (smoke config, 5 Adam steps), their windows, raw-track queries and JAX predictions."""
    import jax

    from configs import schema as config_lib
    from data_prep import normalize
    from ctxjax.train import Trainer, batch_slice
    from data_prep.prepare import prepare
    from data_prep.simulate import simulate
    from export.writer import export_model

    cfg0 = config_lib.load(ROOT / "configs" / "smoke.py")
    tracks, kinds = simulate(cfg0.sim)
    arrays, meta = prepare(tracks, cfg0.data, "simulated", kinds)["train"]  # train has padded histories
    short = {}
    for kind, options in MODELS.items():
        cfg = dataclasses.replace(cfg0, model=dataclasses.replace(cfg0.model, **options))
        trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
        state = trainer.init_state(normalize.fit_for(arrays, cfg.model, meta["rate_hz"]))
        for i in range(5):  # weights away from their init
            state, _ = trainer.train_step(state, batch_slice(arrays, np.arange(i * 16, (i + 1) * 16), 16),
                                          jax.random.PRNGKey(i))
        export_model(data_dir / f"{kind}.npz", cfg, state["params"], state["norm"], meta, training_data="smoke")
        pred, logits = trainer.predict(state["params"], state["norm"], arrays)
        np.savez(data_dir / f"{kind}_windows.npz", obs_xy=arrays["obs_xy"], obs_mask=arrays["obs_mask"],
                 ctx=arrays["ctx"], nbr=arrays["nbr"], nbr_mask=arrays["nbr_mask"], scene_noise=arrays["scene_noise"],
                 pred=pred, logits=logits)
        # raw tracks up to t_last of every 3rd window end time of two scenes; expected = JAX on the offline windows
        queries = {}
        n_q = short[kind] = 0
        for si in np.unique(arrays["scene"])[:2]:
            df = tracks[tracks["scene"] == meta["scenes"][si]]
            in_scene = np.flatnonzero(arrays["scene"] == si)
            for t_last in np.unique(arrays["t_last"][in_scene])[::3]:
                past = df[df["t"] <= t_last + 1e-9]
                w = in_scene[np.isclose(arrays["t_last"][in_scene], t_last)]
                queries.update({f"t_{n_q}": past["t"].to_numpy(), f"id_{n_q}": past["id"].to_numpy(),
                                f"x_{n_q}": past["x"].to_numpy(), f"y_{n_q}": past["y"].to_numpy(),
                                f"agents_{n_q}": arrays["agent_id"][w].astype(np.int64), f"pred_{n_q}": pred[w],
                                f"context_{n_q}": np.array([meta["context_classes"][int(np.argmax(lg))]
                                                            for lg in logits[w]])})
                short[kind] += int((~arrays["obs_mask"][w]).any(1).sum())
                n_q += 1
        np.savez(data_dir / f"{kind}_tracks.npz", **queries)
    return short


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--numpy", help="numpy version to test (default: the first of %s that installs)" % (NUMPY_VERSIONS,))
    args = ap.parse_args(argv)
    t0 = time.time()
    with tempfile.TemporaryDirectory(prefix="old-numpy-") as tmp:
        tmp = Path(tmp)
        np_dir, rt_dir, data_dir = tmp / "numpy", tmp / "runtime", tmp / "data"
        rt_dir.mkdir()
        data_dir.mkdir()
        version = install_old_numpy(np_dir, (args.numpy,) if args.numpy else NUMPY_VERSIONS)
        for f in (ROOT / "export" / "robot").glob("*.py"):  # the robot's copy: the folder's files
            shutil.copy(f, rt_dir / f.name)
        t_install = time.time() - t0
        short = build(data_dir)
        t_build = time.time() - t0 - t_install
        r = subprocess.run([sys.executable, "-I", "-S", "-c", CHILD, str(np_dir), str(rt_dir), str(data_dir), version],
                           capture_output=True, text=True, cwd=tmp, timeout=CHILD_TIMEOUT_S)
        line = next((ln for ln in r.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if r.returncode != 0 or line is None:
            print(r.stdout + r.stderr)
            print(f"FAIL old numpy {version}: the runtime child failed (exit {r.returncode})")
            return 1
        res = json.loads(line[len("RESULT "):])
    print("child: python {} -I -S, numpy {} from {}".format(res["python"], res["numpy"], res["numpy_file"]))
    ok_all = True
    for kind in MODELS:
        k = res[kind]
        ok = (k["pred_diff"] <= TOL and k["logits_diff"] <= TOL and k["tracks_diff"] <= TOL
              and k["context_mismatches"] == 0 and k["windows"] > 0 and k["padded"] > 0 and k["agents"] > 20
              and short[kind] > 0)
        ok_all &= ok
        print("{} {:<7s} numpy {}: {} windows ({} padded) max|dpred| {:.1e} max|dlogits| {:.1e}; raw tracks: {} queries, "
              "{} agents ({} short), max|dpred| {:.1e}, {} context mismatches (tol {:.0e})".format(
                  "PASS" if ok else "FAIL", kind, res["numpy"], k["windows"], k["padded"], k["pred_diff"],
                  k["logits_diff"], k["queries"], k["agents"], short[kind], k["tracks_diff"], k["context_mismatches"], TOL))
    print("old-numpy parity: {:.1f} s (install {:.1f} s, build {:.1f} s)".format(time.time() - t0, t_install, t_build))
    return 0 if ok_all else 1


if __name__ == "__main__":
    sys.exit(main())
