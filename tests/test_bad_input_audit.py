"""Issue 15 audit: the listed bad-input cases that no other test file covered, each one line naming the file (and
line, row or field), a non-zero exit and nothing written -- or the documented behaviour. The other cases of items
1-12 are in test_bad_values, test_bad_training_inputs, test_bad_model_files, test_track_ids, test_output_folders,
test_checkpoints, test_grid_memory, test_utm, test_online, test_replay, test_export and test_tensors."""
from __future__ import annotations

import importlib
import importlib.util
import json
import re
from pathlib import Path

import numpy as np
import pytest

from data_prep.__main__ import main as data_prep_main

ROOT = Path(__file__).resolve().parents[1]
# three people walking at 1 m/s for 40 s, sampled every 0.4 s: (t, id, x, y) in seconds and metres
ROWS = [(round(0.4 * k, 2), pid, -5 + 0.4 * k + pid, 0.5 * pid) for k in range(100) for pid in (1, 2, 3)]


def _one_error(capsys) -> str:
    """The single stderr line (progress bars aside) of a refused command; no traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    lines = [ln for ln in err.replace("\r", "\n").splitlines() if ln.startswith("error")]
    assert len(lines) == 1, err
    return lines[0]


def _raw(path, ids=str, times=lambda t: f"{t:.2f}"):
    path.write_text("scene,t,id,x,y\n" + "\n".join(f"s,{times(t)},{ids(i)},{x:.4f},{y:.4f}" for t, i, x, y in ROWS) + "\n")
    return path


def _eth(path, ids=lambda i: f"{i}.0"):
    path.write_text("\n".join(f"{round(t * 25)}\t{ids(i)}\t{x:.4f}\t{y:.4f}" for t, i, x, y in ROWS) + "\n")
    return path


def _generic(path, ids=str, times=lambda t: f"{t:.2f}"):
    path.write_text("t,id,x,y\n" + "\n".join(f"{times(t)},{ids(i)},{x:.4f},{y:.4f}" for t, i, x, y in ROWS) + "\n")
    return path


def _thor(path, ids=str, times=lambda t: f"{t:.2f}"):
    path.write_text("\n".join(f"{times(t)},{ids(i)},{x:.4f},{y:.4f},1.1,0.500" for t, i, x, y in ROWS) + "\n")
    return path


def _trajnetpp(path, ids=lambda i: i):
    lines = [json.dumps({"scene": {"id": 0, "p": 1, "s": 0, "e": 99, "fps": 2.5}})]
    lines += [json.dumps({"track": {"f": round(t * 2.5), "p": ids(i), "x": x, "y": y}}) for t, i, x, y in ROWS]
    path.write_text("\n".join(lines) + "\n")
    return path


def _refused(capsys, tmp_path, argv) -> str:
    out = tmp_path / "out"
    assert data_prep_main(argv + ["--out", str(out)]) == 2
    assert not out.exists()
    return _one_error(capsys)


# ---------------------------------------------------------------- python -m data_prep (items 2, 6, 7, 8)

def _nan_id(i):
    return "nan" if i == 2 else str(i)


@pytest.mark.parametrize("fmt, write, want", [
    ("prepare", lambda p: _raw(p / "t.csv", _nan_id), r"t.csv: column 'id' must hold integers \(ids must be integers; "
                                                      r"data row 2: empty or NaN\)"),
    ("prepare", lambda p: _raw(p / "t.csv", lambda i: "" if i == 2 else str(i)), r"t.csv: column 'id' must hold "
                                                                                  r"integers .*data row 2: empty or NaN"),
    ("eth_ucy", lambda p: _eth(p / "e.txt", lambda i: "nan" if i == 2 else f"{i}.0"), r"e.txt:2: column 'ped_id' is not "
                                                                                       r"finite: 'nan'"),
    ("generic", lambda p: _generic(p / "g.csv", _nan_id), r"g.csv:3: unknown id format 'nan' in column 'id'"),
    ("thor", lambda p: _thor(p / "t.csv", _nan_id), r"t.csv:2: unknown id format 'nan' in column 'person_id'"),
    ("trajnetpp", lambda p: _trajnetpp(p / "n.ndjson", lambda i: float("nan") if i == 2 else i),
     r"n.ndjson:3: unknown id format nan for track 'p'"),
    ("trajnetpp", lambda p: _trajnetpp(p / "n.ndjson", lambda i: None if i == 2 else i),
     r"n.ndjson:3: unknown id format None for track 'p'"),
], ids=["prepare-nan", "prepare-empty", "eth_ucy", "generic", "thor", "trajnetpp-NaN", "trajnetpp-null"])
def test_nan_ids_are_refused_naming_the_line(tmp_path, capsys, fmt, write, want):
    path = write(tmp_path)
    msg = _refused(capsys, tmp_path, [fmt, "--input", str(path)])
    assert msg.startswith(f"error: {path}") and re.search(want, msg), msg


@pytest.mark.parametrize("fmt, write, stamps, want", [
    ("prepare", _raw, lambda t: f"{t * 1000:.0f}", "times look like milliseconds, not seconds"),
    ("prepare", _raw, lambda t: f"{1.7e12 + t * 1000:.0f}", ":2: t value 1.7e+12 is beyond ±1e+10 s: not a time in "
                                                            "seconds (milliseconds, microseconds or nanoseconds?)"),
    ("prepare", _raw, lambda t: f"{1.7e18 + t * 1e9:.0f}", ":2: t value 1.7e+18 is beyond ±1e+10 s"),
    ("thor", _thor, lambda t: f"{t * 1000:.0f}", "times look like milliseconds, not seconds; THÖR is in metres and seconds"),
], ids=["raw-ms", "raw-unix-ms", "raw-unix-ns", "thor-ms"])
def test_stamps_not_in_seconds_are_refused(tmp_path, capsys, fmt, write, stamps, want):
    path = write(tmp_path / "in.csv", times=stamps)
    msg = _refused(capsys, tmp_path, [fmt, "--input", str(path)])
    assert msg.startswith(f"error: {path}") and want in msg, msg


def test_unix_seconds_are_read(tmp_path, capsys):
    path = _raw(tmp_path / "in.csv", times=lambda t: f"{1.7e9 + t:.2f}")
    assert data_prep_main(["prepare", "--input", str(path), "--out", str(tmp_path / "out")]) == 0
    assert sorted(p.name for p in (tmp_path / "out").iterdir()) == ["test.npz", "train.npz", "val.npz"]


def test_format_out_that_is_a_file(tmp_path, capsys):
    mine = tmp_path / "mine"
    mine.write_text("mine")
    for fmt, path in (("eth_ucy", _eth(tmp_path / "e.txt")), ("thor", _thor(tmp_path / "t.csv"))):
        assert data_prep_main([fmt, "--input", str(path), "--out", str(mine)]) == 2
        assert _one_error(capsys) == f"error: {mine}: cannot write (it is a file, not a folder)"
    assert data_prep_main(["generic", "--input", str(_generic(tmp_path / "g.csv")), "--out", str(mine / "sub")]) == 2
    assert _one_error(capsys) == f"error: {mine / 'sub'}: cannot write ({mine} is a file, not a folder)"
    assert mine.read_text() == "mine"


def test_info_on_files_that_are_no_npz(tmp_path, capsys):
    np.save(tmp_path / "lone.npy", np.zeros(3))
    (tmp_path / "text.npz").write_text("hello\n")
    (tmp_path / "bytes.npz").write_bytes(b"\x00\xff\xfe" * 100)
    for name, what in (("lone.npy", "a single .npy array"), ("text.npz", "not a zip archive, or one cut short"),
                       ("bytes.npz", "not a zip archive, or one cut short")):
        assert data_prep_main(["info", str(tmp_path / name)]) == 2
        assert _one_error(capsys) == (f"error: {tmp_path / name}: not a readable .npz ({what}; prepared data are .npz "
                                      "archives written by python -m data_prep)")  # not numpy's "allow_pickle" advice


def test_atc_ids_beyond_exact_float64_are_refused_as_such(tmp_path):
    from _util import refused
    from test_formats_robot import T0, atc_row

    from data_prep.formats import atc

    rows = [(0.4 * k, pid, -0.8 + 0.4 * k, 0.2 * i) for k in range(5) for i, pid in enumerate((2**53, 2**53 + 1))]
    p = tmp_path / "atc.csv"
    p.write_text("\n".join(atc_row(T0 + t, pid, f"{x * 1000:.1f}", f"{y * 1000:.1f}") for t, pid, x, y in rows) + "\n")
    assert refused(atc.read, p) == (f"{p}:1: person_id 9007199254740992 is not an id this reader keeps exact (it parses "
                                    "the rows as float64: |id| < 2**53; ATC's are below 10**10)")


def test_sharded_utm_scenes_keep_their_origins(tmp_path, smoke_cfg, smoke_tracks):
    """python -m data_prep shard on UTM-sized tracks: the windows and scene_origins of prepare (item 5)."""
    from data_prep import parallel
    from data_prep import prepare as prep
    from data_prep.shards import ShardedSplit
    from data_prep.tracks import read_tracks_csv, write_tracks_csv

    tracks, kinds = smoke_tracks
    write_tracks_csv(tracks.assign(x=tracks["x"] + 500000.0, y=tracks["y"] + 5000000.0), tmp_path / "t.csv")
    ref = prep.prepare(read_tracks_csv(tmp_path / "t.csv"), smoke_cfg.data, "x", kinds)
    parallel.prepare_shards([tmp_path / "t.csv"], tmp_path / "out", smoke_cfg.data, kinds, workers=1, shard_rows=100)
    for split in prep.SPLITS:
        s = ShardedSplit(tmp_path / "out" / split)
        assert s.meta["scene_origins"] == ref[split][1]["scene_origins"]
        assert all(abs(o[1] - 5000000.0) < 100 for o in s.meta["scene_origins"])
        for k, v in ref[split][0].items():
            assert s[k][:].tobytes() == v.tobytes(), (split, k)


# ---------------------------------------------------------------- python train.py --config (items 4, 11)

HEAD = "from configs.schema import Config, DataConfig, ModelConfig, TrainConfig\n\n\ndef get_config():\n"
BAD_CONFIGS = {
    "typo": ("    return Config(train=TrainConfig(epochz=3))\n", ":5: unknown field 'epochz' in TrainConfig"),
    "str_batch": ("    return Config(train=TrainConfig(batch_size='16'))\n",
                  ": config train.batch_size must be int, got str '16'"),
    "raises": ("    raise RuntimeError('boom')\n", ":5: get_config() raised RuntimeError: boom"),
    "source_typo": ("    return Config(data=DataConfig(source='csvv'))\n", ": config data.source must be one of ['sim', "),
    "t_obs_huge": ("    return Config(data=DataConfig(t_obs=10**9))\n",
                   ": config data.t_obs must be at most 10000 steps (what the runtime loads), got 1000000000"),
    "rate_huge": ("    return Config(data=DataConfig(rate_hz=1e6))\n",
                  ": config data.rate_hz must be at most 1000 Hz (what the runtime loads), got 1000000.0"),
    "layers_huge": ("    return Config(model=ModelConfig(lstm_layers=101))\n",
                    ": config model.lstm_layers must be at most 100 layers (what the runtime loads), got 101"),
    "k_huge": ("    return Config(data=DataConfig(k_neighbours=5000))\n",
               ": config data.k_neighbours must be in [0, 1000], got 5000"),
}


@pytest.fixture(scope="module")
def train_main():
    spec = importlib.util.spec_from_file_location("_ctxjax_train_launcher_audit", ROOT / "train.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module.main


@pytest.mark.parametrize("case", list(BAD_CONFIGS))
def test_train_cli_bad_config(tmp_path, capsys, train_main, case):
    """Refused on load, before any simulation or file: a config beyond what the runtime loads would train a model
    the robot refuses (t_obs = 1e9 used to simulate, write the work dir, then fail allocating)."""
    body, want = BAD_CONFIGS[case]
    path = tmp_path / f"{case}.py"
    path.write_text(HEAD + body)
    work = tmp_path / "work"
    assert train_main(["--config", str(path), "--workdir", str(work), "--no-progress"]) == 2
    assert _one_error(capsys).startswith(f"error: {path}{want}")
    assert not work.exists()


def test_config_limits_are_the_runtimes():
    from configs import schema as config_lib
    from data_prep import formats
    from export.robot import runtime

    assert (config_lib.MAX_STEPS, config_lib.MAX_RATE_HZ, config_lib.MAX_NEIGHBOURS, config_lib.MAX_LAYERS) == (
        runtime.MAX_STEPS, runtime.MAX_RATE_HZ, runtime.MAX_NEIGHBOURS, runtime.MAX_LAYERS)
    assert config_lib.CV_BASES == runtime.CV_BASES
    names = [importlib.import_module(f"data_prep.formats.{m}").NAME for m in formats.MODULES]
    assert set(config_lib.DATA_SOURCES) == {"sim", "prepared", "shards", "tracks_csv", "multi", *names}


# ---------------------------------------------------------------- export commands (items 1, 9)

def tiny_model(path, spoil=None):
    """A small context model file written with numpy alone (random weights, unit statistics): what export.writer writes,
    without training; spoil(arrays) changes it first."""
    from export.robot import clustering
    from export.robot import features, runtime

    header = {"magic": runtime.MAGIC, "format_version": 1, "model_kind": "context", "rate_hz": 2.5, "t_obs": 4,
              "t_pred": 3, "feature_names": list(features.FEATURE_NAMES),
              "context_classes": list(clustering.CONTEXT_CLASSES), "min_obs": 2,
              "clustering": {"eps": 1.0, "min_samples": 2, "vel_weight_s": 1.0},
              "model": {"lstm_hidden": 4, "lstm_layers": 1, "ctx_hidden": 4, "dense_hidden": [4], "residual_cv": True}}
    header["tensors"] = runtime.model_tensors(header)
    rng = np.random.default_rng(0)
    arrays = {k: (np.ones(s) if k.endswith("_std") else 0.1 * rng.standard_normal(s)).astype(np.float32)
              for k, s in header["tensors"].items()}
    if spoil is not None:
        spoil(arrays)
    np.savez(path, header=np.frombuffer(json.dumps(header).encode(), np.uint8), **arrays)
    return path


def _nan_weight(arrays):
    arrays["params/traj_head/kernel"].flat[0] = np.nan


def test_replay_with_a_non_finite_model(tmp_path, capsys):
    """python -m eval.replay with NaN weights: the load's one line, exit 2, no output (nothing non-finite is
    published); the same file loads in the online predictor nowhere either."""
    from test_replay import scenario, write_ros1

    from eval import replay
    from export.robot import online, runtime

    good, bad = tiny_model(tmp_path / "good.npz"), tiny_model(tmp_path / "nan.npz", _nan_weight)
    rec = write_ros1(tmp_path / "rec.mcap", scenario(2.5))
    out = tmp_path / "out" / "pred.mcap"
    assert replay.main(["--model", str(bad), "--input", str(rec), "--out", str(out), "--no-progress"]) == 2
    assert _one_error(capsys) == f"error: {bad}: params/traj_head/kernel holds non-finite values"
    assert not out.parent.exists()
    with pytest.raises(runtime.ModelFileError, match="holds non-finite values"):
        online.Predictor.load(bad)
    assert replay.main(["--model", str(good), "--input", str(rec), "--out", str(out), "--no-progress"]) == 0
    assert out.is_file()


def test_bench_with_a_bad_model_file(tmp_path, capsys):
    from eval.bench import runtime as bench

    bad = tiny_model(tmp_path / "nan.npz", _nan_weight)
    assert bench.main(["--model", str(bad), "--people", "1", "--ticks", "1", "--no-torch", "--no-pin"]) == 2
    assert _one_error(capsys) == f"error: {bad}: params/traj_head/kernel holds non-finite values"
    assert bench.main(["--model", str(tmp_path / "none.npz"), "--no-torch", "--no-pin"]) == 2
    assert _one_error(capsys).startswith(f"error: {tmp_path / 'none.npz'}: not a readable model file")
    with pytest.raises(SystemExit) as e:
        bench.main(["--people", "x", "--no-torch"])
    assert e.value.code == 2 and "--people must be comma-separated whole numbers, got 'x'" in capsys.readouterr().err


def test_runtime_predict_tracks_documented_limits(tmp_path):
    """Model.predict_tracks takes seconds on the model's grid: stamps in milliseconds since the start of a recording
    (small numbers, on the grid) leave no track two rows within one window, so no prediction -- documented, not
    detected here (the online predictor refuses them: test_online); unix milliseconds and beyond are refused."""
    from export.robot import runtime

    m = runtime.Model.load(tiny_model(tmp_path / "m.npz"))
    t = np.repeat(np.arange(8) / 2.5, 2)
    ids, x, y = np.tile([1, 2], 8), np.tile([0.0, 3.0], 8) + t, np.zeros(16)
    assert set(m.predict_tracks(t, ids, x, y)) == {1, 2}
    assert m.predict_tracks(t * 1000, ids, x, y) == {}
    with pytest.raises(ValueError, match=r"^tracks: row 0: t = 1.7e\+12 is beyond"):
        m.predict_tracks(t * 1000 + 1.7e12, ids, x, y)


def test_cv_eth_ucy_bad_file_is_one_line(tmp_path, capsys):
    from eval import cv_eth_ucy

    (tmp_path / "eth" / "test").mkdir(parents=True)
    (tmp_path / "eth" / "test" / "x.txt").write_text("0\t1.0\t0.5\n")
    assert cv_eth_ucy.main(["--data", str(tmp_path)]) == 2
    assert _one_error(capsys) == f"error: {tmp_path / 'eth' / 'test' / 'x.txt'}:1: expected 4 columns (frame ped_id x y), found 3"
