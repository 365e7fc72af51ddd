"""The ROS 1 wire writer (export/robot/ros1_wire.py): every byte against genpy's serialisation of the dicts of
export/robot/ros_messages.py, and the object rospy publishes."""
import io
import struct

import numpy as np
import pytest
from test_ros_messages import MIX, PREDS, PREDS_MIX, T_LAST

from eval import replay
from export.robot import ros1_wire
from export.robot import ros_messages as rm
from export.robot.online import TrackPrediction


@pytest.fixture(scope="module")
def classes():
    out = {}
    for t in replay.TYPES.values():
        out.update(replay.ros1_classes(t))
    return out


def genpy_bytes(classes, name, preds, frame_id, stamp):
    buf = io.BytesIO()
    rm.to_ros_message(rm.CONVERTERS[name](preds, frame_id, stamp), replay.TYPES[name], classes).serialize(buf)
    return buf.getvalue()


def _many(seed=0, n=7, t_pred=12, k=6):
    """n predictions of a K-mode mixture, with still steps, a mode below MODE_MIN_WEIGHT, a CV fallback and a
    model prediction without modes among them, and ids up to 2^63."""
    rng = np.random.default_rng(seed)
    t = 1700000000.4 + np.arange(1, t_pred + 1) / 2.5
    out = {}
    for i in range(n):
        tid = [3, 2**31 + 5, 2**63 + 1, 0, 17, 2**40, 99][i % 7]
        modes = np.cumsum(rng.normal(0.0, 0.4, (k, t_pred, 2)), axis=1) + rng.normal(0.0, 20.0, 2)
        modes[:, 3:5] = modes[:, 2:3]  # standing still for two steps: the heading holds
        w = rng.dirichlet(np.ones(k))
        w[-1] = 0.004  # no line for this mode
        w /= w.sum()
        a = rng.uniform(0.05, 1.0, (k, t_pred, 2, 2))
        covs = np.einsum("...ij,...kj->...ik", a, a) + 1e-3 * np.eye(2)
        best = int(np.argmax(w))
        context = ["chaotic", "mixed", "structured", None][i % 4]
        if i == 3:  # a constant-velocity fallback: no modes
            out[tid] = TrackPrediction(tid, t, modes[0], "constant_velocity", None)
        elif i == 5:  # a single-trajectory model's prediction
            out[tid] = TrackPrediction(tid, t, modes[1], "model", context)
        else:
            out[tid] = TrackPrediction(tid, t, modes[best], "model", context, covs[best], modes, w, covs)
    return out


CASES = {"hand": PREDS, "hand mixture": PREDS_MIX, "one mixture": {7: MIX}, "none": {}, "drawn": _many(),
         "drawn, 20": _many(seed=1, n=20)}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("name", rm.OUTPUTS)
def test_wire_bytes_are_genpys(classes, name, case):
    preds = CASES[case]
    for frame_id, stamp in (("odom", T_LAST), ("kart\u00e9/map", (1700000000, 999999999)), ("", 1700000000.25)):
        got = ros1_wire.WRITERS[name](preds, frame_id, stamp)
        assert got == genpy_bytes(classes, name, preds, frame_id, stamp), (name, case, frame_id)


def test_predictions_as_a_list_and_as_a_mapping_give_the_same_bytes():
    preds = _many(seed=2)
    for name in rm.OUTPUTS:
        assert ros1_wire.WRITERS[name](list(preds.values()), "odom", T_LAST) == \
            ros1_wire.WRITERS[name](preds, "odom", T_LAST)


def test_the_bytes_decode_to_the_predictions(classes):
    """Decoded by genpy as a subscriber would: ids, poses, probabilities and covariances of the arrays."""
    preds = _many(seed=3)
    data = ros1_wire.predicted_trajectories(preds, "odom", T_LAST)
    msg = classes["ctxjax_ros/PredictedTrajectories"]().deserialize(data)
    assert [t.track_id for t in msg.pred_trajs] == list(preds)
    for t, p in zip(msg.pred_trajs, preds.values()):
        np.testing.assert_array_equal([(q.position.x, q.position.y) for q in t.trajectory.poses], p.xy)
        assert (t.trajectory.header.stamp.secs, t.trajectory.header.stamp.nsecs) == T_LAST
        if p.modes is None:
            assert (t.probability, list(t.covariance), list(t.modes)) == (0.0, [], [])
        else:
            np.testing.assert_array_equal(np.reshape(t.covariance, (-1, 2, 2)), p.covs)
            np.testing.assert_array_equal([m.probability for m in t.modes], p.mode_weights)
    markers = classes["visualization_msgs/MarkerArray"]().deserialize(ros1_wire.marker_array(preds, "odom", T_LAST))
    assert markers.markers[0].action == rm.DELETEALL
    assert [m.id for m in markers.markers[1:]] == [mid for mid, *_ in rm.marker_lines(preds)]


class _FakeRospy:
    """rospy's publish path as in ros_comm (rospy/topics.py, rospy/msg.py): args_kwds_to_message keeps a single
    argument whose _md5sum is the topic class's; serialize_message sets a top-level header's seq, then serialises."""

    def __init__(self, data_class):
        self.data_class, self.seq = data_class, 0

    def publish(self, msg):
        assert hasattr(msg, "_md5sum") and msg._md5sum == self.data_class._md5sum
        self.seq += 1
        b = io.BytesIO()
        b.seek(4)
        if getattr(msg.__class__, "_has_header", False):
            msg.header.seq = self.seq
            if msg.header.frame_id is None:
                msg.header.frame_id = "0"
        msg.serialize(b)
        end = b.tell()
        b.seek(0)
        b.write(struct.pack("<I", end - 4))
        return b.getvalue()


@pytest.mark.parametrize("name", rm.OUTPUTS)
def test_wire_publishes_as_the_genpy_message(classes, name):
    """The same bytes reach the wire from ros1_wire.wire(data) as from the genpy message, seq included."""
    preds = _many(seed=4)
    cls = classes[replay.TYPES[name]]
    data = ros1_wire.WRITERS[name](preds, "odom", T_LAST)
    genpy_msg = rm.to_ros_message(rm.CONVERTERS[name](preds, "odom", T_LAST), cls, classes)
    pub_wire, pub_genpy = _FakeRospy(cls), _FakeRospy(cls)
    for _ in range(3):
        msg = ros1_wire.wire(cls, data)
        assert type(msg)._type == cls._type and type(msg)._has_header == cls._has_header
        assert pub_wire.publish(msg) == pub_genpy.publish(genpy_msg)
    if cls._has_header:  # AgentPathArray: the third message carries seq 3 (the data itself keeps 0)
        assert pub_wire.publish(ros1_wire.wire(cls, data))[4:8] == struct.pack("<I", 4) and data[:4] == bytes(4)


def test_a_tick_with_the_writers_gives_the_wire_bytes(classes):
    """process_tracked_persons(writers=ros1_wire.WRITERS) -> the bytes of the dicts it gives without."""
    from test_ros_messages import FakeMixturePredictor

    msg = {"header": {"stamp": {"secs": 100, "nsecs": 0}, "frame_id": "odom"},
           "tracks": [{"track_id": 4, "is_occluded": False,
                       "pose": {"pose": {"position": {"x": 1.0, "y": 2.0, "z": 0.0},
                                         "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}}}}]}
    wire_tick = rm.process_tracked_persons(FakeMixturePredictor(), msg, writers=ros1_wire.WRITERS)
    dict_tick = rm.process_tracked_persons(FakeMixturePredictor(), msg)
    for name in rm.OUTPUTS:
        buf = io.BytesIO()
        rm.to_ros_message(dict_tick.outputs[name], replay.TYPES[name], classes).serialize(buf)
        assert wire_tick.outputs[name] == buf.getvalue()
