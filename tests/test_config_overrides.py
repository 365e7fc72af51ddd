"""--set SECTION.FIELD=VALUE overrides (configs.schema.apply_overrides), variant configs, the config's one validation."""
from __future__ import annotations

import argparse
import dataclasses
import importlib.util
from pathlib import Path

import pytest

from configs import schema as config_lib
from configs.schema import Config, ConfigError, ModelConfig, apply_overrides

ROOT = Path(__file__).resolve().parents[1]


def _set(*items, cfg=None):
    return apply_overrides(cfg or Config(), list(items))


# ----------------------------------------------------------------------------- values read as the field's type


def test_int_float_str():
    cfg = _set("train.seed=7", "train.lr=3e-4", "train.ce_weight=1", "train.augment=rotate", "data.source='sim'",
               "train.coordinator_address=\"\"")
    assert cfg.train.seed == 7 and type(cfg.train.seed) is int
    assert cfg.train.lr == 3e-4
    assert cfg.train.ce_weight == 1.0 and type(cfg.train.ce_weight) is float  # "1" read as the field's float
    assert cfg.train.augment == "rotate" and cfg.data.source == "sim" and cfg.train.coordinator_address == ""
    assert cfg == dataclasses.replace(Config(), train=dataclasses.replace(
        Config().train, seed=7, lr=3e-4, ce_weight=1.0, augment="rotate"))


@pytest.mark.parametrize("text, want", [("true", True), ("True", True), ("yes", True), ("1", True), ("on", True),
                                        ("false", False), ("FALSE", False), ("no", False), ("0", False)])
def test_bool(text, want):
    assert _set(f"model.mirror_average={text}").model.mirror_average is want


@pytest.mark.parametrize("text, want", [("64,64", (64, 64)), ("(64, 64)", (64, 64)), ("[32, 16, 8]", (32, 16, 8)),
                                        ("64", (64,)), ("64,", (64,)), (" 128 , 64 ", (128, 64)), ("()", ()), ("", ())])
def test_variable_tuple(text, want):
    assert _set(f"model.dense_hidden={text}").model.dense_hidden == want


def test_fixed_tuple_and_models():
    assert _set("data.split=0.5,0.25,0.25").data.split == (0.5, 0.25, 0.25)
    assert _set("data.split=(0.7, 0.1, 0.2)").data.split == (0.7, 0.1, 0.2)
    assert _set("models=free").models == ("free",)
    assert _set("models=free,context").models == ("free", "context")


@pytest.mark.parametrize("text, want", [("None", None), ("none", None), ("null", None), ("2.5", 2.5), ("3", 3.0)])
def test_optional(text, want):
    assert _set(f"model.ctx_clip={text}", cfg=Config(model=ModelConfig(ctx_clip=1.0))).model.ctx_clip == want


def test_dict_and_one_entry_of_it():
    cfg = _set('data.options={"fold": "eth", "fps": 25}')
    assert cfg.data.options == {"fold": "eth", "fps": 25}
    cfg = _set("data.options.fold=hotel", cfg=cfg)  # one entry; the others kept
    assert cfg.data.options == {"fold": "hotel", "fps": 25}
    assert _set("data.options.fps=12.5", cfg=cfg).data.options["fps"] == 12.5  # a number when it reads as one
    assert _set("data.options={'fold': 'zara1'}").data.options == {"fold": "zara1"}  # a Python literal too


def test_later_override_wins_and_none_is_the_config():
    assert _set("train.seed=1", "train.seed=2").train.seed == 2
    cfg = config_lib.load(ROOT / "configs" / "smoke.py")
    assert apply_overrides(cfg, []) == cfg and config_lib.load(ROOT / "configs" / "smoke.py", []) == cfg


# ----------------------------------------------------------------------------- one line naming the field

BAD = {
    "train.seed=abc": "config train.seed must be int, got 'abc' (--set train.seed=abc)",
    "train.seed=1.5": "config train.seed must be int, got '1.5' (--set train.seed=1.5)",
    "train.lr=fast": "config train.lr must be float, got 'fast' (--set train.lr=fast)",
    "model.mirror_average=maybe": "config model.mirror_average must be bool (true or false), got 'maybe' "
                                  "(--set model.mirror_average=maybe)",
    "model.dense_hidden=64,x": "config model.dense_hidden must be a tuple of int (comma-separated), got '64,x' "
                               "(--set model.dense_hidden=64,x)",
    "data.split=0.5,0.5": "config data.split must be a tuple of 3 float (comma-separated), got '0.5,0.5' "
                          "(--set data.split=0.5,0.5)",
    "model.ctx_clip=wide": "config model.ctx_clip must be float or None, got 'wide' (--set model.ctx_clip=wide)",
    "data.options=[1]": "config data.options must be a dict (JSON, e.g. {\"fold\": \"eth\"}), got '[1]' "
                        "(--set data.options=[1])",
    "trian.seed=1": "--set trian.seed=1: unknown section 'trian' (known: ['sim', 'data', 'model', 'train', 'eval', "
                    "'noise', 'models'])",
    "eval.miss=2": "--set eval.miss=2: unknown field 'miss' in section 'eval' (EvalConfig; fields: miss_threshold_m, "
                   "iou_box_m)",
    "train.seed.x=1": "--set train.seed.x=1: train.seed is int, it has no entry 'x'",
    "train.seed": "--set 'train.seed': expected SECTION.FIELD=VALUE, e.g. train.seed=1",
    # parsed, then refused by validate: the message of the rule, and the overrides that led to it
    "train.lr=0": "config train.lr must be > 0, got 0.0 (after --set train.lr=0)",
    "train.lr=nan": "config train.lr must be a number, not NaN (after --set train.lr=nan)",
    "model.neighbours=9": "config model.neighbours must be in 0 .. data.k_neighbours (8), got 9 "
                          "(after --set model.neighbours=9)",
    "model.kind=ctx": "config model.kind must be one of ['context', 'free'], got 'ctx' (after --set model.kind=ctx)",
    "models=context,context": "config models must be distinct model kinds from ['context', 'free'], got "
                              "('context', 'context') (after --set models=context,context)",
}


@pytest.mark.parametrize("item", list(BAD))
def test_bad_override_is_one_line_naming_the_field(item):
    with pytest.raises(ConfigError) as e:
        _set(item)
    assert str(e.value) == BAD[item]


def test_load_validates_after_overrides(tmp_path):
    path = ROOT / "configs" / "smoke.py"
    cfg = config_lib.load(path, ["train.seed=3", "model.neighbours=4"])
    base = config_lib.load(path)
    assert cfg == dataclasses.replace(base, train=dataclasses.replace(base.train, seed=3),
                                      model=dataclasses.replace(base.model, neighbours=4))
    with pytest.raises(ConfigError, match=r"^config model.smooth_inputs must be False unless model.cv_base is "
                                          r"'adaptive', got True \(after --set model.smooth_inputs=true\)$"):
        config_lib.load(path, ["model.smooth_inputs=true"])
    assert config_lib.load(path, ["model.cv_base=adaptive", "model.smooth_inputs=true"]).model.smooth_inputs
    with pytest.raises(ConfigError, match=r"^config model.still_filter must be False unless model.cv_base is "):
        config_lib.load(path, ["model.still_filter=true"])
    assert config_lib.load(path, ["model.cv_base=adaptive", "model.still_filter=true"]).model.still_filter


# ----------------------------------------------------------------------------- rules that moved into configs.schema


@pytest.mark.parametrize("items, want", [
    (["model.decoder=rnn"], "config model.decoder must be one of ['dense', 'lstm'], got 'rnn'"),
    (["model.ensemble=0"], "config model.ensemble must be >= 1, got 0"),
    (["model.still_average=true", "model.frame=world"],
     "config model.still_average must be False unless model.frame is 'heading', got True"),
    (["model.still_average=true", "model.frame=heading", "model.modes=3"],
     "config model.still_average must be False when model.modes > 0, got True"),
    (["train.ema_decay=1"], "config train.ema_decay must be in [0.0, 1.0), got 1.0"),
    (["noise.clean_short_history=2"], "config noise.clean_short_history must be in [0.0, 1.0], got 2.0"),
    (["data.test_windows=standard"], "config data.test_windows must be 'train' unless data.source is 'eth_ucy' "
                                     "with an options fold (the leave-one-out layout), got 'standard'"),
    (["data.source=shards", "model.cv_base=kalman"], "config model.cv_base must be 'last' with data.source 'shards' "
                                                     "(a Kalman base is fitted in memory; use data.source 'prepared'), "
                                                     "got 'kalman'"),
    (["data.source=multi"], "config data.options must be {'sources': [{'source': ..., 'path': ...}, ...]} with "
                            "data.source 'multi', got {}"),
    (["data.source=multi", 'data.options={"sources": [{"path": "x"}]}'],
     "config data.options.sources[0] needs 'source' and 'path' (and optional 'options'), got keys ['path']"),
    (["data.source=multi", 'data.options={"sources": [{"source": "sim", "path": "x"}]}'],
     "config data.options.sources[0].source must be one of ['tracks_csv', 'eth_ucy', 'thor', 'magni', 'trajnetpp', "
     "'generic', 'jrdb', 'atc', 'mcap'], got 'sim'"),
])
def test_config_rules_refused_on_load(items, want):
    with pytest.raises(ConfigError) as e:
        _set(*items)
    assert str(e.value) == f"{want} (after --set {' '.join(items)})"


def test_section_readers_use_the_same_rules():
    """make_model, prepare_raw and the Trainer refuse through configs.schema, with its messages."""
    from ctxjax.model import make_model
    from data_prep.load import prepare_raw

    with pytest.raises(ConfigError, match=r"^config model.frame must be one of \['world', 'heading'\], got 'polar'$"):
        make_model(ModelConfig(frame="polar"), 12)
    with pytest.raises(ConfigError, match=r"^config model.smooth_inputs must be False unless model.cv_base"):
        make_model(ModelConfig(smooth_inputs=True), 12)
    with pytest.raises(ConfigError, match=r"^config data.t_obs must be >= 1, got 0$"):
        prepare_raw(config_lib.DataConfig(source="tracks_csv", path="x.csv", t_obs=0))


# ----------------------------------------------------------------------------- variant configs


def test_variant_config_is_its_base_plus_the_change():
    base = config_lib.load(ROOT / "configs" / "ethucy.py")
    cfg = config_lib.load(ROOT / "configs" / "ablation" / "no_mirror.py")
    assert cfg == dataclasses.replace(base, model=dataclasses.replace(base.model, mirror_average=False),
                                      models=("context",))
    # the same variant on the command line
    assert cfg == config_lib.load(ROOT / "configs" / "ethucy.py", ["model.mirror_average=false", "models=context"])
    hidden = config_lib.load(ROOT / "configs" / "ablation" / "hidden_32.py")
    assert hidden == config_lib.load(ROOT / "configs" / "ethucy.py", [
        "model.lstm_hidden=32", "model.dense_hidden=64,64,32", "model.decoder_hidden=32", "models=context"])
    robot_now = config_lib.load(ROOT / "configs" / "robot_ethucy.py")
    speed = dataclasses.replace(robot_now, model=dataclasses.replace(robot_now.model, lstm_layers=3))
    assert robot_now.model.lstm_layers == 2 and robot_now.train.speed_scale == 2.0
    assert config_lib.load(ROOT / "configs" / "robot_ablation" /
                           "adaptive_still_ar_slow_scene_standing_average_clip_speed.py") == speed
    clip = dataclasses.replace(speed, train=dataclasses.replace(robot_now.train, speed_scale=1.0))
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_still_ar_slow_scene_standing_average_clip.py") \
        == clip
    average = dataclasses.replace(clip, model=dataclasses.replace(clip.model, ctx_clip=None))
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_still_ar_slow_scene_standing_average.py") == \
        average
    standing = dataclasses.replace(average, model=dataclasses.replace(average.model, still_average=False))
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_still_ar_slow_scene_standing.py") == standing
    robot = dataclasses.replace(standing, noise=dataclasses.replace(robot_now.noise, standing=0.0))
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_still_ar_slow_scene.py") == robot
    slow = dataclasses.replace(robot, model=dataclasses.replace(robot.model, scene_noise=False))
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_still_ar_slow.py") == slow
    ar = dataclasses.replace(robot, model=dataclasses.replace(robot.model, slow_filter=False, scene_noise=False))
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_still_ar.py") == ar
    still = dataclasses.replace(robot, model=dataclasses.replace(robot.model, ar_filter=False, slow_filter=False,
                                                                 scene_noise=False))
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_still.py") == still
    previous = dataclasses.replace(robot, model=dataclasses.replace(robot.model, still_filter=False, ar_filter=False,
                                                                    slow_filter=False, scene_noise=False))
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_smooth_short.py") == previous
    assert config_lib.load(ROOT / "configs" / "robot_ablation" / "adaptive_smooth.py") == dataclasses.replace(
        previous, noise=dataclasses.replace(robot.noise, clean_short_history=0.0))


def test_variant_config_loads_from_any_working_directory(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    cfg = config_lib.load(ROOT / "configs" / "ablation" / "world_frame.py")
    assert cfg.model.frame == "world" and cfg.models == ("context",)


# ----------------------------------------------------------------------------- the commands


def test_set_argument_is_the_same_everywhere():
    p = argparse.ArgumentParser()
    config_lib.add_set_argument(p)
    assert p.parse_args([]).set == []
    assert p.parse_args(["--set", "train.seed=1", "model.neighbours=4", "--set", "models=context"]).set == [
        "train.seed=1", "model.neighbours=4", "models=context"]
    for module in ("train.py", "eval/benchmark.py"):
        text = (ROOT / module).read_text()
        assert "config_lib.add_set_argument(parser)" in text and "args.set" in text, module


@pytest.fixture()
def captured_run(monkeypatch):
    """eval.pipeline.run replaced: records the config it is given, then stops the command (a ValueError: exit 2)."""
    from eval import pipeline

    seen = []

    def fake_run(cfg, workdir, progress=True, log=print, train_log=None):
        seen.append(cfg)
        raise ValueError("stopped by the test")

    monkeypatch.setattr(pipeline, "run", fake_run)
    return seen


def _train_main():
    spec = importlib.util.spec_from_file_location("_ctxjax_train_launcher_overrides", ROOT / "train.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


def test_train_cli_set(tmp_path, capsys, captured_run):
    main = _train_main()
    smoke = ROOT / "configs" / "smoke.py"
    work = tmp_path / "work"
    assert main(["--config", str(smoke), "--set", "train.seed=5", "model.dense_hidden=16,8", "--workdir", str(work),
                 "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == "error: stopped by the test"
    base = config_lib.load(smoke)
    assert captured_run == [dataclasses.replace(base, train=dataclasses.replace(base.train, seed=5),
                                                model=dataclasses.replace(base.model, dense_hidden=(16, 8)))]
    assert main(["--config", str(smoke), "--set", "train.epochs=0", "--workdir", str(work)]) == 2
    assert capsys.readouterr().err.strip() == "error: config train.epochs must be >= 1, got 0 (after --set train.epochs=0)"
    assert len(captured_run) == 1 and not work.exists()


def test_benchmark_seed_is_the_override(tmp_path, capsys, captured_run):
    from eval import benchmark

    args = ["--data", str(tmp_path), "--workdir", str(tmp_path / "b"), "--folds", "eth", "--no-progress", "--jobs", "1"]
    assert benchmark.main(args + ["--seed", "3", "--set", "model.neighbours=4", "train.seed=9"]) == 2
    assert "stopped by the test" in capsys.readouterr().err
    cfg = captured_run[0]
    assert cfg.train.seed == 3 and cfg.model.neighbours == 4  # --seed N is --set train.seed=N, after the others
    assert cfg.data.options == {"fold": "eth"} and cfg.data.test_windows == "standard"
    assert benchmark.main(args + ["--seed", "-1"]) == 2
    assert capsys.readouterr().err.strip() == "error: config train.seed must be >= 0, got -1 (after --set train.seed=-1)"
    assert len(captured_run) == 1
