"""The main job end to end on the smoke config (table, agreement table, exports, resume), and eval.report on its
work dir: tables, CSVs, figures, refusals. One file, so that the smoke main job runs once per test run."""
from __future__ import annotations

import re
import shutil

import numpy as np
import pandas as pd
import pytest

from data_prep import tensors
from eval import baselines, names, report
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


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def workdir(smoke_job):
    """The smoke main job's work dir (tests/conftest.py; read only)."""
    return smoke_job[0]


@pytest.fixture(scope="module")
def rendered(workdir, tmp_path_factory):
    out = tmp_path_factory.mktemp("report")
    assert report.main([str(workdir), "--out", str(out)]) == 0
    return out


def _copy(workdir, dest):
    """The parts of a work dir the report reads (no checkpoints)."""
    shutil.copytree(workdir, dest, ignore=shutil.ignore_patterns("models", "raw_tracks.csv"))
    return dest


def _cell(text: str):
    text = text.strip().replace("**", "")
    if text == "–":
        return np.nan
    try:
        return float(text)
    except ValueError:
        return text


def md_tables(md: str) -> list:
    """[(csv link, header, rows)] of every markdown table, with the CSV linked in the paragraph before it."""
    lines = md.splitlines()
    out, i = [], 0
    while i < len(lines):
        if lines[i].startswith("|"):
            j = i
            while j < len(lines) and lines[j].startswith("|"):
                j += 1
            block = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in lines[i:j]]
            before = [ln for ln in lines[:i] if ln.strip()][-1]
            links = re.findall(r"\(([^()]+\.csv)\)", before)
            out.append((links[-1] if links else None, block[0], [[_cell(c) for c in r] for r in block[2:]]))
            i = j
        else:
            i += 1
    return out


def _agree(md_rows, csv: pd.DataFrame):
    assert len(md_rows) == len(csv)
    for md_row, (_, csv_row) in zip(md_rows, csv.iterrows()):
        for m, c in zip(md_row, csv_row.tolist()):
            if isinstance(m, str):
                assert m == str(c)
            elif np.isnan(m):
                assert pd.isna(c)
            else:
                assert abs(m - float(c)) <= 5e-4 + 1e-9, (m, c)


def test_report_contents(rendered, workdir):
    md = (rendered / "report.md").read_text()
    first = md.split("\n\n", 1)[0]
    assert first.startswith("**smoke, test split**") and "ADE" in first and "FDE" in first
    assert "constant velocity (last step)" in first and "\n" not in first.strip()

    arrays, _ = tensors.load(workdir / "data" / "test.npz")
    n_lab = int((arrays["label"] >= 0).sum())
    n_kind = int((arrays["kind"] >= 0).sum())
    n_kind_lab = int(((arrays["kind"] >= 0) & (arrays["label"] >= 0)).sum())
    tables = {link: (header, rows) for link, header, rows in md_tables(md)}
    assert set(tables) == {"metrics.csv", "horizon.csv", "context_confusion.csv", "label_vs_kind.csv",
                           "head_vs_kind.csv"}
    for link, (header, rows) in tables.items():
        csv_path = rendered / link
        assert csv_path.is_file()
        if link in ("metrics.csv", "horizon.csv"):
            csv = pd.read_csv(csv_path)
            assert [r[0] for r in rows] == list(names.REPORT_MODELS) == csv["model"].tolist()
            assert header == list(csv.columns)
        else:
            csv = pd.read_csv(csv_path, index_col=0)
            assert csv.shape == (3, 3) and len(rows) == 3 and len(header) == 4
            assert list(csv.columns) == ["chaotic", "mixed", "structured"] == header[1:]
            csv = csv.reset_index()
            total = {"context_confusion.csv": n_lab, "label_vs_kind.csv": n_kind_lab, "head_vs_kind.csv": n_kind}[link]
            assert int(csv.iloc[:, 1:].to_numpy().sum()) == total
        _agree(rows, csv)
    assert len(tables["horizon.csv"][0]) == 1 + arrays["fut_xy"].shape[1]
    assert tables["horizon.csv"][0][1] == "0.4 s"

    # the trajectory metrics equal the main job's table (numpy runtime vs JAX)
    mine = pd.read_csv(rendered / "metrics.csv").set_index("model")
    job = pd.read_csv(workdir / "eval" / "results.csv").set_index("model")
    for name, job_name in ((names.CV_LAST, "constant velocity"), (names.CTX, "context-based"), (names.FREE, "context-free")):
        for col, job_col in (("ADE [m]", "ADE"), ("FDE [m]", "FDE"), ("miss rate", "miss_rate"), ("IoU", "IoU")):
            assert mine.loc[name, col] == pytest.approx(job.loc[job_name, job_col], abs=1e-4)
    assert mine.loc[names.CTX, "context acc."] == pytest.approx(job.loc["context-based", "ctx_acc"], abs=1e-9)

    pictures = re.findall(r"!\[[^\]]*\]\(([^()]+)\)", md)
    assert sorted(pictures) == ["confusion.png", "horizon.png", "trajectories.png"]
    for pic in pictures:
        data = (rendered / pic).read_bytes()
        assert data[:8] == PNG_MAGIC and len(data) > 10_000


def test_masked_baselines_use_valid_steps():
    rng = np.random.default_rng(0)
    t_obs, t_pred = 8, 12
    full = rng.normal(size=(5, t_obs, 2))
    mask = np.ones((5, t_obs), bool)
    np.testing.assert_allclose(report.cv_mean_masked(full, mask, t_pred), baselines.cv_mean(full, t_pred))
    np.testing.assert_allclose(report.ls_line_masked(full, mask, t_pred), baselines.ls_line(full, t_pred))
    # walking at v from an arbitrary start, history padded (zeros) at the front: both continue the line exactly
    v, p0 = np.array([0.5, -0.2]), np.array([3.0, 4.0])
    line = p0 + np.arange(t_obs)[:, None] * v
    obs = np.repeat(line[None], 3, axis=0)
    mask = np.zeros((3, t_obs), bool)
    for i, n_valid in enumerate((2, 4, 7)):
        mask[i, -n_valid:] = True
        obs[i, :-n_valid] = 0.0
    truth = line[-1] + np.arange(1, t_pred + 1)[:, None] * v
    for f in (report.cv_mean_masked, report.ls_line_masked):
        np.testing.assert_allclose(f(obs, mask, t_pred), np.repeat(truth[None], 3, axis=0), atol=1e-9)
    # one valid step: standing still
    one = np.zeros((1, t_obs), bool)
    one[0, -1] = True
    for f in (report.cv_mean_masked, report.ls_line_masked):
        np.testing.assert_allclose(f(obs[:1], one, t_pred), np.repeat(obs[:1, -1:], t_pred, axis=1))


@pytest.mark.parametrize("missing", ["export/free.npz", "export/context.npz", "data/test.npz"])
def test_refuses_missing_file(workdir, tmp_path, capsys, missing):
    wd = _copy(workdir, tmp_path / "wd")
    (wd / missing).unlink()
    capsys.readouterr()
    assert report.main([str(wd), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and str(wd / missing) in err
    assert not (wd / "report").exists()
    # with several work dirs, nothing is written for the good one either
    out = tmp_path / "out"
    assert report.main([str(workdir), str(wd), "--out", str(out), "--no-progress"]) == 2
    assert not out.exists()


def test_several_workdirs(workdir, tmp_path):
    other = _copy(workdir, tmp_path / "second")
    with pytest.raises(SystemExit) as e:
        report.main([str(workdir), str(other)])
    assert e.value.code == 2
    out = tmp_path / "out"
    assert report.main([str(workdir), str(other), "--out", str(out), "--no-progress"]) == 0
    md = (out / "report.md").read_text()
    assert md.startswith("**2 work dirs (smoke, second), test split")
    tables = {link: (header, rows) for link, header, rows in md_tables(md)}
    for key in ("combined_ade.csv", "combined_fde.csv"):
        header, rows = tables[key]
        csv = pd.read_csv(out / key)
        assert header == list(csv.columns) == ["model", "smoke", "second", "mean"]
        assert [r[0] for r in rows] == list(names.REPORT_MODELS)
        _agree(rows, csv)
        np.testing.assert_allclose(csv["smoke"], csv["second"])  # the same models on the same data
    for name in ("smoke", "second"):
        assert f"{name}/metrics.csv" in tables and (out / name / "trajectories.png").is_file()
    for pic in re.findall(r"!\[[^\]]*\]\(([^()]+)\)", md):
        assert (out / pic).read_bytes()[:8] == PNG_MAGIC
