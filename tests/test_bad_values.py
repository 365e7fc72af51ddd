"""Wrong units and absurd or cut values are refused by every reader (data_prep/plausibility.py), one line naming the
file (and line, message or frame) and the cause; command-level refusals write nothing."""
from __future__ import annotations

import json

import numpy as np
import pandas as pd
import pytest
from _util import refused
from test_formats_robot import T0, atc_row, write_ros2

from configs.schema import DataConfig
from data_prep import plausibility
from data_prep.__main__ import main
from data_prep.formats import atc, eth_ucy, generic, jrdb, magni, mcap_tracks, thor, trajnetpp
from data_prep.prepare import prepare
from data_prep.tracks import read_tracks_csv, validate_tracks

# two people walking at 1 m/s for 1.6 s, sampled every 0.4 s, in a 1.6 m scene: (t, id, x, y) in metres
WALK = [(0.4 * k, pid, x, y) for k in range(5)
        for pid, x, y in ((1, -0.8 + 0.4 * k, 0.2), (2, 0.3, -0.8 + 0.4 * k))]
MM = 1000.0  # the same walk written in millimetres


def scaled(scale=1.0, rows=WALK, big=None):
    """rows with x, y times scale; big=(row, value) puts one absurd x."""
    out = [(t, pid, x * scale, y * scale) for t, pid, x, y in rows]
    if big is not None:
        i, v = big
        t, pid, _, y = out[i]
        out[i] = (t, pid, v, y)
    return out


def num(v):
    return f"{v:.7f}" if abs(v) < 1e9 else repr(v)


# ---------------------------------------------------------------------------- writers, one per format
# each: (tmp_path, rows, **kw) -> path; data line of rows[i]: LINE[fmt](i)

def w_eth(tmp_path, rows, end="\n"):
    p = tmp_path / "walk.txt"
    p.write_text("\n".join(f"{round(t * 25)}\t{pid}.0\t{num(x)}\t{num(y)}" for t, pid, x, y in rows) + end)
    return p


def w_thor(tmp_path, rows, end="\n"):
    p = tmp_path / "walk.csv"
    p.write_text("\n".join(f"{t:.2f},{pid},{num(x)},{num(y)},1.1,0.500" for t, pid, x, y in rows) + end)
    return p


def w_magni(tmp_path, rows, end="\n"):
    p = tmp_path / "Scenario.csv"
    rows = sorted(rows, key=lambda r: (r[1], r[0]))  # tracklets contiguous, in time order
    p.write_text("Time,ag_id,tracklet_id,x,y\n"
                 + "\n".join(f"{t:.2f},Helmet_{pid},{pid},{num(x)},{num(y)}" for t, pid, x, y in rows) + end)
    return p


def w_generic(tmp_path, rows, end="\n"):
    p = tmp_path / "walk.csv"
    p.write_text("t,id,x,y\n" + "\n".join(f"{t:.2f},{pid},{num(x)},{num(y)}" for t, pid, x, y in rows) + end)
    return p


def w_raw(tmp_path, rows, end="\n"):
    p = tmp_path / "tracks.csv"
    p.write_text("scene,t,id,x,y\n" + "\n".join(f"s,{t:.2f},{pid},{num(x)},{num(y)}" for t, pid, x, y in rows) + end)
    return p


def w_trajnetpp(tmp_path, rows, end="\n"):
    p = tmp_path / "walk.ndjson"
    lines = [json.dumps({"scene": {"id": 0, "p": 1, "s": 0, "e": 4, "fps": 2.5}})]
    lines += [json.dumps({"track": {"f": round(t * 2.5), "p": pid, "x": x, "y": y}}) for t, pid, x, y in rows]
    p.write_text("\n".join(lines) + end)
    return p


def w_jrdb(tmp_path, rows, end="\n"):
    labels = {}
    for t, pid, x, y in rows:
        box = {"cx": x, "cy": y, "cz": 0.8, "l": 0.5, "w": 0.5, "h": 1.7, "rot_z": 0.0}
        labels.setdefault(f"{round(t * 15):06d}.pcd", []).append({"label_id": f"pedestrian:{pid}", "box": box})
    p = tmp_path / "walk.json"
    p.write_text(json.dumps({"labels": labels}))
    return p


def w_mcap(tmp_path, rows, end="\n"):
    msgs = {}
    for t, pid, x, y in rows:
        msgs.setdefault(round(t * 1e9), []).append((pid, False, x, y, 0.0))
    p = tmp_path / "walk.mcap"
    return write_ros2(p, [((1700000000 + ns // 10**9, ns % 10**9), tr) for ns, tr in sorted(msgs.items())])


def w_atc(tmp_path, rows, end="\n"):
    """ATC is in millimetres: rows in metres are written x 1000."""
    p = tmp_path / "atc-day.csv"
    p.write_text("\n".join(atc_row(T0 + t, pid, f"{x * 1000:.1f}", f"{y * 1000:.1f}") for t, pid, x, y in rows) + end)
    return p


READERS = {  # name: (writer, reader, line of rows[i] in the file, or None where a file has no lines)
    "eth_ucy": (w_eth, eth_ucy.read, lambda i: i + 1),
    "thor": (w_thor, thor.read, lambda i: i + 1),
    "magni": (w_magni, magni.read, None),
    "generic": (w_generic, generic.read, lambda i: i + 2),
    "prepare": (w_raw, read_tracks_csv, lambda i: i + 2),
    "trajnetpp": (w_trajnetpp, trajnetpp.read, lambda i: i + 2),
    "jrdb": (w_jrdb, jrdb.read, None),
    "mcap": (w_mcap, mcap_tracks.read, None),
    "atc": (w_atc, atc.read, lambda i: i + 1),
}
TEXT = ("eth_ucy", "thor", "magni", "generic", "prepare", "atc")


@pytest.mark.parametrize("fmt", list(READERS))
def test_metres_are_read(fmt, tmp_path):
    write, read, _ = READERS[fmt]
    out = read(write(tmp_path, WALK))
    assert len(out) == len(WALK)
    assert np.abs(out["x"]).max() == pytest.approx(0.8, abs=1e-9)


# ------------------------------------------------------------------------------ 1. millimetres as metres

@pytest.mark.parametrize("fmt", [f for f in READERS if f != "atc"])
def test_millimetres_read_as_metres(fmt, tmp_path):
    write, read, _ = READERS[fmt]
    p = write(tmp_path, scaled(MM))  # |x|, |y| <= 800: below the 1000 m bound of the text formats
    msg = refused(read, p)
    assert msg.startswith(str(p)), msg
    assert "median walking speed 1000 m/s over 8 moving steps" in msg, msg
    assert "positions look like millimetres, not metres" in msg, msg
    # the common case, coordinates in the thousands, is caught by the 1000 m bound where a format has one
    if fmt in ("thor", "magni", "generic", "trajnetpp"):
        p = write(tmp_path, scaled(10 * MM))
        assert "look like millimetres" in refused(read, p)


def test_atc_micrometres_and_metres(tmp_path):
    msg = refused(atc.read, w_atc(tmp_path, scaled(MM)))  # micrometres in the mm columns
    assert "median walking speed 1000 m/s" in msg and "ATC is in millimetres" in msg
    # metres in the mm columns, with one |x| >= 100 so that the "all below 100" check of the first rows passes
    p = tmp_path / "atc-metres.csv"
    p.write_text("\n".join(atc_row(T0 + t, pid, f"{x:.3f}", f"{y:.3f}") for t, pid, x, y in [(0.0, 3, 150.0, 0.2)] + WALK)
                 + "\n")
    for rate in (None, 2.5):  # as recorded, and resampled on the fly
        assert refused(atc.read, p, rate_hz=rate) == (
            f"{p}: people move at most 0.001 m/s (95th percentile of 8 moving steps) in scenes at most 0.151 m across: "
            f"positions look like metres, not millimetres; ATC is in millimetres and seconds")


# ------------------------------------------------------------------------------ 2. metres as millimetres

@pytest.mark.parametrize("fmt", [f for f in READERS if f != "atc"])
def test_positions_1000x_too_small(fmt, tmp_path):
    """A 1.6 m walk scaled down 1000x (what --unit mm does to a metre file; for the fixed-unit formats a
    file converted twice): people at 1 mm/s in a 1.6 mm scene."""
    write, read, _ = READERS[fmt]
    p = write(tmp_path, scaled(1 / MM))
    msg = refused(read, p)
    assert msg.startswith(str(p)), msg
    assert "people move at most 0.001 m/s (95th percentile of 8 moving steps) in scenes at most 0.0016 m across" \
        in msg, msg
    assert "positions look like kilometres, not metres" in msg, msg


def test_generic_unit_mm_on_a_metre_file(tmp_path):
    p = w_generic(tmp_path, WALK)
    msg = refused(generic.read, p, unit="mm")
    assert msg == (f"{p}: people move at most 0.001 m/s (95th percentile of 8 moving steps) in scenes at most "
                   f"0.0016 m across: positions look like metres, not millimetres; pass the right --unit (now mm) "
                   f"and --time-unit (now s)")
    assert len(generic.read(p, unit="m")) == len(WALK)
    # --time-unit ms on a file in seconds; --unit m on a millimetre file
    assert "median walking speed 1000 m/s" in refused(generic.read, p, time_unit="ms")
    assert "positions look like millimetres" in refused(generic.read, w_generic(tmp_path, scaled(MM)))


def test_generic_milliseconds_read_as_seconds(tmp_path):
    rows = [(t * 1000, pid, x + 10 * (pid == 2), y) for t, pid, x, y in WALK]  # a 12 m scene, t in ms
    p = w_generic(tmp_path, rows)
    assert refused(generic.read, p) == (
        f"{p}: people move at most 0.001 m/s (95th percentile of 8 moving steps) with samples a median 400 s apart: "
        f"times look like milliseconds, not seconds; pass the right --unit (now m) and --time-unit (now s)")
    assert len(generic.read(p, time_unit="ms")) == len(WALK)


def test_standing_people_and_single_rows_are_not_judged(tmp_path):
    still = [(0.4 * k, pid, 0.001 * pid, 0.0) for k in range(5) for pid in (1, 2)]  # exact repeats: no moving step
    for fmt, (write, read, _) in READERS.items():
        if fmt != "atc":  # (ATC's own first-rows check takes |x|, |y| < 100 mm for metres)
            assert len(read(write(tmp_path, still))) == 10, fmt
    # a slow crowd in a big scene is people, not a unit error
    slow = [(0.4 * k, pid, 5.0 * pid + 0.001 * k, 0.0) for k in range(5) for pid in (1, 2)]
    assert len(read_tracks_csv(w_raw(tmp_path, slow))) == 10


# ---------------------------------------------------------------------------------- 3. absurd values

BIG_ROW = 5  # WALK[5]: person 2 at t = 0.8 s


@pytest.mark.parametrize("fmt", list(READERS))
def test_1e300_is_refused_naming_the_line(fmt, tmp_path):
    write, read, line = READERS[fmt]
    p = write(tmp_path, scaled(big=(BIG_ROW, 1e300)))  # (w_atc writes it as 1e303 mm: "x / 1000 value 1e+300")
    msg = refused(read, p)
    where = {"magni": f"{p}:9",  # rows sorted by tracklet: person 2's third row is data row 8
             "jrdb": f"{p}: frame 000012.pcd, pedestrian:2",
             "mcap": f"{p}: message 3 on /spencer/perception/tracked_persons: track_id 2"}
    start = where.get(fmt) or f"{p}:{line(BIG_ROW)}"
    assert msg.startswith(start + ": "), msg
    assert "1e+300 is beyond ±1e+08 m: not a position in metres" in msg, msg


def test_generic_1e300_with_large_coordinates_allowed_and_in_other_columns(tmp_path):
    p = w_generic(tmp_path, scaled(big=(BIG_ROW, 1e300)))
    assert refused(generic.read, p, allow_large_coordinates=True) == (
        f"{p}:7: x value 1e+300 is beyond ±1e+08 m: not a position in metres")
    # UTM-sized coordinates stay accepted with --allow-large-coordinates
    utm = [(t, pid, x + 4.5e5, y + 5.6e6) for t, pid, x, y in WALK]
    assert generic.read(w_generic(tmp_path, utm), allow_large_coordinates=True)["y"].max() > 5.6e6
    p.write_text("t,id,x,y,yaw\n0,1,0,0,0\n0.4,1,0.5,0,1e300\n")
    assert refused(generic.read, p, columns="t=t,id=id,x=x,y=y,heading=yaw") == (
        f"{p}:3: yaw value 1e+300 is beyond ±1e+06 rad: not an angle in radians")
    p.write_text("t,id,x,y\n0,1,0,0\n1e300,1,0.5,0\n")
    assert refused(generic.read, p).startswith(f"{p}:3: t value 1e+300 is beyond ±1e+10 s: not a time in seconds")
    p.write_text("t,id,x,y\n1700000000000,1,0,0\n1700000000400,1,0.5,0\n")  # unix ms read as s
    assert refused(generic.read, p).startswith(f"{p}:2: t value 1.7e+12 is beyond ±1e+10 s: not a time in seconds "
                                               f"(milliseconds")
    assert len(generic.read(p, time_unit="ms")) == 2


def test_other_absurd_values(tmp_path):
    p = tmp_path / "walk.txt"
    p.write_text("0\t1.0\t0.0\t0.0\n1e300\t1.0\t0.5\t0.0\n")
    assert refused(eth_ucy.read, p) == f"{p}:2: frame / fps value 4e+298 is beyond ±1e+10 s: not a time in seconds " \
                                       f"(milliseconds, microseconds or nanoseconds?)"
    p = tmp_path / "j.json"
    box = {"cx": 0.0, "cy": 0.0, "rot_z": 10**400}
    p.write_text(json.dumps({"labels": {"000000.pcd": [{"label_id": "pedestrian:1", "box": box}]}}))
    assert refused(jrdb.read, p).startswith(f"{p}: frame 000000.pcd, pedestrian:1: box field 'rot_z' is not finite: 1")
    p.write_text(json.dumps({"labels": {"1" + "0" * 30 + ".pcd": []}}))
    assert "is beyond 1e+10 s: not a frame number" in refused(jrdb.read, p)
    p = tmp_path / "t.ndjson"
    p.write_text('{"track": {"f": 0, "p": 1, "x": 0, "y": 0}}\n{"track": {"f": 1, "p": 1, "x": 1%s, "y": 0}}\n'
                 % ("0" * 400))
    assert refused(trajnetpp.read, p).startswith(f"{p}:2: non-finite value 1000000000")


def test_1e300_never_reaches_prepared_arrays(tmp_path):
    rows = scaled(big=(BIG_ROW, 1e300))
    df = pd.DataFrame(rows, columns=["t", "id", "x", "y"]).assign(scene="s")
    assert refused(validate_tracks, df, "mem") == (
        "mem: 1 values beyond ±1e+08 m in column 'x' (first at data row 6: '1e+300'): not a position in metres")
    assert refused(prepare, df, DataConfig(), "mem").startswith("mem: 1 values beyond ±1e+08 m in column 'x'")
    # a raw-track CSV: its line (blank lines counted)
    p = w_raw(tmp_path, rows)
    p.write_text(p.read_text().replace("\n", "\n\n", 1))
    assert refused(read_tracks_csv, p) == f"{p}:8: x value 1e+300 is beyond ±1e+08 m: not a position in metres"


# ------------------------------------------------------------------------------ 4. a cut last line

@pytest.mark.parametrize("fmt", TEXT)
def test_short_last_row_is_refused(fmt, tmp_path):
    write, read, _ = READERS[fmt]
    p = write(tmp_path, WALK)
    text = p.read_text().rstrip("\n")
    last = text.splitlines()[-1]
    p.write_text(text[: len(text) - len(last)] + last.split(",")[0].split("\t")[0][:3])  # "1.6" of "1.60,2,..."
    msg = refused(read, p)
    n = len(text.splitlines())
    assert msg.startswith(f"{p}:{n}: expected "), msg
    assert msg.endswith("found 1 (the last line has no newline: file cut short?)"), msg
    # a row with fewer fields than the header, not at the end (the raw-track CSV used to read it as NaN)
    lines = text.splitlines()
    lines[2] = "\t".join(lines[2].split("\t")[:3]) if fmt == "eth_ucy" else lines[2].rsplit(",", 1)[0]
    p.write_text("\n".join(lines) + "\n")
    msg = refused(read, p)
    assert msg.startswith(f"{p}:3: expected "), msg
    assert "file cut short" not in msg


def test_raw_csv_short_row_names_the_line(tmp_path):
    p = tmp_path / "tracks.csv"
    p.write_text("scene,t,id,x,y\ns,0.0,1,0.0,0.0\n\ns,0.4,1,0.5\ns,0.8,1,1.0,0.0\n")
    assert refused(read_tracks_csv, p) == f"{p}:4: expected 5 fields like the header, found 4"
    p.write_text("scene,t,id,x,y\ns,0.0,1,0.0,0.0\ns,0.4,1,0.5")
    assert refused(read_tracks_csv, p) == (
        f"{p}:3: expected 5 fields like the header, found 4 (the last line has no newline: file cut short?)")
    # a field that is there but empty keeps the old message
    p.write_text("scene,t,id,x,y\ns,0.0,1,0.0,0.0\ns,0.4,1,0.5,\n")
    assert refused(read_tracks_csv, p).startswith(f"{p}: 1 non-finite or non-numeric values in column 'y'")


@pytest.mark.parametrize("fmt", ["trajnetpp", "jrdb", "mcap"])
def test_cut_structured_files_are_refused(fmt, tmp_path):
    write, read, _ = READERS[fmt]
    p = write(tmp_path, WALK)
    data = p.read_bytes()
    p.write_bytes(data[: len(data) - 7])
    msg = refused(read, p)
    assert msg.startswith(str(p))
    assert {"trajnetpp": "invalid JSON", "jrdb": "truncated or invalid JSON", "mcap": "truncated or corrupt MCAP"}[fmt] \
        in msg, msg


@pytest.mark.parametrize("fmt", TEXT)
def test_last_field_cut_without_newline(fmt, tmp_path):
    """Fixed precision: the cut value has fewer decimal places than every other row; refused."""
    write, read, _ = READERS[fmt]
    p = write(tmp_path, WALK, end="")
    assert len(read(p)) == len(WALK)  # a complete file without a final newline is fine
    text = p.read_text()
    cut = text[:-2]
    p.write_text(cut)
    msg = refused(read, p)
    n = len(text.splitlines())
    value = cut.splitlines()[-1].replace("\t", ",").split(",")[-1]
    assert msg.startswith(f"{p}:{n}: the file ends without a newline inside the value {value!r}"), msg
    assert msg.endswith("file cut short?"), msg
    p.write_text(cut + "\n")  # with a newline it is read as written (no way to tell)
    assert len(read(p)) == len(WALK)


def test_variable_precision_without_newline_is_read_as_written(tmp_path):
    """THÖR's CSVs end without a newline and trim trailing zeros ("0.1", "0.18"): nothing to compare with."""
    p = tmp_path / "exp.csv"
    p.write_text("0.02,12001,-0.046,-3.443,0.141,2.356\n0.43,12001,-0.077,-3.491,0.1,-1.5\n"
                 "0.84,12001,-0.069,-3.509,0.0,0.18")
    assert thor.read(p)["heading"].tolist() == [2.356, -1.5, 0.18]
    assert plausibility.final_field_problem("0.18", ["2.356", "-1.5"]) is None
    assert "has 1 decimal places where every other row has at least 3" in \
        plausibility.final_field_problem("1.2", ["2.356", "-1.571"])
    assert "has 3 digits where every other row has at least 5" in \
        plausibility.final_field_problem("120", ["12001", "12002"])
    assert plausibility.final_field_problem("1.2e3", ["2.356"]) is None


# --------------------------------------------------------------------------------- the command line

@pytest.mark.parametrize("case", ["mm", "1e300", "short"])
def test_command_line_refuses_and_writes_nothing(case, tmp_path, capsys):
    rows = {"mm": scaled(MM), "1e300": scaled(big=(BIG_ROW, 1e300)), "short": WALK}[case]
    for fmt, cmd in (("prepare", "prepare"), ("eth_ucy", "eth_ucy"), ("generic", "generic")):
        write = READERS[fmt][0]
        p = write(tmp_path, rows)
        if case == "short":
            p.write_text(p.read_text()[:-12])
        out = tmp_path / f"out-{fmt}"
        assert main([cmd, "--input", str(p), "--out", str(out)]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and err[0].startswith(f"error: {p}"), err
        assert not out.exists()
