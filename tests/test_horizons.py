"""eval.horizons: the autoregressive rollout of eval.rollout (against single calls and an independent recomputation from raw
tracks), the horizon scoring, and the command on a tiny work dir (smoke models)."""
from __future__ import annotations

import dataclasses
import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from configs.schema import to_json
from data_prep.prepare import prepare
from eval import horizons, metrics, names, rollout
from export.robot import runtime

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def hz_cfg(smoke_cfg):
    """The smoke config with 9 scenes split whole into train / val / test (the smoke split is cut in time, which
    leaves 8 frames per test block: too short for longer horizons)."""
    return dataclasses.replace(smoke_cfg, sim=dataclasses.replace(smoke_cfg.sim, n_scenes=9),
                               data=dataclasses.replace(smoke_cfg.data, split=(0.34, 0.33, 0.33)))


@pytest.fixture(scope="module")
def exact_tracks(hz_cfg):
    """Tracks of hz_cfg with float32-exact positions, so that the float32 prepared windows hold them exactly."""
    from data_prep.simulate import simulate

    tracks, kinds = simulate(hz_cfg.sim)
    return tracks.assign(x=tracks["x"].astype(np.float32).astype(np.float64),
                         y=tracks["y"].astype(np.float32).astype(np.float64)), kinds


@pytest.fixture(scope="module")
def long_test(hz_cfg, exact_tracks):
    """The test split of hz_cfg with futures of 2 * t_pred steps."""
    tracks, kinds = exact_tracks
    cfg = dataclasses.replace(hz_cfg.data, t_pred=2 * hz_cfg.data.t_pred)
    return prepare(tracks, cfg, "simulated", kinds)["test"]


@pytest.fixture(scope="module")
def models(smoke_cfg, smoke_splits, smoke_models, tmp_path_factory):
    """The two smoke models, and a context model with neighbours in the heading frame (untrained weights)."""
    from data_prep import normalize
    from ctxjax.train import Trainer
    from export.writer import export_model

    out = {kind: runtime.Model.load(path) for kind, (_, _, path) in smoke_models.items()}
    arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, frame="heading", neighbours=3))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit_for(arrays, cfg.model))
    path = export_model(tmp_path_factory.mktemp("nbr") / "nbr.npz", cfg, state["params"], state["norm"], meta)
    out["neighbours+heading"] = runtime.Model.load(path)
    return out


def test_horizon_steps():
    assert horizons.horizon_steps([5, 7.5, 10], 2.5) == [12, 19, 25]  # 12.5 -> 12: ties to even, the trained horizon
    assert horizons.horizon_steps([1.2, 2.4], 2.5) == [3, 6]
    with pytest.raises(horizons.HorizonError, match="repeated"):
        horizons.horizon_steps([5, 4.9], 2.5)
    with pytest.raises(horizons.HorizonError, match="shorter than one step"):
        horizons.horizon_steps([0.1], 2.5)
    with pytest.raises(horizons.HorizonError):
        horizons.parse_horizons("5,x")


@pytest.mark.parametrize("kind", ["context", "free", "neighbours+heading"])
def test_rollout_of_t_pred_steps_is_one_call(models, smoke_splits, kind):
    model = models[kind]
    arrays, _ = smoke_splits["test"]
    want, _ = model.predict_windows(arrays)
    got = rollout.rollout(model, arrays, model.t_pred)
    np.testing.assert_array_equal(got, want)
    np.testing.assert_array_equal(rollout.rollout(model, arrays, 2)[:, :2], want[:, :2])


@pytest.mark.parametrize("kind", ["context", "free", "neighbours+heading"])
def test_second_stage_equals_the_runtime_on_raw_tracks(models, exact_tracks, long_test, kind):
    """Independent recomputation for the largest group: raw tracks = everyone's observed rows up to the present
    time, then the group's first-stage predictions; Model.windows_from_tracks builds the inputs of stage 2."""
    model = models[kind]
    tracks, _ = exact_tracks
    arrays, meta = long_test
    p = model.t_pred
    pred = rollout.rollout(model, arrays, 2 * p)
    first, _ = model.predict_windows(arrays)
    np.testing.assert_array_equal(pred[:, :p], first)

    group_N, _, size_G = rollout.group_slots(arrays["scene"], arrays["t_last"], arrays["agent_id"], model.rate_hz)
    rows = np.flatnonzero(group_N == np.argmax(size_G))
    assert rows.size >= 3
    scene = meta["scenes"][arrays["scene"][rows[0]]]
    t0 = float(arrays["t_last"][rows[0]])
    seen = tracks[(tracks["scene"] == scene) & (tracks["t"] <= t0 + 1e-9)]
    steps = np.arange(1, p + 1) / model.rate_hz
    t = np.concatenate([seen["t"].to_numpy(), np.repeat(t0 + steps[None, :], rows.size, axis=0).ravel()])
    ids = np.concatenate([seen["id"].to_numpy(), np.repeat(arrays["agent_id"][rows], p)])
    x = np.concatenate([seen["x"].to_numpy(), pred[rows, :p, 0].ravel()])
    y = np.concatenate([seen["y"].to_numpy(), pred[rows, :p, 1].ravel()])
    w = model.windows_from_tracks(t, ids, x, y)
    assert sorted(w["ids"].tolist()) == sorted(arrays["agent_id"][rows].tolist())
    if kind == "context":  # the cluster features of the predicted frames are not trivial
        assert np.abs(w["ctx"][:, -1, 5:]).sum() > 0
    second, _ = model.predict_windows(w)
    by_id = {a: i for i, a in enumerate(w["ids"].tolist())}
    want = second[[by_id[a] for a in arrays["agent_id"][rows].tolist()]]
    # to 1 um, not bit for bit: the float32 network's BLAS rounding depends on the batch's row count on some CPUs
    np.testing.assert_allclose(pred[rows, p:], want, rtol=0, atol=1e-6)


def test_score_counts_only_windows_known_up_to_the_horizon():
    fut = np.zeros((3, 4, 2))
    pred = np.zeros((3, 4, 2))
    pred[:, :, 0] = np.array([1.0, 2.0, 3.0])[:, None]  # window i is off by i + 1 at every step
    fut_mask = np.array([[1, 1, 1, 1], [1, 1, 0, 1], [1, 0, 0, 0]], bool)
    arrays = {"fut_xy": fut, "fut_mask": fut_mask, "obs_mask": np.array([[1, 1], [0, 1], [1, 1]], bool)}
    s = horizons.score(arrays, {"m": pred}, 4)
    np.testing.assert_array_equal(s["windows"], [3, 2, 1, 1])
    np.testing.assert_array_equal(s["full_history"], [2, 1, 1, 1])
    np.testing.assert_allclose(s["m"][0], [2.0, 1.5, 1.0, 1.0])
    np.testing.assert_allclose(s["m"][1], [2.0, 1.5, 1.0, 1.0])
    none = horizons.score({**arrays, "fut_mask": np.zeros((3, 4), bool)}, {"m": pred}, 4)
    assert np.isnan(none["m"][0]).all() and (none["windows"] == 0).all()


@pytest.fixture(scope="module")
def workdir(hz_cfg, smoke_models, tmp_path_factory):
    """A tiny work dir: hz_cfg and the two exported smoke models (no data/: the command simulates)."""
    wd = tmp_path_factory.mktemp("wd") / "smoke"
    (wd / "export").mkdir(parents=True)
    (wd / "config.json").write_text(to_json(hz_cfg))
    for kind, (_, _, path) in smoke_models.items():
        shutil.copy(path, wd / "export" / f"{kind}.npz")
    return wd


def test_command_writes_tables_and_figure(workdir, hz_cfg, models, tmp_path):
    out = tmp_path / "out"
    assert horizons.main([str(workdir), "--out", str(out), "--horizons", "1.2,2.4,3.6", "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["horizons.csv", "horizons.md", "horizons.png"]
    assert (out / "horizons.png").read_bytes()[:8] == PNG_MAGIC
    md = (out / "horizons.md").read_text()
    for col in ("1.2 s (3 steps = 1.2 s)", "2.4 s (6 steps = 2.4 s)", "3.6 s (9 steps = 3.6 s)"):
        assert col in md
    for row in ("| constant velocity |", "| context-free |", "| context-based |", "| agent-windows"):
        assert row in md
    assert "Thesis comparison" in md and "0.521 / 0.528" in md

    csv = pd.read_csv(out / "horizons.csv")
    measured = csv[csv["kind"] == "measured"]
    assert sorted(set(measured["model"])) == sorted(names.HORIZON_MODELS)
    assert sorted(set(measured["steps"].astype(int))) == [3, 6, 9]
    assert len(measured) == 9 and (csv["kind"] == "cited").sum() == len(horizons.THESIS_CITED)
    assert (measured["windows"] > 0).all() and measured["ADE"].notna().all()

    # the trained horizon is one runtime call: its numbers are those of predict_windows on the same windows
    from data_prep.simulate import simulate

    tracks, kinds = simulate(hz_cfg.sim)
    arrays, _ = prepare(tracks, dataclasses.replace(hz_cfg.data, t_pred=9), "simulated", kinds)["test"]
    known = arrays["fut_mask"][:, :3].all(axis=1)
    pred, _ = models["context"].predict_windows(arrays)
    s, c = metrics.ade(pred[known], arrays["fut_xy"][known, :3], arrays["fut_mask"][known, :3])
    row = measured[(measured["model"] == names.CTX) & (measured["steps"] == 3)].iloc[0]
    assert int(row["windows"]) == int(known.sum())
    assert row["ADE"] == pytest.approx(s / c, rel=1e-9)
    # windows thin out with the horizon
    counts = measured[measured["model"] == names.CV].sort_values("steps")["windows"].to_numpy()
    assert (np.diff(counts) <= 0).all()


def test_na_cells_for_horizons_without_windows(smoke_cfg):
    cfg = dataclasses.replace(smoke_cfg, data=dataclasses.replace(smoke_cfg.data, source="magni",
                                                                   options={"ids": "tracklet"}))
    scores = {"windows": np.array([5, 5, 0, 0]), "full_history": np.array([2, 2, 0, 0]),
              **{m: (np.array([0.1, 0.2, np.nan, np.nan]), np.array([0.1, 0.3, np.nan, np.nan])) for m in names.HORIZON_MODELS}}
    res = horizons.Result("magni", Path("runs/magni"), cfg, 2.5, 2, [0.8, 1.6], [2, 4], scores, 5)
    table = horizons.result_table(res)
    assert "| constant velocity | 0.200 / 0.300 | n/a (tracklets are 8 s) |" in table
    assert "| agent-windows (with full history) | 5 (2) | 0 (0) |" in table
    rows = horizons.result_rows(res)
    assert [r["note"] for r in rows if r["steps"] == 4] == ["n/a (tracklets are 8 s)"] * 3


@pytest.mark.parametrize("missing", ["workdir", "config.json", "export/free.npz"])
def test_refuses_missing_files(workdir, tmp_path, capsys, missing):
    wd = tmp_path / "wd"
    shutil.copytree(workdir, wd)
    if missing == "workdir":
        shutil.rmtree(wd)
    else:
        (wd / missing).unlink()
    out = tmp_path / "out"
    assert horizons.main([str(wd), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("error: ")
    assert (str(wd) if missing == "workdir" else str(wd / missing)) in err
    assert not out.exists()


def _eth_result(smoke_cfg, fold="eth"):
    cfg = dataclasses.replace(smoke_cfg, data=dataclasses.replace(smoke_cfg.data, source="eth_ucy",
                                                                   options={"fold": fold}))
    n = 25
    scores = {"windows": np.arange(n, 0, -1) * 10, "full_history": np.arange(n, 0, -1) * 5,
              **{m: (np.linspace(0.1, 2.5, n) + i, np.linspace(0.2, 5.0, n) + i)
                 for i, m in enumerate(names.HORIZON_MODELS)}}
    return horizons.Result(fold, Path(f"runs/ethucy/{fold}"), cfg, 2.5, 12, [5.0, 7.5, 10.0], [12, 19, 25], scores, 250)


def test_thesis_numbers_beside_ours(smoke_cfg):
    res = _eth_result(smoke_cfg)
    md = horizons.thesis_section([res])
    ctx_5s = horizons._pair(res.scores[names.CTX][0][11], res.scores[names.CTX][1][11])  # 12 steps = 4.8 s
    assert f"| 6.5 | ETH-UNIV, 5 s | context-based | 0.521 / 0.528 | 0.977 / 5.111 / 0.787 | eth, 4.8 s | {ctx_5s} | 140 |" in md
    free_10s = horizons._pair(res.scores[names.FREE][0][24], res.scores[names.FREE][1][24])
    assert f"| 6.3 | 10 s | context-free | 16.89 / 22.34 | 0.278 / 47.32 / 0.175 | {free_10s} |" in md
    assert "| 6.6 | UCY-ZARA01, 5 s | context-based | 0.507 / 0.518 | 0.978 / 5.110 / 0.788 | no work dir of the zara1 " in md
    assert "Comparability: none" in md


def test_thesis_numbers_are_reference_md_s(smoke_cfg):
    """Every number of REFERENCE.md §1's table of the thesis's Tables 6.1-6.7 is in the comparison, as printed."""
    import re

    ref = Path(__file__).resolve().parents[2] / "shared" / "REFERENCE.md"
    if not ref.is_file():
        pytest.skip(f"{ref} not here")
    rows = [ln for ln in ref.read_text().splitlines() if re.match(r"\| 6\.\d \|", ln)]
    assert len(rows) == 7
    md = horizons.thesis_section([_eth_result(smoke_cfg)])
    shown = set(re.findall(r"\d+\.\d+", md))
    for ln in rows:
        for number in re.findall(r"\d+\.\d+", ln.split("|", 3)[3]):  # past the table number and "data, horizon"
            assert number in shown, (number, ln)
