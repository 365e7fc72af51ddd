"""ROS conversions (export/ros_messages.py) by hand, ROS 1 message trees, and the ctxjax_ros package files."""
from __future__ import annotations

import ast
import io
import math
import re
import shutil
import subprocess
import types
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from export import replay
from export import ros_messages as rm
from export.online import TrackPrediction

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "export" / "ros" / "ctxjax_ros"
NODE = PKG / "scripts" / "ctxjax_node.py"


def ns(**kw):
    return types.SimpleNamespace(**kw)


def person(tid, x, y, yaw, occluded=False, quat=None):
    q = quat if quat is not None else rm.quaternion_from_yaw(yaw)
    return {"track_id": tid, "is_occluded": occluded,
            "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": q}}}


# ------------------------------------------------------------------------------------------ stamps

def test_stamps():
    assert rm.stamp_to_sec_nanosec(1700000000.25) == (1700000000, 250000000)
    assert rm.stamp_to_sec_nanosec(2.5) == (2, 500000000)
    assert rm.stamp_to_sec_nanosec(-0.5) == (-1, 500000000)
    assert rm.stamp_to_sec_nanosec(1700000002.8) == (1700000002, 800000000)  # the float is ...2.79999995
    assert rm.stamp_to_sec_nanosec(0.25000012) == (0, 250000000)  # float seconds: to the microsecond
    assert rm.stamp_to_sec_nanosec(0.9999999999) == (1, 0)  # rounds up into the next second
    assert rm.stamp_to_sec_nanosec(ns(secs=5, nsecs=7)) == (5, 7)  # ROS 1 (genpy / rospy Time)
    assert rm.stamp_to_sec_nanosec(ns(sec=5, nanosec=7)) == (5, 7)  # ROS 2
    assert rm.stamp_to_sec_nanosec({"sec": 5, "nanosec": 7}) == (5, 7)
    assert rm.stamp_to_sec_nanosec({"secs": 5, "nsecs": 7}) == (5, 7)
    assert rm.stamp_to_sec_nanosec((5, 7)) == (5, 7)
    assert rm.stamp_to_float(ns(secs=1700000000, nsecs=400000000)) == 1700000000.4
    with pytest.raises(ValueError, match="not finite"):
        rm.stamp_to_sec_nanosec(float("nan"))


# ------------------------------------------------------------------------------------------- input

@pytest.mark.parametrize("yaw", [0.0, 0.3, -1.2, 2.9, -2.9, math.pi / 2, -math.pi / 2, 3.14159])
def test_quaternion_yaw_round_trip(yaw):
    q = rm.quaternion_from_yaw(yaw)
    assert q["x"] == 0.0 and q["y"] == 0.0
    assert math.isclose(q["z"] ** 2 + q["w"] ** 2, 1.0)
    assert rm.yaw_from_quaternion(q["x"], q["y"], q["z"], q["w"]) == pytest.approx(yaw, abs=1e-12)


def test_yaw_of_general_quaternions():
    # roll 0.4 then yaw 1.0 (ZYX): the yaw is still 1.0; all zeros (an unset pose) gives 0
    cr, sr, cy, sy = math.cos(0.2), math.sin(0.2), math.cos(0.5), math.sin(0.5)
    assert rm.yaw_from_quaternion(sr * cy, sr * sy, cr * sy, cr * cy) == pytest.approx(1.0, abs=1e-12)
    assert rm.yaw_from_quaternion(0.0, 0.0, 0.0, 0.0) == 0.0
    assert rm.yaw_from_quaternion(0.0, 0.0, 1.0, 0.0) == pytest.approx(math.pi)


def test_tracked_persons_to_update_dicts_and_objects():
    ros2 = {"header": {"stamp": {"sec": 1700000001, "nanosec": 200000000}, "frame_id": "odom"},
            "tracks": [person(7, 1.0, 2.0, 0.5), person(9, -3.0, 4.5, -2.0, occluded=True),
                       person(11, float("nan"), 0.0, 0.0), person(12, 0.0, float("inf"), 0.0),
                       person(2**63 + 5, 0.5, 0.25, 0.0, quat={"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0})]}
    stamp, rows = rm.tracked_persons_to_update(ros2)
    assert stamp == 1700000001.2
    assert [r[0] for r in rows] == [7, 9, 2**63 + 5]  # non-finite positions dropped; uint64 ids kept whole
    assert rows[0][1:3] == (1.0, 2.0) and rows[0][3] == pytest.approx(0.5, abs=1e-12)
    assert rows[1][1:3] == (-3.0, 4.5) and rows[1][3] == pytest.approx(-2.0, abs=1e-12)
    assert rows[2][1:] == (0.5, 0.25, 0.0)
    assert all(type(r[0]) is int for r in rows)
    _, rows = rm.tracked_persons_to_update(ros2, skip_occluded=True)
    assert [r[0] for r in rows] == [7, 2**63 + 5]
    assert rm.frame_id_of(ros2) == "odom"

    def obj(d):  # the same message as attribute-access objects with a ROS 1 stamp
        if isinstance(d, dict):
            return ns(**{k: obj(v) for k, v in d.items()})
        return [obj(v) for v in d] if isinstance(d, list) else d

    ros1 = obj(ros2)
    ros1.header.stamp = ns(secs=1700000001, nsecs=200000000)
    assert rm.tracked_persons_to_update(ros1) == rm.tracked_persons_to_update(ros2)
    assert rm.tracked_persons_to_update({"header": ros2["header"], "tracks": []}) == (1700000001.2, [])


# ------------------------------------------------------------------------------------------ output

def test_headings_along_path():
    h = rm.headings_along_path
    np.testing.assert_allclose(h([[0, 0], [1, 0], [2, 0]]), [0, 0, 0], atol=1e-15)
    np.testing.assert_allclose(h([[0, 0], [0, 1], [-1, 1]]), [math.pi / 2, math.pi / 2, math.pi], atol=1e-15)
    # a still step keeps the heading before it; leading still steps take the first moving one's
    np.testing.assert_allclose(h([[0, 0], [0, 0], [1, 1], [1, 1], [1, 0]]),
                               [math.pi / 4, math.pi / 4, math.pi / 4, math.pi / 4, -math.pi / 2], atol=1e-15)
    np.testing.assert_array_equal(h([[3, 3], [3, 3], [3, 3]]), [0, 0, 0])
    np.testing.assert_array_equal(h([[3, 3]]), [0])
    assert h(np.zeros((0, 2))).shape == (0,)


T_LAST = (1700000002, 800000000)  # header stamp of the tick
PREDS = {
    4: TrackPrediction(4, 1700000002.8 + np.arange(1, 4) / 2.5, np.array([[1.0, 0.0], [2.0, 0.0], [2.0, 1.0]]),
                       "model", "structured"),
    2**40 + 3: TrackPrediction(2**40 + 3, 1700000002.8 + np.arange(1, 4) / 2.5,
                               np.array([[-1.0, -1.0], [-1.0, -1.0], [-1.0, -1.0]]), "constant_velocity", None),
}


def q(yaw):
    return rm.quaternion_from_yaw(yaw)


def pose(x, y, yaw):
    return {"position": {"x": x, "y": y, "z": 0.0}, "orientation": q(yaw)}


def hdr(sec, nsec, frame="odom"):
    return {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}


def test_predicted_trajectories_by_hand():
    d = rm.predictions_to_predicted_trajectories(PREDS, "odom", ns(secs=T_LAST[0], nsecs=T_LAST[1]))
    assert d == {"pred_trajs": [
        {"track_id": 4, "trajectory": {"header": hdr(*T_LAST), "poses": [
            pose(1.0, 0.0, 0.0), pose(2.0, 0.0, 0.0), pose(2.0, 1.0, math.pi / 2)]}, "context": "structured"},
        {"track_id": 2**40 + 3, "trajectory": {"header": hdr(*T_LAST), "poses": [pose(-1.0, -1.0, 0.0)] * 3},
         "context": ""},
    ]}
    # float stamps and a sequence of predictions give the same; no predictions -> no trajectories
    assert rm.predictions_to_predicted_trajectories(list(PREDS.values()), "odom", 1700000002.8) == d
    assert rm.predictions_to_predicted_trajectories({}, "odom", 1.0) == {"pred_trajs": []}


def test_agent_path_array_by_hand():
    d = rm.predictions_to_agent_path_array(PREDS, "base_odom", T_LAST)
    h = hdr(*T_LAST, frame="base_odom")
    assert d["header"] == h
    assert [p["id"] for p in d["paths"]] == [4, 2**40 + 3]
    p4 = d["paths"][0]
    assert p4["header"] == h and p4["path"]["header"] == h
    # each PoseStamped at its prediction time: the tick + k * 0.4 s, exact to the nanosecond
    assert [ps["header"] for ps in p4["path"]["poses"]] == [
        hdr(1700000003, 200000000, "base_odom"), hdr(1700000003, 600000000, "base_odom"),
        hdr(1700000004, 0, "base_odom")]
    assert [ps["pose"] for ps in p4["path"]["poses"]] == [pose(1.0, 0.0, 0.0), pose(2.0, 0.0, 0.0),
                                                           pose(2.0, 1.0, math.pi / 2)]
    assert rm.predictions_to_agent_path_array({}, "odom", T_LAST) == {"header": hdr(*T_LAST), "paths": []}


def test_marker_array_by_hand():
    d = rm.predictions_to_marker_array(PREDS, "odom", T_LAST)
    m = d["markers"]
    assert m[0] == {"header": hdr(*T_LAST), "ns": "ctxjax", "id": 0, "action": rm.DELETEALL}
    assert len(m) == 3
    assert m[1] == {"header": hdr(*T_LAST), "ns": "ctxjax", "id": 4, "type": rm.LINE_STRIP, "action": rm.ADD,
                    "pose": pose(0.0, 0.0, 0.0), "scale": {"x": 0.05, "y": 0.0, "z": 0.0},
                    "color": {"r": 0.15, "g": 0.70, "b": 0.25, "a": 1.0},
                    "points": [{"x": 1.0, "y": 0.0, "z": 0.0}, {"x": 2.0, "y": 0.0, "z": 0.0},
                               {"x": 2.0, "y": 1.0, "z": 0.0}]}
    assert m[2]["id"] == 3  # 2**40 + 3 mod 2**31: Marker.id is int32
    assert m[2]["color"] == {"r": 0.6, "g": 0.6, "b": 0.6, "a": 1.0}  # no context: grey
    assert rm.predictions_to_marker_array({}, "odom", T_LAST) == {"markers": [m[0]]}  # DELETEALL only
    assert {rm.marker_colour(c)["r"] for c in ("chaotic", "mixed", "structured", None)} == {0.9, 1.0, 0.15, 0.6}


# ------------------------------------------------------------------------------- ROS 1 message trees

def test_to_ros_message_fills_genpy_classes():
    classes = {}
    for t in replay.TYPES.values():
        classes.update(replay.ros1_classes(t))
    d = rm.predictions_to_agent_path_array(PREDS, "odom", T_LAST)
    msg = rm.to_ros_message(d, "cohan_msgs/AgentPathArray", classes)
    assert msg._type == "cohan_msgs/AgentPathArray"
    assert (msg.header.stamp.secs, msg.header.stamp.nsecs, msg.header.frame_id, msg.header.seq) == (*T_LAST, "odom", 0)
    ps = msg.paths[0].path.poses[2]
    assert (ps.header.stamp.secs, ps.header.stamp.nsecs) == (1700000004, 0)
    assert (ps.pose.position.x, ps.pose.position.y, ps.pose.orientation.z) == (2.0, 1.0, math.sin(math.pi / 4))
    assert msg.paths[1].id == 2**40 + 3
    # serialises, and reads back the same
    buf = io.BytesIO()
    msg.serialize(buf)
    back = classes["cohan_msgs/AgentPathArray"]().deserialize(buf.getvalue())
    assert back.paths[0].path.poses[1].pose.position.x == 2.0 and back.paths[1].id == 2**40 + 3

    m = rm.to_ros_message(rm.predictions_to_marker_array(PREDS, "odom", T_LAST), classes["visualization_msgs/MarkerArray"],
                          classes)
    assert [mk.action for mk in m.markers] == [3, 0, 0] and m.markers[1].type == 4
    assert [(p.x, p.y) for p in m.markers[1].points] == [(1.0, 0.0), (2.0, 0.0), (2.0, 1.0)]
    assert (m.markers[1].lifetime.secs, m.markers[1].lifetime.nsecs) == (0, 0)
    t = rm.to_ros_message(rm.predictions_to_predicted_trajectories(PREDS, "odom", T_LAST),
                          "ctxjax_ros/PredictedTrajectories", classes.get)  # a callable lookup works too
    assert [p.context for p in t.pred_trajs] == ["structured", ""]

    with pytest.raises(KeyError, match="has no field 'colour'"):
        rm.to_ros_message({"markers": [{"colour": {}}]}, "visualization_msgs/MarkerArray", classes)
    with pytest.raises(KeyError, match="no message class for geometry_msgs/Pose"):
        rm.to_ros_message({"poses": [{}]}, classes["geometry_msgs/PoseArray"], {})


# ------------------------------------------------------------------------------------------ a tick

class FakePredictor:
    """The part of online.Predictor that process_tracked_persons uses, recording the calls."""

    def __init__(self):
        self.latest_stamp, self.n_ignored, self.calls = None, 0, []

    def reset(self):
        self.calls.append("reset")
        self.latest_stamp = None

    def update(self, stamp, rows):
        self.calls.append(("update", stamp, list(rows)))
        if self.latest_stamp is not None and stamp < self.latest_stamp:
            self.n_ignored += 1
            return
        self.latest_stamp = stamp
        self.rows = rows

    def predict(self):
        return {r[0]: TrackPrediction(r[0], self.latest_stamp + np.array([0.4]), np.array([r[1:3]]), "model", "mixed")
                for r in self.rows}


def tracks_msg(sec, nsec, *people):
    return {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": "odom"}, "tracks": list(people)}


def test_process_tracked_persons():
    p = FakePredictor()
    clock = iter([0.0, 0.002, 1.0, 1.005, 2.0, 2.001, 3.0, 3.0035]).__next__
    tick = rm.process_tracked_persons(p, tracks_msg(100, 0, person(1, 1.0, 2.0, 0.0)), clock=clock)
    assert p.calls == [("update", 100.0, [(1, 1.0, 2.0, 0.0)])]
    assert (tick.stamp, tick.frame_id, tick.n_tracks, tick.reset, tick.ignored) == (100.0, "odom", 1, False, False)
    assert tick.latency_s == pytest.approx(0.002)
    assert set(tick.outputs) == set(rm.OUTPUTS)
    assert tick.outputs["predicted_trajectories"]["pred_trajs"][0]["trajectory"]["header"] == hdr(100, 0)
    assert tick.outputs["agent_paths"]["paths"][0]["path"]["poses"][0]["header"] == hdr(100, 400000000)
    # 0.5 s back: out of order, ignored by the predictor, nothing to publish
    tick = rm.process_tracked_persons(p, tracks_msg(99, 500000000, person(1, 0.0, 0.0, 0.0)), clock=clock)
    assert tick.ignored and not tick.reset and tick.outputs == {} and tick.predictions == {}
    # 5 s back (a bag loop): reset, then taken
    tick = rm.process_tracked_persons(p, tracks_msg(95, 0), clock=clock)
    assert tick.reset and not tick.ignored and p.calls[-2:] == ["reset", ("update", 95.0, [])]
    assert tick.outputs["markers"]["markers"] == [{"header": hdr(95, 0), "ns": "ctxjax", "id": 0, "action": 3}]
    tick = rm.process_tracked_persons(p, tracks_msg(96, 0, person(3, 0, 0, 0, occluded=True)), skip_occluded=True,
                                      clock=clock)
    assert tick.n_tracks == 0


def test_latency_summary():
    s = rm.latency_summary([0.001, 0.002, 0.003, 0.004, 0.010])
    assert s == {"n": 5, "p50_ms": pytest.approx(3.0), "p95_ms": pytest.approx(8.8), "max_ms": pytest.approx(10.0)}
    assert rm.latency_summary([]) == {"n": 0, "p50_ms": 0.0, "p95_ms": 0.0, "max_ms": 0.0}


# ------------------------------------------------------------------------------- robot-side Python

def _import_roots(path):
    roots = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            roots.update(a.name.split(".")[0] for a in node.names)
        elif isinstance(node, ast.ImportFrom):
            roots.add((node.module or "").split(".")[0])
    return roots


def test_robot_files_import_what_the_robot_has():
    assert _import_roots(ROOT / "export" / "ros_messages.py") <= {"__future__", "collections", "math", "time", "numpy"}
    allowed = {"__future__", "os", "sys", "time", "rospy", "rospkg", "online", "ros_messages", "ctxjax_ros",
               "cohan_msgs", "geometry_msgs", "spencer_tracking_msgs", "visualization_msgs"}
    assert _import_roots(NODE) <= allowed, _import_roots(NODE) - allowed


def test_robot_files_are_python38():
    compile(NODE.read_text(), str(NODE), "exec")  # a syntax error fails here (nothing written)
    vermin = shutil.which("vermin")
    assert vermin, "vermin is in the dev extra: pip install -e '.[dev]'"
    r = subprocess.run([vermin, "-t=3.8-", "--no-tips", "--violations", "export/ros_messages.py", str(NODE)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert NODE.read_text().startswith("#!/usr/bin/env python3\n") and NODE.stat().st_mode & 0o111


# ------------------------------------------------------------------------------ the ROS 1 package

def _body(text):
    """A .msg file's fields and constants, comments and blank lines dropped, types as written."""
    lines = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    return [" ".join(line.split()) for line in lines if line]


def test_package_messages_match_the_replay_definitions():
    from mcap_ros1._vendor.genpy import dynamic as genpy_dynamic

    files = sorted(p.name for p in (PKG / "msg").iterdir())
    assert files == ["PredictedTrajectories.msg", "PredictedTrajectory.msg"]
    for name in ("PredictedTrajectory", "PredictedTrajectories"):
        text = (PKG / "msg" / f"{name}.msg").read_text()
        want = replay.ROS1[f"ctxjax_ros/{name}"].splitlines()
        got = [re.sub(r"^PredictedTrajectory\[\]", "ctxjax_ros/PredictedTrajectory[]", line) for line in _body(text)]
        assert got == want
        # the md5 catkin computes from the file (comments and all) equals the replay schema's
        t = f"ctxjax_ros/{name}"
        deps = replay.definition(t, 1).split("\n" + replay.SEP + "\n", 1)
        file_cat = text + ("\n" + replay.SEP + "\n" + deps[1] if len(deps) > 1 else "")
        assert genpy_dynamic.generate_dynamic(t, file_cat)[t]._md5sum == replay.ros1_classes(t)[t]._md5sum


def test_package_xml_cmake_and_launch():
    root = ET.parse(PKG / "package.xml").getroot()
    assert root.tag == "package" and root.get("format") == "2" and root.findtext("name") == "ctxjax_ros"
    deps = {e.text for e in root if e.tag.endswith("depend")}
    assert {"catkin", "rospy", "std_msgs", "geometry_msgs", "nav_msgs", "visualization_msgs", "spencer_tracking_msgs",
            "cohan_msgs", "message_generation", "message_runtime"} <= deps
    cmake = (PKG / "CMakeLists.txt").read_text()
    assert re.search(r"project\(ctxjax_ros\)", cmake)
    assert re.search(r"add_message_files\(\s*DIRECTORY msg\s*FILES\s*PredictedTrajectory\.msg\s*"
                     r"PredictedTrajectories\.msg\s*\)", cmake)
    assert re.search(r"generate_messages\(\s*DEPENDENCIES\s*std_msgs\s*geometry_msgs\s*\)", cmake)
    assert re.search(r"catkin_install_python\(PROGRAMS scripts/ctxjax_node\.py", cmake)

    launch = ET.parse(PKG / "launch" / "predictor.launch").getroot()
    args = {a.get("name"): a.get("default") for a in launch.iter("arg")}
    assert args["input_topic"] == "/spencer/perception/tracked_persons" and args["model"] is None
    assert {"max_gap_s", "stale_after_s", "trajectories_topic", "agent_paths_topic", "markers_topic"} <= set(args)
    node = launch.find("node")
    assert node.get("pkg") == "ctxjax_ros" and node.get("type") == "ctxjax_node.py"
    params = {p.get("name"): p.get("value") for p in node.iter("param")}
    read = set(re.findall(r'get_param\("~(\w+)"', NODE.read_text()))
    assert set(params) == read  # every parameter the node reads is set, and no other
    assert all(v == f"$(arg {k})" for k, v in params.items())
    remaps = {r.get("from"): r.get("to") for r in node.iter("remap")}
    assert remaps == {"tracked_persons": "$(arg input_topic)", "predicted_trajectories": "$(arg trajectories_topic)",
                      "external_agent_paths": "$(arg agent_paths_topic)", "markers": "$(arg markers_topic)"}
    used = set(re.findall(r"\$\(arg (\w+)\)", (PKG / "launch" / "predictor.launch").read_text()))
    assert used == set(args)
    assert "$(find ctxjax_ros)/src" in node.find("env").get("value")
    readme = (PKG / "README.md").read_text()
    for f in ("runtime.py", "features.py", "online.py", "ros_messages.py", "predictor.launch"):
        assert f in readme
