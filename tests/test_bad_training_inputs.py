"""Bad training inputs and configs: one line naming the file (and the field or array), exit 2, no traceback and
nothing written; the main job never exports untrained weights or writes a NaN table.

Tiny hand-made prepared splits (4 + 3 steps); nearly every case is refused before any training.
"""
from __future__ import annotations

import dataclasses
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from configs import schema as config_lib
from configs.schema import Config, ConfigError, DataConfig, ModelConfig, TrainConfig
from data_prep import tensors
from data_prep.prepare import KINDS, SPLITS
from export.robot import clustering
from export.robot import features

ROOT = Path(__file__).resolve().parents[1]
T_OBS, T_PRED, K = 4, 3, 8
SIZES = {"train": 32, "val": 16, "test": 16}


def _train_main():
    spec = importlib.util.spec_from_file_location("_ctxjax_train_launcher", ROOT / "train.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def tiny_split(n: int, split: str):
    """(arrays, meta) of n straight-walking agents, every step observed and known."""
    rng = np.random.default_rng([7, SPLITS.index(split)])
    xy = (rng.uniform(-5, 5, (n, 1, 2)) + rng.uniform(-0.5, 0.5, (n, 1, 2)) * np.arange(T_OBS + T_PRED)[None, :, None])
    arrays = {
        "obs_xy": xy[:, :T_OBS].astype(np.float32), "obs_mask": np.ones((n, T_OBS), bool),
        "ctx": rng.normal(0, 0.1, (n, T_OBS, len(features.FEATURE_NAMES))).astype(np.float32),
        "fut_xy": xy[:, T_OBS:].astype(np.float32), "fut_mask": np.ones((n, T_PRED), bool),
        "nbr": np.zeros((n, K, 4), np.float32), "nbr_mask": np.zeros((n, K), bool), "scene_noise": np.zeros((n, 2), np.float32),
        "label": rng.integers(0, 3, n).astype(np.int32), "label_score": np.zeros(n, np.float32),
        "kind": np.full(n, -1, np.int32), "scene": np.zeros(n, np.int32),
        "agent_id": np.arange(n, dtype=np.int64), "t_last": np.arange(n, dtype=np.float64),
    }
    meta = {"rate_hz": 2.5, "t_obs": T_OBS, "t_pred": T_PRED, "k_neighbours": K,
            "feature_names": list(features.FEATURE_NAMES), "context_classes": list(clustering.CONTEXT_CLASSES),
            "kinds": list(KINDS), "scenes": ["s0"], "source": "tiny", "split": split}
    return arrays, meta


def write_npz(path: Path, arrays: dict, meta: dict) -> None:
    """An .npz as tensors.save writes it, but as given (no check, padding not zeroed): a bad file."""
    meta = dict(meta, format=tensors.FORMAT, format_version=tensors.FORMAT_VERSION, n_windows=len(arrays["label"]))
    blob = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(path, meta=blob, **arrays)


def prepared_dir(root: Path, change=None, sizes=SIZES) -> Path:
    """root/data/{train,val,test}.npz of tiny splits; change(split, arrays, meta) spoils one in place."""
    d = root / "data"
    d.mkdir(parents=True)
    for split in SPLITS:
        arrays, meta = tiny_split(sizes[split], split)
        if change is not None:
            change(split, arrays, meta)
        write_npz(d / f"{split}.npz", arrays, meta)
    return d


def tiny_cfg(data_dir: Path, **train) -> Config:
    return Config(
        data=DataConfig(source="prepared", path=str(data_dir), t_obs=T_OBS, t_pred=T_PRED),
        model=ModelConfig(lstm_hidden=8, lstm_layers=1, ctx_hidden=4, dense_hidden=(8,)),
        train=TrainConfig(batch_size=16, epochs=1, checkpoint_every=5, **train),
        models=("context",),
    )


def refused_by_main(capsys, cfg_path: Path, workdir: Path) -> str:
    """train.py's main on cfg_path: exit 2, nothing on stdout, one stderr line (returned), work dir untouched."""
    rc = _train_main()(["--config", str(cfg_path), "--workdir", str(workdir), "--no-progress"])
    out, err = capsys.readouterr()
    assert rc == 2 and out == ""
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert not workdir.exists(), sorted(p.name for p in workdir.iterdir())
    return lines[0]


# ----------------------------------------------------------------------------- bad prepared data (item 4)


def _nan(name, index):
    def change(split, arrays, meta):
        arrays[name][index] = np.nan
    return change


def _set(name, index, value):
    def change(split, arrays, meta):
        arrays[name][index] = value
    return change


BAD_DATA = {
    # split, change, the message after "<file>: "
    "nan_test_target": ("test", _nan("fut_xy", (3, 1, 0)),
                        "array 'fut_xy' has non-finite values where fut_mask is True, first at window 3, step 1"),
    "inf_train_obs": ("train", _set("obs_xy", (5, 0, 1), np.inf),
                      "array 'obs_xy' has non-finite values where obs_mask is True, first at window 5, step 0"),
    "nan_val_obs": ("val", _nan("obs_xy", (0, 3, 0)),
                    "array 'obs_xy' has non-finite values where obs_mask is True, first at window 0, step 3"),
    "nan_val_ctx": ("val", _nan("ctx", (2, 1, 7)),
                    "array 'ctx' has non-finite values where obs_mask is True, first at window 2, step 1"),
    "nan_train_padding": ("train", lambda s, a, m: (a["fut_mask"].__setitem__((4, 2), False),
                                                     a["fut_xy"].__setitem__((4, 2, 1), np.nan)),
                          "array 'fut_xy' has non-finite values in padded entries (fut_mask False; padding must be 0), "
                          "first at window 4, step 2"),
    "nan_neighbour": ("test", lambda s, a, m: (a["nbr_mask"].__setitem__((6, 0), True),
                                                a["nbr"].__setitem__((6, 0, 3), np.nan)),
                      "array 'nbr' has non-finite values where nbr_mask is True, first at window 6, neighbour 0"),
    "inf_scene_noise": ("val", _set("scene_noise", (5, 1), np.inf),
                        "array 'scene_noise' has non-finite values, first at window 5"),
    "no_future_train": ("train", _set("fut_mask", slice(None), False),
                        "array 'fut_mask' is False everywhere: none of the 32 windows has a known future position"),
    "no_future_test": ("test", _set("fut_mask", slice(None), False),
                       "array 'fut_mask' is False everywhere: none of the 16 windows has a known future position"),
    "label_out_of_range": ("val", _set("label", 9, 3), "array 'label' has value 3 at window 9, outside -1 .. 2 "
                                                       "(meta has 3 classes)"),
    "meta_missing_key": ("val", lambda s, a, m: m.pop("kinds"), "metadata missing ['kinds']"),
    "meta_bad_t_obs": ("test", lambda s, a, m: m.__setitem__("t_obs", "4"),
                       "metadata t_obs must be an integer >= 1, got '4'"),
}


@pytest.mark.parametrize("case", list(BAD_DATA))
def test_bad_split_refused_at_load(tmp_path, case):
    split, change, want = BAD_DATA[case]
    d = prepared_dir(tmp_path, lambda s, a, m: change(s, a, m) if s == split else None)
    with pytest.raises(tensors.TensorFileError) as e:
        tensors.load(d / f"{split}.npz")
    assert str(e.value) == f"{d / split}.npz: {want}"


@pytest.mark.parametrize("case", ["nan_test_target", "no_future_train", "nan_val_obs"])
def test_train_cli_refuses_bad_split_before_any_work(tmp_path, capsys, case):
    split, change, want = BAD_DATA[case]
    d = prepared_dir(tmp_path, lambda s, a, m: change(s, a, m) if s == split else None)
    cfg_path = tmp_path / "cfg.json"
    cfg_path.write_text(config_lib.to_json(tiny_cfg(d)))
    assert refused_by_main(capsys, cfg_path, tmp_path / "work") == f"error: {d / split}.npz: {want}"


@pytest.mark.parametrize("split", ["val", "train", "test"])
def test_empty_split_refused(tmp_path, capsys, split):
    d = prepared_dir(tmp_path, sizes=dict(SIZES, **{split: 0}))
    cfg_path = tmp_path / "cfg.json"
    cfg_path.write_text(config_lib.to_json(tiny_cfg(d)))
    assert refused_by_main(capsys, cfg_path, tmp_path / "work") == (
        f"error: {d / split}.npz: the {split} split has 0 agent-windows "
        f"(training, model selection and the test table each need some)")


def test_run_validates_config_before_any_work(tmp_path):
    from eval.pipeline import run

    cfg = tiny_cfg(prepared_dir(tmp_path), lr=0.0)
    with pytest.raises(ConfigError) as e:
        run(cfg, tmp_path / "work", progress=False, log=lambda m: None)
    assert str(e.value) == "config train.lr must be > 0, got 0.0"
    assert not (tmp_path / "work").exists()


def test_train_refuses_no_validation_future_and_zero_epochs(tmp_path):
    from ctxjax.train import train

    tr, va = tiny_split(32, "train")[0], tiny_split(16, "val")[0]
    cfg = tiny_cfg(tmp_path)
    va_empty = {k: v[:0] for k, v in va.items()}
    with pytest.raises(ValueError, match=r"^validation split has 0 agent-windows and no known future position"):
        train(cfg, tr, va_empty, tmp_path / "m", progress=False)
    zero = dataclasses.replace(cfg, train=dataclasses.replace(cfg.train, epochs=0))
    with pytest.raises(ConfigError, match=r"^config train.epochs must be >= 1, got 0$"):  # configs.schema's rule
        train(zero, tr, va, tmp_path / "m2", progress=False)
    assert not (tmp_path / "m2").exists()  # refused before the work dir is made


def test_no_finite_val_ade_is_an_error_not_untrained_weights(tmp_path):
    """Val inputs that slipped past the load checks (NaN observed): every epoch's val ADE is NaN, the best
    weights would be the initial ones; train() refuses at the end instead of returning them."""
    from ctxjax.train import NonFinitePredictionError, train

    tr, va = tiny_split(32, "train")[0], tiny_split(16, "val")[0]
    va["obs_xy"][0, 2, 0] = np.nan
    with pytest.raises(NonFinitePredictionError) as e:
        train(tiny_cfg(tmp_path), tr, va, tmp_path / "m", progress=False)
    assert str(e.value) == (f"no epoch of the context model gave a finite val ADE (last: nan) in {tmp_path / 'm'}; "
                            f"the weights were never selected, nothing to export")


def test_non_finite_test_predictions_export_nothing(tmp_path, monkeypatch):
    """Finite inputs but a model predicting NaN: an error naming the model; no export, no table."""
    import jax

    from eval import pipeline
    from ctxjax.train import NonFinitePredictionError, Trainer

    def fake_train(cfg, tr, va, workdir, progress=True, log=None):
        return {"best_params": {}, "norm": {}, "best_val_ade": jax.numpy.float32(1.0), "best_step": 1}

    def nan_predict(self, params, norm, arrays, batch_size=1024):
        n = arrays["label"].shape[0]
        return np.full((n, self.t_pred, 2), np.nan, np.float32), np.zeros((n, 3), np.float32)

    monkeypatch.setattr(pipeline, "train", fake_train)
    monkeypatch.setattr(Trainer, "predict", nan_predict)
    work = tmp_path / "work"
    with pytest.raises(NonFinitePredictionError) as e:
        pipeline.run(tiny_cfg(prepared_dir(tmp_path)), work, progress=False, log=lambda m: None)
    assert str(e.value) == ("context-based model: non-finite predictions for 16 of 16 test windows (first: window 0); "
                            "nothing exported")
    assert not (work / "export").exists() and not (work / "eval").exists()


def test_dbscan_refuses_eps_not_positive():
    x = np.array([[0.0, 0.0], [0.5, 0.0], [5.0, 5.0]])
    assert clustering.dbscan(x, 1.0, 2).tolist() == [0, 0, -1]
    for eps in (-1.0, 0.0, float("nan")):
        with pytest.raises(ValueError, match=r"^DBSCAN eps must be > 0, got"):
            clustering.dbscan(x, eps, 2)
        with pytest.raises(ValueError, match=r"^DBSCAN eps must be > 0, got"):
            features.grid_features(np.zeros((2, 1, 2)), np.ones((2, 1), bool), 0.4, eps, 2, 1.0)
    with pytest.raises(ValueError, match=r"^DBSCAN min_samples must be >= 1, got 0$"):
        clustering.dbscan(x, 1.0, 0)


# ----------------------------------------------------------------------------- configs (items 4 and 11)

HEAD = "from configs.schema import Config, DataConfig, ModelConfig, SimConfig, TrainConfig\n\n\ndef get_config():\n"

BAD_PY = {
    # file text, the message after "<file>"
    "typo": (HEAD + "    return Config(train=TrainConfig(epochz=3))\n", ":5: unknown field 'epochz' in TrainConfig"),
    "typo_section": (HEAD + "    return Config(trian=TrainConfig())\n", ":5: unknown field 'trian' in Config"),
    "str_batch": (HEAD + "    return Config(train=TrainConfig(batch_size='16'))\n",
                  ": config train.batch_size must be int, got str '16'"),
    "float_epochs": (HEAD + "    return Config(train=TrainConfig(epochs=2.5))\n",
                     ": config train.epochs must be int, got float 2.5"),
    "bool_epochs": (HEAD + "    return Config(train=TrainConfig(epochs=True))\n",
                    ": config train.epochs must be int, got bool True"),
    "t_obs_0": (HEAD + "    return Config(data=DataConfig(t_obs=0))\n", ": config data.t_obs must be >= 1, got 0"),
    "t_obs_neg": (HEAD + "    return Config(data=DataConfig(t_obs=-3))\n", ": config data.t_obs must be >= 1, got -3"),
    "batch_0": (HEAD + "    return Config(train=TrainConfig(batch_size=0))\n",
                ": config train.batch_size must be >= 1, got 0"),
    "epochs_0": (HEAD + "    return Config(train=TrainConfig(epochs=0))\n", ": config train.epochs must be >= 1, got 0"),
    "lr_0": (HEAD + "    return Config(train=TrainConfig(lr=0.0))\n", ": config train.lr must be > 0, got 0.0"),
    "lr_neg": (HEAD + "    return Config(train=TrainConfig(lr=-1e-3))\n", ": config train.lr must be > 0, got -0.001"),
    "lr_nan": (HEAD + "    return Config(train=TrainConfig(lr=float('nan')))\n",
               ": config train.lr must be a number, not NaN"),
    "eps_neg": (HEAD + "    return Config(data=DataConfig(dbscan_eps=-1))\n",
                ": config data.dbscan_eps must be > 0, got -1"),
    "split_neg": (HEAD + "    return Config(data=DataConfig(split=(0.8, 0.3, -0.1)))\n",
                  ": config data.split must be three fractions > 0 (train, val, test), got (0.8, 0.3, -0.1)"),
    "split_sum": (HEAD + "    return Config(data=DataConfig(split=(0.6, 0.6, 0.2)))\n",
                  ": config data.split must be fractions that add up to 1, got (0.6, 0.6, 0.2)"),
    "bad_choice": (HEAD + "    return Config(model=ModelConfig(kind='ctx'))\n",
                   ": config model.kind must be one of ['context', 'free'], got 'ctx'"),
    "models_dup": (HEAD + "    return Config(models=('free', 'free'))\n",
                   ": config models must be distinct model kinds from ['context', 'free'], got ('free', 'free')"),
    "syntax": (HEAD + "    return Config(\n", ":5: syntax error: '(' was never closed"),
    "raises": (HEAD + "    return {}['train']\n", ":5: get_config() raised KeyError: 'train'"),
    "module_raises": ("import no_such_module_xyz\n",
                      ":1: loading the file raised ModuleNotFoundError: No module named 'no_such_module_xyz'"),
    "no_get_config": ("X = 1\n", ": a config file must define get_config()"),
    "returns_dict": (HEAD + "    return {}\n", ": get_config() must return configs.schema.Config, got dict"),
    "positional": (HEAD + "    return Config(TrainConfig())\n", ": config sim must be SimConfig, got TrainConfig"),
}


@pytest.mark.parametrize("case", list(BAD_PY))
def test_bad_python_config_one_line_naming_file_and_field(tmp_path, case):
    text, want = BAD_PY[case]
    path = tmp_path / f"{case}.py"
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        config_lib.load(path)
    assert str(e.value) == f"{path}{want}"


BAD_JSON = {
    "unknown_key": ('{"train": {"epochz": 3}}', "unknown field 'epochz' in section 'train' (TrainConfig)"),
    "unknown_section": ('{"trian": {}}', "unknown section 'trian' (known: ['sim', 'data', 'model', 'train', "
                                         "'eval', 'noise', 'models'])"),
    "str_batch": ('{"train": {"batch_size": "16"}}', "config train.batch_size must be int, got str '16'"),
    "lr_0": ('{"train": {"lr": 0}}', "config train.lr must be > 0, got 0"),
    "section_not_object": ('{"train": 3}', "config section 'train' must be an object, got int 3"),
    "not_object": ("[1, 2]", "config must be a JSON object of sections, got list"),
    "truncated": ('{"train": ', "not valid JSON (Expecting value: line 1 column 11 (char 10))"),
    "empty": ("", "not valid JSON (Expecting value: line 1 column 1 (char 0))"),
}


@pytest.mark.parametrize("case", list(BAD_JSON))
def test_bad_config_json_one_line_naming_file_and_field(tmp_path, case):
    text, want = BAD_JSON[case]
    path = tmp_path / "work" / "config.json"
    path.parent.mkdir()
    path.write_text(text)
    with pytest.raises(ConfigError) as e:
        config_lib.load(path)
    assert str(e.value) == f"{path}: {want}"


def test_unreadable_config(tmp_path):
    path = tmp_path / "config.json"
    path.write_bytes(b"\xff\xfe{")
    with pytest.raises(ConfigError, match=r"config\.json: cannot read the config \(UnicodeDecodeError: "):
        config_lib.load(path)
    other = tmp_path / "cfg.yaml"
    other.write_text("train: {}\n")
    with pytest.raises(ConfigError) as e:
        config_lib.load(other)
    assert str(e.value) == f"{other}: a config is a Python file (.py) defining get_config(), or a config.json"
    with pytest.raises(FileNotFoundError, match=r"nope\.py: config file not found"):
        config_lib.load(tmp_path / "nope.py")


def test_every_shipped_config_and_its_json_pass_validation():
    shipped = [p for p in sorted((ROOT / "configs").rglob("*.py")) if not p.name.startswith("_") and p.name != "schema.py"]
    assert len(shipped) >= 25 and ROOT / "configs" / "ablation" / "no_mirror.py" in shipped
    for path in shipped:  # every config file (configs/schema.py is the schema, not a config)
        cfg = config_lib.load(path)
        assert config_lib.from_json(config_lib.to_json(cfg)) == cfg, path


@pytest.mark.parametrize("case", ["lr_0", "typo"])
def test_train_cli_bad_config_in_process(tmp_path, capsys, case):
    text, want = BAD_PY[case]
    path = tmp_path / "cfg.py"
    path.write_text(text)
    assert refused_by_main(capsys, path, tmp_path / "work") == f"error: {path}{want}"


def test_train_cli_bad_config_subprocess(tmp_path):
    text, want = BAD_PY["epochs_0"]
    path = tmp_path / "cfg.py"
    path.write_text(text)
    work = tmp_path / "work"
    r = subprocess.run([sys.executable, "train.py", "--config", str(path), "--workdir", str(work), "--no-progress"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert r.returncode == 2 and r.stdout == "" and "Traceback" not in r.stderr
    assert r.stderr.strip().splitlines() == [f"error: {path}{want}"]
    assert not work.exists()
