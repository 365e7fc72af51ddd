"""The main job end to end on the smoke config: table, agreement table, exports, resume."""
import shutil

import numpy as np
import pandas as pd

from eval.pipeline import run
from export.robot import runtime


def test_main_job_smoke(tmp_path, smoke_cfg, smoke_job):
    wd, res, logs = smoke_job  # run(smoke_cfg, wd, ...) once per session (tests/conftest.py)
    assert logs and not any(line.startswith("data: reusing") for line in logs)  # it simulated and prepared
    table = res["table"]
    assert table["model"].tolist() == ["constant velocity", "context-based", "context-free"]
    assert table[["ADE", "FDE", "MaxDist", "IoU", "miss_rate"]].notna().all().all()
    assert (table["FDE"] >= table["ADE"] - 1e-9).all()  # errors grow with the horizon here
    assert np.isnan(table.loc[0, "ctx_acc"]) and 0 <= table.loc[1, "ctx_acc"] <= 1
    csv = pd.read_csv(wd / "eval" / "results.csv")
    assert csv["model"].tolist() == table["model"].tolist()
    assert (wd / "eval" / "results.md").read_text().startswith("| model | ADE | FDE |")
    agree = res["agreement"]
    assert agree.shape == (3, 3) and agree.to_numpy().sum() == table.loc[0, "windows"]
    for kind in ("context", "free"):
        m = runtime.Model.load(res["exports"][kind])
        assert m.kind == kind and m.t_pred == smoke_cfg.data.t_pred
    assert (wd / "config.json").exists() and (wd / "models" / "context" / "metrics.jsonl").exists()

    # a second run (in a copy of the work dir) reuses the prepared data and the finished checkpoints and gives
    # the same table
    shutil.copytree(wd, tmp_path / "wd")
    logs2 = []
    res2 = run(smoke_cfg, tmp_path / "wd", progress=False, log=logs2.append)
    assert any(line.startswith("data: reusing") for line in logs2)
    pd.testing.assert_frame_equal(res2["table"], table)
