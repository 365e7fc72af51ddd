"""python -m eval.calibration: the table equals eval/uncertainty.py on the same windows, per class too; all or nothing."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from eval import calibration
from eval import uncertainty as unc


def _windows(n, seed):
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 1, 2)) * 0.5
    obs = np.cumsum(np.repeat(v, 4, axis=1), axis=1) + rng.normal(size=(n, 4, 2)) * 0.02
    fut = obs[:, -1:] + np.arange(1, 4)[None, :, None] * v + rng.normal(size=(n, 3, 2)) * 0.1
    return {"obs_xy": obs.astype(np.float32), "obs_mask": np.ones((n, 4), bool), "fut_xy": fut.astype(np.float32),
            "fut_mask": np.ones((n, 3), bool), "label": rng.integers(0, 2, n)}  # no "structured" window


class _Scene:
    dataset, name = "ethucy", "eth"

    def __init__(self):
        self.train, self.test = _windows(400, 0), _windows(120, 1)
        self.test["fut_mask"][:10, -1] = False

    def test_fn(self, perturbation_of):
        assert perturbation_of(0) is None  # clean windows
        return self.test


def test_command_table_equals_the_metrics(tmp_path, monkeypatch, capsys):
    scene = _Scene()
    monkeypatch.setattr("eval.robustness.load_scenes", lambda d, root: [scene])
    out = tmp_path / "cal"
    assert calibration.main(["--data", str(tmp_path), "--out", str(out), "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["calibration.csv", "calibration.md", "reliability.png"]
    df = pd.read_csv(out / "calibration.csv")
    assert df["context"].tolist() == ["all", "chaotic", "mixed"]  # classes without windows are left out
    assert df["windows"].tolist() == [120, int((scene.test["label"] == 0).sum()), int((scene.test["label"] == 1).sum())]
    tr, te = scene.train, scene.test
    w, mu, cv = unc.cv_gaussian(te["obs_xy"], te["obs_mask"],
                                unc.fit_cv_gaussian(tr["obs_xy"], tr["obs_mask"], tr["fut_xy"], tr["fut_mask"]))
    s, c = unc.nll(w, mu, cv, te["fut_xy"], te["fut_mask"])
    cov = unc.coverage(w, mu, cv, te["fut_xy"], te["fut_mask"], levels=(0.5, 0.9))
    row = df.iloc[0]
    assert row["NLL"] == pytest.approx(s / c) and c == 120 * 3 - 10
    assert row["cover@0.9"] == pytest.approx(cov["covered"][1].sum() / c)
    assert row["cover@0.5 step 3"] == pytest.approx(cov["covered"][0][2] / 110)
    assert row["area@0.9"] == pytest.approx(cov["area"][1].sum() / c)
    assert row["diagram@0.9"] == row["cover@0.9"]
    assert 0.8 < row["cover@0.9"] < 0.97  # fitted on windows drawn like the test ones
    md = (out / "calibration.md").read_text()
    assert f"| ethucy | eth | {calibration.CV_GAUSSIAN} | all | 120 |" in md and "nan" not in md
    assert "wrote" in capsys.readouterr().out


def test_command_errors_are_one_line_and_write_nothing(tmp_path, monkeypatch, capsys):
    assert calibration.main(["--data", str(tmp_path), "--datasets", "atc", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip() == "error: --datasets: unknown ['atc'] (one of ethucy, magni, thor)"
    assert calibration.main(["--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'none'}: data folder not found"
    monkeypatch.setattr("eval.robustness.load_scenes", lambda d, root: [_Scene()])
    (tmp_path / "file").write_text("mine")
    assert calibration.main(["--data", str(tmp_path), "--out", str(tmp_path / "file"), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'file'}: cannot write (it is a file, not a folder)"
    assert (tmp_path / "file").read_text() == "mine" and not (tmp_path / "o").exists()
