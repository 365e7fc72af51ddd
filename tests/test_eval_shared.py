"""The shared pieces of eval/: the table writer (eval.tables), the work-dir layout (eval.workdir), batched
prediction (eval.rollout.predict), and the benchmark's AVG cell."""
from __future__ import annotations

import dataclasses
import json

import numpy as np
import pandas as pd
import pytest

from eval import rollout, tables
from eval import workdir as layout


def _read_md(text: str) -> list:
    """The cells of a markdown table, header first (separator row dropped)."""
    rows = [[c.strip() for c in ln.strip().strip("|").split("|")] for ln in text.strip().splitlines()]
    assert set(text.strip().splitlines()[1]) <= set("|-")
    return [rows[0], *rows[2:]]


def test_table_written_and_read_back(tmp_path):
    df = pd.DataFrame({"model": ["constant velocity", "context-based"], "ADE": [0.5234, 0.4], "windows": [12, 7],
                       "ok": [True, False]})
    csv, md = tables.write_table(df, tmp_path / "out" / "results")
    assert (csv.name, md.name) == ("results.csv", "results.md")
    pd.testing.assert_frame_equal(pd.read_csv(csv), df)
    text = md.read_text()
    assert text == ("| model | ADE | windows | ok |\n|---|---|---|---|\n| constant velocity | 0.523 | 12 | True |\n"
                    "| context-based | 0.400 | 7 | False |\n")
    cells = _read_md(text)
    assert cells[0] == list(df.columns)
    assert [float(r[1]) for r in cells[1:]] == [0.523, 0.4] and [int(r[2]) for r in cells[1:]] == [12, 7]
    # an index, and a lead paragraph before the table
    _, md = tables.write_table(df.set_index("model"), tmp_path / "ti", index=True, lead="Lead.\n\n")
    assert md.read_text().startswith("Lead.\n\n| model | ADE |")
    assert pd.read_csv(tmp_path / "ti.csv", index_col=0).index.tolist() == df["model"].tolist()


def test_markdown_non_finite_and_bold():
    df = pd.DataFrame({"model": ["a", "b", "c"], "ADE": [0.31, np.nan, 0.2], "IoU": [0.5, 0.7, np.inf]})
    assert tables.markdown(df).splitlines()[3] == "| b | nan | 0.700 |"  # eval.evaluate's old writer: as Python prints
    text = tables.markdown(df, nonfinite="–", bold={"ADE": "min", "IoU": "max"})
    assert _read_md(text)[1:] == [["a", "0.310", "0.500"], ["b", "–", "0.700"], ["c", "**0.200**", "–"]]
    # a tie in the shown digits is bold in every tied row; a column with one number has no best
    tie = pd.DataFrame({"m": ["x", "y"], "v": [0.1001, 0.1004], "w": [1.0, np.nan]})
    assert _read_md(tables.markdown(tie, bold={"v": "min", "w": "min"}))[1:] == [["x", "**0.100**", "1.000"],
                                                                                  ["y", "**0.100**", "nan"]]
    assert tables.markdown_rows(["a", "b"], [[1, "x"]]) == "| a | b |\n|---|---|\n| 1 | x |"


def _workdir(tmp_path, split="test"):
    wd = tmp_path / "job"
    (wd / "export").mkdir(parents=True)
    (wd / "data").mkdir()
    (wd / "config.json").write_text(json.dumps({"data": {"source": "sim"}}))
    for kind in ("context", "free"):
        (wd / "export" / f"{kind}.npz").write_bytes(b"x")
    if split:
        (wd / "data" / f"{split}.npz").write_bytes(b"x")
    return wd


def test_hand_made_workdir_is_found(tmp_path):
    wd = _workdir(tmp_path)
    assert layout.locate(wd) == {"config": wd / "config.json", "free": wd / "export" / "free.npz",
                                 "context": wd / "export" / "context.npz"}
    files = layout.locate(wd, "test")
    assert files["data"] == wd / "data" / "test.npz" and list(files) == ["config", "data", "free", "context"]
    assert layout.split_path(wd, "val") == wd / "data" / "val.npz"
    assert layout.model_dir(wd, "free") == wd / "models" / "free" and layout.eval_dir(wd) == wd / "eval"
    # prepared data read in place: the split is found under data.path
    prepared = tmp_path / "prepared"
    prepared.mkdir()
    (prepared / "val.npz").write_bytes(b"x")
    (wd / "config.json").write_text(json.dumps({"data": {"source": "prepared", "path": str(prepared)}}))
    assert layout.locate(wd, "val")["data"] == prepared / "val.npz"


@pytest.mark.parametrize("missing", ["", "config.json", "data/test.npz", "export/free.npz", "export/context.npz"])
def test_workdir_refusals_name_the_missing_file(tmp_path, missing):
    wd = _workdir(tmp_path)
    if missing:
        (wd / missing).unlink()
    else:
        wd = tmp_path / "nowhere"
    with pytest.raises(layout.WorkdirError) as e:
        layout.locate(wd, "test")
    assert str(wd / missing if missing else wd) in str(e.value) and "\n" not in str(e.value)


def test_prep_key_reader(tmp_path, smoke_cfg):
    wd = _workdir(tmp_path)
    assert layout.read_prep_key(wd) is None and not layout.simulated_by(wd, smoke_cfg.sim)
    layout.prep_key_path(wd).write_text(layout.data_key(smoke_cfg))
    key = layout.read_prep_key(wd)
    assert key["data"]["t_obs"] == smoke_cfg.data.t_obs and "sim" in key
    assert not layout.simulated_by(wd, smoke_cfg.sim)  # no raw_tracks.csv / kinds.json yet
    layout.raw_tracks_path(wd).write_text("t,id,x,y\n")
    layout.kinds_path(wd).write_text("{}")
    assert layout.simulated_by(wd, smoke_cfg.sim)
    assert not layout.simulated_by(wd, dataclasses.replace(smoke_cfg.sim, n_scenes=smoke_cfg.sim.n_scenes + 1))
    layout.prep_key_path(wd).write_text("{cut short")
    assert layout.read_prep_key(wd) is None


def test_workdir_names():
    assert layout.names(["runs/a", "runs/b"]) == ["a", "b"]
    assert layout.names(["x/eth", "y/eth"]) == ["x_eth", "y_eth"]
    assert layout.names(["x/eth", "x/eth"]) == ["x_eth", "x_eth_2"]


class _Model:
    """predict_windows of a stand-in model: the present position repeated, logits = window index."""

    t_pred = 3

    def __init__(self):
        self.calls = []

    def predict_windows(self, w):
        assert sorted(w) == sorted(rollout.WINDOW_KEYS)
        self.calls.append(w["obs_xy"].shape[0])
        pred = np.repeat(w["obs_xy"][:, -1:], self.t_pred, axis=1)
        return pred, np.repeat(w["obs_xy"][:, -1, :1], 3, axis=1)


def test_predict_in_batches(monkeypatch):
    monkeypatch.setattr(rollout, "BATCH", 4)
    n = 10
    w = {k: np.zeros((n, 2)) for k in rollout.WINDOW_KEYS}
    w["obs_xy"] = np.arange(n * 2 * 2, dtype=np.float64).reshape(n, 2, 2)
    w["label"] = np.zeros(n)  # other keys are not passed on
    model = _Model()

    class Bar:
        done = 0

        def update(self, k):
            Bar.done += k

    pred, logits = rollout.predict(model, w, Bar())
    assert model.calls == [4, 4, 2] and Bar.done == n
    np.testing.assert_array_equal(pred, np.repeat(w["obs_xy"][:, -1:], 3, axis=1))
    np.testing.assert_array_equal(logits[:, 0], w["obs_xy"][:, -1, 0])
    empty = {k: v[:0] for k, v in w.items()}
    pred, logits = rollout.predict(model, empty)
    assert pred.shape == (0, 3, 2) and logits.shape == (0, 3) and model.calls == [4, 4, 2]


def test_benchmark_avg_is_empty_unless_every_fold_ran():
    from eval import benchmark

    rows = {"constant velocity": (1.0, 2.0), "context-based": (0.5, 1.0)}
    df = benchmark.table({"eth": rows}, {"eth": 181})
    assert df.loc[df["model"] == "constant velocity", "AVG"].item() == ""
    md = tables.markdown(df)
    assert "| constant velocity | 1.000/2.000 |  |" in md and "nan" not in md
    assert df.loc[df["model"] == "test agent-windows", "AVG"].item() == "181"
    every = benchmark.table({f: {m: (a + i, b + i) for m, (a, b) in rows.items()} for i, f in enumerate(benchmark.FOLDS)},
                            {f: 1 for f in benchmark.FOLDS})
    assert df.columns.tolist() == ["model", "eth", "AVG"]
    assert every.loc[every["model"] == "context-based", "AVG"].item() == "2.500/3.000"


def test_benchmark_side_by_side_schedule(tmp_path, monkeypatch):
    """--jobs N: each fold prepared, then its models trained, then finished; at most N tasks at a time, a free
    worker takes a finish before a training; a fold's time is the sum of its tasks'; an error stops the run."""
    import threading
    import types
    from concurrent.futures import ThreadPoolExecutor

    from data_prep.tracks import TrackFileError
    from eval import benchmark

    log, lock, live = [], threading.Lock(), [0, 0]  # (task, fold, kind) in start order; running now, most at once
    seconds = {"prepare": 1.0, "train": 10.0, "finish": 0.5}

    def task(what, cfg, workdir, kind=None):
        with lock:
            log.append((what, workdir.name, kind))
            live[0] += 1
            live[1] = max(live[1], live[0])
        threading.Event().wait(0.01)
        with lock:
            live[0] -= 1
        if what == "finish":
            return ({"cv": (len(workdir.name), 2.0)}, 7, 0.0), seconds[what]
        return None, seconds[what]

    monkeypatch.setattr(benchmark, "_task", task)
    cfg = types.SimpleNamespace(models=("context", "free"))
    cfgs = {"eth": cfg, "zara1": cfg, "univ": cfg}
    out = list(benchmark.run_folds(cfgs, tmp_path, 2, False, executor=ThreadPoolExecutor(2)))
    assert sorted(out) == [(f, {"cv": (len(f), 2.0)}, 7, 1.0 + 2 * 10.0 + 0.5) for f in sorted(cfgs)]
    assert live[1] == 2 and len(log) == 3 * 4
    for fold in cfgs:
        at = {(w, k): i for i, (w, f, k) in enumerate(log) if f == fold}
        assert at[("prepare", None)] < min(at[("train", "context")], at[("train", "free")])
        assert max(at[("train", "context")], at[("train", "free")]) < at[("finish", None)]
    trains = [f for w, f, _ in log if w == "train"]
    assert trains == sorted(trains, key=list(cfgs).index)  # trainings in the folds' order
    ready = [("train", "univ", "free"), ("train", "eth", "free"), ("prepare", "univ", None), ("finish", "zara1", None),
             ("finish", "eth", None)]
    rank = {f: i for i, f in enumerate(cfgs)}
    assert [benchmark.next_task(ready, rank) for _ in range(5)] == [
        ("finish", "eth", None), ("finish", "zara1", None), ("prepare", "univ", None), ("train", "eth", "free"),
        ("train", "univ", "free")] and ready == []

    def broken(what, cfg, workdir, kind=None):
        if what == "train":
            raise TrackFileError(f"{workdir}: bad file")
        return None, 0.0

    monkeypatch.setattr(benchmark, "_task", broken)
    pool = ThreadPoolExecutor(2)
    with pytest.raises(TrackFileError, match="bad file"):
        list(benchmark.run_folds(cfgs, tmp_path, 2, False, executor=pool))
    assert pool._shutdown  # stopped, nothing left running
