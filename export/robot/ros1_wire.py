"""The node's three outputs written straight into the ROS 1 wire format, and a message object rospy publishes as is.

ros_messages.py turns predictions into dicts, and the node fills each dict into its rospy (genpy) message before
rospy serialises it. With a mixture model that is thousands of dicts and message objects per tick: at 20 people
and 6 modes, building the dicts, filling the messages and serialising them took ~85 % of the node's tick. Here the
same bytes are written from the predictions' arrays (numpy's tobytes for the poses, covariances and points,
struct for the rest), from the same values: the headings (ros_messages.headings_along_paths), the poses
(ros_messages.pose_rows, as the dicts' _poses), the prediction stamps (ros_messages._offset_stamp) and the marker
lines (ros_messages.marker_lines). tests/test_ros1_wire.py checks every byte against genpy's
serialisation of to_ros_message(the dict).

ROS 1 serialisation (the ROS wiki's "msg" serialisation rules): little-endian; an integer or float field as
its type's bytes; bool as one byte; time and duration as two 32-bit integers (secs, nsecs; unsigned for time,
signed for duration); string as uint32 byte length + UTF-8 bytes; a variable-length array as uint32 count + the
elements; a nested message as its fields in order. std_msgs/Header is uint32 seq, time stamp, string frame_id;
every seq here is 0 (what the dicts leave; rospy sets the top-level header's seq when it publishes, see wire()).

Imports numpy and the standard library only; Python 3.8 syntax (the robot's files).
"""
from __future__ import print_function

import struct

import numpy as np

try:  # the runtime works as `export.robot.*` in the project and as lone files on the robot
    from export.robot import ros_messages as rm
except ImportError:  # pragma: no cover - exercised on the robot only
    import ros_messages as rm  # type: ignore

_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_F64 = struct.Struct("<d")
_HEADER = struct.Struct("<3I")  # seq, stamp secs, stamp nsecs
_MARKER_INTS = struct.Struct("<3i")  # id, type, action
_SCALE = struct.Struct("<3d")
_COLOUR = struct.Struct("<4f")
_LIFETIME_LOCKED = struct.Struct("<2iB")  # duration lifetime (secs, nsecs), bool frame_locked
_ZERO_POSE = bytes(7 * 8)  # a Pose left to its defaults: position and quaternion all 0
_IDENTITY_POSE = rm.pose_rows(np.zeros((1, 2)), [0.0]).tobytes()  # _pose(0, 0, 0)


def _string(s):
    b = s.encode("utf-8")
    return _U32.pack(len(b)) + b


def _header(sec, nsec, frame):
    """A Header's bytes: seq 0, the stamp, frame (its _string bytes)."""
    return _HEADER.pack(0, sec, nsec) + frame


def _pose_array(head, rows):
    """geometry_msgs/PoseArray: header, Pose[] poses."""
    return head + _U32.pack(rows.shape[0]) + rows.tobytes()


def _float64_array(a):
    a = np.ascontiguousarray(a, np.float64).reshape(-1)
    return _U32.pack(a.size) + a.tobytes()


def predicted_trajectories(preds, frame_id, stamp):
    """ctxjax_ros/PredictedTrajectories of ros_messages.predictions_to_predicted_trajectories, as bytes."""
    sec, nsec = rm.stamp_to_sec_nanosec(stamp)
    head = _header(sec, nsec, _string(str(frame_id)))
    items = rm._items(preds)
    out = [_U32.pack(len(items))]
    for tid, p in items:
        context = rm.field(p, "context")
        xy = rm._xy(p)
        out += [_U64.pack(int(tid)), _pose_array(head, rm.pose_rows(xy, rm.headings_along_path(xy))),
                _string("" if context is None else str(context))]
        mix = rm.mixture_of(p)
        if mix is None:  # probability 0, covariance [], modes []
            out.append(_F64.pack(0.0) + _U32.pack(0) + _U32.pack(0))
            continue
        weights, means, covs, best = mix
        out += [_F64.pack(float(weights[best])), _float64_array(covs[best]), _U32.pack(weights.shape[0])]
        yaw = rm.headings_along_paths(means)
        for k in range(weights.shape[0]):
            out += [_pose_array(head, rm.pose_rows(means[k], yaw[k])), _F64.pack(float(weights[k])),
                    _float64_array(covs[k])]
    return b"".join(out)


def agent_path_array(preds, frame_id, stamp):
    """cohan_msgs/AgentPathArray of ros_messages.predictions_to_agent_path_array, as bytes."""
    sec, nsec = rm.stamp_to_sec_nanosec(stamp)
    frame = _string(str(frame_id))
    head = _header(sec, nsec, frame)
    t0 = sec + nsec * 1e-9
    items = rm._items(preds)
    out = [head, _U32.pack(len(items))]
    for tid, p in items:
        t = np.asarray(rm.field(p, "t"), np.float64).reshape(-1).tolist()
        xy = rm._xy(p)
        rows = rm.pose_rows(xy, rm.headings_along_path(xy))
        n = min(len(t), rows.shape[0])  # as the dicts' zip
        out += [head, _U64.pack(int(tid)), head, _U32.pack(n)]  # AgentPath: header, id, nav_msgs/Path: header, poses
        for k in range(n):  # PoseStamped: header at the step's prediction time, pose
            s, ns = rm._offset_stamp(sec, nsec, t[k] - t0)
            out += [_HEADER.pack(0, s, ns), frame, rows[k].tobytes()]
    return b"".join(out)


_LINE_TAIL = _U32.pack(0) + _string("") + _string("") + b"\x00"  # colors [], text, mesh_resource, mesh materials


def marker_array(preds, frame_id, stamp, radius=None):
    """visualization_msgs/MarkerArray of ros_messages.predictions_to_marker_array, as bytes (ROS 1's Marker);
    radius as there."""
    sec, nsec = rm.stamp_to_sec_nanosec(stamp)
    head = _header(sec, nsec, _string(str(frame_id)))
    ns = _string(rm.NS)
    lines = rm.marker_lines(preds, radius)
    out = [_U32.pack(1 + len(lines)),  # DELETEALL: every other field at its default
           head, ns, _MARKER_INTS.pack(0, 0, rm.DELETEALL), _ZERO_POSE, _SCALE.pack(0.0, 0.0, 0.0),
           _COLOUR.pack(0.0, 0.0, 0.0, 0.0), _LIFETIME_LOCKED.pack(0, 0, 0), _U32.pack(0), _LINE_TAIL]
    for mid, width, colour, xy in lines:
        xy = np.asarray(xy, np.float64).reshape(-1, 2)
        points = np.zeros((xy.shape[0], 3), np.float64)  # geometry_msgs/Point x, y, z = 0
        points[:, 0:2] = xy
        out += [head, ns, _MARKER_INTS.pack(mid, rm.LINE_STRIP, rm.ADD), _IDENTITY_POSE, _SCALE.pack(width, 0.0, 0.0),
                _COLOUR.pack(colour["r"], colour["g"], colour["b"], colour["a"]), _LIFETIME_LOCKED.pack(0, 0, 0),
                _U32.pack(points.shape[0]), points.tobytes(), _LINE_TAIL]
    return b"".join(out)


WRITERS = {"predicted_trajectories": predicted_trajectories, "agent_paths": agent_path_array,
           "markers": marker_array}  # keyed as ros_messages.OUTPUTS


class _Header(object):
    """The top-level header rospy's serialize_message writes seq into (and reads frame_id of)."""
    __slots__ = ("seq", "frame_id")

    def __init__(self):
        self.seq, self.frame_id = 0, ""


_WIRE_CLASSES = {}


def wire(data_class, data):
    """An object rospy's Publisher(topic, data_class).publish() takes as a data_class message whose serialisation
    is `data` (bytes of this module): rospy checks a message by its class's _md5sum (args_kwds_to_message), sets a
    top-level header's seq if the class has one (serialize_message), then calls serialize(buff). The seq it sets
    replaces the first 4 bytes (Header.seq comes first in such a message)."""
    cls = _WIRE_CLASSES.get(data_class)
    if cls is None:
        has_header = bool(getattr(data_class, "_has_header", False))

        def serialize(self, buff):
            if has_header:
                buff.write(_U32.pack(self.header.seq & 0xFFFFFFFF))
                buff.write(memoryview(self._data)[4:])
            else:
                buff.write(self._data)

        cls = type("Wire" + data_class.__name__, (object,), {
            "__slots__": ("_data", "header"), "_type": data_class._type, "_md5sum": data_class._md5sum,
            "_full_text": getattr(data_class, "_full_text", ""), "_has_header": has_header, "serialize": serialize,
            "__doc__": "{} already serialised (ros1_wire.wire)".format(data_class._type)})
        _WIRE_CLASSES[data_class] = cls
    msg = cls()
    msg._data = data
    msg.header = _Header()
    return msg
