"""Raw input of any format through the command line and the pipeline's loader."""
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from configs.schema import ConfigError, DataConfig
from data_prep import tensors
from data_prep.load import prepare_raw
from data_prep.tracks import TrackFileError

ROOT = Path(__file__).resolve().parents[1]
SHARED = Path(os.environ.get("CTXJAX_SHARED_DATA", ROOT.parent / "shared" / "data"))


def _thor_file(path: Path, n_people=6, n_samples=40):
    """THÖR CLiFF-LHMP rows (time, id, x, y, v, angle), 2.5 Hz per person with per-person phase."""
    rows = []
    for p in range(n_people):
        phase = 0.07 * p
        for k in range(n_samples):
            t = phase + 0.4 * k
            rows.append(f"{t:.3f},{1000 + p},{0.5 * p + 0.3 * t:.4f},{0.2 * p - 0.1 * t:.4f},0.3,0.1")
    path.write_text("\n".join(rows) + "\n")
    return path


def _run(*args):
    return subprocess.run([sys.executable, "-m", "data_prep", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120)


def test_format_command_converts_resamples_and_writes_splits(tmp_path):
    src = _thor_file(tmp_path / "run.csv")
    out = tmp_path / "prep"
    r = _run("thor", "--input", str(src), "--out", str(out), "--t-obs", "4", "--t-pred", "3")
    assert r.returncode == 0, r.stderr
    assert "train:" in r.stdout and "rate 2.5 Hz, windows 4+3 steps" in r.stdout
    for split in ("train", "val", "test"):
        arrays, meta = tensors.load(out / f"{split}.npz")
        assert meta["t_obs"] == 4 and meta["split_by"] == "time" and meta["rate_hz"] == 2.5
        assert arrays["label"].shape[0] > 0
    # resampled onto the common grid: people with different phases are now synchronised
    arrays, _ = tensors.load(out / "train.npz")
    np.testing.assert_allclose(arrays["t_last"] * 2.5, np.round(arrays["t_last"] * 2.5), atol=1e-9)
    # person 1000 moves (0.3, -0.1) m/s: 0.12, -0.04 m per step, whatever the phase
    w = np.flatnonzero(arrays["agent_id"] == 1000)[0]
    np.testing.assert_allclose(np.diff(arrays["obs_xy"][w], axis=0), [[0.12, -0.04]] * 3, atol=1e-5)


def test_format_command_bad_input_one_line_and_nothing_written(tmp_path):
    src = tmp_path / "bad.csv"
    src.write_text("0.0,1,0.0,0.0,0.3\n")  # five columns
    out = tmp_path / "prep"
    r = _run("thor", "--input", str(src), "--out", str(out))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith(f"error: {src}:1:") and "expected 6 columns" in lines[0]
    assert not out.exists()


def test_format_help_lists_its_options():
    r = _run("eth_ucy", "--help")
    assert r.returncode == 0 and "--fold" in r.stdout and "--test-windows" in r.stdout and "--rate-hz" in r.stdout


def test_eth_fold_with_standard_test_windows():
    root = SHARED / "eth_ucy"
    if not root.is_dir():
        pytest.skip(f"shared ETH/UCY data not found at {root}")
    cfg = DataConfig(source="eth_ucy", path=str(root), options={"fold": "eth"}, test_windows="standard")
    splits = prepare_raw(cfg, log=lambda m: None)
    assert splits["test"][0]["label"].shape[0] == 181
    assert splits["test"][1]["window_mode"] == "standard"
    assert splits["train"][1]["split_by"] == "given" and splits["train"][0]["label"].shape[0] > 10000
    assert "biwi_eth" not in splits["train"][1]["scenes"]


def test_standard_windows_need_the_leave_one_out_root(tmp_path):
    src = _thor_file(tmp_path / "run.csv")
    with pytest.raises(ConfigError, match=r"^config data.test_windows must be 'train' unless data.source is 'eth_ucy' "
                                          r"with an options fold \(the leave-one-out layout\), got 'standard'$"):
        prepare_raw(DataConfig(source="thor", path=str(src), test_windows="standard"))
    with pytest.raises(TrackFileError, match=r"run.csv: not a folder; data.test_windows 'standard' reads the ETH/UCY"):
        prepare_raw(DataConfig(source="eth_ucy", path=str(src), options={"fold": "eth"}, test_windows="standard"))
