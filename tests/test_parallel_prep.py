"""Parallel preparation into shards: the same arrays as the serial prepare, errors that name the file, nothing half-written."""
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from data_prep import __main__ as cli
from data_prep import parallel, shards, tensors
from data_prep.prepare import SPLITS, load_prepared, prepare, write_prepared
from data_prep.tracks import TrackFileError, read_tracks_csv, write_tracks_csv

ROOT = Path(__file__).resolve().parents[1]


def _write_files(tracks, folder, n_files):
    """Scenes dealt round-robin over n_files CSVs: a file's scenes are not consecutive in the sorted order."""
    scenes = sorted(tracks["scene"].unique())
    paths = []
    for i in range(n_files):
        paths.append(folder / f"part{i}.csv")
        write_tracks_csv(tracks[tracks["scene"].isin(scenes[i::n_files])], paths[-1])
    return paths


def _serial(paths, cfg, kinds, tmp_path):
    """The serial path on the same tracks (the CSVs read back), through its .npz files."""
    tracks = pd.concat([read_tracks_csv(p) for p in paths], ignore_index=True)
    write_prepared(tmp_path / "serial", prepare(tracks, cfg, "src", kinds))
    return load_prepared(tmp_path / "serial")


def _assert_same(root, serial, min_shards=1):
    for split in SPLITS:
        s = shards.ShardedSplit(root / split)
        arrays, meta = serial[split]
        assert s.meta == meta
        assert len(s.shards) >= min_shards
        assert set(s) == set(tensors.ARRAYS)
        got = s.load()
        for k in tensors.ARRAYS:
            assert got[k].dtype == arrays[k].dtype and got[k].shape == arrays[k].shape, k
            np.testing.assert_array_equal(got[k], arrays[k], err_msg=k)


def test_two_workers_give_the_serial_arrays_in_the_serial_order(tmp_path, smoke_cfg, smoke_tracks):
    tracks, _ = smoke_tracks
    paths = _write_files(tracks, tmp_path, 3)
    serial = _serial(paths, smoke_cfg.data, None, tmp_path)  # no kinds: 6 scenes in one group -> 4 / 1 / 1 scenes
    assert serial["train"][1]["split_by"] == "scene"
    res = parallel.prepare_shards(paths, tmp_path / "out", smoke_cfg.data, None, workers=2, shard_rows=97, source="src")
    _assert_same(tmp_path / "out", serial, min_shards=2)
    assert res["splits"]["train"]["n_windows"] == serial["train"][0]["label"].shape[0]
    assert len(res["worker_peak_rss_kib"]) == 3 and min(res["worker_peak_rss_kib"]) > 0
    assert not list((tmp_path / "out").glob(".shards-*"))  # no temporary left
    # every shard holds at most shard_rows rows of consecutive scenes of one file, and the index says which
    train = shards.ShardedSplit(tmp_path / "out" / "train")
    names = train.meta["scenes"]
    owner = {s: i for i, p in enumerate(paths) for s in read_tracks_csv(p)["scene"].unique()}
    scene_col, lo, files_seen = train["scene"][:], 0, set()
    for entry in train.shards:
        rows = scene_col[lo:lo + entry["rows"]]
        lo += entry["rows"]
        assert entry["rows"] <= 97 and [rows[0], rows[-1]] == entry["scenes"]
        assert len({owner[names[i]] for i in rows}) == 1
        files_seen |= {owner[names[i]] for i in rows}
    assert files_seen == {0, 1, 2}

    # again into the same folder (other shard size, one worker): replaced, same arrays
    parallel.prepare_shards(paths, tmp_path / "out", smoke_cfg.data, None, workers=1, shard_rows=10_000, source="src")
    _assert_same(tmp_path / "out", serial)


def test_time_split_with_kinds(tmp_path, smoke_cfg, smoke_tracks):
    tracks, kinds = smoke_tracks  # 2 scenes per kind: no val / test scene per kind -> every scene cut in time
    paths = _write_files(tracks, tmp_path, 3)
    serial = _serial(paths, smoke_cfg.data, kinds, tmp_path)
    assert serial["train"][1]["split_by"] == "time"
    assert set(np.unique(serial["train"][0]["kind"])) == {0, 1, 2}
    parallel.prepare_shards(paths, tmp_path / "out", smoke_cfg.data, kinds, workers=2, shard_rows=50, source="src")
    _assert_same(tmp_path / "out", serial, min_shards=2)


def test_bad_file_is_named_and_nothing_is_written(tmp_path, smoke_cfg, smoke_tracks):
    tracks, kinds = smoke_tracks
    paths = _write_files(tracks, tmp_path, 3)
    df = pd.read_csv(paths[1], dtype=str)
    df.loc[5, "x"] = "oops"
    df.to_csv(paths[1], index=False)
    out = tmp_path / "out"
    with pytest.raises(TrackFileError, match=r"part1\.csv: 1 non-finite or non-numeric values in column 'x'"):
        parallel.prepare_shards(paths, out, smoke_cfg.data, kinds, workers=2)
    assert list(out.iterdir()) == []  # neither a split nor a temporary folder
    # a scene in two files
    write_tracks_csv(tracks[tracks["scene"] == sorted(tracks["scene"].unique())[0]], paths[1])
    with pytest.raises(TrackFileError, match=r"scene 'sim_000' is in both .*part0\.csv and .*part1\.csv"):
        parallel.prepare_shards(paths, out, smoke_cfg.data, kinds, workers=2)
    # a folder that is not a sharded split is never replaced
    (out / "train").mkdir()
    (out / "train" / "mine.txt").write_text("keep")
    with pytest.raises(TrackFileError, match=r"train: exists and is not a sharded split"):
        parallel.prepare_shards([paths[0], paths[2]], out, smoke_cfg.data, kinds, workers=1)
    assert (out / "train" / "mine.txt").read_text() == "keep"
    with pytest.raises(TrackFileError, match=r"nothere\.csv: not found"):
        parallel.input_files([tmp_path / "nothere.csv"])


def test_cli_shard_and_info(tmp_path, smoke_cfg, smoke_tracks, capsys):
    tracks, kinds = smoke_tracks
    folder = tmp_path / "raw"
    folder.mkdir()
    _write_files(tracks, folder, 2)
    (tmp_path / "kinds.json").write_text(json.dumps(kinds))
    out = tmp_path / "out"
    rc = cli.main(["shard", "--input", str(folder), "--out", str(out), "--kinds", str(tmp_path / "kinds.json"),
                   "--config", str(ROOT / "configs" / "smoke.py"), "--workers", "2", "--shard-rows", "200"])
    text = capsys.readouterr().out
    assert rc == 0
    assert "2 files" in text and "train:" in text and "shards" in text
    assert cli.main(["info", str(out / "val")]) == 0
    text = capsys.readouterr().out
    assert "windows in" in text and "obs_xy" in text and '"split": "val"' in text
    assert cli.main(["shard", "--input", str(tmp_path / "missing"), "--out", str(out)]) == 2
    assert "missing: not found" in capsys.readouterr().err
