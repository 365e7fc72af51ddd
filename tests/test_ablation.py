"""The ablation table of eval.report --ablation: means and spreads over seeds, hand-computed; refusals."""
import pandas as pd
import pytest

from eval import ablation, report

FOLDS = ablation.FOLDS


def _bench(path, rows):
    path.mkdir(parents=True)
    df = pd.DataFrame([{"model": m, **{f: f"{a + i * 0.1:.3f}/{b + i * 0.1:.3f}" for i, f in enumerate(FOLDS)},
                        "AVG": "x"} for m, (a, b) in rows.items()])
    df = pd.concat([df, pd.DataFrame([{"model": "SingularTrajectory (cited)", **{f: "" for f in FOLDS},
                                       "AVG": "0.47/0.90"}])])
    df.to_csv(path / "benchmark.csv", index=False)
    return path


def test_ablation_means_and_spreads(tmp_path):
    cv = (0.5, 1.0)
    a0 = _bench(tmp_path / "a0", {"constant velocity": cv, "context-based": (0.4, 0.8), "context-free": (0.45, 0.9)})
    a1 = _bench(tmp_path / "a1", {"constant velocity": cv, "context-based": (0.6, 1.2), "context-free": (0.45, 0.9)})
    b0 = _bench(tmp_path / "b0", {"constant velocity": cv, "context-based": (0.3, 0.7)})
    df = ablation.ablation_table({"full": [a0, a1], "no x": [b0]})
    assert list(df["model"]) == ["constant velocity", "full: context-based", "full: context-free", "no x: context-based"]
    row = df.set_index("model").loc["full: context-based"]
    # seeds 0.4.. and 0.6.. on each scene: mean 0.5 (+0.1 per scene), AVG of the seeds 0.6 and 0.8 -> 0.7 +- 0.1
    assert row["eth"] == "0.500/1.000" and row["zara2"] == "0.900/1.400"
    assert row["AVG"] == "0.700/1.200 ± 0.100/0.200" and row["seeds"] == 2
    assert row["AVG ADE min"] == pytest.approx(0.6) and row["AVG FDE max"] == pytest.approx(1.4)
    assert df.set_index("model").loc["no x: context-based", "AVG"] == "0.500/0.900"
    assert df.set_index("model").loc["constant velocity", "AVG"] == "0.700/1.200"


def test_report_command_writes_the_ablation(tmp_path, capsys):
    a = _bench(tmp_path / "a", {"constant velocity": (0.5, 1.0), "context-based": (0.4, 0.8)})
    assert report.main(["--ablation", f"full={a}", "--out", str(tmp_path / "out")]) == 0
    md = (tmp_path / "out" / "ablation.md").read_text()
    assert "| full: context-based | 1 | 0.400/0.800 |" in md
    assert len(pd.read_csv(tmp_path / "out" / "ablation.csv")) == 2


def test_ablation_refusals(tmp_path, capsys):
    a = _bench(tmp_path / "a", {"constant velocity": (0.5, 1.0), "context-based": (0.4, 0.8)})
    b = _bench(tmp_path / "b", {"constant velocity": (0.6, 1.0), "context-based": (0.4, 0.8)})
    with pytest.raises(ablation.AblationError, match="constant velocity differs"):
        ablation.ablation_table({"x": [a], "y": [b]})
    with pytest.raises(ablation.AblationError, match="NAME=DIR"):
        ablation.parse_spec("no-equals-sign")
    assert report.main(["--ablation", f"x={tmp_path / 'missing'}", "--out", str(tmp_path / "o")]) == 2
    assert "missing/benchmark.csv: not found" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_ablation_configs_change_one_thing_each():
    """configs/ablation/*.py: configs/ethucy.py with one named change (and the context model only)."""
    import dataclasses
    from pathlib import Path

    from configs import schema as config_lib

    root = Path(__file__).resolve().parents[1] / "configs"
    best = config_lib.to_dict(config_lib.load(root / "ethucy.py"))
    expected = {"world_frame": {("model", "frame")}, "no_augment": {("train", "augment")},
                "no_neighbours": {("model", "neighbours")}, "rmse_loss": {("train", "loss")},
                "dense_head": {("model", "decoder")}, "no_cv_residual": {("model", "residual_cv")},
                "final_loss": {("train", "loss_horizon")}, "no_mirror": {("model", "mirror_average")},
                "no_interaction": {("model", "nbr_interaction")}, "nbr_hidden_32": {("model", "nbr_hidden")},
                "hidden_32": {("model", "lstm_hidden"), ("model", "dense_hidden"), ("model", "decoder_hidden")}}
    found = sorted(p.stem for p in (root / "ablation").glob("*.py") if not p.stem.startswith("_"))
    assert found == sorted(expected)
    for name, changed in expected.items():
        cfg = config_lib.load(root / "ablation" / f"{name}.py")
        assert cfg.models == ("context",)
        d = config_lib.to_dict(dataclasses.replace(cfg, models=config_lib.load(root / "ethucy.py").models))
        diff = {(s, k) for s in d if isinstance(d[s], dict) for k in d[s] if d[s][k] != best[s][k]}
        assert diff == changed, name


def test_ablation_val_column_from_metrics(tmp_path):
    import json

    a = _bench(tmp_path / "a", {"constant velocity": (0.5, 1.0), "context-based": (0.4, 0.8)})
    for i, f in enumerate(FOLDS):
        d = a / f / "models" / "context"
        d.mkdir(parents=True)
        recs = [{"step": 1, "val_ade": 0.5 + i * 0.1, "val_fde": 1.0}, {"step": 2, "val_ade": 0.3 + i * 0.1, "val_fde": 0.6}]
        (d / "metrics.jsonl").write_text("".join(json.dumps(r) + "\n" for r in recs))
    df = ablation.ablation_table({"full": [a]}).set_index("model")
    assert df.loc["full: context-based", "val AVG"] == "0.500/0.600"  # best records: 0.3..0.7 -> 0.5, fde 0.6
    assert df.loc["constant velocity", "val AVG"] == ""


def test_ablation_val_column_tolerates_a_cut_last_line(tmp_path, capsys):
    """metrics.jsonl is read as the training reads it (ctxjax.checkpoints.read_metrics): a last line cut short by a
    killed run is dropped with a warning; a broken line before it, or a record without val_ade, is one line and exit 2."""
    import json

    a = _bench(tmp_path / "a", {"constant velocity": (0.5, 1.0), "context-based": (0.4, 0.8)})
    paths = []
    for f in FOLDS:
        d = a / f / "models" / "context"
        d.mkdir(parents=True)
        paths.append(d / "metrics.jsonl")
        paths[-1].write_text(json.dumps({"step": 1, "val_ade": 0.5, "val_fde": 1.0}) + "\n" + '{"step": 2, "val_a')
    df = ablation.ablation_table({"full": [a]}).set_index("model")
    assert df.loc["full: context-based", "val AVG"] == "0.500/1.000"
    assert "metrics.jsonl: line 2 is cut short" in capsys.readouterr().err
    for path in paths:
        path.write_text(json.dumps({"step": 1, "val_ade": 0.5, "val_fde": 1.0}) + "\n")
    paths[2].write_text('{"step": 1, "val_a\n' + json.dumps({"step": 2, "val_ade": 0.5, "val_fde": 1.0}) + "\n")
    assert report.main(["--ablation", f"full={a}", "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {paths[2]}: line 1: not a JSON record") and err.count("\n") == 1
    paths[2].write_text(json.dumps({"step": 1, "val_ade": 0.5}) + "\n")
    assert report.main(["--ablation", f"full={a}", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == f"error: {paths[2]}: the record of step 1 has no numeric val_ade and val_fde\n"
    assert not (tmp_path / "o").exists()


def test_ablation_out_that_cannot_be_written(tmp_path, capsys):
    a = _bench(tmp_path / "a", {"constant velocity": (0.5, 1.0), "context-based": (0.4, 0.8)})
    (tmp_path / "o").write_text("mine")
    assert report.main(["--ablation", f"full={a}", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err == f"error: {tmp_path / 'o'}: cannot write (it is a file, not a folder)\n"
    assert (tmp_path / "o").read_text() == "mine" and sorted(p.name for p in tmp_path.iterdir()) == ["a", "o"]
