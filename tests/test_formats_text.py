"""Text converters (thor, magni, trajnetpp, generic): values by hand, every bad input with its message."""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _util import refused, shared_data

from data_prep.formats import generic, magni, thor, trajnetpp
from data_prep.resample import resample, summary

ROOT = Path(__file__).resolve().parents[1]




def write(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def rows_of(df):
    return [tuple(r) for r in df.itertuples(index=False)]


def assert_rows(df, want, columns):
    assert list(df.columns) == columns
    got = rows_of(df)
    assert len(got) == len(want), (got, want)
    for g, w in zip(got, want):
        assert g[0] == w[0] and g[2] == w[2], (g, w)
        assert g[1] == pytest.approx(w[1], abs=1e-12) and g[3:] == pytest.approx(tuple(w[3:]), abs=1e-12), (g, w)
    assert df["id"].dtype == np.int64
    for c in columns[3:] + ["t"]:
        assert df[c].dtype == np.float64




RAW = ["scene", "t", "id", "x", "y"]


@pytest.mark.parametrize("mod", [thor, magni, trajnetpp, generic])
def test_contract_and_defaults(mod, tmp_path):
    assert isinstance(mod.NAME, str) and isinstance(mod.HELP, str)
    parser = argparse.ArgumentParser()
    mod.add_arguments(parser)
    opts = vars(parser.parse_args([]))
    files = {
        "thor": ("a.csv", "0.4,1,0.0,0.0,0.0,0.0\n"),
        "magni": ("a.csv", "Time,x,y,ag_id,tracklet_id\n0.4,0,0,Helmet_1,0\n"),
        "trajnetpp": ("a.ndjson", '{"track": {"f": 0, "p": 1, "x": 0, "y": 0}}\n{"track": {"f": 1, "p": 1, "x": 0, "y": 0}}\n'),
        "generic": ("a.csv", "t,id,x,y\n0.4,1,0,0\n"),
    }
    name, text = files[mod.NAME]
    out = mod.read(write(tmp_path / name, text), **opts)
    assert list(out.columns[:5]) == RAW
    msg = refused(mod.read, tmp_path / "missing.csv", **opts)
    assert msg.startswith(f"{tmp_path / 'missing.csv'}: file") and msg.endswith("not found")
    assert "empty file" in refused(mod.read, write(tmp_path / ("empty" + Path(name).suffix), "\n \n"), **opts)


# ----------------------------------------------------------------------------------------------- thor

THOR_TEXT = """0.43,12001,-0.077,-3.491,0.1,-1.571
0.02,12001,-0.046,-3.443,432.0,2.356

0.84,12001,-0.069,-3.509,0.0,0.0
0.10,12002,5.5,7.25,1.2,3.142
"""


def test_thor_values(tmp_path):
    p = write(tmp_path / "exp-1-run-2.csv", THOR_TEXT)
    out = thor.read(p)
    assert_rows(out, [("exp-1-run-2", 0.43, 12001, -0.077, -3.491, -1.571),
                      ("exp-1-run-2", 0.02, 12001, -0.046, -3.443, 2.356),  # velocity 432 ignored
                      ("exp-1-run-2", 0.84, 12001, -0.069, -3.509, 0.0),
                      ("exp-1-run-2", 0.10, 12002, 5.5, 7.25, 3.142)], RAW + ["heading"])
    assert list(thor.read(p, no_heading=True).columns) == RAW
    # resampled: id 12001 at 0.4 (0.38/0.41 of 0.02 -> 0.43) and 0.8; 12002 (one sample off grid) dropped
    r = resample(out, 2.5, 1.0, str(p))
    assert list(r.t) == [0.4, 0.8] and list(r.id) == [12001, 12001]
    w = 0.38 / 0.41
    assert r.x.iloc[0] == pytest.approx(-0.046 + w * (-0.077 + 0.046))
    w2 = 0.37 / 0.41
    assert r.y.iloc[1] == pytest.approx(-3.491 + w2 * (-3.509 + 3.491))


def test_thor_folder(tmp_path):
    write(tmp_path / "thor1" / "exp-1-run-2.csv", "0.4,12001,1,2,0,0\n")
    write(tmp_path / "thor3" / "exp-3-run-2.csv", "0.8,32001,3,4,0,0\n")
    out = thor.read(tmp_path)
    assert list(out.scene) == ["exp-1-run-2", "exp-3-run-2"] and list(out.id) == [12001, 32001]
    write(tmp_path / "copy" / "exp-1-run-2.csv", "0.4,12001,1,2,0,0\n")
    assert "two files share a scene name" in refused(thor.read, tmp_path)
    assert refused(thor.read, tmp_path / "nothing") == f"{tmp_path / 'nothing'}: file or folder not found"


@pytest.mark.parametrize("line3, message", [
    ("0.84,12001,-0.069,-3.509,0.0", "expected 6 columns (time, person_id, x, y, velocity, motion_angle), found 5"),
    ("0.84,12001,-0.069,-3.509,0.0,0.0,7", "expected 6 columns (time, person_id, x, y, velocity, motion_angle), found 7"),
    ("0.84,12001,abc,-3.509,0.0,0.0", "non-numeric value 'abc' in column 'x'"),
    ("0.84,12001,-0.069,,0.0,0.0", "empty value in column 'y'"),
    ("0.84,12001,-0.069,nan,0.0,0.0", "non-finite value 'nan' in column 'y'"),
    ("inf,12001,-0.069,1,0.0,0.0", "non-finite value 'inf' in column 'time'"),
    ("0.84,12001,-0.069,1,0.0,x", "non-numeric value 'x' in column 'motion_angle'"),
    ("0.84,p12,-0.069,-3.509,0.0,0.0", "unknown id format 'p12' in column 'person_id' (ids must be integers)"),
    ("0.84,12.5,-0.069,-3.509,0.0,0.0", "unknown id format '12.5' in column 'person_id' (ids must be integers)"),
    ("0.84,12001,45210,-3509,0.0,0.0", "coordinates up to 45210 look like millimetres; this format is in metres"),
])
def test_thor_bad_lines(tmp_path, line3, message):
    p = write(tmp_path / "run.csv", "0.02,12001,-0.046,-3.443,0.141,2.356\n0.43,12001,-0.077,-3.491,0.1,-1.571\n"
                                   + line3 + "\n")
    assert refused(thor.read, p) == f"{p}:3: {message}"


def test_thor_velocity_is_not_checked(tmp_path):
    p = write(tmp_path / "run.csv", "0.02,12001,-0.046,-3.443,junk,2.356\n")
    assert len(thor.read(p)) == 1


# ----------------------------------------------------------------------------------------------- magni

MAGNI_HEADER = "Time,frame_id,x,y,z,ag_id,data_label,map_name,tracklet_id"


def magni_line(t, x, y, agent, tracklet):
    return f"{t},{round(t * 100)},{x},{y},1.7,Helmet_{agent},Visitors-Alone,3009_map.png,{tracklet}.0"


def magni_file(path, blocks):
    """blocks: (agent, tracklet, t0, n) in file order; x = t, y = agent."""
    lines = [MAGNI_HEADER]
    for agent, tracklet, t0, n in blocks:
        for i in range(n):
            t = round(t0 + 0.4 * i, 2)
            lines.append(magni_line(t, t, agent, agent, tracklet))
    return write(path, "\n".join(lines) + "\n")


def test_magni_values_and_runs(tmp_path):
    p = magni_file(tmp_path / "Scenario_9.csv", [
        (3, 0, 0.01, 2), (3, 1, 0.81, 2),  # run 1: agent 3, two tracklets
        (9, 2, 0.41, 2),                    # run 1: agent 9 (Time back to 0.41: new agent, same run)
        (9, 3, 0.01, 2),                    # same agent, clock restarted -> run 2
        (3, 4, 0.05, 1),                    # run 2: agent 3
        (8, 5, 0.01, 1),                    # run 2: agent 8, new in this run
        (3, 6, 0.01, 1),                    # agent 3 again, after another agent -> run 3
    ])
    out = magni.read(p)
    r1, r2, r3 = "Scenario_9_run01", "Scenario_9_run02", "Scenario_9_run03"
    assert_rows(out, [
        (r1, 0.01, 0, 0.01, 3.0), (r1, 0.41, 0, 0.41, 3.0), (r1, 0.81, 1, 0.81, 3.0), (r1, 1.21, 1, 1.21, 3.0),
        (r1, 0.41, 2, 0.41, 9.0), (r1, 0.81, 2, 0.81, 9.0),
        (r2, 0.01, 3, 0.01, 9.0), (r2, 0.41, 3, 0.41, 9.0), (r2, 0.05, 4, 0.05, 3.0),
        (r2, 0.01, 5, 0.01, 8.0), (r3, 0.01, 6, 0.01, 3.0),
    ], RAW)
    agents = magni.read(p, ids="agent")
    assert list(agents.id) == [3, 3, 3, 3, 9, 9, 9, 9, 3, 8, 3]
    assert list(agents.scene) == list(out.scene)


def test_magni_header_only_needed_columns_any_order(tmp_path):
    p = write(tmp_path / "m.csv", "tracklet_id,ag_id,y,x,Time\n7,Helmet_10,2.5,-1.25,3.21\n")
    assert_rows(magni.read(p), [("m_run01", 3.21, 7, -1.25, 2.5)], RAW)


@pytest.mark.parametrize("line, message", [
    (magni_line(0.81, 1, 2, 3, 0)[:-4], "expected 9 columns like the header's line 1, found 8"),
    (magni_line(0.81, 1, 2, 3, 0) + ",x", "expected 9 columns like the header's line 1, found 10"),
    (magni_line(0.81, "1,2", 2, 3, 0).replace("1,2,2", "one,2"), "non-numeric value 'one' in column 'x'"),
    (magni_line(0.81, 1, "inf", 3, 0), "non-finite value 'inf' in column 'y'"),
    (magni_line(0.81, 1, 2, 3, 0).replace("0.0", "t0"), "unknown id format 't0' in column 'tracklet_id' (ids must be integers)"),
    (magni_line(0.81, 1, 2, 3, 0).replace("Helmet_3", "Helmet"),
     "unknown id format 'Helmet' in column 'ag_id' (expected e.g. Helmet_3)"),
    (magni_line(0.81, 3926.0, -455.9, 3, 0), "coordinates up to 3926 look like millimetres; this format is in metres"),
    (magni_line(0.01, 1, 2, 3, 0), "Time 0.01 of tracklet 0 does not increase"),
    (magni_line(0.81, 1, 2, 4, 0), "tracklet 0 mixes two agents"),
])
def test_magni_bad_lines(tmp_path, line, message):
    p = write(tmp_path / "m.csv", "\n".join([MAGNI_HEADER, magni_line(0.01, 1, 2, 3, 0), magni_line(0.41, 1, 2, 3, 0),
                                             line]) + "\n")
    assert refused(magni.read, p) == f"{p}:4: {message}"


def test_magni_bad_files(tmp_path):
    p = write(tmp_path / "m.csv", "Time,frame_id,x,y,ag_id\n0.01,1,0,0,Helmet_1\n")
    assert refused(magni.read, p).startswith(f"{p}: missing columns ['tracklet_id'] (need Time, x, y, ag_id, tracklet_id")
    p = write(tmp_path / "h.csv", MAGNI_HEADER + "\n")
    assert refused(magni.read, p) == f"{p}: no data rows (only a header)"
    p = magni_file(tmp_path / "split.csv", [(3, 0, 0.01, 1), (3, 1, 0.41, 1), (3, 0, 0.81, 1)])
    assert refused(magni.read, p) == (f"{p}:4: tracklet 0 continues here after other rows "
                                      "(the rows of a tracklet must be contiguous)")


# ----------------------------------------------------------------------------------------------- trajnet++

def ndjson(path, objs, tail=""):
    return write(path, "".join(json.dumps(o) + "\n" for o in objs) + tail)


def scene(sid=0, p=1, s=780, e=980, fps=2.5):
    d = {"id": sid, "p": p, "s": s, "e": e}
    if fps is not None:
        d.update(fps=fps, tag=[1, []])
    return {"scene": d}


def track(f, p, x, y):
    return {"track": {"f": f, "p": p, "x": x, "y": y}}


def test_trajnetpp_eth_frames(tmp_path):
    p = ndjson(tmp_path / "biwi_eth.ndjson", [scene(), scene(1, 2), track(780, 1, 1.0, 2.0), track(790, 1, 1.5, 2.25),
                                               track(780, 2, -3.0, 4.0), track(800, 1, 2.0, 2.5)])
    out = trajnetpp.read(p)
    # fps 2.5 (rows per second) x frame step 10 -> 25 frames per second: t = f / 25
    assert_rows(out, [("biwi_eth", 31.2, 1, 1.0, 2.0), ("biwi_eth", 31.6, 1, 1.5, 2.25), ("biwi_eth", 31.2, 2, -3.0, 4.0),
                      ("biwi_eth", 32.0, 1, 2.0, 2.5)], RAW)
    assert list(trajnetpp.read(p, frame_rate=10.0).t) == pytest.approx([78.0, 79.0, 78.0, 80.0])
    assert list(resample(out, 2.5, 1.0, str(p)).t) == [31.2, 31.2, 31.6, 32.0]


def test_trajnetpp_synthetic_step_one_and_default_fps(tmp_path):
    p = ndjson(tmp_path / "orca.ndjson", [scene(fps=None), track(0, 1, 0.0, 0.0), track(1, 1, 0.5, 0.0),
                                          track(2, 1, 1.0, 0.0), track(5, 1, 2.5, 0.0)])
    assert list(trajnetpp.read(p).t) == pytest.approx([0.0, 0.4, 0.8, 2.0])  # step 1 at the default --fps 2.5
    assert list(trajnetpp.read(p, fps=5.0).t) == pytest.approx([0.0, 0.2, 0.4, 1.0])
    p2 = ndjson(tmp_path / "wild.ndjson", [scene(fps=2), track(0, 1, 0, 0), track(5, 1, 0, 0), track(10, 1, 0, 0)])
    assert list(trajnetpp.read(p2, fps=7.0).t) == pytest.approx([0.0, 0.5, 1.0])  # the scene's fps 2 wins over --fps


@pytest.mark.parametrize("last, message", [
    ('{"track": {"f": 800, "p": 1, "x": 1.0, "y"', "invalid JSON (Expecting ':' delimiter at column 43); truncated file?"),
    ("[1, 2]", 'expected {"scene": {...}} or {"track": {...}}, found list'),
    ('{"track": {"f": 800, "p": 1}, "x": 1}', 'expected {"scene": {...}} or {"track": {...}}, found [\'track\', \'x\']'),
    ('{"person": {"f": 800}}', 'expected {"scene": {...}} or {"track": {...}}, found [\'person\']'),
    ('{"track": {"f": 800, "p": 1, "x": 1.0}}', "track line lacks the keys ['y'] (needs f, p, x, y)"),
    ('{"track": [800, 1, 1.0, 2.0]}', "the track value must be an object, found list"),
    ('{"track": {"f": 800, "p": "ped1", "x": 1.0, "y": 2.0}}', "unknown id format 'ped1' for track 'p' (ids must be integers)"),
    ('{"track": {"f": 800, "p": 1.5, "x": 1.0, "y": 2.0}}', "unknown id format 1.5 for track 'p' (ids must be integers)"),
    ('{"track": {"f": 800, "p": 1, "x": null, "y": 2.0}}', "non-numeric value None for track 'x'"),
    ('{"track": {"f": 800, "p": 1, "x": "1.0", "y": 2.0}}', "non-numeric value '1.0' for track 'x'"),
    ('{"track": {"f": 800, "p": 1, "x": 1.0, "y": NaN}}', "non-finite value nan for track 'y'"),
    ('{"track": {"f": Infinity, "p": 1, "x": 1.0, "y": 2.0}}', "non-finite value inf for track 'f'"),
    ('{"track": {"f": 800, "p": 1, "x": 1.0, "y": 2.0, "prediction_number": 0}}',
     "track row with 'prediction_number': a prediction file, not data"),
    ('{"scene": {"id": 3, "p": 1, "s": 900, "e": 800}}', "scene start frame s=900 is after its end e=800"),
    ('{"scene": {"id": 3, "p": 1, "s": 800}}', "scene line lacks the keys ['e'] (needs id, p, s, e)"),
    ('{"scene": {"id": 3, "p": 1, "s": 800, "e": 900, "fps": 0}}', "scene fps must be positive, got 0"),
    ('{"track": {"f": 800, "p": 1, "x": 13200.0, "y": 5850.0}}',
     "coordinates up to 13200 look like millimetres; this format is in metres"),
])
def test_trajnetpp_bad_lines(tmp_path, last, message):
    p = ndjson(tmp_path / "t.ndjson", [scene(), track(780, 1, 1.0, 2.0), track(790, 1, 1.5, 2.0)], tail=last + "\n")
    assert refused(trajnetpp.read, p) == f"{p}:4: {message}"


def test_trajnetpp_bad_files(tmp_path):
    p = ndjson(tmp_path / "s.ndjson", [scene(), scene(1)])
    assert refused(trajnetpp.read, p) == f"{p}: no track rows (2 scene lines only)"
    p = ndjson(tmp_path / "f.ndjson", [scene(fps=2.5), scene(1, fps=2.0), track(0, 1, 0, 0), track(1, 1, 0, 0)])
    assert refused(trajnetpp.read, p) == f"{p}: scene lines disagree on fps: 2 (line 2), 2.5 (line 1); pass --frame-rate"
    assert list(trajnetpp.read(p, frame_rate=1.0).t) == [0.0, 1.0]
    p = ndjson(tmp_path / "one.ndjson", [scene(), track(780, 1, 0, 0), track(780, 2, 0, 0)])
    assert refused(trajnetpp.read, p) == f"{p}: cannot infer the frame step (no pedestrian has two rows); pass --frame-rate"
    assert list(trajnetpp.read(p, frame_rate=25.0).t) == [31.2, 31.2]
    assert "--frame-rate must be a positive number" in refused(trajnetpp.read, p, frame_rate=-1.0)


# ----------------------------------------------------------------------------------------------- generic

def test_generic_header_scene_heading_units(tmp_path):
    p = write(tmp_path / "mine.csv", "seq,time,person,px,py,yaw,other\n"
                                     "A,1500,3,250,-100,0.5,x\n"
                                     "A,1900,3,260,-90,0.6,y\n"
                                     "B,0,3,0,0,-3.0,z\n")
    out = generic.read(p, columns="t=time,id=person,x=px,y=py,scene=seq,heading=yaw", unit="cm", time_unit="ms")
    assert_rows(out, [("A", 1.5, 3, 2.5, -1.0, 0.5), ("A", 1.9, 3, 2.6, -0.9, 0.6), ("B", 0.0, 3, 0.0, 0.0, -3.0)],
                RAW + ["heading"])


def test_generic_no_header_frames_and_delimiters(tmp_path):
    want = [("lab", 0.4, 1, 1.0, 2.0), ("lab", 0.8, 1, 1.5, 2.5)]
    opts = dict(columns="t=0,id=1,x=2,y=3", no_header=True, time_unit="frame", frame_rate=25.0, scene="lab")
    for name, text, delim in [("a.tsv", "10\t1\t1.0\t2.0\n20\t1\t1.5\t2.5\n", "auto"),
                              ("b.txt", "  10  1 1.0   2.0\n\n20 1 1.5 2.5\n", "auto"),
                              ("c.csv", "10;1;1.0;2.0\n20;1;1.5;2.5\n", "semicolon"),
                              ("d.csv", "10|1|1.0|2.0\n20|1|1.5|2.5\n", "|"),
                              ("e.csv", '10,"1",1.0,2.0\n20,"1",1.5,2.5\n', "comma")]:
        assert_rows(generic.read(write(tmp_path / name, text), delimiter=delim, **opts), want, RAW)
    p = write(tmp_path / "mm.csv", "t,id,x,y\n0.0,1,1500,-250\n")
    assert_rows(generic.read(p, unit="mm"), [("mm", 0.0, 1, 1.5, -0.25)], RAW)


@pytest.mark.parametrize("text, opts, message", [
    ("t,id,x\n0,1,2\n", {}, "{p}: missing columns ['y'] (the header has ['t', 'id', 'x'])"),
    ("t,id,x,y\n0,1,2,3\n0.4,1,2,3,4\n", {}, "{p}:3: expected 4 columns like the header's line 1, found 5"),
    ("t,id,x,y\n\n0,1,2\n", {}, "{p}:3: expected 4 columns like the header's line 1, found 3"),
    ("0,1,2,3\n0.4,1,2\n", {"no_header": True, "columns": "t=0,id=1,x=2,y=3"},
     "{p}:2: expected 4 columns like the first line's line 1, found 3"),
    ("0,1,2\n", {"no_header": True, "columns": "t=0,id=1,x=2,y=3"}, "{p}: column index 3 out of range: the file has 3 columns"),
    ("t,id,x,y\n0,1,2,3\n0.4,1,two,3\n", {}, "{p}:3: non-numeric value 'two' in column 'x'"),
    ("t,id,x,y\n0,1,2,3\n-inf,1,2,3\n", {}, "{p}:3: non-finite value '-inf' in column 't'"),
    ("t,id,x,y\n0,ped_1,2,3\n0,ped_2,2,3\n", {},
     "{p}:2: unknown id format 'ped_1' in column 'id' (ids must be integers) (2 such rows)"),
    ("t,id,x,y\n0,1,2,3\n0.4,1,45210,3\n", {},
     "{p}:3: coordinates up to 45210 look like millimetres; --unit m gives metres above 1000; pass the right --unit "
     "(or --allow-large-coordinates for e.g. UTM)"),
    ("t,id,x,y\n0,1,2,3\n0.4,1,4521000,3\n", {"unit": "mm"},
     "{p}:3: coordinates up to 4.521e+06 mm = 4521 m cannot be a pedestrian scene; --unit mm gives metres above 1000; "
     "pass the right --unit (or --allow-large-coordinates for e.g. UTM)"),
    ("t,id,x,y\n", {}, "{p}: no data rows (only a header)"),
    ("t,id,x,y\n0,1,2,3\n", {"time_unit": "frame"}, "{p}: --time-unit frame needs --frame-rate (frames per second)"),
    ("t,id,x,y\n0,1,2,3\n", {"columns": "t=t,id=id,x=x"}, "{p}: --columns lacks the required fields ['y'] (need t, id, x, y)"),
    ("t,id,x,y\n0,1,2,3\n", {"columns": "t=t,id=id,x=x,y=y,z=z"},
     "{p}: --columns: unknown field 'z' (fields: t, id, x, y, scene, heading)"),
    ("t,id,x,y\n0,1,2,3\n", {"columns": "t=0,id=1,x=2,y=y", "no_header": True},
     "{p}: --columns: with --no-header columns are 0-based indices, got 'y'"),
    ("t,id,x,y,s\n0,1,2,3,a\n", {"columns": "t=t,id=id,x=x,y=y,scene=s", "scene": "lab"},
     "{p}: give either a scene column in --columns or --scene, not both"),
    ("t,id,x,y,s\n0,1,2,3,a\n0,2,2,3,\n", {"columns": "t=t,id=id,x=x,y=y,scene=s"}, "{p}:3: empty value in column 's' (scene)"),
    ("t,id,x,y\n0,1,2,3\n", {"delimiter": "ab"},
     "{p}: --delimiter must be auto, comma, tab, semicolon, whitespace or one character, got 'ab'"),
])
def test_generic_bad_input(tmp_path, text, opts, message):
    p = write(tmp_path / "g.csv", text)
    assert refused(generic.read, p, **opts) == message.format(p=p)


def test_generic_large_coordinates_allowed(tmp_path):
    p = write(tmp_path / "utm.csv", "t,id,x,y\n0,1,500123.5,6400000.25\n")
    out = generic.read(p, allow_large_coordinates=True)
    assert out.x.iloc[0] == 500123.5 and out.y.iloc[0] == 6400000.25


# ----------------------------------------------------------------------------------------------- shared data

THOR_README = {  # data/README.md, section 2
    "thor1/exp-1-run-2.csv": dict(rows=2180, ids=87, t=(0.02, 255.02), x=(-5.22, 6.02), y=(-5.92, 7.59), first=12001),
    "thor3/exp-3-run-2.csv": dict(rows=2721, ids=126, t=(0.02, 290.66), x=(-5.25, 6.72), y=(-6.00, 8.48), first=32001),
}


@pytest.mark.parametrize("name", sorted(THOR_README))
def test_shared_thor_matches_readme(name):
    path = shared_data() / "thor_cliff" / name
    want = THOR_README[name]
    out = thor.read(path)
    s = summary(out)
    assert s["n_rows"] == want["rows"] and s["n_tracks"] == want["ids"] and s["n_scenes"] == 1
    assert (s["t_min"], s["t_max"]) == pytest.approx(want["t"])
    assert (out.x.min(), out.x.max()) == pytest.approx(want["x"], abs=0.005)
    assert (out.y.min(), out.y.max()) == pytest.approx(want["y"], abs=0.005)
    assert out.id.min() == want["first"] and out.scene.iloc[0] == Path(name).stem
    assert s["median_dt_s"] == pytest.approx(0.41) and not out.duplicated(["t", "id"]).any()
    assert (out.heading.abs() <= 3.142).all()  # motion_angle in radians, pi written as 3.142
    r = resample(out, 2.5, 1.0, str(path))
    k = r.t.to_numpy() * 2.5
    assert np.array_equal(r.t.to_numpy(), np.round(k) / 2.5)  # exactly on the grid
    assert summary(r)["rate_hz"] == pytest.approx(2.5)
    per_t = r.groupby("t").size()
    assert per_t.max() > 1  # people now share time steps (before: ~1.2 per distinct timestamp)


def test_shared_magni_tracklets_and_runs():
    path = shared_data() / "thor_magni_sc5" / "Scenario_5.csv"
    out = magni.read(path)
    s = summary(out)
    assert s["n_rows"] == 10040 and s["n_tracks"] == 502 and out.id.nunique() == 502
    assert (out.groupby("id").size() == 20).all()
    assert (s["t_min"], s["t_max"]) == pytest.approx((0.01, 333.21))
    assert (out.x.min(), out.x.max()) == pytest.approx((-4.96, 8.09), abs=0.005)
    assert (out.y.min(), out.y.max()) == pytest.approx((-3.92, 3.71), abs=0.005)
    assert sorted(out.scene.unique()) == [f"Scenario_5_run0{r}" for r in (1, 2, 3, 4)]
    agents = magni.read(path, ids="agent")
    blocks = [list(pd.unique(g.id)) for _, g in agents.groupby("scene", sort=True)]
    assert blocks == [[3, 9, 8, 10], [10, 8, 1, 3, 6], [10, 1, 6, 3, 8], [3, 8, 9, 10]]  # data/README.md
    assert not agents.duplicated(["scene", "id", "t"]).any()  # no (Time, agent) clash inside a run
    r = resample(out, 2.5, 1.0, str(path))
    assert (r.groupby(["scene", "id"]).size() == 19).all()  # samples at 0.01 + 0.4 k: 19 grid points in 7.6 s
