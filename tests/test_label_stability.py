"""python -m eval.label_stability: flip rates and class fractions by hand; the smoke run equals preparing by hand."""
from __future__ import annotations

import numpy as np
import pandas as pd
import pytest

from eval import label_stability as ls


def test_compare_by_hand():
    clean = np.array([0, 1, 1, 2, -1, 2])
    noisy = [np.array([0, 1, 2, 2, 1, 1]), np.array([1, 1, 1, 2, 0, -1])]  # window 5 unlabelled in seed 1
    kind = np.array([0, 1, 2, 2, 0, -1])
    row = ls.compare(clean, noisy, kind)
    assert row["windows"] == 4  # windows 4 and 5 have no label in one of the runs
    assert row["clean chaotic"] == 0.25 and row["clean mixed"] == 0.5 and row["clean structured"] == 0.25
    assert row["noisy chaotic"] == pytest.approx((0.25 + 0.0) / 2) and row["noisy structured"] == pytest.approx(0.375)
    assert row["flipped"] == pytest.approx((1 / 4 + 1 / 4) / 2)
    assert row["agree clean"] == 0.75 and row["agree noisy"] == pytest.approx((1.0 + 0.5) / 2)
    assert "agree clean" not in ls.compare(clean, noisy)


def test_jitter_is_seeded_white_noise_on_positions_only(smoke_tracks):
    tracks, _ = smoke_tracks
    a, b = ls.jittered(tracks, 0.1, 3), ls.jittered(tracks, 0.1, 3)
    pd.testing.assert_frame_equal(a, b)
    d = np.concatenate([a["x"] - tracks["x"], a["y"] - tracks["y"]])
    assert abs(d.std() - 0.1) < 0.005 and abs(d.mean()) < 0.005
    assert a[["scene", "t", "id"]].equals(tracks[["scene", "t", "id"]])


def test_command_on_the_smoke_simulation(tmp_path, smoke_cfg, smoke_tracks, monkeypatch, capsys):
    """Both rules by default, rows side by side, each equal to preparing by hand with that rule."""
    import dataclasses

    from data_prep.prepare import prepare

    tracks, kinds = smoke_tracks
    monkeypatch.setattr("data_prep.simulate.simulate", lambda sim, **k: (tracks, kinds))
    out = tmp_path / "ls"
    assert ls.main(["--datasets", "sim", "--config", "configs/smoke.py", "--seeds", "1", "--out", str(out),
                    "--no-progress"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["label_scenes.png", "label_stability.csv", "label_stability.md",
                                                      "label_stability.png"]
    table = pd.read_csv(out / "label_stability.csv")
    assert table["rule"].tolist() == ["thesis", "robust"]
    for _, row in table.iterrows():
        cfg = dataclasses.replace(smoke_cfg.data, label_rule=row["rule"])
        clean = prepare(tracks, cfg, "simulated", kinds)["test"][0]
        noisy = [prepare(ls.jittered(tracks, 0.1, 0), cfg, "simulated", kinds)["test"][0]["label"]]
        want = ls.compare(clean["label"], noisy, clean["kind"])
        for k, v in want.items():
            assert row[k] == pytest.approx(v), (row["rule"], k)
    md = (out / "label_stability.md").read_text()
    assert "| sim | simulated | thesis |" in md and "| sim | simulated | robust |" in md
    capsys.readouterr()
    assert ls.main(["--datasets", "sim,atc", "--out", str(out)]) == 2
    assert capsys.readouterr().err.strip() == "error: --datasets: unknown ['atc'] (one of sim, ethucy, magni, thor)"
    assert ls.main(["--datasets", "sim", "--sigma", "0", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip() == "error: --sigma must be > 0" and not (tmp_path / "o").exists()
    assert ls.main(["--datasets", "sim", "--rule", "thesis,dbscan", "--out", str(tmp_path / "o")]) == 2
    assert capsys.readouterr().err.strip() == "error: --rule: unknown ['dbscan'] (one of thesis, robust)"
    assert not (tmp_path / "o").exists()


def test_busiest_span():
    t = np.array([0.0, 1.0, 50.0, 50.4, 50.8, 51.2, 200.0])
    assert ls._busiest(t, 2.0) == (50.0, 52.0)
    assert ls._busiest(np.zeros(0), 60.0) == (0.0, 60.0)
