"""Track ids stay exact int64 end to end (no float64 round trip merging ids above 2**53);
ids beyond int64 are refused with one line naming the file."""
import json

import numpy as np
import pandas as pd
import pytest
from _util import refused

from data_prep.formats import eth_ucy, generic, jrdb, trajnetpp
from data_prep.resample import resample
from data_prep.tracks import read_tracks_csv, validate_tracks

BIG = 2**53          # float64(2**53 + 1) == float64(2**53): the two ids would merge through float
TOO_BIG = 2**63      # one past int64


def two_people() -> pd.DataFrame:
    # person BIG walks along x at y=0, person BIG+1 at y=30: merged, they would be one track jumping 30 m
    return pd.DataFrame({"scene": "s", "t": [0.0, 0.4, 0.0, 0.4], "id": [BIG, BIG, BIG + 1, BIG + 1],
                         "x": [0.0, 1.0, 0.0, 1.0], "y": [0.0, 0.0, 30.0, 30.0]})


def test_validate_keeps_ids_above_2_53_apart():
    out = validate_tracks(two_people(), "mem")
    assert out["id"].dtype == np.int64
    assert out["id"].tolist() == [BIG, BIG + 1, BIG, BIG + 1]  # sorted by (scene, t, id)
    assert out.groupby("id")["y"].agg(list).to_dict() == {BIG: [0.0, 0.0], BIG + 1: [30.0, 30.0]}
    # same through text ids (object column), as a reader might hand them over
    text = two_people().assign(id=lambda d: d["id"].astype(str))
    assert validate_tracks(text, "mem")["id"].tolist() == [BIG, BIG + 1, BIG, BIG + 1]


def test_csv_round_trip_and_resample_keep_ids_apart(tmp_path):
    p = tmp_path / "tracks.csv"
    two_people().to_csv(p, index=False)
    out = read_tracks_csv(p)
    assert out["id"].tolist() == [BIG, BIG + 1, BIG, BIG + 1]
    grid = resample(out, 5.0, 1.0, str(p))  # grid 0, 0.2, 0.4 for each person, no splits
    assert grid["id"].dtype == np.int64
    assert sorted(set(grid["id"].tolist())) == [BIG, BIG + 1]
    assert grid[grid.id == BIG]["y"].tolist() == [0.0, 0.0, 0.0]
    assert grid[grid.id == BIG + 1]["y"].tolist() == [30.0, 30.0, 30.0]
    assert grid[grid.id == BIG + 1]["x"].tolist() == pytest.approx([0.0, 0.5, 1.0])
    assert grid.attrs.get("split_ids", {}) in ({}, {"s": {}})


def test_raw_csv_id_beyond_int64(tmp_path):
    p = tmp_path / "tracks.csv"
    p.write_text(f"scene,t,id,x,y\ns,0.0,1,0.0,0.0\ns,0.0,{TOO_BIG},1.0,0.0\n")
    msg = refused(read_tracks_csv, p)
    assert msg.startswith(f"{p}: column 'id' must hold integers") and "int64" in msg and str(TOO_BIG) in msg
    msg = refused(resample, pd.DataFrame({"scene": "s", "t": [0.0], "id": [TOO_BIG], "x": [0.0], "y": [0.0]}), 2.5, 1.0,
                  "src.csv")
    assert msg.startswith("src.csv: column 'id' must hold integers") and "int64" in msg


def test_generic_ids(tmp_path):
    p = tmp_path / "g.csv"
    p.write_text(f"t,id,x,y\n0.0,{BIG},0.0,0.0\n0.0,{BIG + 1},0.0,30.0\n")
    assert generic.read(p)["id"].tolist() == [BIG, BIG + 1]
    p.write_text(f"t,id,x,y\n0.0,1,0.0,0.0\n0.0,{TOO_BIG},0.0,30.0\n")
    msg = refused(generic.read, p)
    assert msg.startswith(f"{p}:3: unknown id format '{TOO_BIG}' in column 'id'") and "int64" in msg


def test_trajnetpp_ids(tmp_path):
    def write(p_id):
        lines = [{"scene": {"id": 0, "p": 1, "s": 0, "e": 10, "fps": 2.5, "tag": [1, []]}},
                 {"track": {"f": 0, "p": 1, "x": 0.0, "y": 0.0}}, {"track": {"f": 1, "p": 1, "x": 0.5, "y": 0.0}},
                 {"track": {"f": 0, "p": p_id, "x": 0.0, "y": 30.0}}]
        p = tmp_path / "t.ndjson"
        p.write_text("".join(json.dumps(o) + "\n" for o in lines))
        return p
    assert trajnetpp.read(write(BIG + 1))["id"].tolist() == [1, 1, BIG + 1]
    p = write(TOO_BIG)
    msg = refused(trajnetpp.read, p)
    assert msg.startswith(f"{p}:4: unknown id format {TOO_BIG} for track 'p'") and "int64" in msg


def test_eth_ucy_ids(tmp_path):
    p = tmp_path / "eth.txt"
    p.write_text(f"0.0\t{BIG}\t0.0\t0.0\n0.0\t{BIG + 1}\t0.0\t30.0\n")
    assert eth_ucy.read_file(p)["id"].tolist() == [BIG, BIG + 1]
    p.write_text(f"0.0\t1.0\t0.0\t0.0\n10.0\t{TOO_BIG}\t0.0\t30.0\n")
    msg = refused(eth_ucy.read_file, p)
    assert msg.startswith(f"{p}:2: ped_id {TOO_BIG} is beyond the int64 range")


def test_jrdb_ids(tmp_path):
    def write(n):
        box = {"cx": 0.0, "cy": 0.0, "cz": 0.8, "l": 0.5, "w": 0.5, "h": 1.7, "rot_z": 0.0}
        p = tmp_path / "j.json"
        p.write_text(json.dumps({"labels": {"000000.pcd": [{"label_id": "pedestrian:1", "box": box},
                                                           {"label_id": f"pedestrian:{n}", "box": box}]}}))
        return p
    assert jrdb.read(write(BIG + 1))["id"].tolist() == [1, BIG + 1]
    p = write(TOO_BIG)
    msg = refused(jrdb.read, p)
    assert msg.startswith(f"{p}: id {TOO_BIG} of 'pedestrian:{TOO_BIG}' in frame 000000.pcd is beyond the int64 range")
