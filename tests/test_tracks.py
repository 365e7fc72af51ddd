"""Raw-track input: bad files get a one-line error naming the file and the problem; nothing half-written."""
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from data_prep.tracks import TrackFileError, read_tracks_csv, validate_tracks

ROOT = Path(__file__).resolve().parents[1]
GOOD = "scene,t,id,x,y\ns,0.0,1,0.0,0.0\ns,0.4,1,0.5,0.0\n"


def _write(tmp_path, text, name="tracks.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


@pytest.mark.parametrize(
    "text, problem",
    [
        ("scene,t,id,x\ns,0.0,1,0.0\n", r"missing columns \['y'\]"),
        ("scene,t,id,x,y\ns,0.0,1,nan,0.0\n", r"non-finite or non-numeric values in column 'x'"),
        ("scene,t,id,x,y\ns,0.0,1,0.0,abc\n", r"non-finite or non-numeric values in column 'y'"),
        ("scene,t,id,x,y\ns,0.0,1,0.0,0.0\ns,0.0,1,1.0,0.0\n", r"2 rows share a \(scene, t, id\)"),
        ("scene,t,id,x,y\n", r"no rows"),
        ("", r"empty file"),
        ("scene,t,id,x,y\ns,0.0,1.5,0.0,0.0\n", r"column 'id' must hold integers"),
    ],
)
def test_bad_files_are_rejected_with_file_and_problem(tmp_path, text, problem):
    p = _write(tmp_path, text)
    with pytest.raises(TrackFileError, match=problem) as e:
        read_tracks_csv(p)
    assert str(e.value).startswith(str(p))
    assert "\n" not in str(e.value)


def test_good_file_is_typed_and_sorted(tmp_path):
    p = _write(tmp_path, "scene,t,id,x,y,extra\nb,0.4,2,1,1,z\na,0.4,1,0.5,0,z\na,0.0,1,0,0,z\n")
    df = read_tracks_csv(p)
    assert list(df.columns) == ["scene", "t", "id", "x", "y"]
    assert df["scene"].tolist() == ["a", "a", "b"] and df["t"].tolist() == [0.0, 0.4, 0.4]
    assert df["id"].dtype == "int64"


def test_validate_names_source():
    with pytest.raises(TrackFileError, match="^robot-log: missing columns"):
        validate_tracks(pd.DataFrame({"t": [0.0]}), "robot-log")


def _run(*args):
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, cwd=ROOT, timeout=120)


@pytest.mark.parametrize("text", ["scene,t,id,x\ns,0,1,0\n", "scene,t,id,x,y\ns,0,1,nan,0\n",
                                  "scene,t,id,x,y\ns,0,1,0,0\ns,0,1,0,0\n", "scene,t,id,x,y\n"])
def test_prepare_cli_one_line_error_and_nothing_written(tmp_path, text):
    p = _write(tmp_path, text)
    out = tmp_path / "out"
    r = _run("-m", "data_prep", "prepare", "--input", str(p), "--out", str(out))
    assert r.returncode == 2
    assert "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {p}:")
    assert not out.exists()


def test_train_cli_one_line_error_on_bad_tracks(tmp_path):
    p = _write(tmp_path, "scene,t,id,x,y\ns,0,1,nan,0\n")
    cfg = tmp_path / "cfg.py"
    cfg.write_text(
        "import dataclasses\nfrom configs.schema import Config, DataConfig\n"
        f"def get_config():\n    return Config(data=DataConfig(source='tracks_csv', path={str(p)!r}))\n"
    )
    work = tmp_path / "work"
    r = _run("train.py", "--config", str(cfg), "--workdir", str(work), "--no-progress")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    want = f"error: {p}: 1 non-finite or non-numeric values in column 'x' (first at data row 1: 'nan')"
    assert r.stderr.strip().splitlines() == [want]
    assert not (work / "data").exists()


def test_help_is_truthful():
    r = _run("-m", "data_prep", "prepare", "--help")
    assert r.returncode == 0 and "--input" in r.stdout and "--out" in r.stdout
    r = _run("train.py", "--help")
    assert r.returncode == 0 and "--config" in r.stdout and "--workdir" in r.stdout
