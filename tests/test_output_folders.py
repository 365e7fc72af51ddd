"""Outputs (export/files.py atomic_write, output_folder): all or nothing, the umask's mode, and an output that
cannot be written (a file, no permission, a full disk) is one line naming it and the cause, with nothing left."""
import errno
import json
import os
import stat
import tempfile
from pathlib import Path

import numpy as np
import pytest

from data_prep import __main__ as cli
from export import files
from data_prep.prepare import load_prepared, write_prepared
from data_prep.tracks import write_tracks_csv
from export.files import OutputError, atomic_write, output_folder

ROOT = Path(__file__).resolve().parents[1]
SMOKE = str(ROOT / "configs" / "smoke.py")
ENOSPC = OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _mode(p: Path) -> int:
    return stat.S_IMODE(p.stat().st_mode)


def _errors(capsys) -> list:
    """The error lines of stderr (progress bars aside); there must be no traceback."""
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return [ln for ln in err.replace("\r", "\n").splitlines() if ln.startswith("error")]


def _listing(folder: Path) -> list:
    return sorted(str(p.relative_to(folder)) for p in folder.rglob("*"))


@pytest.fixture
def umask():
    """Set the umask for the test (restored after)."""
    old = os.umask(0o022)
    yield os.umask
    os.umask(old)


@pytest.fixture
def raw_csv(tmp_path, smoke_tracks):
    tr, kinds = smoke_tracks
    path = tmp_path / "raw.csv"
    write_tracks_csv(tr, path)
    return path


def _full_disk_on_call(monkeypatch, n: int):
    """np.savez_compressed writes part of its file, then fails with ENOSPC from its n-th call on."""
    real = np.savez_compressed
    calls = []

    def savez(f, *a, **k):
        calls.append(1)
        if len(calls) >= n:
            f.write(b"PK\x03\x04 half a file")
            raise ENOSPC
        return real(f, *a, **k)

    monkeypatch.setattr(np, "savez_compressed", savez)


@pytest.mark.parametrize("mask, file_mode, dir_mode", [(0o022, 0o644, 0o755), (0o077, 0o600, 0o700), (0o002, 0o664, 0o775)])
def test_written_files_get_the_umask_mode(tmp_path, umask, smoke_cfg, smoke_splits, smoke_tracks, mask, file_mode, dir_mode):
    from export.writer import export_model

    umask(mask)
    assert files.file_mode() == file_mode and files.file_mode(folder=True) == dir_mode
    out = tmp_path / "prepared"
    write_prepared(out, smoke_splits)
    assert _mode(out) == dir_mode
    assert {p.name: _mode(p) for p in out.iterdir()} == {f"{s}.npz": file_mode for s in ("train", "val", "test")}
    tr, kinds = smoke_tracks
    write_tracks_csv(tr, tmp_path / "raw.csv", extra={tmp_path / "raw.kinds.json": lambda t: Path(t).write_text("{}")})
    assert _mode(tmp_path / "raw.csv") == _mode(tmp_path / "raw.kinds.json") == file_mode
    meta = smoke_splits["train"][1]
    model = export_model(tmp_path / "export" / "m.npz", smoke_cfg, {"dense": {"kernel": np.ones((2, 2))}},
                         {"mean": np.zeros(2)}, meta)
    assert _mode(model) == file_mode  # the robot's ROS node (another user) reads it under umask 022


def test_out_that_is_a_file_is_one_line_and_untouched(tmp_path, raw_csv, capsys):
    out = tmp_path / "out"
    out.write_text("mine")
    before = _listing(tmp_path)
    assert cli.main(["prepare", "--input", str(raw_csv), "--out", str(out), "--config", SMOKE]) == 2
    assert _errors(capsys) == [f"error: {out}: cannot write (it is a file, not a folder)"]
    assert out.read_text() == "mine" and _listing(tmp_path) == before
    # below a file
    assert cli.main(["prepare", "--input", str(raw_csv), "--out", str(out / "sub"), "--config", SMOKE]) == 2
    assert _errors(capsys) == [f"error: {out / 'sub'}: cannot write ({out} is a file, not a folder)"]
    assert _listing(tmp_path) == before


def test_full_disk_leaves_nothing(tmp_path, raw_csv, smoke_splits, monkeypatch, capsys):
    out = tmp_path / "new" / "out"
    _full_disk_on_call(monkeypatch, 2)  # train.npz is written, val.npz fails half-way
    before = _listing(tmp_path)
    assert cli.main(["prepare", "--input", str(raw_csv), "--out", str(out), "--config", SMOKE]) == 2
    assert _errors(capsys) == [f"error: {out}: cannot write (No space left on device)"]
    assert _listing(tmp_path) == before  # no train.npz, no temporary folder, not even new/
    # into an existing folder with old outputs: they stay as they were
    monkeypatch.undo()
    write_prepared(out, smoke_splits)
    (out / "notes.txt").write_text("mine")
    old = {p.name: p.read_bytes() for p in out.iterdir()}
    _full_disk_on_call(monkeypatch, 3)
    with pytest.raises(OutputError) as e:
        write_prepared(out, smoke_splits)
    assert str(e.value) == f"{out}: cannot write (No space left on device)" and e.value.errno == errno.ENOSPC
    assert {p.name: p.read_bytes() for p in out.iterdir()} == old
    assert sorted(p.name for p in out.parent.iterdir()) == ["out"]


def test_not_writable_is_one_line(tmp_path, raw_csv, monkeypatch, capsys):
    out = tmp_path / "out"

    def refused(dir=None, prefix=None, **k):  # the tests run as root, whom chmod does not stop
        raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), os.path.join(dir, f"{prefix}x"))

    monkeypatch.setattr(tempfile, "mkdtemp", refused)
    assert cli.main(["prepare", "--input", str(raw_csv), "--out", str(out), "--config", SMOKE]) == 2
    assert _errors(capsys) == [f"error: {out}: cannot write (Permission denied)"]
    assert not out.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into a read-only folder")
def test_read_only_folder_is_one_line(tmp_path, smoke_splits):
    (tmp_path / "ro").mkdir()
    (tmp_path / "ro").chmod(0o555)
    try:
        with pytest.raises(OutputError, match=r"ro/out: cannot write \(Permission denied"):
            write_prepared(tmp_path / "ro" / "out", smoke_splits)
        assert list((tmp_path / "ro").iterdir()) == []
    finally:
        (tmp_path / "ro").chmod(0o755)


def test_existing_out_is_replaced_split_by_split_and_keeps_other_files(tmp_path, smoke_splits):
    out = tmp_path / "out"
    out.mkdir()
    for s in ("train", "val", "test"):
        (out / f"{s}.npz").write_text("old")
    (out / "raw_tracks.csv").write_text("keep")
    write_prepared(out, smoke_splits)
    assert set(load_prepared(out)) == {"train", "val", "test"}
    assert (out / "raw_tracks.csv").read_text() == "keep"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # the temporary folder is gone
    # a folder where a split's file goes: refused before anything moves
    (out / "val.npz").unlink()
    (out / "val.npz").mkdir()
    before = (out / "train.npz").read_bytes()
    with pytest.raises(OutputError, match=r"out/val.npz: cannot write \(it is a folder\)"):
        write_prepared(out, smoke_splits)
    assert (out / "train.npz").read_bytes() == before and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_atomic_write_rules(tmp_path, monkeypatch):
    (tmp_path / "d").mkdir()
    with pytest.raises(OutputError, match=r"d: cannot write \(it is a folder\)"):
        atomic_write(tmp_path / "d", lambda t: Path(t).write_text("x"))

    def full(t):
        Path(t).write_text("half")
        raise ENOSPC

    target = tmp_path / "a" / "b" / "f.json"
    with pytest.raises(OutputError) as e:
        atomic_write(target, full)
    assert str(e.value) == f"{target}: cannot write (No space left on device)"
    assert _listing(tmp_path) == ["d"]  # no temporary file, and the folders it made are gone
    # several files: the kinds JSON never lands without its tracks (and the tracks not without it)
    df = __import__("pandas").DataFrame({"scene": ["s"], "t": [0.0], "id": [1], "x": [0.0], "y": [0.0]})
    with pytest.raises(OutputError, match=r"raw.kinds.json: cannot write \(No space left on device\)"):
        write_tracks_csv(df, tmp_path / "raw.csv", extra={tmp_path / "raw.kinds.json": full})
    assert _listing(tmp_path) == ["d"]
    # an error reading an input inside a write is not turned into an output error
    elsewhere = tmp_path / "d" / "input.csv"
    with pytest.raises(FileNotFoundError, match="input.csv"):
        atomic_write(tmp_path / "x.txt", lambda t: Path(t).write_text(elsewhere.read_text()))


def test_simulate_out_that_is_a_folder(tmp_path, monkeypatch, capsys, smoke_tracks):
    monkeypatch.setattr("data_prep.simulate.simulate", lambda *a, **k: smoke_tracks)
    (tmp_path / "sim").mkdir()
    assert cli.main(["simulate", "--out", str(tmp_path / "sim"), "--config", SMOKE]) == 2
    assert _errors(capsys) == [f"error: {tmp_path / 'sim'}: cannot write (it is a folder)"]
    assert _listing(tmp_path) == ["sim"]
    assert cli.main(["simulate", "--out", str(tmp_path / "s.csv"), "--config", SMOKE]) == 0
    assert json.loads((tmp_path / "s.kinds.json").read_text()) == smoke_tracks[1]


def test_shard_out_errors(tmp_path, raw_csv, monkeypatch, capsys):
    out = tmp_path / "shards"
    out.write_text("mine")
    assert cli.main(["shard", "--input", str(raw_csv), "--out", str(out), "--config", SMOKE, "--workers", "1"]) == 2
    assert _errors(capsys) == [f"error: {out}: cannot write (it is a file, not a folder)"]
    assert out.read_text() == "mine"
    out.unlink()
    real = np.save
    calls = []

    def save(path, *a, **k):
        calls.append(path)
        if len(calls) > 20:
            raise ENOSPC
        return real(path, *a, **k)

    monkeypatch.setattr(np, "save", save)
    assert cli.main(["shard", "--input", str(raw_csv), "--out", str(out), "--config", SMOKE, "--workers", "1"]) == 2
    assert _errors(capsys) == [f"error: {out}: cannot write (No space left on device)"]
    assert list(out.iterdir()) == []  # no split, no temporary folder (the empty folder stays, as it always has)


def test_horizons_out_that_is_a_file(tmp_path):
    from eval import horizons

    (tmp_path / "h").write_text("mine")
    with pytest.raises(OutputError, match=r"h: cannot write \(it is a file, not a folder\)"):
        horizons.write([], tmp_path / "h")
    with output_folder(tmp_path / "new") as tmp:
        (tmp / "a.md").write_text("a")
    assert _listing(tmp_path) == ["h", "new", "new/a.md"]


def test_main_job_work_dir_that_is_a_file(tmp_path, capsys, monkeypatch, smoke_tracks):
    """python train.py --workdir FILE: one line naming the output and the cause, exit 2."""
    import importlib.util

    monkeypatch.setattr("data_prep.simulate.simulate", lambda *a, **k: smoke_tracks)
    spec = importlib.util.spec_from_file_location("_ctxjax_train_launcher", ROOT / "train.py")
    main_script = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(main_script)
    work = tmp_path / "work"
    work.write_text("mine")
    assert main_script.main(["--config", SMOKE, "--workdir", str(work), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {work / 'data' / 'raw_tracks.csv'}: cannot write ({work} is a file, not a folder)\n"
    assert _listing(tmp_path) == ["work"] and work.read_text() == "mine"


def test_prepared_data_half_rewritten_is_never_reused(tmp_path, smoke_cfg, smoke_tracks, monkeypatch):
    """The main job drops data/prep_key.json before it rewrites data/: a run killed meanwhile prepares again."""
    from eval import pipeline

    monkeypatch.setattr("data_prep.simulate.simulate", lambda *a, **k: smoke_tracks)
    data = tmp_path / "data"
    data.mkdir()
    (data / "prep_key.json").write_text("an older config")

    def killed(*a, **k):
        raise KeyboardInterrupt

    monkeypatch.setattr(pipeline.prep, "write_prepared", killed)
    with pytest.raises(KeyboardInterrupt):
        pipeline.load_data(smoke_cfg, tmp_path, log=lambda m: None)
    assert not (data / "prep_key.json").exists()


# ---------------------------------------------------------------- the eval commands: one line, nothing partial


def _half_written_then_full(path):
    Path(path).write_text("half")
    raise ENOSPC


def test_horizons_command_out_that_cannot_be_written(tmp_path, monkeypatch, capsys):
    from eval import horizons

    monkeypatch.setattr(horizons, "evaluate_all", lambda *a, **k: [])
    (tmp_path / "h").write_text("mine")
    assert horizons.main(["wd", "--out", str(tmp_path / "h"), "--no-progress"]) == 2
    assert _errors(capsys) == [f"error: {tmp_path / 'h'}: cannot write (it is a file, not a folder)"]
    assert _listing(tmp_path) == ["h"]
    monkeypatch.setattr(horizons, "figure", lambda results, path: _half_written_then_full(path))
    monkeypatch.setattr(horizons, "markdown", lambda results: "md")
    assert horizons.main(["wd", "--out", str(tmp_path / "new" / "h"), "--no-progress"]) == 2
    assert _errors(capsys) == [f"error: {tmp_path / 'new' / 'h'}: cannot write (No space left on device)"]
    assert _listing(tmp_path) == ["h"]  # no horizons.md beside a missing figure, no temporary folder


def test_report_command_out_that_cannot_be_written(tmp_path, monkeypatch, capsys):
    from eval import report

    monkeypatch.setattr(report, "run_all", lambda *a, **k: ["a result"])
    (tmp_path / "r").write_text("mine")
    assert report.main(["wd", "--out", str(tmp_path / "r"), "--no-progress"]) == 2
    assert _errors(capsys) == [f"error: {tmp_path / 'r'}: cannot write (it is a file, not a folder)"]

    def half(results, out):  # the CSVs and a figure written, then the disk is full
        (out / "metrics.csv").write_text("x")
        _half_written_then_full(out / "horizon.png")

    monkeypatch.setattr(report, "_write_report", half)
    old = tmp_path / "wd" / "report"
    old.mkdir(parents=True)
    (old / "report.md").write_text("the previous report")
    assert report.main([str(tmp_path / "wd"), "--no-progress"]) == 2
    assert _errors(capsys) == [f"error: {old}: cannot write (No space left on device)"]
    assert _listing(tmp_path) == ["r", "wd", "wd/report", "wd/report/report.md"]  # the previous report as it was
    assert (old / "report.md").read_text() == "the previous report"


def test_robustness_command_out_that_cannot_be_written(tmp_path, monkeypatch, capsys):
    import types

    from eval import robustness

    monkeypatch.setattr(robustness, "load_scenes", lambda *a, **k: [types.SimpleNamespace(dataset="thor", name="s")])
    monkeypatch.setattr(robustness, "evaluate_scene", lambda *a, **k: [
        {"dataset": "thor", "scene": "s", "level": "clean", "method": "m", "ADE": 1.0, "FDE": 2.0}])
    monkeypatch.setattr(robustness, "markdown", lambda *a, **k: "md")
    monkeypatch.setattr(robustness, "plot", lambda df, path: _half_written_then_full(path))
    (tmp_path / "data").mkdir()
    args = ["--data", str(tmp_path / "data"), "--datasets", "thor", "--no-progress", "--out"]
    assert robustness.main(args + [str(tmp_path / "new" / "out")]) == 2
    assert _errors(capsys) == [f"error: {tmp_path / 'new' / 'out'}: cannot write (No space left on device)"]
    assert _listing(tmp_path) == ["data"]  # no robustness.csv without its figure
    (tmp_path / "out").write_text("mine")
    assert robustness.main(args + [str(tmp_path / "out")]) == 2
    assert _errors(capsys) == [f"error: {tmp_path / 'out'}: cannot write (it is a file, not a folder)"]


def test_benchmark_command_errors_are_one_line(tmp_path, monkeypatch, capsys):
    import pandas as pd

    from eval import pipeline
    from ctxjax.train import NonFiniteLossError
    from eval import benchmark

    (tmp_path / "eth_ucy").mkdir()
    args = ["--data", str(tmp_path / "eth_ucy"), "--workdir", str(tmp_path / "wd"), "--folds", "eth",
            "--config", SMOKE, "--no-progress", "--jobs", "1"]  # in this process: pipeline.run is replaced below

    def nan_loss(*a, **k):
        raise NonFiniteLossError("context model: the training loss became NaN at step 3")

    monkeypatch.setattr(pipeline, "run", nan_loss)
    assert benchmark.main(args) == 2
    assert _errors(capsys) == ["error: context model: the training loss became NaN at step 3"]

    def full(*a, **k):
        raise OutputError(f"{tmp_path / 'wd' / 'eth' / 'data'}: cannot write (No space left on device)")

    monkeypatch.setattr(pipeline, "run", full)
    assert benchmark.main(args) == 2
    assert _errors(capsys) == [f"error: {tmp_path / 'wd' / 'eth' / 'data'}: cannot write (No space left on device)"]
    # the tables: both or neither
    monkeypatch.setattr(pipeline, "run", lambda *a, **k: {})
    monkeypatch.setattr("data_prep.prepare.load_prepared", lambda d: {"test": ({"label": np.zeros(3)}, {})})
    monkeypatch.setattr(benchmark, "fold_rows", lambda res, test: {})
    monkeypatch.setattr(benchmark, "table", lambda per_fold, counts: pd.DataFrame({"model": ["cv"], "eth": ["1/2"]}))
    (tmp_path / "wd" / "benchmark.md").mkdir(parents=True)
    assert benchmark.main(args) == 2
    assert _errors(capsys) == [f"error: {tmp_path / 'wd' / 'benchmark.md'}: cannot write (it is a folder)"]
    assert _listing(tmp_path / "wd") == ["benchmark.md"]


def test_results_table_both_files_or_neither(tmp_path):
    import pandas as pd

    from eval.tables import write_table

    df = pd.DataFrame({"model": ["cv"], "ADE": [0.5]})
    (tmp_path / "results.md").mkdir()
    with pytest.raises(OutputError, match=r"results.md: cannot write \(it is a folder\)"):
        write_table(df, tmp_path / "results")
    assert _listing(tmp_path) == ["results.md"]
    (tmp_path / "results.md").rmdir()
    csv, md = write_table(df, tmp_path / "e" / "results")
    assert pd.read_csv(csv).equals(df) and "| cv | 0.500 |" in md.read_text()
