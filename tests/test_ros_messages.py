"""ROS conversions (export/robot/ros_messages.py) by hand, ROS 1 message trees, and the ctxjax_ros package files."""
from __future__ import annotations

import ast
import importlib.util
import io
import math
import re
import shutil
import subprocess
import sys
import types
import xml.etree.ElementTree as ET
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from mcap_ros1._vendor.genpy import dynamic as genpy_dynamic
from test_formats_robot import ros1_schema

from eval import replay
from export.robot import ros1_wire
from export.robot import ros_messages as rm
from export.robot.online import TrackPrediction

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "export" / "ros" / "ctxjax_ros"
NODE = PKG / "scripts" / "ctxjax_node.py"


def ns(**kw):
    return types.SimpleNamespace(**kw)


def person(tid, x, y, yaw, occluded=False, quat=None):
    q = quat if quat is not None else rm.quaternion_from_yaw(yaw)
    return {"track_id": tid, "is_occluded": occluded,
            "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": q}}}


def obj(d):
    """A dict message as attribute-access objects (as rospy / genpy messages read)."""
    if isinstance(d, dict):
        return ns(**{k: obj(v) for k, v in d.items()})
    return [obj(v) for v in d] if isinstance(d, list) else d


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

    ros1 = obj(ros2)  # the same message as attribute-access objects with a ROS 1 stamp
    ros1.header.stamp = ns(secs=1700000001, nsecs=200000000)
    assert rm.tracked_persons_to_update(ros1) == rm.tracked_persons_to_update(ros2)
    assert rm.tracked_persons_to_update({"header": ros2["header"], "tracks": []}) == (1700000001.2, [])


def tracked(tid, x, y, yaw, occluded=False, quat=None, z=0.0, pose_cov=None, linear=(0.0, 0.0, 0.0), angular_z=0.0,
            twist_cov=None):
    """A whole spencer_tracking_msgs/TrackedPerson as a dict: pose and twist with their covariances."""
    p = person(tid, x, y, yaw, occluded, quat)
    p["pose"]["pose"]["position"]["z"] = z
    p["pose"]["covariance"] = pose_cov if pose_cov is not None else [0.0] * 36
    p["twist"] = {"twist": {"linear": dict(zip("xyz", linear)), "angular": {"x": 0.0, "y": 0.0, "z": angular_z}},
                  "covariance": twist_cov if twist_cov is not None else [0.0] * 36}
    return p


def test_tracked_persons_to_tracked_agents_by_hand():
    ros2 = {"header": {"stamp": {"sec": 1700000001, "nanosec": 200000000}, "frame_id": "odom"},
            "tracks": [tracked(7, 1.0, 2.0, 0.5, pose_cov=[float(i) for i in range(36)], linear=(0.5, -0.25, 0.0),
                               angular_z=0.1, twist_cov=[0.5] * 36),
                       tracked(9, -3.0, 4.5, -2.0, occluded=True, z=0.2),
                       tracked(11, float("nan"), 0.0, 0.0),
                       tracked(2**63 + 5, 0.5, 0.25, 0.0, quat={"x": 0.0, "y": 0.0, "z": 0.0, "w": 0.0})]}
    d = rm.tracked_persons_to_tracked_agents(ros2)
    zeros = [0.0] * 36

    def agent(tid, position, orientation, pose_cov=zeros, linear=(0.0, 0.0, 0.0), angular_z=0.0, twist_cov=zeros):
        # type 1: AgentType.HUMAN; the segment's type 1: TrackedSegmentType.TORSO (CoHAN reads that one)
        return {"track_id": tid, "type": 1, "name": f"human{tid}", "segments": [{
            "type": 1,
            "pose": {"pose": {"position": dict(zip("xyz", position)), "orientation": dict(zip("xyzw", orientation))},
                     "covariance": pose_cov},
            "twist": {"twist": {"linear": dict(zip("xyz", linear)), "angular": {"x": 0.0, "y": 0.0, "z": angular_z}},
                      "covariance": twist_cov}}]}

    a7 = agent(7, (1.0, 2.0, 0.0), (0.0, 0.0, math.sin(0.25), math.cos(0.25)),
               pose_cov=[float(i) for i in range(36)], linear=(0.5, -0.25, 0.0), angular_z=0.1, twist_cov=[0.5] * 36)
    a9 = agent(9, (-3.0, 4.5, 0.2), (0.0, 0.0, math.sin(-1.0), math.cos(-1.0)))
    big = agent(2**63 + 5, (0.5, 0.25, 0.0), (0.0, 0.0, 0.0, 0.0))  # the tracker's values as they are
    # the input's header; the non-finite row dropped, as for the predictor; uint64 ids whole
    assert d == {"header": {"stamp": {"sec": 1700000001, "nanosec": 200000000}, "frame_id": "odom"},
                 "agents": [a7, a9, big]}
    assert rm.tracked_persons_to_tracked_agents(ros2, skip_occluded=True)["agents"] == [a7, big]
    for skip in (False, True):  # the agents are the predictor's rows: every predicted path has its agent
        assert ([a["track_id"] for a in rm.tracked_persons_to_tracked_agents(ros2, skip)["agents"]]
                == [r[0] for r in rm.tracked_persons_to_update(ros2, skip)[1]])

    ros1 = obj(ros2)  # attribute access, a ROS 1 stamp and tuples for the covariances, as genpy has them
    ros1.header.stamp = ns(secs=1700000001, nsecs=200000000)
    for t in ros1.tracks:
        t.pose.covariance, t.twist.covariance = tuple(t.pose.covariance), tuple(t.twist.covariance)
    assert rm.tracked_persons_to_tracked_agents(ros1) == d
    assert rm.tracked_persons_to_tracked_agents({"header": ros2["header"], "tracks": []}) == {
        "header": ros2["header"], "agents": []}


# cohan_msgs/TrackedAgents and its dependencies: TrackedAgents.msg as in LAAS-HRI/CoHAN2.0, TrackedAgent,
# TrackedSegment (and the constants TrackedSegmentType.TORSO = 1, AgentType.HUMAN = 1) as the CoHAN2.0 docs
# (LAAS-HRI/CoHAN2.0_docs, msg/) give them, with Noetic's geometry_msgs. Not pinned to an md5: a fork's
# TrackedAgent.msg (Smart-Wheelchair-RRC/CoHAN2.0) has a `float64 radius` more, so the exact upstream text is
# unsure; the converter sets only fields both have, and fills either (the test below).
COHAN_AGENTS_ROS1 = {
    "cohan_msgs/TrackedAgents": "std_msgs/Header header\ncohan_msgs/TrackedAgent[] agents",
    "cohan_msgs/TrackedAgent": ("int8 STATIC=0\nint8 MOVING=1\nint8 STOPPED=2\nint8 BLOCKED=3\n"
                                "uint64 track_id\nint8 state\nint8 type\nstring name\n{radius}"
                                "cohan_msgs/TrackedSegment[] segments"),
    "cohan_msgs/TrackedSegment": ("int8 type\ngeometry_msgs/PoseWithCovariance pose\n"
                                  "geometry_msgs/TwistWithCovariance twist\ngeometry_msgs/AccelWithCovariance accel"),
    "geometry_msgs/PoseWithCovariance": "geometry_msgs/Pose pose\nfloat64[36] covariance",
    "geometry_msgs/TwistWithCovariance": "geometry_msgs/Twist twist\nfloat64[36] covariance",
    "geometry_msgs/Twist": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
    "geometry_msgs/AccelWithCovariance": "geometry_msgs/Accel accel\nfloat64[36] covariance",
    "geometry_msgs/Accel": "geometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular",
}


def cohan_agents_classes(radius=False):
    """{type name: genpy class} for cohan_msgs/TrackedAgents (with the fork's radius field if radius)."""
    bodies = dict(COHAN_AGENTS_ROS1)
    bodies["cohan_msgs/TrackedAgent"] = bodies["cohan_msgs/TrackedAgent"].format(radius="float64 radius\n" if radius else "")
    with mock.patch.dict(replay.ROS1, bodies):
        text = replay.definition("cohan_msgs/TrackedAgents", 1)
    return genpy_dynamic.generate_dynamic("cohan_msgs/TrackedAgents", text)


def test_geometry_bodies_are_noetics():
    classes = cohan_agents_classes()  # md5s of Noetic's geometry_msgs (rosbags' ROS1_NOETIC typestore gives the same)
    assert classes["geometry_msgs/PoseWithCovariance"]._md5sum == "c23e848cf1b7533a8d7c259073a97e6f"
    assert classes["geometry_msgs/TwistWithCovariance"]._md5sum == "1fe8a28e6890a4cc3ae4c3ca5c7d82e6"
    assert classes["geometry_msgs/AccelWithCovariance"]._md5sum == "ad5a718d699c6be72a02b8d6a139f334"


@pytest.mark.parametrize("radius", [False, True])
def test_tracked_agents_fill_genpy_classes(radius):
    classes = cohan_agents_classes(radius)
    msg_in = {"header": {"stamp": {"sec": 1700000001, "nanosec": 200000000}, "frame_id": "odom"},
              "tracks": [tracked(7, 1.0, 2.0, 0.5, pose_cov=[float(i) for i in range(36)], linear=(0.5, -0.25, 0.0),
                                 angular_z=0.1, twist_cov=[0.5] * 36), tracked(2**40 + 3, -1.0, 0.0, 0.0)]}
    msg = rm.to_ros_message(rm.tracked_persons_to_tracked_agents(msg_in), "cohan_msgs/TrackedAgents", classes)
    buf = io.BytesIO()
    msg.serialize(buf)
    back = classes["cohan_msgs/TrackedAgents"]().deserialize(buf.getvalue())
    assert (back.header.stamp.secs, back.header.stamp.nsecs, back.header.frame_id) == (1700000001, 200000000, "odom")
    assert [a.track_id for a in back.agents] == [7, 2**40 + 3]
    a = back.agents[0]
    assert (a.type, a.name, a.state, len(a.segments)) == (1, "human7", 0, 1)  # state: its default
    seg = a.segments[0]
    assert seg.type == 1
    assert (seg.pose.pose.position.x, seg.pose.pose.position.y, seg.pose.pose.orientation.z) == (1.0, 2.0, math.sin(0.25))
    assert list(seg.pose.covariance) == [float(i) for i in range(36)] and list(seg.twist.covariance) == [0.5] * 36
    assert (seg.twist.twist.linear.x, seg.twist.twist.linear.y, seg.twist.twist.angular.z) == (0.5, -0.25, 0.1)
    assert (seg.accel.accel.linear.x, list(seg.accel.covariance)) == (0.0, [0.0] * 36)
    if radius:
        assert a.radius == 0.0  # left to CoHAN's default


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


# --------------------------------------------------------------------------- mixture outputs (issue 14, item 4)

MIX_MODES = np.array([[[1.0, 0.0], [2.0, 0.0], [3.0, 0.0]],
                      [[1.0, 0.5], [1.5, 1.0], [2.0, 1.5]],
                      [[0.0, 0.0], [-1.0, 0.0], [-2.0, 0.0]]])
MIX_WEIGHTS = np.array([0.695, 0.3, 0.005])  # the third below MODE_MIN_WEIGHT: no line
MIX_COVS = np.array([[[[0.04, 0.01], [0.01, 0.09]], [[0.08, 0.02], [0.02, 0.18]], [[0.16, -0.05], [-0.05, 0.25]]],
                     [[[0.25, 0.0], [0.0, 0.01]], [[0.5, 0.1], [0.1, 0.3]], [[1.0, 0.2], [0.2, 0.6]]],
                     [[[1.0, 0.0], [0.0, 1.0]], [[2.0, 0.0], [0.0, 2.0]], [[3.0, 0.0], [0.0, 3.0]]]])
MIX = TrackPrediction(7, 1700000002.8 + np.arange(1, 4) / 2.5, MIX_MODES[0], "model", "mixed", covs=MIX_COVS[0],
                      modes=MIX_MODES, mode_weights=MIX_WEIGHTS, mode_covs=MIX_COVS)
PREDS_MIX = {7: MIX, **PREDS}  # a mixture model's prediction, then a model one without modes and a CV fallback


def _mahalanobis2(points, mean, cov):
    d = np.asarray(points) - np.asarray(mean)
    return np.einsum("...i,ij,...j->...", d, np.linalg.inv(cov), d)


def test_ellipse_points_are_on_the_90_percent_ellipse():
    from scipy.stats import chi2

    assert rm.ELLIPSE_RADIUS == pytest.approx(2.1460, abs=5e-5)
    assert rm.ELLIPSE_RADIUS ** 2 == pytest.approx(chi2.ppf(0.9, 2), rel=1e-12)
    r2 = -2.0 * math.log(0.1)
    for mean, cov in [((1.0, -2.0), [[0.5, 0.3], [0.3, 0.2]]), ((0.0, 0.0), [[0.01, 0.0], [0.0, 0.04]]),
                      ((5e5, 4e6), [[0.04, -0.03], [-0.03, 0.09]]), ((0.0, 0.0), [[2.0, 0.0], [0.0, 2.0]])]:
        pts = rm.ellipse_points(mean, cov)
        assert pts.shape == (rm.ELLIPSE_SEGMENTS + 1, 2)
        np.testing.assert_array_equal(pts[0], pts[-1])  # closed
        d2 = _mahalanobis2(pts - np.asarray(mean), np.zeros(2), np.asarray(cov))  # relative first: no cancellation
        np.testing.assert_allclose(d2, r2, rtol=1e-6, atol=0)
        # evenly around: the whitened angles step by 2 pi / segments
        white = np.linalg.solve(np.linalg.cholesky(np.asarray(cov)), (pts - np.asarray(mean))[:-1].T).T
        ang = np.unwrap(np.arctan2(white[:, 1], white[:, 0]))
        np.testing.assert_allclose(np.abs(np.diff(ang)), 2 * np.pi / rm.ELLIPSE_SEGMENTS, rtol=1e-6)
    batch = rm.ellipse_points(MIX_MODES[0], MIX_COVS[0])  # a whole track at once: (T, S + 1, 2)
    assert batch.shape == (3, rm.ELLIPSE_SEGMENTS + 1, 2)
    for k in range(3):
        np.testing.assert_allclose(_mahalanobis2(batch[k], MIX_MODES[0, k], MIX_COVS[0, k]), r2, rtol=1e-6)


def test_predicted_trajectories_of_a_mixture_by_hand():
    d = rm.predictions_to_predicted_trajectories(PREDS_MIX, "odom", T_LAST)
    t7, t4, cv = d["pred_trajs"]
    single = rm.predictions_to_predicted_trajectories(PREDS, "odom", T_LAST)["pred_trajs"]
    assert [t4, cv] == single  # predictions without modes: the dicts of before (no mixture keys)
    assert set(t4) == set(cv) == {"track_id", "trajectory", "context"}
    assert (t7["track_id"], t7["context"], t7["probability"]) == (7, "mixed", 0.695)
    assert t7["trajectory"] == {"header": hdr(*T_LAST), "poses": [pose(1.0, 0.0, 0.0), pose(2.0, 0.0, 0.0),
                                                                  pose(3.0, 0.0, 0.0)]}
    # 4 numbers per pose, row-major xx, xy, yx, yy, pose after pose
    assert t7["covariance"] == [0.04, 0.01, 0.01, 0.09, 0.08, 0.02, 0.02, 0.18, 0.16, -0.05, -0.05, 0.25]
    assert len(t7["modes"]) == 3  # all of them, in the model's order, the most likely included
    assert [m["probability"] for m in t7["modes"]] == [0.695, 0.3, 0.005]
    assert t7["modes"][0]["trajectory"] == t7["trajectory"] and t7["modes"][0]["covariance"] == t7["covariance"]
    m1 = t7["modes"][1]
    assert m1["covariance"] == [0.25, 0.0, 0.0, 0.01, 0.5, 0.1, 0.1, 0.3, 1.0, 0.2, 0.2, 0.6]
    assert m1["trajectory"]["header"] == hdr(*T_LAST)
    assert [(q["position"]["x"], q["position"]["y"], q["position"]["z"]) for q in m1["trajectory"]["poses"]] == [
        (1.0, 0.5, 0.0), (1.5, 1.0, 0.0), (2.0, 1.5, 0.0)]
    yaw = [rm.yaw_from_quaternion(*(q["orientation"][c] for c in "xyzw")) for q in m1["trajectory"]["poses"]]
    np.testing.assert_allclose(yaw, [math.pi / 4] * 3, atol=1e-15)  # along the mode's own motion
    m2 = t7["modes"][2]
    np.testing.assert_allclose([rm.yaw_from_quaternion(*(q["orientation"][c] for c in "xyzw"))
                                for q in m2["trajectory"]["poses"]], [math.pi] * 3, atol=1e-15)
    # a dict prediction (no namedtuple) reads the same; one without the mixture keys is a plain one
    as_dict = {7: dict(MIX._asdict())}
    assert rm.predictions_to_predicted_trajectories(as_dict, "odom", T_LAST)["pred_trajs"] == [t7]
    plain = {4: {k: v for k, v in PREDS[4]._asdict().items() if k in ("t", "xy", "context")}}
    assert rm.predictions_to_predicted_trajectories(plain, "odom", T_LAST)["pred_trajs"] == [t4]


def test_headings_along_paths_is_the_rule_per_path():
    paths = np.array([[[0, 0], [1, 0], [2, 0], [2, 1]], [[0, 0], [0, 0], [1, 1], [1, 1]], [[3, 3]] * 4,
                      [[0, 0], [0, 1], [-1, 1], [-1, 1]]], np.float64)
    got = rm.headings_along_paths(paths)
    for p, g in zip(paths, got):
        np.testing.assert_allclose(g, rm.headings_along_path(p), atol=1e-15)
    assert rm.headings_along_paths(np.zeros((2, 1, 2))).shape == (2, 1)


def test_marker_array_of_a_mixture():
    d = rm.predictions_to_marker_array(PREDS_MIX, "odom", T_LAST)
    m = d["markers"]
    single = rm.predictions_to_marker_array(PREDS, "odom", T_LAST)["markers"]
    assert m[0] == single[0]  # the DELETEALL first
    lines, extra = m[1:4], m[4:]
    assert [mk["id"] for mk in lines] == [7, 4, 3] and lines[1:] == single[1:]  # every track's line as before
    assert lines[0] == dict(single[1], id=7, color=rm.marker_colour("mixed"),
                            points=[{"x": x, "y": 0.0, "z": 0.0} for x in (1.0, 2.0, 3.0)])
    np.testing.assert_array_equal(rm.ellipse_steps(12), [2, 5, 8, 11])  # every 1.2 s at 2.5 Hz, the last included
    np.testing.assert_array_equal(rm.ellipse_steps(3), [2])
    np.testing.assert_array_equal(rm.ellipse_steps(4), [0, 3])
    assert len(extra) == 1 + 1  # track 7's ellipse at its last step (of 3), and its second mode (the third < 1 %)
    keys = [(mk["ns"], mk["id"]) for mk in m[1:]]
    assert len(set(keys)) == len(keys) and {mk["ns"] for mk in m} == {"ctxjax"}  # one ns: the DELETEALL clears all
    assert all(-2**31 <= mk["id"] < 2**31 for mk in m) and [mk["id"] for mk in extra] == [-1, -2]
    colour = rm.marker_colour("mixed")
    r2 = -2.0 * math.log(0.1)
    for k, mk in zip(rm.ellipse_steps(3), extra[:1]):
        assert (mk["type"], mk["action"], mk["header"], mk["pose"]) == (rm.LINE_STRIP, rm.ADD, hdr(*T_LAST),
                                                                        pose(0.0, 0.0, 0.0))
        assert mk["scale"] == {"x": rm.ELLIPSE_WIDTH_M, "y": 0.0, "z": 0.0}
        assert mk["color"] == dict(colour, a=colour["a"] * rm.ELLIPSE_ALPHA)
        pts = np.array([[p["x"], p["y"]] for p in mk["points"]])
        assert len(pts) == rm.ELLIPSE_SEGMENTS + 1 and {p["z"] for p in mk["points"]} == {0.0}
        np.testing.assert_allclose(_mahalanobis2(pts, MIX_MODES[0, k], MIX_COVS[0, k]), r2, rtol=1e-6)
    mode = extra[1]
    assert mode["scale"]["x"] == rm.MODE_WIDTH_M and mode["type"] == rm.LINE_STRIP
    assert mode["color"] == dict(colour, a=pytest.approx(0.3 / 0.695))
    assert [[p["x"], p["y"]] for p in mode["points"]] == MIX_MODES[1].tolist()
    assert rm.predictions_to_marker_array(PREDS, "odom", T_LAST) == {"markers": single}


def test_mixture_messages_fill_genpy_classes():
    classes = {}
    for t in replay.TYPES.values():
        classes.update(replay.ros1_classes(t))
    msg = rm.to_ros_message(rm.predictions_to_predicted_trajectories(PREDS_MIX, "odom", T_LAST),
                            "ctxjax_ros/PredictedTrajectories", classes)
    buf = io.BytesIO()
    msg.serialize(buf)
    back = classes["ctxjax_ros/PredictedTrajectories"]().deserialize(buf.getvalue())
    t7, t4 = back.pred_trajs[0], back.pred_trajs[1]
    assert t7.probability == 0.695 and list(t7.covariance) == MIX_COVS[0].reshape(-1).tolist()
    assert [m.probability for m in t7.modes] == [0.695, 0.3, 0.005]
    assert list(t7.modes[1].covariance) == MIX_COVS[1].reshape(-1).tolist()
    assert [(p.position.x, p.position.y) for p in t7.modes[1].trajectory.poses] == [(1.0, 0.5), (1.5, 1.0), (2.0, 1.5)]
    assert (t7.modes[1].trajectory.header.stamp.secs, t7.modes[1].trajectory.header.frame_id) == (T_LAST[0], "odom")
    assert (t4.probability, list(t4.covariance), list(t4.modes)) == (0.0, [], [])  # the message defaults
    mk = rm.to_ros_message(rm.predictions_to_marker_array(PREDS_MIX, "odom", T_LAST), "visualization_msgs/MarkerArray",
                           classes)
    buf = io.BytesIO()
    mk.serialize(buf)
    back = classes["visualization_msgs/MarkerArray"]().deserialize(buf.getvalue())
    assert [m.id for m in back.markers] == [0, 7, 4, 3, -1, -2]
    assert len(back.markers[4].points) == rm.ELLIPSE_SEGMENTS + 1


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
    assert _import_roots(ROOT / "export" / "robot" / "ros_messages.py") <= {"__future__", "collections", "gc", "math", "time", "numpy"}
    assert _import_roots(ROOT / "export" / "robot" / "ros1_wire.py") <= {"__future__", "math", "struct", "numpy", "export",
                                                                         "ros_messages"}
    assert _import_roots(ROOT / "export" / "robot" / "recalibrate.py") <= {"__future__", "collections", "math", "numpy"}
    allowed = {"__future__", "os", "sys", "time", "rospy", "rospkg", "online", "ros_messages", "ros1_wire", "recalibrate",
               "ctxjax_ros",
               "cohan_msgs", "geometry_msgs", "spencer_tracking_msgs", "visualization_msgs"}
    assert _import_roots(NODE) <= allowed, _import_roots(NODE) - allowed


def test_robot_files_are_python38():
    compile(NODE.read_text(), str(NODE), "exec")  # a syntax error fails here (nothing written)
    # the venv's bin/ first: `.venv/bin/python -m pytest` without activating the venv has it off PATH
    vermin = shutil.which("vermin", path=str(Path(sys.executable).parent)) or shutil.which("vermin")
    assert vermin, "vermin is in the dev extra: pip install -e '.[dev]'"
    r = subprocess.run([vermin, "-t=3.8-", "--no-tips", "--violations", "export/robot/ros_messages.py", str(NODE)],
                       capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0, r.stdout + r.stderr
    assert NODE.read_text().startswith("#!/usr/bin/env python3\n") and NODE.stat().st_mode & 0o111


# ------------------------------------------------------------------------------ the ROS 1 package

def _body(text):
    """A .msg file's fields and constants, comments and blank lines dropped, types as written."""
    lines = [line.split("#", 1)[0].strip() for line in text.splitlines()]
    return [" ".join(line.split()) for line in lines if line]


def test_package_messages_match_the_replay_definitions():
    files = sorted(p.name for p in (PKG / "msg").iterdir())
    assert files == ["PredictedMode.msg", "PredictedTrajectories.msg", "PredictedTrajectory.msg"]
    for name in ("PredictedMode", "PredictedTrajectory", "PredictedTrajectories"):
        text = (PKG / "msg" / f"{name}.msg").read_text()
        want = replay.ROS1[f"ctxjax_ros/{name}"].splitlines()
        got = [re.sub(r"^(PredictedTrajectory|PredictedMode)\[\]", r"ctxjax_ros/\1[]", line) for line in _body(text)]
        assert got == want
        # the md5 catkin computes from the file (comments and all) equals the replay schema's
        t = f"ctxjax_ros/{name}"
        deps = replay.definition(t, 1).split("\n" + replay.SEP + "\n", 1)
        file_cat = text + ("\n" + replay.SEP + "\n" + deps[1] if len(deps) > 1 else "")
        assert genpy_dynamic.generate_dynamic(t, file_cat)[t]._md5sum == replay.ros1_classes(t)[t]._md5sum


# The ROS 1 md5sums of the upstream messages (Noetic's std/geometry/nav/visualization_msgs; spencer_tracking_msgs,
# CoHAN 2.0's cohan_msgs): a subscriber refuses a publisher whose md5 differs, so the project's definitions (the
# replay's schemas, the test recordings' TrackedPersons) must give exactly these.
UPSTREAM_MD5 = {
    "spencer_tracking_msgs/TrackedPersons": "21c0b1a57c4933e68f39aa3802861828",
    "spencer_tracking_msgs/TrackedPerson": "28bdd0d6d6551c668e4fde8aecdf1885",
    "cohan_msgs/AgentPathArray": "be9631bea00a14da0ca7d5484c81b047",
    "cohan_msgs/AgentPath": "29ce340fe7be67ca71e7a759a6c84930",
    "visualization_msgs/MarkerArray": "d155b9ce5188fbaf89745847fd5882d7",
    "nav_msgs/Path": "6227e2b7e9cce15051f669a5e197bbf7",
}


@pytest.mark.parametrize("type_name", list(UPSTREAM_MD5))
def test_message_md5s_are_upstreams(type_name):
    if type_name.startswith("spencer_tracking_msgs/"):  # the input: the schema the test recordings are written with
        classes = genpy_dynamic.generate_dynamic("spencer_tracking_msgs/TrackedPersons", ros1_schema())
    else:  # the outputs: the replay's definitions (eval/replay.py), which the node's to_ros_message fills too
        classes = replay.ros1_classes(type_name)
    assert classes[type_name]._md5sum == UPSTREAM_MD5[type_name]


@pytest.mark.filterwarnings("ignore::DeprecationWarning")  # catkin_pkg calls pyparsing by its old names
def test_package_xml_is_valid_for_catkin():
    """Parsed as catkin does, with catkin_pkg (dev extra), not as plain XML: catkin_pkg (Noetic's 0.4.24 and
    newer) refuses a format 2 package.xml with a condition attribute, and catkin_make stops."""
    from catkin_pkg.package import parse_package

    warnings = []
    pkg = parse_package(str(PKG / "package.xml"), warnings=warnings)  # validates: InvalidPackage if not
    assert warnings == []
    assert (pkg.name, pkg.package_format, pkg.version) == ("ctxjax_ros", 3, "0.1.0")
    assert [d.name for d in pkg.buildtool_depends] == ["catkin"]
    assert {"message_generation", "std_msgs", "geometry_msgs"} <= {d.name for d in pkg.build_depends}
    assert {"message_runtime", "std_msgs", "geometry_msgs"} <= {d.name for d in pkg.build_export_depends}

    def run_deps(ros_python_version):
        pkg.evaluate_conditions({"ROS_PYTHON_VERSION": ros_python_version})
        return {d.name for d in pkg.exec_depends if d.evaluated_condition}

    assert run_deps("3") == {"message_runtime", "rospy", "std_msgs", "geometry_msgs", "nav_msgs", "visualization_msgs",
                             "spencer_tracking_msgs", "cohan_msgs", "python3-numpy"}
    assert "python3-numpy" not in run_deps("2")  # the condition is read
    # every package catkin_package exports at run time is a run dependency
    cmake = (PKG / "CMakeLists.txt").read_text()
    exported = re.search(r"CATKIN_DEPENDS([^)]*)\)", cmake).group(1).split()
    assert set(exported) <= run_deps("3")


def test_package_xml_cmake_and_launch():
    cmake = (PKG / "CMakeLists.txt").read_text()
    assert re.search(r"project\(ctxjax_ros\)", cmake)
    assert re.search(r"add_message_files\(\s*DIRECTORY msg\s*FILES\s*PredictedMode\.msg\s*PredictedTrajectory\.msg\s*"
                     r"PredictedTrajectories\.msg\s*\)", cmake)
    assert re.search(r"generate_messages\(\s*DEPENDENCIES\s*std_msgs\s*geometry_msgs\s*\)", cmake)
    assert re.search(r"catkin_install_python\(PROGRAMS scripts/ctxjax_node\.py", cmake)

    launch = ET.parse(PKG / "launch" / "predictor.launch").getroot()
    args = {a.get("name"): a.get("default") for a in launch.iter("arg")}
    assert args["input_topic"] == "/spencer/perception/tracked_persons" and args["model"] is None
    assert {"max_gap_s", "stale_after_s", "trajectories_topic", "agent_paths_topic", "markers_topic"} <= set(args)
    # CoHAN 2.0's agent_path_predict node reads the paths on its private topic external_agent_paths, and the
    # agents on /tracked_agents; the bridge to the latter is off unless asked for
    assert args["agent_paths_topic"] == "/agent_path_predict/external_agent_paths"
    assert (args["publish_tracked_agents"], args["tracked_agents_topic"]) == ("false", "/tracked_agents")
    node = launch.find("node")
    assert node.get("pkg") == "ctxjax_ros" and node.get("type") == "ctxjax_node.py"
    params = {p.get("name"): p.get("value") for p in node.iter("param")}
    read = set(re.findall(r'get_param\("~(\w+)"', NODE.read_text()))
    assert set(params) == read  # every parameter the node reads is set, and no other
    assert all(v == f"$(arg {k})" for k, v in params.items())
    remaps = {r.get("from"): r.get("to") for r in node.iter("remap")}
    assert remaps == {"tracked_persons": "$(arg input_topic)", "predicted_trajectories": "$(arg trajectories_topic)",
                      "external_agent_paths": "$(arg agent_paths_topic)", "markers": "$(arg markers_topic)",
                      "tracked_agents": "$(arg tracked_agents_topic)"}
    types_ = {p.get("name"): p.get("type") for p in node.iter("param")}
    assert types_["publish_tracked_agents"] == "bool"
    used = set(re.findall(r"\$\(arg (\w+)\)", (PKG / "launch" / "predictor.launch").read_text()))
    assert used == set(args)
    assert "$(find ctxjax_ros)/src" in node.find("env").get("value")
    readme = (PKG / "README.md").read_text()
    for f in ("export/robot/*.py", "predictor.launch"):  # the copy instruction: one folder
        assert f in readme
    # where CoHAN listens, and the two message packages no rosdistro has (cloned into src/)
    for text in (readme, (ROOT / "README.md").read_text()):
        assert "/agent_path_predict/external_agent_paths" in text and "/move_base/" not in text
        assert 'predict_type="external"' in text and "/tracked_agents" in text
        assert "spencer-project/spencer_people_tracking" in text and "LAAS-HRI/CoHAN2.0" in text


# ------------------------------------------------------------------------------ the node's CoHAN bridge

def node_with_fakes(monkeypatch, params, cohan_agents=True):
    """The node module on a fake rospy and genpy message classes; rospy.published collects (topic, msg)."""
    classes = {}
    for t in replay.TYPES.values():
        classes.update(replay.ros1_classes(t))
    classes.update(genpy_dynamic.generate_dynamic("spencer_tracking_msgs/TrackedPersons", ros1_schema()))
    if cohan_agents:
        classes.update(cohan_agents_classes())
    mods = {}
    for t, c in classes.items():
        pkg, name = t.split("/")
        if pkg not in mods:
            mods[pkg] = types.ModuleType(f"{pkg}.msg")
            top = types.ModuleType(pkg)
            top.msg = mods[pkg]
            monkeypatch.setitem(sys.modules, pkg, top)
            monkeypatch.setitem(sys.modules, f"{pkg}.msg", mods[pkg])
        setattr(mods[pkg], name, c)

    rospy = types.ModuleType("rospy")
    rospy.published = []

    class Publisher:  # as rospy: the class's message by its md5, serialised; here decoded as a subscriber would
        def __init__(self, topic, cls, queue_size):
            self.topic, self.cls = topic, cls

        def publish(self, msg):
            assert msg._md5sum == self.cls._md5sum
            buf = io.BytesIO()
            msg.serialize(buf)
            rospy.published.append((self.topic, self.cls().deserialize(buf.getvalue())))

    rospy.Publisher = Publisher
    rospy.Subscriber = lambda *a, **kw: None
    rospy.get_param = lambda name, default=None: params.get(name, default)
    for level in ("logdebug", "loginfo", "logwarn", "logwarn_throttle"):
        setattr(rospy, level, lambda *a: None)
    monkeypatch.setitem(sys.modules, "rospy", rospy)
    spec = importlib.util.spec_from_file_location("ctxjax_node_bridge", NODE)
    node = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(node)
    return node, rospy, classes


def fake_online(predictor):
    predictor.model = ns(kind="context", rate_hz=2.5, t_obs=8, t_pred=12)
    return ns(Predictor=ns(load=lambda path, **kw: predictor))


def genpy_tracks(classes, sec, nsec, people):
    """A genpy TrackedPersons: people = [(track_id, occluded, x, y, vx)]."""
    msg = classes["spencer_tracking_msgs/TrackedPersons"]()
    msg.header.stamp.secs, msg.header.stamp.nsecs, msg.header.frame_id = sec, nsec, "odom"
    for tid, occluded, x, y, vx in people:
        p = classes["spencer_tracking_msgs/TrackedPerson"]()
        p.track_id, p.is_occluded = tid, occluded
        p.pose.pose.position.x, p.pose.pose.position.y, p.pose.pose.orientation.w = x, y, 1.0
        p.twist.twist.linear.x = vx
        msg.tracks.append(p)
    return msg


@pytest.mark.parametrize("skip_occluded", [False, True])
def test_node_publishes_tracked_agents_with_the_paths_ids(monkeypatch, skip_occluded):
    params = {"~model": "m.npz", "~publish_tracked_agents": True, "~skip_occluded": skip_occluded,
              "~report_every_s": 1e9}
    node, rospy, classes = node_with_fakes(monkeypatch, params)
    pn = node.PredictorNode(fake_online(FakePredictor()), rm, ros1_wire)
    pn.on_tracks(genpy_tracks(classes, 100, 500000000, [(4, False, 1.0, 2.0, 0.5), (2**40 + 3, True, -1.0, 0.0, 0.0)]))
    topics = [t for t, _ in rospy.published]
    assert topics == ["tracked_agents", "predicted_trajectories", "external_agent_paths", "markers"]  # agents first
    agents, paths = rospy.published[0][1], rospy.published[2][1]
    ids = [4] if skip_occluded else [4, 2**40 + 3]
    assert [a.track_id for a in agents.agents] == [p.id for p in paths.paths] == ids
    assert (agents.header.stamp.secs, agents.header.stamp.nsecs, agents.header.frame_id) == (100, 500000000, "odom")
    seg = agents.agents[0].segments[0]
    assert (seg.type, seg.pose.pose.position.x, seg.pose.pose.position.y, seg.twist.twist.linear.x) == (1, 1.0, 2.0, 0.5)
    assert agents.agents[0].type == 1
    agents.serialize(io.BytesIO())
    # an out-of-order stamp: the predictor ignores it, and nothing is published, agents neither
    pn.on_tracks(genpy_tracks(classes, 100, 0, [(4, False, 1.0, 2.0, 0.5)]))
    assert len(rospy.published) == 4


def test_node_bridge_is_off_by_default(monkeypatch):
    # cohan_msgs without TrackedAgents: the node does not need it unless asked for the bridge
    node, rospy, classes = node_with_fakes(monkeypatch, {"~model": "m.npz", "~report_every_s": 1e9}, cohan_agents=False)
    pn = node.PredictorNode(fake_online(FakePredictor()), rm, ros1_wire)
    pn.on_tracks(genpy_tracks(classes, 100, 0, [(4, False, 1.0, 2.0, 0.5)]))
    assert [t for t, _ in rospy.published] == ["predicted_trajectories", "external_agent_paths", "markers"]


class FakeMixturePredictor(FakePredictor):
    """FakePredictor whose model predictions carry two modes (a mixture model's TrackPredictions)."""

    def predict(self):
        out = {}
        for r in self.rows:
            t = self.latest_stamp + np.array([0.4, 0.8])
            modes = np.array([[r[1:3], [r[1] + 0.4, r[2]]], [r[1:3], [r[1], r[2] + 0.4]]], np.float64)
            covs = np.tile(np.array([[0.04, 0.01], [0.01, 0.09]]), (2, 2, 1, 1))
            out[r[0]] = TrackPrediction(r[0], t, modes[0], "model", "mixed", covs[0], modes, np.array([0.6, 0.4]), covs)
        return out


def test_node_publishes_the_modes(monkeypatch):
    """The node's classes fill the nested PredictedMode[] and the ellipse markers (to_ros_message, as on the robot)."""
    node, rospy, classes = node_with_fakes(monkeypatch, {"~model": "m.npz", "~report_every_s": 1e9}, cohan_agents=False)
    assert "ctxjax_ros/PredictedMode" in node.CLASSES
    pn = node.PredictorNode(fake_online(FakeMixturePredictor()), rm, ros1_wire)
    pn.on_tracks(genpy_tracks(classes, 100, 0, [(4, False, 1.0, 2.0, 0.5)]))
    trajs, paths, markers = (m for _, m in rospy.published)
    t = trajs.pred_trajs[0]
    assert t.probability == 0.6 and len(t.covariance) == 8 and [m.probability for m in t.modes] == [0.6, 0.4]
    assert (t.modes[1].trajectory.poses[1].position.x, t.modes[1].trajectory.poses[1].position.y) == (1.0, 2.4)
    assert [(p.pose.position.x, p.pose.position.y) for p in paths.paths[0].path.poses] == [(1.0, 2.0), (1.4, 2.0)]
    assert [m.id for m in markers.markers] == [0, 4, -1, -2]  # the line, the last step's ellipse, the other mode
    for msg in (trajs, paths, markers):
        msg.serialize(io.BytesIO())


def test_node_recalibrates_the_ellipses_from_the_outcomes(monkeypatch):
    """~recalibrate: after the tracks reach a kept prediction's last step, that step's ellipse is drawn at the
    recalibrated radius (one outcome: its own rank); the published covariances are unchanged; off: nominal."""
    from export.robot import recalibrate

    def ticks(params):
        node, rospy, classes = node_with_fakes(monkeypatch, dict({"~model": "m.npz", "~report_every_s": 1e9}, **params),
                                               cohan_agents=False)
        online = fake_online(FakeMixturePredictor())
        online.Predictor.load("m.npz").model.t_pred = 2  # FakeMixturePredictor's two steps
        pn = node.PredictorNode(online, rm, ros1_wire, recalibrate)
        for sec, nsec, x in ((100, 0, 1.0), (100, 400000000, 1.3), (100, 800000000, 1.5)):
            pn.on_tracks(genpy_tracks(classes, sec, nsec, [(4, False, x, 2.0, 0.5)]))
        return pn, [m for _, m in rospy.published]

    plain, published = ticks({})
    assert plain.recalibrator is None
    pn, recal_published = ticks({"~recalibrate": True})
    # the first tick's prediction: modes at 100.4 s and 100.8 s (weights 0.6 / 0.4); the track at 1.3 and 1.5
    assert pn.recalibrator.outcomes().tolist() == [1, 1]  # the second tick's prediction is not kept (record_every)
    step = 1  # the last step: the one with an ellipse marker (two steps)
    r = math.sqrt(pn.recalibrator.radius2(rm.ELLIPSE_LEVEL)[step])
    assert abs(r - rm.ELLIPSE_RADIUS) > 0.1
    mine, nominal = recal_published[-1], published[-1]
    ellipse = [m for m in mine.markers if m.id == -1][0]
    traj = recal_published[-3].pred_trajs[0]
    mean = np.array([traj.trajectory.poses[step].position.x, traj.trajectory.poses[step].position.y])
    cov = np.array(traj.covariance).reshape(-1, 2, 2)[step]
    want = rm.ellipse_points(mean, cov, r)
    np.testing.assert_allclose([[p.x, p.y] for p in ellipse.points], want, atol=1e-9)
    base = [m for m in nominal.markers if m.id == -1][0]
    np.testing.assert_allclose([[p.x, p.y] for p in base.points], rm.ellipse_points(mean, cov), atol=1e-9)
    assert list(recal_published[-3].pred_trajs[0].covariance) == list(published[-3].pred_trajs[0].covariance)


def test_settle_heap_takes_what_is_alive_out_of_full_collections():
    """settle_heap collects, then freezes: objects alive before it are no longer in the oldest generation that a
    full collection walks; objects made after it are."""
    import gc

    keep = [[i] for i in range(1000)]  # lists: always tracked by the collector (a dict of atoms is not)
    assert all(gc.is_tracked(x) for x in keep)
    try:
        n = rm.settle_heap()
        assert n >= 1000
        later = ["made after"]
        oldest = {id(o) for o in gc.get_objects(generation=2)}
        assert not any(id(d) in oldest for d in keep)
        gc.collect()  # survivors of a full collection go to the oldest generation, the frozen ones stay out
        oldest = {id(o) for o in gc.get_objects(generation=2)}
        assert id(later) in oldest and id(keep[0]) not in oldest
    finally:
        gc.unfreeze()
