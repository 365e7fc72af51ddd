"""Robot-side converters (jrdb, atc, mcap): values by hand, every bad input with its message, ATC in chunks."""
from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from _util import refused
from mcap.writer import Writer as McapWriter
from mcap_ros1._vendor.genpy import dynamic as genpy_dynamic
from mcap_ros1.writer import Writer as Ros1Writer
from mcap_ros2.writer import Writer as Ros2Writer

from data_prep import formats
from data_prep.formats import atc, jrdb, mcap_tracks
from data_prep.resample import resample

COLS = ["scene", "t", "id", "x", "y", "heading"]




def assert_rows(df, want, tol=1e-12):
    """want: (scene, t, id, x, y, heading) per row, in order."""
    assert list(df.columns) == COLS
    assert df["id"].dtype == np.int64
    for c in ("t", "x", "y", "heading"):
        assert df[c].dtype == np.float64
    got = [tuple(r) for r in df.itertuples(index=False)]
    assert len(got) == len(want), (got, want)
    for g, w in zip(got, want):
        assert g[0] == w[0] and g[2] == w[2], (g, w)
        assert g[1] == pytest.approx(w[1], abs=tol) and g[3:] == pytest.approx(tuple(w[3:]), abs=tol), (g, w)


def test_registered_with_options():
    for name, mod in (("jrdb", jrdb), ("atc", atc), ("mcap", mcap_tracks)):
        assert formats.get(name) is mod
        parser = argparse.ArgumentParser()
        mod.add_arguments(parser)
        assert isinstance(mod.HELP, str) and mod.HELP
    p = argparse.ArgumentParser()
    atc.add_arguments(p)
    assert vars(p.parse_args([])) == {"rate_hz": None, "max_gap_s": 1.0, "chunksize": 500_000}
    p = argparse.ArgumentParser()
    mcap_tracks.add_arguments(p)
    assert vars(p.parse_args(["--skip-occluded"])) == {"topic": "/spencer/perception/tracked_persons",
                                                       "skip_occluded": True}
    p = argparse.ArgumentParser()
    jrdb.add_arguments(p)
    assert vars(p.parse_args([])) == {"label_rate": 15.0}


# ------------------------------------------------------------------------------------------ JRDB

def ped(n, cx, cy, rot, **extra):
    box = {"cx": cx, "cy": cy, "cz": 0.8, "l": 0.5, "w": 0.5, "h": 1.7, "rot_z": rot}
    box.update(extra)
    return {"label_id": f"pedestrian:{n}", "box": box, "attributes": {"occlusion": "Fully_visible"}}


def jrdb_file(tmp_path, labels, name="bytes-cafe_0.json"):
    p = tmp_path / name
    p.write_text(json.dumps({"labels": labels}, indent=1))
    return p


def test_jrdb_values(tmp_path):
    p = jrdb_file(tmp_path, {
        "000003.pcd": [ped(12, 1.5, -2.0, 0.25)],
        "000000.pcd": [ped(12, 1.0, -2.5, 0.5), ped(3, -4.0, 6.0, -3.0)],
        "000001.pcd": [],
    })
    out = jrdb.read(p)
    s = "bytes-cafe_0"
    assert_rows(out, [(s, 0.0, 12, 1.0, -2.5, 0.5), (s, 0.0, 3, -4.0, 6.0, -3.0), (s, 0.2, 12, 1.5, -2.0, 0.25)])
    assert jrdb.read(p, label_rate=7.5)["t"].tolist() == [0.0, 0.0, 0.4]
    (tmp_path / "other").mkdir()
    jrdb_file(tmp_path / "other", {"000010.pcd": [ped(1, 0.0, 0.0, 0.0)]}, name="b.json")
    jrdb_file(tmp_path / "other", {"000000.pcd": [ped(1, 2.0, 0.0, 0.0)]}, name="a.json")
    both = jrdb.read(tmp_path / "other")
    assert_rows(both, [("a", 0.0, 1, 2.0, 0.0, 0.0), ("b", 10 / 15, 1, 0.0, 0.0, 0.0)])


def test_jrdb_refusals(tmp_path):
    good = json.dumps({"labels": {"000000.pcd": [ped(1, 0.0, 0.0, 0.0)]}}, indent=1)
    p = tmp_path / "cut.json"
    p.write_text(good[: len(good) // 2])
    msg = refused(jrdb.read, p)
    assert msg.startswith(f"{p}: truncated or invalid JSON at line ") and " column " in msg
    p.write_text('{"labels": {"000000.pcd": [}}')
    assert refused(jrdb.read, p).startswith(f"{p}: truncated or invalid JSON at line 1 column 28")
    p.write_text(json.dumps({"frames": {}}))
    assert refused(jrdb.read, p) == f"{p}: no top-level 'labels' object (found ['frames']); is this a JRDB labels_3d file?"

    def bad(labels):
        return refused(jrdb.read, jrdb_file(tmp_path, labels, "bad.json"))

    b = tmp_path / "bad.json"
    car = dict(ped(1, 0, 0, 0), label_id="car:3")
    assert bad({"000012.pcd": [car]}) == f"{b}: unknown id format 'car:3' in frame 000012.pcd (expected 'pedestrian:<int>')"
    assert bad({"000012.pcd": [dict(car, label_id="pedestrian:x")]}).startswith(
        f"{b}: unknown id format 'pedestrian:x' in frame 000012.pcd")
    assert bad({"000012.pcd": [{"box": {}}]}).startswith(f"{b}: unknown id format 'None' in frame 000012.pcd")
    nocy = ped(4, 1.0, 2.0, 0.0)
    del nocy["box"]["cy"]
    assert bad({"000002.pcd": [nocy]}) == f"{b}: frame 000002.pcd, pedestrian:4: box lacks 'cy'"
    assert bad({"000002.pcd": [{"label_id": "pedestrian:4"}]}) == f"{b}: frame 000002.pcd, pedestrian:4: no 'box' object"
    assert bad({"000002.pcd": [ped(4, "1.0", 2.0, 0.0)]}) == (
        f"{b}: frame 000002.pcd, pedestrian:4: box field 'cx' is not a number: '1.0'")
    assert bad({"000005.pcd": [ped(7, 1, 1, 0), ped(7, 2, 2, 0)]}) == f"{b}: frame 000005.pcd: pedestrian:7 appears twice"
    assert bad({"frame.pcd": []}) == f"{b}: frame key 'frame.pcd' has no frame number (expected e.g. '000012.pcd')"
    assert bad({"000001.pcd": [], "000002.pcd": []}) == f"{b}: no labels (the file has 2 frames, none with a pedestrian)"
    assert refused(jrdb.read, tmp_path / "nope.json") == f"{tmp_path / 'nope.json'}: file or folder not found"
    assert refused(jrdb.read, p, label_rate=0.0).endswith("label rate must be a positive number of Hz, got 0.0")


# ------------------------------------------------------------------------------------------- ATC

T0 = 1351651349.820


def atc_row(t, pid, x, y, angle=0.5, z=1600, v=1200.0, facing=0.4):
    return f"{t:.3f},{pid},{x},{y},{z},{v},{angle},{facing}"


def write_lines(path: Path, lines) -> Path:
    path.write_text("".join(line + "\n" for line in lines))
    return path


def test_atc_values(tmp_path):
    p = write_lines(tmp_path / "atc-20121031.csv", [
        atc_row(T0, 9200300, 41343, -18396, angle=-2.6105),
        atc_row(T0, 9200400, -1500, 250, angle=3.1),
        "",  # blank lines are skipped
        atc_row(T0 + 0.033, 9200300, 41380, -18350, angle=-2.6),
        atc_row(T0 + 0.071, 9200400, -1450, 260, angle=-3.1),
    ])
    out = atc.read(p)
    s = "atc-20121031"
    dt1 = float(np.float64(f"{T0 + 0.033:.3f}") - np.float64(f"{T0:.3f}"))
    dt2 = float(np.float64(f"{T0 + 0.071:.3f}") - np.float64(f"{T0:.3f}"))
    assert abs(dt1 - 0.033) < 1e-6 and abs(dt2 - 0.071) < 1e-6  # float64 keeps the ms of unix times
    assert_rows(out, [(s, 0.0, 9200300, 41.343, -18.396, -2.6105), (s, 0.0, 9200400, -1.5, 0.25, 3.1),
                      (s, dt1, 9200300, 41.38, -18.35, -2.6), (s, dt2, 9200400, -1.45, 0.26, -3.1)], tol=0)
    for chunksize in (1, 2, 3):
        pd.testing.assert_frame_equal(atc.read(p, chunksize=chunksize), out, check_exact=True)


def test_atc_refusals(tmp_path):
    good = [atc_row(T0 + i * 0.03, 1, 1000 + i, 2000) for i in range(4)]
    p = tmp_path / "day.csv"

    def bad(lines, **kw):
        write_lines(p, lines)
        msgs = {refused(atc.read, p, chunksize=c, **kw) for c in (1, 2, 1000)}
        assert len(msgs) == 1, msgs  # the same message whatever the chunk size
        return msgs.pop()

    fields = "(time, person_id, x, y, z, velocity, angle_of_motion, facing_angle)"
    assert bad(good[:2] + [good[2] + ",7"] + good[3:]) == f"{p}:3: expected 8 fields {fields}, found 9"
    assert bad(good[:2] + [good[2].rsplit(",", 1)[0]] + good[3:]) == f"{p}:3: expected 8 fields {fields}, found 7"
    assert bad([good[0].rsplit(",", 1)[0]] + good[1:]) == f"{p}:1: expected 8 fields {fields}, found 7"
    assert bad([good[0] + ",1"] + good[1:]) == f"{p}:1: expected 8 fields {fields}, found 9"
    assert bad(good[:3] + [good[3].replace(",1003,", ",abc,")]) == f"{p}:4: column 'x' is not a number: 'abc'"
    assert bad(good[:3] + [good[3].replace(",1003,", ",,")]) == f"{p}:4: column 'x' is empty"
    assert bad(good[:3] + [good[3].replace(",2000,", ",inf,")]) == f"{p}:4: column 'y' is not finite: 'inf'"
    assert bad(["time,person_id,x,y,z,velocity,angle_of_motion,facing_angle"] + good) == (
        f"{p}:1: column 'time' is not a number: 'time' (ATC files have no header row)")
    assert bad(good[:1] + [good[1].replace(",1,", ",1.5,")]) == f"{p}:2: person_id 1.5 is not an integer"
    assert bad([]) == f"{p}: empty file (no data rows)"
    assert bad(["", "  "]) == f"{p}: empty file (no data rows)"
    metres = [atc_row(T0 + i * 0.03, 1, 41.3 + i, -18.4) for i in range(5)]
    assert bad(metres) == (f"{p}: coordinates look like metres; ATC is in millimetres "
                           f"(all |x|, |y| of the first 5 rows are below 100, largest 45.3)")
    # only with resampling: time order, and no second position at one time
    back = [good[0], good[2], good[1], good[3]]
    assert len(atc.read(write_lines(p, back))) == 4
    assert bad(back, rate_hz=2.5) == (f"{p}:3: time goes backwards (earlier than line 2); "
                                      f"--rate-hz needs the rows in time order, as ATC records them")
    clash = good[:2] + [good[1].replace(",1001,", ",1500,")] + good[2:]
    assert bad(clash, rate_hz=2.5) == f"{p}:3: person 1 has a second row, at another position, at the time of line 2"
    assert bad(good, rate_hz=0.0) == f"{p}: rate_hz must be a positive number, got 0.0"
    assert refused(atc.read, tmp_path / "none.csv") == f"{tmp_path / 'none.csv'}: file or folder not found"


def atc_day(tmp_path) -> Path:
    """~900 rows, irregular 25-42 ms frames; A walks at constant velocity; B has a 2.3-s gap (split);
    C is seen briefly twice (split); D is one row between grid points (dropped); one exact repeat."""
    rng = np.random.default_rng(7)
    ms = np.concatenate(([0], np.cumsum(rng.integers(25, 43, 420))))
    rows = []
    for f, t_ms in enumerate(ms):
        t = T0 + t_ms / 1000.0
        if f < 300:   # A: x = 1000 + 1200 mm/s * t, y = -500 - 300 mm/s * t (exact to 0.1 mm in the file)
            rows.append((t, 100, f"{1000 + 1.2 * t_ms:.1f}", f"{-500 - 0.3 * t_ms:.1f}", 0.25))
        if 40 <= f < 400 and not 120 <= f < 190:
            rows.append((t, 200, 5000 - 2 * f, 3000 + f, 3.0 if f % 2 else -3.0))
        if 10 <= f < 40 or 350 <= f < 380:
            rows.append((t, 150, -8000 + 5 * f, 100, -1.0))
        if f == 205:
            rows.append((t, 300, 0, 0, 0.0))
        if f == 60:
            rows.append(rows[-1])
    return write_lines(tmp_path / "atc-day.csv", [atc_row(t, pid, x, y, angle=a) for t, pid, x, y, a in rows])


def test_atc_chunks_give_the_same_table(tmp_path):
    p = atc_day(tmp_path)
    raw = atc.read(p)
    assert len(raw) == 300 + 290 + 60 + 1 + 1
    for chunksize in (1, 7, 100):
        pd.testing.assert_frame_equal(atc.read(p, chunksize=chunksize), raw, check_exact=True)

    whole = resample(raw, 2.5, 1.0, str(p))   # the reference: resampling the whole file at once
    one = atc.read(p, rate_hz=2.5, max_gap_s=1.0, chunksize=10**6)
    for chunksize in (7, 64):
        many = atc.read(p, rate_hz=2.5, max_gap_s=1.0, chunksize=chunksize)
        for ref in (one, whole):
            # resample unwraps heading with one cumulative sum over the whole table it is given, so
            # heading may differ in the last bits between batches; every other value is identical
            pd.testing.assert_frame_equal(many.drop(columns="heading"), ref.drop(columns="heading"), check_exact=True)
            np.testing.assert_allclose(many["heading"], ref["heading"], rtol=0, atol=1e-12)
        assert many.attrs["split_ids"] == whole.attrs["split_ids"]

    # by hand: the grid, the parts and their ids
    assert np.all(np.abs(one["t"] * 2.5 - np.round(one["t"] * 2.5)) < 1e-9)
    assert sorted(one["id"].unique()) == [100, 150, 200, 301, 302]
    assert one.attrs["split_ids"] == {"atc-day": {301: 150, 302: 200}}
    a = one[one["id"] == 100]
    t_a = a["t"].to_numpy()  # A's first row is the file's first: its times are the file's times
    np.testing.assert_allclose(a["x"], 1.0 + 1.2 * t_a, atol=1e-6)   # 1e-6: the unix times' float64 rounding
    np.testing.assert_allclose(a["y"], -0.5 - 0.3 * t_a, atol=1e-6)
    np.testing.assert_allclose(a["heading"], 0.25, atol=1e-12)
    assert a["t"].iloc[0] == 0.0 and len(a) == round(a["t"].iloc[-1] * 2.5) + 1
    b_first, b_second = one[one["id"] == 200], one[one["id"] == 302]
    assert b_first["t"].max() < b_second["t"].min() - 2.0  # nothing interpolated across the gap
    # B's heading flips between 3.0 and -3.0: interpolated the short way round, through pi, never near 0
    assert np.all(np.abs(one.loc[one["id"].isin([200, 302]), "heading"]) >= 3.0 - 1e-9)


# ------------------------------------------------------------------------------------------ MCAP

SEP = "=" * 80
TOPIC = "/spencer/perception/tracked_persons"
_DEPS = [
    ("geometry_msgs/PoseWithCovariance", "{g}Pose pose\nfloat64[36] covariance\n"),
    ("geometry_msgs/Pose", "{g}Point position\n{g}Quaternion orientation\n"),
    ("geometry_msgs/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/Quaternion", "float64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"),
    ("geometry_msgs/TwistWithCovariance", "{g}Twist twist\nfloat64[36] covariance\n"),
    ("geometry_msgs/Twist", "{g}Vector3 linear\n{g}Vector3 angular\n"),
    ("geometry_msgs/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
]
_PERSON = ("uint64 track_id\nbool is_occluded\nbool is_matched\nuint64 detection_id\n{age} age\n"
           "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n")


def ros1_schema() -> str:
    """TrackedPersons with its dependencies, as ROS 1 writes them (gendeps --cat)."""
    parts = [("std_msgs/Header", "uint32 seq\ntime stamp\nstring frame_id\n"),
             ("spencer_tracking_msgs/TrackedPerson", _PERSON.format(age="duration"))]
    parts += [(n, body.format(g="")) for n, body in _DEPS]   # ROS 1: same-package types unqualified
    return "Header header\nTrackedPerson[] tracks\n" + "".join(f"{SEP}\nMSG: {n}\n{b}" for n, b in parts)


def ros2_schema() -> str:
    """The same for ROS 2: every type fully qualified, builtin_interfaces for time and duration."""
    parts = [("std_msgs/Header", "builtin_interfaces/Time stamp\nstring frame_id\n"),
             ("spencer_tracking_msgs/TrackedPerson", _PERSON.format(age="builtin_interfaces/Duration"))]
    parts += [(n, body.format(g="geometry_msgs/")) for n, body in _DEPS]
    return ("std_msgs/Header header\nspencer_tracking_msgs/TrackedPerson[] tracks\n"
            + "".join(f"{SEP}\nMSG: {n}\n{b}" for n, b in parts))


def quat(yaw):
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


# header.stamp (sec, nsec) and tracks (track_id, is_occluded, x, y, yaw)
MESSAGES = [
    ((1700000000, 500_000_000), [(7, False, 1.0, 2.0, 0.5), (9, True, -3.0, 4.5, -2.0)]),
    ((1700000000, 900_000_000), [(7, False, 1.25, 2.5, 0.75)]),
    ((1700000001, 300_000_000), [(9, False, -2.5, 4.0, 3.0), (7, False, 1.5, 3.0, 1.0)]),
    ((1700000001, 700_000_000), []),
]


def expected(scene, skip_occluded=False):
    ts = [0.0, 0.4, 0.8]
    rows = []
    for (_stamp, tracks), t in zip(MESSAGES, ts):
        for tid, occl, x, y, yaw in tracks:
            if not (skip_occluded and occl):
                rows.append((scene, t, tid, x, y, yaw))
    return rows


def write_ros1(path, messages=MESSAGES, topic=TOPIC, extra=()):
    types = genpy_dynamic.generate_dynamic("spencer_tracking_msgs/TrackedPersons", ros1_schema())
    Persons, Person = types["spencer_tracking_msgs/TrackedPersons"], types["spencer_tracking_msgs/TrackedPerson"]
    with open(path, "wb") as f, Ros1Writer(f) as w:
        for i, ((sec, nsec), tracks) in enumerate(messages):
            m = Persons()
            m.header.stamp.secs, m.header.stamp.nsecs, m.header.frame_id = sec, nsec, "odom"
            for tid, occl, x, y, yaw in tracks:
                p = Person()
                p.track_id, p.is_occluded, p.is_matched = tid, occl, not occl
                p.pose.pose.position.x, p.pose.pose.position.y = x, y
                o = p.pose.pose.orientation
                o.x, o.y, o.z, o.w = quat(yaw)
                m.tracks.append(p)
            w.write_message(topic, m, log_time=(i + 1) * 1000)
        for t, msg in extra:
            w.write_message(t, msg, log_time=10**6)
    return path


def write_ros2(path, messages=MESSAGES, topic=TOPIC):
    with open(path, "wb") as f, Ros2Writer(f) as w:
        schema = w.register_msgdef("spencer_tracking_msgs/msg/TrackedPersons", ros2_schema())
        for i, ((sec, nsec), tracks) in enumerate(messages):
            msg = {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "odom"}, "tracks": [
                {"track_id": tid, "is_occluded": occl, "is_matched": not occl, "detection_id": 0,
                 "age": {"sec": 1, "nanosec": 0},
                 "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0},
                                   "orientation": dict(zip("xyzw", quat(yaw)))}, "covariance": [0.0] * 36},
                 "twist": {"twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0},
                                     "angular": {"x": 0.0, "y": 0.0, "z": 0.0}}, "covariance": [0.0] * 36}}
                for tid, occl, x, y, yaw in tracks]}
            w.write_message(topic, schema, msg, log_time=(i + 1) * 1000)
    return path


@pytest.mark.parametrize("writer", [write_ros1, write_ros2], ids=["ros1", "ros2"])
def test_mcap_values(tmp_path, writer):
    p = writer(tmp_path / "tiago_run.mcap")
    assert_rows(mcap_tracks.read(p), expected("tiago_run"))
    assert_rows(mcap_tracks.read(p, skip_occluded=True), expected("tiago_run", skip_occluded=True))


def test_mcap_without_channels_in_summary(tmp_path):
    """Valid MCAP whose summary section does not repeat the channels (or has no summary): read front to back."""
    from mcap.reader import make_reader

    good = write_ros2(tmp_path / "good.mcap")
    with open(good, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        schema = next(iter(summary.schemas.values()))
        payloads = [m.data for _, _, m in reader.iter_messages()]
    for kw in ({"repeat_channels": False, "repeat_schemas": False},
               {"repeat_channels": False, "repeat_schemas": False, "use_chunking": False, "use_statistics": False,
                "use_summary_offsets": False}):
        p = tmp_path / "bare.mcap"
        with open(p, "wb") as f:
            w = McapWriter(f, **kw)
            w.start(profile="ros2")
            cid = w.register_channel(TOPIC, "cdr", w.register_schema(schema.name, schema.encoding, schema.data))
            w.register_channel("/other", "cdr", 0)
            for i, data in enumerate(reversed(payloads)):   # log times in the right order, written reversed
                w.add_message(cid, log_time=len(payloads) - i, publish_time=0, data=data)
            w.finish()
        with open(p, "rb") as f:
            s = make_reader(f).get_summary()
            assert s is None or not s.channels
        assert_rows(mcap_tracks.read(p), expected("bare"))
        assert refused(mcap_tracks.read, p, topic="/x") == f"{p}: no topic '/x'; topics in the file: /other, {TOPIC}"


def test_mcap_ros2_schema_round_trip(tmp_path):
    """The ROS 2 schema layout above: what the writer encodes, the decoder reads back."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    p = write_ros2(tmp_path / "rt.mcap")
    with open(p, "rb") as f:
        decoded = [m for *_, m in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    assert [(m.header.stamp.sec, m.header.stamp.nanosec) for m in decoded] == [s for s, _ in MESSAGES]
    assert [(p.track_id, p.is_occluded, p.pose.pose.position.x) for p in decoded[0].tracks] == [(7, False, 1.0), (9, True, -3.0)]


def test_mcap_refusals(tmp_path):
    good = write_ros1(tmp_path / "good.mcap")
    data = good.read_bytes()

    p = tmp_path / "notes.mcap"
    p.write_text("hello, this is text\n")
    assert refused(mcap_tracks.read, p) == (f"{p}: not an MCAP file (starts with b'hello, t', "
                                            f"expected the MCAP magic b'\\x89MCAP0\\r\\n')")
    p.write_bytes(b"#ROSBAG V2.0\n" + b"\0" * 64)
    assert refused(mcap_tracks.read, p).startswith(f"{p}: a ROS 1 bag, not an MCAP file")
    p.write_bytes(data[: len(data) // 2])
    assert refused(mcap_tracks.read, p) == (f"{p}: truncated or corrupt MCAP (no closing magic at the end of its "
                                            f"{len(data) // 2} bytes: the recording was cut short or not closed)")
    p.write_bytes(data[:5])
    assert refused(mcap_tracks.read, p) == f"{p}: truncated or corrupt MCAP (only 5 bytes)"
    # a flipped byte inside the compressed chunk: caught by the chunk CRC
    from mcap.reader import make_reader

    with open(good, "rb") as f:
        chunk = make_reader(f).get_summary().chunk_indexes[0]
    broken = bytearray(data)
    broken[chunk.chunk_start_offset + chunk.chunk_length - 5] ^= 0xFF
    p.write_bytes(bytes(broken))
    assert refused(mcap_tracks.read, p).startswith(f"{p}: truncated or corrupt MCAP (")

    assert refused(mcap_tracks.read, good, topic="/tracks") == (
        f"{good}: no topic '/tracks'; topics in the file: {TOPIC}")

    String = genpy_dynamic.generate_dynamic("std_msgs/String", "string data\n")["std_msgs/String"]
    two = write_ros1(tmp_path / "two.mcap", extra=[("/chatter", String(data="hi")), ("/a", String(data="x"))])
    assert refused(mcap_tracks.read, two, topic="/x") == f"{two}: no topic '/x'; topics in the file: /a, /chatter, {TOPIC}"
    assert refused(mcap_tracks.read, two, topic="/chatter") == (
        f"{two}: topic '/chatter' carries std_msgs/String, not spencer_tracking_msgs/TrackedPersons")

    # message 2 does not decode: bytes cut short under a correct schema
    p = tmp_path / "garbage.mcap"
    with open(good, "rb") as f:
        reader = make_reader(f)
        schema = next(iter(reader.get_summary().schemas.values()))
        first = next(reader.iter_messages())[2].data
    with open(p, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros1")
        sid = w.register_schema(schema.name, schema.encoding, schema.data)
        cid = w.register_channel(TOPIC, "ros1", sid)
        w.add_message(cid, log_time=1, publish_time=1, data=first)
        w.add_message(cid, log_time=2, publish_time=2, data=first[:30])
        w.finish()
    msg = refused(mcap_tracks.read, p)
    assert msg.startswith(f"{p}: message 2 on {TOPIC}: cannot decode (")

    empty = write_ros1(tmp_path / "empty.mcap", messages=[((5, 0), [])])
    assert refused(mcap_tracks.read, empty) == f"{empty}: no tracked persons in the 1 message on '{TOPIC}'"
    dup = write_ros2(tmp_path / "dup.mcap", messages=[((5, 0), [(3, False, 0, 0, 0), (3, False, 1, 1, 0)])])
    assert refused(mcap_tracks.read, dup) == (f"{dup}: track_id 3 appears twice at header.stamp 5.000000000 "
                                              f"(message 1 on {TOPIC})")
    nan = write_ros2(tmp_path / "nan.mcap", messages=[((5, 0), [(3, False, float("nan"), 0, 0)])])
    assert refused(mcap_tracks.read, nan) == f"{nan}: message 1 on {TOPIC}: track_id 3 has a non-finite position (nan, 0.0)"
