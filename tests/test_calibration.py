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
    monkeypatch.setattr("eval.robustness.load_scenes", lambda d, root, split="test", rule="thesis": [scene])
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
    seen = []
    monkeypatch.setattr("eval.robustness.load_scenes",
                        lambda d, root, split="test", rule="thesis": seen.append((split, rule)) or [scene])
    assert calibration.main(["--data", str(tmp_path), "--split", "val", "--label-rule", "robust", "--out",
                             str(tmp_path / "v"),
                             "--no-progress"]) == 0
    assert seen == [("val", "robust")] and "on the clean val windows" in (tmp_path / "v" / "calibration.md").read_text()


def test_command_errors_are_one_line_and_write_nothing(tmp_path, monkeypatch, capsys):
    assert calibration.main(["--data", str(tmp_path), "--datasets", "atc", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip() == "error: --datasets: unknown ['atc'] (one of ethucy, magni, thor)"
    assert calibration.main(["--data", str(tmp_path / "none"), "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'none'}: data folder not found"
    monkeypatch.setattr("eval.robustness.load_scenes", lambda d, root, split="test", rule="thesis": [_Scene()])
    (tmp_path / "file").write_text("mine")
    assert calibration.main(["--data", str(tmp_path), "--out", str(tmp_path / "file"), "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == f"error: {tmp_path / 'file'}: cannot write (it is a file, not a folder)"
    assert (tmp_path / "file").read_text() == "mine" and not (tmp_path / "o").exists()


def test_mixture_model_scored_like_the_metrics(tmp_path, monkeypatch, capsys, smoke_cfg, smoke_splits, smoke_models):
    """--model: an exported mixture model's rows are eval/uncertainty.py of its runtime output; a one-trajectory
    model is refused in one line naming the file."""
    import dataclasses

    import jax
    import jax.numpy as jnp
    from _util import drawn_weights

    from ctxjax.train import Trainer
    from data_prep import normalize
    from eval.rollout import predict_mixture
    from export.robot import runtime
    from export.writer import export_model

    train, meta = smoke_splits["train"]
    test = smoke_splits["test"][0]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, modes=2))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    norm = jax.tree.map(jnp.asarray, normalize.fit_for(train, cfg.model))
    params = drawn_weights(trainer, norm, meta["t_obs"], len(meta["feature_names"]), seed=2)
    path = export_model(tmp_path / "m" / "context.npz", cfg, params, norm, meta)
    scene = _Scene()
    scene.train, scene.test = train, test
    monkeypatch.setattr("eval.robustness.load_scenes", lambda d, root, split="test", rule="thesis": [scene])
    out = tmp_path / "cal"
    assert calibration.main(["--data", str(tmp_path), "--model", f"ethucy:K2={tmp_path / 'm'}", "--out", str(out),
                             "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["calibration.csv", "calibration.md", "modes.png",
                                                     "reliability.png"]
    assert (out / "modes.png").stat().st_size > 10000
    df = pd.read_csv(out / "calibration.csv")
    row = df[(df["method"] == "K2: context-based") & (df["context"] == "all")].iloc[0]
    w, mu, cv = predict_mixture(runtime.Model.load(path), test)
    best = unc.best_of_k(mu, test["fut_xy"], test["fut_mask"])
    s, c = unc.nll(w, mu, cv, test["fut_xy"], test["fut_mask"])
    assert row["minADE"] == pytest.approx(best["ADE"][0] / best["ADE"][1]) and row["NLL"] == pytest.approx(s / c)
    assert row["minADE"] <= row["ADE"] and row["windows"] == test["label"].shape[0]
    cv_row = df[(df["method"] == calibration.CV_GAUSSIAN) & (df["context"] == "all")].iloc[0]
    assert cv_row["minADE"] == pytest.approx(cv_row["ADE"])  # one mode: best-of-1 is the mean
    capsys.readouterr()
    one = tmp_path / "one"
    one.mkdir()
    (one / "context.npz").write_bytes(smoke_models["context"][2].read_bytes())
    assert calibration.main(["--data", str(tmp_path), "--model", f"ethucy:one={one}", "--out", str(tmp_path / "o2"),
                             "--no-progress"]) == 2
    assert capsys.readouterr().err.strip() == (f"error: {one / 'context.npz'}: one trajectory (modes 0); calibration "
                                               "needs a mixture head (model.modes > 0)")
    assert not (tmp_path / "o2").exists()


def test_example_windows_and_ellipses_by_hand():
    """modes.png's windows: the two most likely modes end furthest apart, both likely enough; its ellipse outline
    lies at the 90 % Mahalanobis radius."""
    means = np.zeros((4, 3, 2, 2))
    means[:, 1, -1] = [[1.0, 0.0], [3.0, 0.0], [2.0, 0.0], [9.0, 0.0]]  # mode 1's end, 0 for modes 0 and 2
    wt = np.array([[0.5, 0.4, 0.1], [0.5, 0.4, 0.1], [0.4, 0.5, 0.1], [0.85, 0.1, 0.05]])  # window 3: mode 1 unlikely
    np.testing.assert_array_equal(calibration.pick_examples(wt, means, n=2), [1, 2])
    np.testing.assert_array_equal(calibration.pick_examples(wt[3:], means[3:], n=2), [])
    cov = np.array([[0.5, 0.2], [0.2, 0.3]])
    mean = np.array([1.0, -2.0])
    r = np.sqrt(unc.chi2_radius2(0.9))
    assert r == pytest.approx(np.sqrt(-2 * np.log(0.1)))
    e = calibration.ellipse(mean, cov, r) - mean
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", e, np.linalg.inv(cov), e), r * r, rtol=1e-9)


def test_scenes_option_scores_only_the_named_scenes(tmp_path, monkeypatch, capsys):
    """--scenes keeps the named scenes in their order; an unknown name is one line naming the scenes there are."""
    from eval.robustness import select_scenes

    eth, hotel = _Scene(), _Scene()
    hotel.name = "hotel"
    assert select_scenes([eth, hotel], "") == [eth, hotel]
    assert select_scenes([eth, hotel], " hotel ") == [hotel]
    assert select_scenes([eth, hotel], "hotel,eth") == [eth, hotel]
    with pytest.raises(ValueError, match="unknown zara9 \\(scored here: eth, hotel\\)"):
        select_scenes([eth, hotel], "eth,zara9")
    monkeypatch.setattr("eval.robustness.load_scenes", lambda d, root, split="test", rule="thesis": [eth, hotel])
    out = tmp_path / "cal"
    assert calibration.main(["--data", str(tmp_path), "--scenes", "hotel", "--out", str(out), "--no-progress"]) == 0
    assert set(pd.read_csv(out / "calibration.csv")["scene"]) == {"hotel"}
    assert calibration.main(["--data", str(tmp_path), "--scenes", "univ", "--out", str(tmp_path / "o"),
                             "--no-progress"]) == 2
    assert "--scenes: unknown univ (scored here: eth, hotel)" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()
