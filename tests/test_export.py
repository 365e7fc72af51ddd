"""Export and the numpy runtime: parity with JAX (windows and raw tracks), refusal of bad files."""
import dataclasses
import json
import re
import shutil
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest
from _util import import_roots

from data_prep import normalize
from ctxjax.train import Trainer, batch_slice
from export.robot import runtime
from export.writer import export_model

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-5


@pytest.fixture(params=["context", "free"])
def exported(request, smoke_models):
    """(kind, trainer, state, path) of the smoke model of each kind (tests/conftest.py)."""
    return (request.param, *smoke_models[request.param])


def test_runtime_matches_jax_on_windows(exported, smoke_splits):
    kind, trainer, state, path = exported
    model = runtime.Model.load(path)
    assert model.kind == kind
    arrays, _ = smoke_splits["train"]  # parity needs any windows; train has short (padded) histories
    pred_j, logits_j = trainer.predict(state["params"], state["norm"], arrays)
    pred_n, logits_n = model.predict(arrays["obs_xy"], arrays["obs_mask"], arrays["ctx"])
    assert (~arrays["obs_mask"]).any(), "parity must cover padded histories"
    assert np.max(np.abs(pred_n - pred_j)) <= TOL
    assert np.max(np.abs(logits_n - logits_j)) <= TOL
    if kind == "context":
        assert np.abs(logits_j).max() > 0


def test_runtime_from_raw_tracks_matches_offline_pipeline(exported, smoke_tracks, smoke_splits):
    """The runtime computes the context features itself from raw tracks; predictions equal the offline path."""
    kind, trainer, state, path = exported
    model = runtime.Model.load(path)
    tracks, _ = smoke_tracks
    arrays, meta = smoke_splits["train"]
    pred_j, logits_j = trainer.predict(state["params"], state["norm"], arrays)
    checked = 0
    short = 0
    for si in np.unique(arrays["scene"])[:2]:
        scene = meta["scenes"][si]
        df = tracks[tracks["scene"] == scene]
        in_scene = np.flatnonzero(arrays["scene"] == si)
        for t_last in np.unique(arrays["t_last"][in_scene])[::3]:
            past = df[df["t"] <= t_last + 1e-9]
            out = model.predict_tracks(past["t"].to_numpy(), past["id"].to_numpy(), past["x"].to_numpy(),
                                       past["y"].to_numpy())
            for w in in_scene[np.isclose(arrays["t_last"][in_scene], t_last)]:
                got = out[int(arrays["agent_id"][w])]
                assert np.max(np.abs(got["xy"] - pred_j[w])) <= TOL
                if kind == "context":
                    assert got["context"] == meta["context_classes"][int(np.argmax(logits_j[w]))]
                np.testing.assert_allclose(got["t"], t_last + np.arange(1, meta["t_pred"] + 1) / meta["rate_hz"])
                checked += 1
                short += int(not arrays["obs_mask"][w].all())
    assert checked > 20 and short > 0


def test_header_describes_the_model(exported):
    kind, _, state, path = exported
    with np.load(path, allow_pickle=False) as z:
        header = json.loads(bytes(z["header"]).decode())
        names = set(z.files)
    assert header["magic"] == runtime.MAGIC and header["format_version"] == 1  # no model option: the plain network
    assert header["model_kind"] == kind and header["training_data"] == "smoke"
    assert set(header["tensors"]) | {"header"} == names
    assert {"norm/traj_mean", "norm/tgt_std", "norm/ctx_mean"} <= names
    assert header["config"]["model"]["kind"] == kind
    assert len(header["feature_names"]) == 10


def _rewrite_header(src, dst, **changes):
    with np.load(src, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    h = json.loads(bytes(data["header"]).decode())
    h.update(changes)
    data["header"] = np.frombuffer(json.dumps(h).encode(), np.uint8)
    np.savez(dst, **data)


def test_runtime_refuses_bad_files(exported, tmp_path):
    _, _, _, path = exported
    for version in (runtime.FORMAT_VERSION + 1, 0, "2", None):
        _rewrite_header(path, tmp_path / "v.npz", format_version=version)
        with pytest.raises(runtime.ModelFileError, match=r"v\.npz: format version {} is not supported".format(
                re.escape(repr(version)))):
            runtime.Model.load(tmp_path / "v.npz")
    _rewrite_header(path, tmp_path / "v2.npz", format_version=2)  # every version up to FORMAT_VERSION is read
    assert runtime.Model.load(tmp_path / "v2.npz").header["format_version"] == 2
    _rewrite_header(path, tmp_path / "magic.npz", magic="SOMETHING")
    with pytest.raises(runtime.ModelFileError, match=r"magic\.npz: magic 'SOMETHING'"):
        runtime.Model.load(tmp_path / "magic.npz")
    (tmp_path / "trunc.npz").write_bytes(path.read_bytes()[:-200])
    with pytest.raises(runtime.ModelFileError, match=r"trunc\.npz: not a readable model file"):
        runtime.Model.load(tmp_path / "trunc.npz")


def _with_filter(data, h, base, q, r):
    """The arrays of a model file turned into one with cv_base `base` and the filter parameters q, r, its
    header and weights consistent: the "adaptive" summary holds the bank's posterior (len(r),), so the first
    dense layer gets as many (zero) input rows."""
    d = dict(data, **{"norm/kf_q": np.asarray(q, np.float32), "norm/kf_r": np.asarray(r, np.float32)})
    if base == "adaptive" and len(r) > 1:
        k = d["params/dense_0/kernel"]
        d["params/dense_0/kernel"] = np.concatenate([k, np.zeros((len(r), k.shape[1]), np.float32)])
    tensors = {n: list(v.shape) for n, v in d.items() if n != "header"}
    d["header"] = np.frombuffer(json.dumps(dict(h, format_version=3, model=dict(h["model"], cv_base=base),
                                                tensors=tensors)).encode(), np.uint8)
    return d


def test_runtime_refuses_unusable_filter_parameters(exported, tmp_path, smoke_splits):
    _, _, _, path = exported
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    h = json.loads(bytes(data["header"]).decode())
    cases = {"nan_q": ("adaptive", [np.nan], [0.1, 0.2]), "zero_r": ("adaptive", [1e-3], [0.0, 0.2]),
             "one_r": ("adaptive", [1e-3], [0.1]), "bank_for_kalman": ("kalman", [1e-3], [0.1, 0.2])}
    for name, (base, q, r) in cases.items():
        np.savez(tmp_path / f"{name}.npz", **_with_filter(data, h, base, q, r))
        with pytest.raises(runtime.ModelFileError, match=r"{}\.npz: .*kf_[qr]".format(name)):
            runtime.Model.load(tmp_path / f"{name}.npz")
    np.savez(tmp_path / "ok.npz", **_with_filter(data, h, "adaptive", [1e-3], runtime.KF_BANK_R))
    model = runtime.Model.load(tmp_path / "ok.npz")
    assert model.model_cfg["cv_base"] == "adaptive"
    arrays, _ = smoke_splits["test"]
    pred, _ = model.predict(arrays["obs_xy"][:4], arrays["obs_mask"][:4], arrays["ctx"][:4])  # it runs, too
    assert pred.shape == (4, model.t_pred, 2) and np.all(np.isfinite(pred))


def test_runtime_imports_only_numpy_and_stdlib():
    robot = sorted((ROOT / "export" / "robot").glob("*.py"))
    assert {f.name for f in robot} >= {"runtime.py", "features.py", "clustering.py", "geometry.py", "online.py"}
    siblings = {f.stem for f in robot}
    allowed = {"numpy", "json", "zipfile", "math", "collections", "gc", "struct", "threading", "time", "__future__", "export", *siblings}
    for f in robot:
        roots = import_roots(f)
        assert roots <= allowed, (f.name, roots - allowed)


def test_runtime_is_python38_syntax():
    # the venv's bin/ first: `.venv/bin/python -m pytest` without activating the venv has it off PATH
    vermin = shutil.which("vermin", path=str(Path(sys.executable).parent)) or shutil.which("vermin")
    assert vermin, "vermin is in the dev extra: pip install -e '.[dev]'"
    r = subprocess.run([vermin, "-t=3.8-", "--no-tips", "--violations", "export/robot/"],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr


def test_runtime_runs_as_lone_files(exported, tmp_path, smoke_splits):
    """On the robot the files of export/robot/ are copied; they must work without the project."""
    _, _, _, path = exported
    for f in (ROOT / "export" / "robot").glob("*.py"):
        shutil.copy(f, tmp_path / f.name)
    arrays, _ = smoke_splits["test"]
    np.savez(tmp_path / "win.npz", obs_xy=arrays["obs_xy"][:5], obs_mask=arrays["obs_mask"][:5], ctx=arrays["ctx"][:5])
    # the project's own `export` package is made unimportable, as on the robot
    code = ("import sys; sys.path.insert(0, ''); sys.modules['export'] = None; import numpy as np, runtime; "
            "assert runtime.features.__name__ == 'features'; m = runtime.Model.load(%r); w = np.load('win.npz'); "
            "p, _ = m.predict(w['obs_xy'], w['obs_mask'], w['ctx']); np.save('p.npy', p)") % str(path)
    import sys

    r = subprocess.run([sys.executable, "-I", "-c", code], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    ref, _ = runtime.Model.load(path).predict(arrays["obs_xy"][:5], arrays["obs_mask"][:5], arrays["ctx"][:5])
    np.testing.assert_array_equal(np.load(tmp_path / "p.npy"), ref)


def test_runtime_matches_jax_with_clipped_context_inputs(tmp_path, smoke_cfg, smoke_splits):
    """model.ctx_clip bounds the standardised context features in both implementations alike."""
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, ctx_clip=0.5))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit(arrays, cfg.model.residual_cv))
    for i in range(3):
        state, _ = trainer.train_step(state, batch_slice(arrays, np.arange(i * 16, (i + 1) * 16), 16),
                                      jax.random.PRNGKey(i))
    path = export_model(tmp_path / "clip.npz", cfg, state["params"], state["norm"], meta)
    pred_j, logits_j = trainer.predict(state["params"], state["norm"], arrays)
    pred_n, logits_n = runtime.Model.load(path).predict(arrays["obs_xy"], arrays["obs_mask"], arrays["ctx"])
    assert np.max(np.abs(pred_n - pred_j)) <= TOL and np.max(np.abs(logits_n - logits_j)) <= TOL
    # the clip is active: without it the JAX outputs differ
    unclipped = dataclasses.replace(cfg, model=dataclasses.replace(cfg.model, ctx_clip=None))
    pred_u, _ = Trainer(unclipped, meta["t_obs"], meta["t_pred"], 10).predict(state["params"], state["norm"], arrays)
    assert np.max(np.abs(pred_u - pred_j)) > 1e-4


def test_format_version_is_the_lowest_that_describes_the_file():
    assert runtime.format_version_for({}) == 1 and runtime.format_version_for(dict(runtime.MODEL_DEFAULTS)) == 1
    changed = {"frame": "heading", "neighbours": 2, "nbr_hidden": 16, "nbr_interaction": True, "decoder": "lstm",
               "decoder_hidden": 8, "layer_norm": True, "ctx_clip": 3.0, "residual_gate": True, "mirror_average": True,
               "ensemble": 2, "cv_base": "kalman", "smooth_inputs": True, "modes": 3, "still_filter": True,
               "ar_filter": True, "slow_filter": True, "scene_noise": True, "still_average": True}
    assert set(changed) == set(runtime.MODEL_DEFAULTS), "a new model option needs a version rule"
    for key, value in changed.items():
        want = (8 if key in runtime.VERSION_8_OPTIONS else 7 if key in runtime.VERSION_7_OPTIONS
                else 6 if key in runtime.VERSION_6_OPTIONS
                else 5 if key in runtime.VERSION_5_OPTIONS
                else 4 if key in runtime.VERSION_4_OPTIONS
                else 3 if key in runtime.VERSION_3_OPTIONS else 2)
        assert runtime.format_version_for({**runtime.MODEL_DEFAULTS, key: value}) == want, key


def test_runtime_refuses_non_finite_weights_and_bad_statistics(exported, tmp_path):
    _, _, _, path = exported
    with np.load(path, allow_pickle=False) as z:
        data = {k: z[k] for k in z.files}
    weight = next(k for k in sorted(data) if k.startswith("params/"))
    for name, key, value in (("nan_w", weight, np.nan), ("inf_w", weight, np.inf), ("nan_std", "norm/traj_std", np.nan),
                             ("zero_std", "norm/tgt_std", 0.0), ("neg_std", "norm/ctx_std", -1.0)):
        d = dict(data)
        d[key] = np.array(d[key], copy=True)
        d[key].flat[0] = value
        np.savez(tmp_path / f"{name}.npz", **d)
        with pytest.raises(runtime.ModelFileError, match=r"{}\.npz: {}".format(name, re.escape(key))):
            runtime.Model.load(tmp_path / f"{name}.npz")
