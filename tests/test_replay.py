"""MCAP replay (eval/replay.py) and the rospy node: outputs decode (mcap and rosbags), equal the offline
pipeline's predictions on the same windows, and the node publishes exactly what the replay writes."""
from __future__ import annotations

import dataclasses
import gc
import importlib.util
import io
import math
import os
import shutil
import sys
import types
from pathlib import Path

import jax
import numpy as np
import pytest
from mcap.reader import make_reader
from mcap.writer import Writer as McapWriter
from mcap_ros1._vendor.genpy import dynamic as genpy_dynamic
from mcap_ros1.decoder import DecoderFactory as Ros1Decoders
from mcap_ros1.writer import Writer as Ros1Writer
from mcap_ros2.decoder import DecoderFactory as Ros2Decoders
from mcap_ros2.writer import Writer as Ros2Writer
from test_formats_robot import ros1_schema, ros2_schema

from data_prep import normalize
from ctxjax.train import Trainer, batch_slice
from data_prep.formats import mcap_tracks
from data_prep.tracks import TrackFileError
from eval import replay
from export.robot import online, runtime
from export.robot import ros_messages as rm
from export.robot.runtime import ModelFileError
from export.writer import export_model

ROOT = Path(__file__).resolve().parents[1]
TOPIC = mcap_tracks.DEFAULT_TOPIC
FRAME = "tiago_odom"
T0 = 1_700_000_000
N_FRAMES = 22
BIG_ID = 2**40 + 3
KW = {"max_gap_s": 0.5, "stale_after_s": 2.0}  # holes of one 0.4 s frame are not interpolated (offline parity)


@pytest.fixture(scope="module")
def model_path(tmp_path_factory, smoke_cfg, smoke_splits):
    """The context model after a few Adam steps, exported (as tests/test_export.py's fixture)."""
    tr_arrays, meta = smoke_splits["train"]
    cfg = dataclasses.replace(smoke_cfg, model=dataclasses.replace(smoke_cfg.model, kind="context"))
    trainer = Trainer(cfg, meta["t_obs"], meta["t_pred"], len(meta["feature_names"]))
    state = trainer.init_state(normalize.fit(tr_arrays, cfg.model.residual_cv))
    for i in range(5):
        b = batch_slice(tr_arrays, np.arange(i * 16, (i + 1) * 16), 16)
        state, _ = trainer.train_step(state, b, jax.random.PRNGKey(i))
    return export_model(tmp_path_factory.mktemp("model") / "context.npz", cfg, state["params"], state["norm"], meta,
                        training_data="smoke")


def scenario(rate_hz):
    """[((sec, nsec), log_time, [(track_id, occluded, x, y, yaw)])] on the model grid, one message per frame.

    1: walks the whole time (occluded at frames 6-7); 2, 3: a pair walking together; 4: a hole of two
    frames (9-10); 5: gone for 2.8 s (> stale_after_s: dropped) and back; 6: a single frame (constant
    velocity from one sample); 7 (id 2^40 + 3): appears at frame 15; frame 13: nobody at all.
    """
    rng = np.random.default_rng(3)
    dt_ns = round(1e9 / rate_hz)
    msgs = []
    for k in range(N_FRAMES):
        t = k / rate_hz
        people = [(1, 6 <= k <= 7, -5.0 + 1.2 * t, 0.4 * math.sin(0.5 * t)),
                  (2, False, 4.0 - 1.0 * t, 2.0), (3, False, 4.0 - 1.0 * t, 2.8)]
        if 3 <= k <= 8 or k >= 11:
            people.append((4, False, 1.0 + 0.1 * t, -3.0 + 0.9 * t))
        if k <= 4 or k >= 12:
            people.append((5, False, -2.0 + 0.6 * t, 3.0 - 0.2 * t))
        if k == 6:
            people.append((6, False, 0.5, 0.5))
        if k >= 15:
            people.append((BIG_ID, False, 3.0 - 0.8 * (t - 6.0), -1.0))
        if k == 13:
            people = []
        rows = [(tid, occl, x + 0.03 * rng.standard_normal(), y + 0.03 * rng.standard_normal(), 0.1 * tid)
                for tid, occl, x, y in people]
        ns = T0 * 1_000_000_000 + k * dt_ns
        msgs.append(((ns // 1_000_000_000, ns % 1_000_000_000), ns + 37_000_000 + 11 * k, rows))
    return msgs


def quat(yaw):
    return 0.0, 0.0, math.sin(yaw / 2), math.cos(yaw / 2)


def write_ros1(path, msgs, frame=FRAME):
    cls = genpy_dynamic.generate_dynamic("spencer_tracking_msgs/TrackedPersons", ros1_schema())
    Persons, Person = cls["spencer_tracking_msgs/TrackedPersons"], cls["spencer_tracking_msgs/TrackedPerson"]
    with open(path, "wb") as f, Ros1Writer(f) as w:
        for (sec, nsec), log_time, rows in msgs:
            m = Persons()
            m.header.stamp.secs, m.header.stamp.nsecs, m.header.frame_id = sec, nsec, frame
            for tid, occl, x, y, yaw in rows:
                p = Person()
                p.track_id, p.is_occluded, p.is_matched = tid, occl, not occl
                p.pose.pose.position.x, p.pose.pose.position.y = x, y
                o = p.pose.pose.orientation
                o.x, o.y, o.z, o.w = quat(yaw)
                m.tracks.append(p)
            w.write_message(TOPIC, m, log_time=log_time, publish_time=log_time + 5)
    return path


def write_ros2(path, msgs, frame=FRAME):
    with open(path, "wb") as f, Ros2Writer(f) as w:
        schema = w.register_msgdef("spencer_tracking_msgs/msg/TrackedPersons", ros2_schema())
        for (sec, nsec), log_time, rows in msgs:
            msg = {"header": {"stamp": {"sec": sec, "nanosec": nsec}, "frame_id": frame}, "tracks": [
                {"track_id": tid, "is_occluded": occl, "is_matched": not occl, "detection_id": 0,
                 "age": {"sec": 1, "nanosec": 0},
                 "pose": {"pose": {"position": {"x": x, "y": y, "z": 0.0}, "orientation": dict(zip("xyzw", quat(yaw)))},
                          "covariance": [0.0] * 36},
                 "twist": {"twist": {"linear": {"x": 0.0, "y": 0.0, "z": 0.0}, "angular": {"x": 0.0, "y": 0.0, "z": 0.0}},
                           "covariance": [0.0] * 36}}
                for tid, occl, x, y, yaw in rows]}
            w.write_message(TOPIC, schema, msg, log_time=log_time, publish_time=log_time + 5)
    return path


WRITERS = {"ros1": write_ros1, "ros2": write_ros2}


def plain(obj):
    """A decoded message (genpy, mcap_ros2 or rosbags objects) as nested dicts; times as {"sec", "nanosec"}."""
    if hasattr(obj, "secs") and hasattr(obj, "nsecs") and not hasattr(obj, "__dataclass_fields__"):
        return {"sec": int(obj.secs), "nanosec": int(obj.nsecs)}
    if dataclasses.is_dataclass(obj):
        return {f.name: plain(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if hasattr(obj, "__slots__") and not isinstance(obj, (str, bytes)):
        return {s: plain(getattr(obj, s)) for s in obj.__slots__ if s != "seq"}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return obj.tolist()
    if isinstance(obj, (bytes, bytearray)):  # uint8[] (mcap_ros2 gives bytes, rosbags an array)
        return list(obj)
    return obj


def read_output(path):
    """{topic: [(log_time, publish_time, plain message, raw bytes)]}, the schemas {topic: Schema}, the profile."""
    out, schemas = {}, {}
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[Ros1Decoders(), Ros2Decoders()])
        profile = reader.get_header().profile
        for schema, channel, message, decoded in reader.iter_decoded_messages(log_time_order=True):
            out.setdefault(channel.topic, []).append((message.log_time, message.publish_time, plain(decoded),
                                                      message.data))
            schemas[channel.topic] = (schema, channel)
    return out, schemas, profile


def offline_reference(model, msgs, upto):
    """runtime.Model.predict_tracks on every row up to message `upto` (the offline pipeline)."""
    t, ids, x, y = [], [], [], []
    for (sec, nsec), _, rows in msgs[: upto + 1]:
        for tid, _, px, py, _ in rows:
            t.append(sec + nsec * 1e-9)
            ids.append(tid)
            x.append(px)
            y.append(py)
    if not msgs[upto][2]:
        return {}
    return model.predict_tracks(np.array(t), np.array(ids, np.int64), np.array(x), np.array(y))


def stamp_ns(st):
    return st["sec"] * 1_000_000_000 + st["nanosec"]


@pytest.fixture(scope="module", params=["ros1", "ros2"])
def replayed(request, model_path, tmp_path_factory):
    enc = request.param
    model = runtime.Model.load(model_path)
    msgs = scenario(model.rate_hz)
    d = tmp_path_factory.mktemp(enc)
    rec = WRITERS[enc](d / "tiago_run.mcap", msgs)
    out = d / "pred.mcap"
    summary = replay.replay(model_path, rec, out, progress=False, **KW)
    return enc, model, msgs, rec, out, summary


def garbage_second_message(good, bad):
    """A copy of good's first message, then that message cut to 30 bytes (it cannot decode), written to bad;
    returns (bad, good's schema)."""
    with open(good, "rb") as f:
        reader = make_reader(f)
        schema = next(iter(reader.get_summary().schemas.values()))
        first = next(reader.iter_messages())[2].data
    with open(bad, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros1")
        cid = w.register_channel(TOPIC, "ros1", w.register_schema(schema.name, schema.encoding, schema.data))
        w.add_message(cid, log_time=1, publish_time=1, data=first)
        w.add_message(cid, log_time=2, publish_time=2, data=first[:30])
        w.finish()
    return bad, schema


def test_output_equals_offline_pipeline(replayed):
    enc, model, msgs, _, out, summary = replayed
    topics, _, profile = read_output(out)
    assert profile == enc
    assert set(topics) == set(replay.TOPICS.values())
    assert all(len(v) == len(msgs) for v in topics.values())  # one message per topic per input message
    assert summary["messages"] == summary["ticks"] == len(msgs) and summary["ignored"] == summary["resets"] == 0
    assert summary["tracks_seen"] == 7
    rate, step_ns = model.rate_hz, round(1e9 / model.rate_hz)
    n_model = n_cv = 0
    for i, (stamp, log_time, rows) in enumerate(msgs):
        (lt1, pt1, traj, _), (lt2, pt2, paths, _), (lt3, pt3, markers, _) = (
            topics[replay.TOPICS[n]][i] for n in rm.OUTPUTS)
        assert lt1 == lt2 == lt3 == log_time and pt1 == pt2 == pt3 == log_time + 5
        hdr = {"stamp": {"sec": stamp[0], "nanosec": stamp[1]}, "frame_id": FRAME}
        offline = offline_reference(model, msgs, i)
        present = [r[0] for r in rows]
        assert [p["track_id"] for p in traj["pred_trajs"]] == present  # every person, in the tracker's order
        assert [p["id"] for p in paths["paths"]] == present and paths["header"] == hdr
        assert markers["markers"][0]["action"] == rm.DELETEALL and markers["markers"][0]["header"] == hdr
        lines = markers["markers"][1:]
        assert [m["id"] for m in lines] == [tid % 2**31 for tid in present]
        for p, ap, line in zip(traj["pred_trajs"], paths["paths"], lines):
            tid = p["track_id"]
            assert p["trajectory"]["header"] == hdr and ap["header"] == hdr and ap["path"]["header"] == hdr
            xy = np.array([[q["position"]["x"], q["position"]["y"]] for q in p["trajectory"]["poses"]])
            assert xy.shape == (model.t_pred, 2)
            if tid in offline:  # the model: the offline pipeline's prediction on the same window
                assert np.max(np.abs(xy - offline[tid]["xy"])) <= 1e-6
                assert p["context"] == offline[tid]["context"] and p["context"] in model.context_classes
                n_model += 1
            else:  # too short a history: constant velocity from the last two samples (one here: standing)
                past = [(s, r) for s, _, rs in msgs[: i + 1] for r in rs if r[0] == tid]
                assert len(past) == 1 or stamp_ns({"sec": past[-2][0][0], "nanosec": past[-2][0][1]}) < (
                    stamp_ns(hdr["stamp"]) - KW["max_gap_s"] * 1e9)
                np.testing.assert_allclose(xy, np.tile(past[-1][1][2:4], (model.t_pred, 1)), rtol=0, atol=1e-12)
                assert p["context"] == ""
                n_cv += 1
            yaw = [rm.yaw_from_quaternion(*(q["orientation"][c] for c in "xyzw")) for q in p["trajectory"]["poses"]]
            np.testing.assert_allclose(yaw, rm.headings_along_path(xy), atol=1e-9)
            assert [q["position"]["z"] for q in p["trajectory"]["poses"]] == [0.0] * model.t_pred
            pxy = np.array([[q["pose"]["position"]["x"], q["pose"]["position"]["y"]] for q in ap["path"]["poses"]])
            np.testing.assert_array_equal(pxy, xy)
            # each PoseStamped at its prediction time, exact: the tick + k / rate
            assert [stamp_ns(q["header"]["stamp"]) for q in ap["path"]["poses"]] == [
                stamp_ns(hdr["stamp"]) + k * step_ns for k in range(1, model.t_pred + 1)]
            assert {q["header"]["frame_id"] for q in ap["path"]["poses"]} == {FRAME}
            np.testing.assert_array_equal([[pt["x"], pt["y"]] for pt in line["points"]], xy)
            assert (line["type"], line["action"], line["ns"], line["header"]) == (rm.LINE_STRIP, rm.ADD, "ctxjax", hdr)
            want = rm.marker_colour(p["context"] or None)
            assert all(abs(line["color"][c] - want[c]) < 1e-6 for c in "rgba")  # float32 on the wire
        assert set(offline) <= set(present)
        offline_times = [o["t"] for o in offline.values()]
        for t in offline_times:
            np.testing.assert_allclose(t, stamp[0] + stamp[1] * 1e-9 + np.arange(1, model.t_pred + 1) / rate,
                                       rtol=0, atol=1e-6)
    assert not topics[replay.TOPICS["markers"]][13][2]["markers"][1:]  # nobody: only the DELETEALL
    assert n_model > 50 and n_cv >= 3
    assert summary["model"] == n_model and summary["constant_velocity"] == n_cv


def test_schemas(replayed):
    enc, _, _, _, out, _ = replayed
    _, schemas, _ = read_output(out)
    for name, topic in replay.TOPICS.items():
        schema, channel = schemas[topic]
        text = schema.data.decode()
        if enc == "ros1":
            assert (schema.name, schema.encoding, channel.message_encoding) == (replay.TYPES[name], "ros1msg", "ros1")
            assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\nuint32 seq\ntime stamp\n" in text
        else:
            assert (schema.name, schema.encoding, channel.message_encoding) == (
                replay.ros2_name(replay.TYPES[name]), "ros2msg", "cdr")
            assert "\n" + "=" * 80 + "\nMSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id" in text
            assert "\nMSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec" in text
            for block in text.split("=" * 80):  # ROS 2: every type fully qualified
                for typ, _, _ in replay.fields(block.split("\n", 2)[-1] if "MSG:" in block else block):
                    assert "/" in typ or typ in rm.PRIMITIVES, typ
        blocks = text.split("\n" + "=" * 80 + "\n")
        assert all(b.startswith("MSG: ") for b in blocks[1:]) and len(blocks) == len(set(blocks))
    if enc == "ros1":  # md5 of the written schemas: the Noetic messages' (what a ROS 1 subscriber checks)
        md5 = {t: genpy_dynamic.generate_dynamic(s.name, s.data.decode())[s.name]._md5sum
               for t, (s, _) in schemas.items()}
        assert md5[replay.TOPICS["markers"]] == "d155b9ce5188fbaf89745847fd5882d7"


def test_rosbags_decodes_the_same(replayed):
    """An independent decoder: rosbags' typestores (Noetic / Humble), whose own visualization_msgs, nav_msgs,
    geometry_msgs and std_msgs must agree with the schemas in the file (register refuses a different definition)."""
    rosbags = pytest.importorskip("rosbags.typesys", reason="test-only: pip install rosbags")
    enc, _, _, _, out, _ = replayed
    topics, schemas, _ = read_output(out)
    store = rosbags.get_typestore(rosbags.Stores.ROS1_NOETIC if enc == "ros1" else rosbags.Stores.ROS2_HUMBLE)
    for topic, (schema, _) in schemas.items():
        name = schema.name if "/msg/" in schema.name else replay.ros2_name(schema.name)
        store.register(rosbags.get_types_from_msg(schema.data.decode(), name))
        if enc == "ros1":
            assert store.generate_msgdef(name, ros_version=1)[1] == genpy_dynamic.generate_dynamic(
                schema.name, schema.data.decode())[schema.name]._md5sum
        for _, _, want, data in topics[topic]:
            msg = store.deserialize_ros1(data, name) if enc == "ros1" else store.deserialize_cdr(data, name)
            got = plain(msg)
            assert _subset(want, got), topic


def _subset(a, b):
    """Every field of the mcap decoding a equals rosbags' b (float32 to 1e-6)."""
    if isinstance(a, dict):
        return all(k in b and _subset(v, b[k]) for k, v in a.items() if not k.startswith("_"))
    if isinstance(a, list):
        return len(a) == len(b) and all(_subset(x, y) for x, y in zip(a, b))
    if isinstance(a, float):
        return abs(a - b) <= 1e-6 * max(1.0, abs(a))
    return a == b


def test_ros1_and_ros2_replays_agree(model_path, tmp_path):
    model = runtime.Model.load(model_path)
    msgs = scenario(model.rate_hz)
    got = {}
    for enc, w in WRITERS.items():
        replay.replay(model_path, w(tmp_path / f"{enc}.mcap", msgs), tmp_path / f"{enc}_out.mcap", progress=False, **KW)
        got[enc] = read_output(tmp_path / f"{enc}_out.mcap")[0]
    for topic in replay.TOPICS.values():
        for (_, _, a, _), (_, _, b, _) in zip(got["ros1"][topic], got["ros2"][topic]):
            assert _subset(a, b)  # ROS 2 has more Marker fields (texture, mesh_file): a subset


# ------------------------------------------------------------------------- a mixture model (issue 14, item 4)

@pytest.fixture(scope="module")
def mixture_path(tmp_path_factory, smoke_cfg, smoke_splits):
    from _util import export_mixture_model

    return export_mixture_model(tmp_path_factory.mktemp("mix") / "mix.npz", smoke_cfg, smoke_splits, modes=3)


def decoded_input(rec):
    with open(rec, "rb") as f:
        reader = make_reader(f, decoder_factories=[Ros1Decoders(), Ros2Decoders()])
        return [m for *_, m in reader.iter_decoded_messages(log_time_order=True)]


@pytest.mark.parametrize("enc", ["ros1", "ros2"])
def test_mixture_fields_round_trip(mixture_path, tmp_path, enc):
    """A mixture model's replay: probability, covariance and modes (PredictedMode[]) and the ellipse markers decode
    (mcap's decoders and rosbags') to the dicts the node's code makes on the same messages."""
    model = runtime.Model.load(mixture_path)
    k, t_pred = model.model_cfg["modes"], model.t_pred
    msgs = scenario(model.rate_hz)
    rec = WRITERS[enc](tmp_path / "rec.mcap", msgs)
    out = tmp_path / "out.mcap"
    summary = replay.replay(mixture_path, rec, out, progress=False, **KW)
    assert summary["model"] > 50 and summary["constant_velocity"] > 0
    topics, schemas, _ = read_output(out)
    text = schemas[replay.TOPICS["predicted_trajectories"]][0].data.decode()
    assert "\nMSG: ctxjax_ros/PredictedMode\ngeometry_msgs/PoseArray trajectory\nfloat64 probability\n" in text
    assert "float64 probability\nfloat64[] covariance\nctxjax_ros/PredictedMode[] modes\n" in text
    predictor = online.Predictor.load(mixture_path, **KW)  # the replay's: the same options
    ticks = [rm.process_tracked_persons(predictor, m) for m in decoded_input(rec)]
    n_model = n_cv = 0
    for i, tick in enumerate(ticks):
        for name in rm.OUTPUTS:
            assert _subset(tick.outputs[name], topics[replay.TOPICS[name]][i][2]), (i, name)
        traj = topics[replay.TOPICS["predicted_trajectories"]][i][2]["pred_trajs"]
        markers = topics[replay.TOPICS["markers"]][i][2]["markers"]
        for p in traj:
            src = tick.predictions[p["track_id"]]
            if src.source == "model":
                probs = [m["probability"] for m in p["modes"]]
                assert len(probs) == k and abs(sum(probs) - 1.0) <= 1e-12 and p["probability"] == max(probs)
                best = p["modes"][int(np.argmax(probs))]
                assert best["trajectory"]["poses"] == p["trajectory"]["poses"]
                assert best["covariance"] == p["covariance"]
                assert len(p["covariance"]) == 4 * t_pred  # float64 on the wire: exact
                assert p["covariance"] == src.covs.reshape(-1).tolist()
                assert all(m["covariance"] == c.reshape(-1).tolist() for m, c in zip(p["modes"], src.mode_covs))
                n_model += 1
            else:
                assert (p["probability"], p["covariance"], p["modes"]) == (0.0, [], [])
                n_cv += 1
        n_lines = len(traj)
        assert [m["id"] for m in markers[1:1 + n_lines]] == [p["track_id"] % 2**31 for p in traj]  # as before
        ids = [m["id"] for m in markers[1 + n_lines:]]  # the ellipses and other modes: -1, -2, ...
        assert ids == list(range(-1, -1 - len(ids), -1))
        assert sum(1 for m in markers[1 + n_lines:] if m["scale"]["x"] == rm.ELLIPSE_WIDTH_M) == len(rm.ellipse_steps(t_pred)) * sum(
            1 for p in tick.predictions.values() if p.source == "model")
    assert n_model == summary["model"] and n_cv == summary["constant_velocity"]
    try:
        import rosbags.typesys as rosbags
    except ImportError:  # test-only, optional: the mcap decoders above still checked it
        return
    store = rosbags.get_typestore(rosbags.Stores.ROS1_NOETIC if enc == "ros1" else rosbags.Stores.ROS2_HUMBLE)
    for topic, (schema, _) in schemas.items():
        name = schema.name if "/msg/" in schema.name else replay.ros2_name(schema.name)
        store.register(rosbags.get_types_from_msg(schema.data.decode(), name))
        for _, _, want, data in topics[topic]:
            msg = store.deserialize_ros1(data, name) if enc == "ros1" else store.deserialize_cdr(data, name)
            assert _subset(want, plain(msg)), topic


# ------------------------------------------------------------------------------------- the rospy node

def fake_ros(monkeypatch, params, inbox):
    """rospy, rospkg-free, and the message packages as genpy classes: enough for the node to run here."""
    classes = {}
    for t in replay.TYPES.values():
        classes.update(replay.ros1_classes(t))
    classes.update(genpy_dynamic.generate_dynamic("spencer_tracking_msgs/TrackedPersons", ros1_schema()))
    for t, c in classes.items():
        pkg, name = t.split("/")
        mod = sys.modules.get(f"{pkg}.msg")
        if mod is None or not getattr(mod, "_fake", False):
            top = types.ModuleType(pkg)
            mod = types.ModuleType(f"{pkg}.msg")
            mod._fake = True
            top.msg = mod
            monkeypatch.setitem(sys.modules, pkg, top)
            monkeypatch.setitem(sys.modules, f"{pkg}.msg", mod)
        setattr(mod, name, c)

    rospy = types.ModuleType("rospy")
    rospy.published, rospy.log, rospy.subscribers = [], [], []

    class Publisher:
        def __init__(self, topic, cls, queue_size):
            self.topic, self.cls, self.seq = topic, cls, 0

        def publish(self, msg):  # as rospy: a message is the class's if its md5 is (args_kwds_to_message); a
            assert msg._md5sum == self.cls._md5sum  # top-level header gets the topic's count as seq (serialize_message)
            self.seq += 1
            if getattr(type(msg), "_has_header", False):
                msg.header.seq = self.seq
            buf = io.BytesIO()
            msg.serialize(buf)
            rospy.published.append((self.topic, buf.getvalue(), self.seq))

    class Subscriber:
        def __init__(self, topic, cls, cb, queue_size, buff_size):
            rospy.subscribers.append((topic, cls, cb))

    def get_param(name, default=KeyError):
        if name in params:
            return params[name]
        if default is KeyError:
            raise KeyError(name)
        return default

    def spin():
        (_, _, cb), = rospy.subscribers
        for msg in inbox:
            cb(msg)

    def log(level):
        return lambda *a: rospy.log.append((level, a))

    rospy.Publisher, rospy.Subscriber, rospy.get_param, rospy.spin = Publisher, Subscriber, get_param, spin
    rospy.init_node = lambda name: None
    for level in ("logdebug", "loginfo", "logwarn", "logfatal"):
        setattr(rospy, level, log(level))
    rospy.logwarn_throttle = lambda period, *a: rospy.log.append(("logwarn", a))
    monkeypatch.setitem(sys.modules, "rospy", rospy)
    return rospy


def load_node(tmp_path, monkeypatch):
    """The node as on the robot: the files of export/robot/ copied into a folder on the path, no `export` package."""
    src = tmp_path / "src"
    src.mkdir()
    for f in (ROOT / "export" / "robot").glob("*.py"):
        shutil.copy(f, src / f.name)
    monkeypatch.syspath_prepend(str(src))
    for name in [m for m in sys.modules if m == "export" or m.startswith("export.")]:
        monkeypatch.setitem(sys.modules, name, None)  # `from export.robot import runtime` fails, as on the robot
    for name in ("runtime", "features", "clustering", "geometry", "online", "ros_messages"):  # imported afresh, and gone after the test
        monkeypatch.setitem(sys.modules, name, None)
        monkeypatch.delitem(sys.modules, name)
    spec = importlib.util.spec_from_file_location("ctxjax_node", ROOT / "export/ros/ctxjax_ros/scripts/ctxjax_node.py")
    node = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(node)
    return node


def test_node_publishes_what_the_replay_writes(model_path, tmp_path, monkeypatch):
    model = runtime.Model.load(model_path)
    msgs = scenario(model.rate_hz)
    msgs = msgs[:5] + [((msgs[4][0][0], msgs[4][0][1] - 100_000_000), msgs[4][1] + 1, msgs[4][2])] + msgs[5:]
    rec = write_ros1(tmp_path / "rec.mcap", msgs)  # message 6 is 0.1 s older than message 5: ignored
    out = tmp_path / "out.mcap"
    summary = replay.replay(model_path, rec, out, progress=False, **KW)
    assert summary["ignored"] == 1 and summary["ticks"] == len(msgs) - 1
    written, _, _ = read_output(out)
    with open(rec, "rb") as f:
        inbox = [m for *_, m in make_reader(f, decoder_factories=[Ros1Decoders()]).iter_decoded_messages()]

    params = {"~model": str(model_path), "~max_gap_s": KW["max_gap_s"], "~stale_after_s": KW["stale_after_s"],
              "~report_every_s": 0.0}
    rospy = fake_ros(monkeypatch, params, inbox)
    node = load_node(tmp_path, monkeypatch)
    assert node.import_runtime()[0].runtime.__name__ == "runtime"  # the copied lone files, not the project's
    try:
        node.main()
    finally:
        gc.unfreeze()  # the node froze the heap it was set up in (ros_messages.settle_heap): this test process's
    topics = {"predicted_trajectories": replay.TOPICS["predicted_trajectories"],
              "external_agent_paths": replay.TOPICS["agent_paths"], "markers": replay.TOPICS["markers"]}
    by_topic = {}
    for topic, data, seq in rospy.published:
        if topic == "external_agent_paths":  # AgentPathArray's header: rospy's seq, where the replay leaves 0
            assert data[:4] == seq.to_bytes(4, "little")
            data = bytes(4) + data[4:]
        by_topic.setdefault(topics[topic], []).append(data)
    for topic, items in written.items():
        assert by_topic[topic] == [data for *_, data in items]  # byte for byte
    levels = [lv for lv, _ in rospy.log]
    assert levels.count("logdebug") == len(msgs) - 1 and levels.count("logwarn") == 1
    assert any("p95" in a[0] for lv, a in rospy.log if lv == "loginfo")

    # no model parameter: one fatal line, exit 1
    rospy2 = fake_ros(monkeypatch, {}, [])
    monkeypatch.setattr(node, "rospy", rospy2)
    with pytest.raises(SystemExit) as e:
        node.main()
    assert e.value.code == 1 and rospy2.log[-1][0] == "logfatal"


# ------------------------------------------------------------------------------------ bad input, CLI

def refused(fn, *args, **kwargs):
    with pytest.raises((TrackFileError, ModelFileError)) as e:
        fn(*args, **kwargs)
    msg = str(e.value)
    assert "\n" not in msg
    return msg


def test_bad_input_is_refused_as_mcap_tracks_does(model_path, tmp_path):
    good = write_ros1(tmp_path / "good.mcap", scenario(2.5)[:4])
    data = good.read_bytes()
    out = tmp_path / "out" / "pred.mcap"
    cases = []
    p = tmp_path / "notes.mcap"
    p.write_text("hello, this is text\n")
    cases.append((p, {}))
    p = tmp_path / "cut.mcap"
    p.write_bytes(data[: len(data) // 2])
    cases.append((p, {}))
    cases.append((good, {"topic": "/tracks"}))
    cases.append((tmp_path / "missing.mcap", {}))
    for path, kw in cases:
        want = refused(mcap_tracks.read_file, path, **kw)
        assert refused(replay.replay, model_path, path, out, progress=False, **kw) == want
    # message 2 does not decode: refused while writing; nothing is left behind
    bad, schema = garbage_second_message(good, tmp_path / "garbage.mcap")
    assert refused(replay.replay, model_path, bad, out, progress=False).startswith(
        f"{bad}: message 2 on {TOPIC}: cannot decode (")
    assert not out.parent.exists()  # no output, no temporary file, not even the folder (atomic_write removes it)
    empty = tmp_path / "empty.mcap"
    with open(empty, "wb") as f:
        w = McapWriter(f)
        w.start(profile="ros1")
        w.register_channel(TOPIC, "ros1", w.register_schema(schema.name, schema.encoding, schema.data))
        w.finish()
    assert refused(replay.replay, model_path, empty, out, progress=False) == f"{empty}: no messages on '{TOPIC}'"
    assert not out.exists()
    assert refused(replay.replay, tmp_path / "none.npz", good, out).startswith(f"{tmp_path / 'none.npz'}: not a readable")
    assert refused(replay.replay, model_path, good, good) == f"{good}: the output would overwrite the input recording"
    assert good.read_bytes() == data


def test_cli(model_path, tmp_path, capsys):
    rec = write_ros2(tmp_path / "rec.mcap", scenario(2.5))
    out = tmp_path / "pred.mcap"
    assert replay.main(["--model", str(model_path), "--input", str(rec), "--out", str(out), "--max-gap-s", "0.5",
                        "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert f"{rec}: {N_FRAMES} messages on {TOPIC} (ros2), 7 tracks seen, {N_FRAMES} ticks" in text
    assert "per-tick latency (update + predict + conversion): p50 " in text and " ms, max " in text
    assert f"wrote {out}: /ctxjax/predicted_trajectories, /ctxjax/external_agent_paths, /ctxjax/markers" in text
    assert read_output(out)[2] == "ros2"
    umask = os.umask(0)
    os.umask(umask)
    assert out.stat().st_mode & 0o777 == 0o666 & ~umask  # not the temporary file's 0600
    assert replay.main(["--model", str(model_path), "--input", str(tmp_path / "nope.mcap"), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {tmp_path / 'nope.mcap'}: file not found\n"
    import subprocess

    r = subprocess.run([sys.executable, "-m", "eval.replay", "--help"], capture_output=True, text=True, cwd=ROOT)
    assert r.returncode == 0 and "--max-gap-s" in r.stdout


# ------------------------------------------------------------------------------ units (issue 15 item 3)

def scaled(msgs, factor):
    """scenario() messages with every position times factor (1000: the recording in millimetres)."""
    return [(stamp, log_time, [(tid, occl, x * factor, y * factor, yaw) for tid, occl, x, y, yaw in rows])
            for stamp, log_time, rows in msgs]


@pytest.mark.parametrize("enc,factor,unit", [("ros1", 1000.0, "millimetres"), ("ros2", 1000.0, "millimetres"),
                                             ("ros1", 100.0, "centimetres"), ("ros2", 1e-3, "kilometres")])
def test_wrong_units_are_refused_before_anything_runs(model_path, tmp_path, monkeypatch, capsys, enc, factor, unit):
    rec = WRITERS[enc](tmp_path / "tiago_mm.mcap", scaled(scenario(2.5), factor))
    out = tmp_path / "out" / "pred.mcap"

    def boom(*a, **k):
        raise AssertionError("the predictor ran")

    monkeypatch.setattr(replay.ros_messages, "process_tracked_persons", boom)
    msg = refused(replay.replay, model_path, rec, out, progress=False, **KW)
    assert msg == refused(mcap_tracks.read_file, rec)  # data_prep's own line, word for word
    assert msg.startswith(f"{rec}: topic {TOPIC}: ") and f"positions look like {unit}, not metres" in msg
    assert msg.endswith("the tracker's positions must be metres (ROS REP 103)")
    assert not out.parent.exists()
    assert replay.main(["--model", str(model_path), "--input", str(rec), "--out", str(out), "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {msg}\n" and not out.parent.exists()


def test_unit_check_follows_skip_occluded_and_its_sample(model_path, tmp_path, monkeypatch):
    """The sample is the rows the predictor gets (occluded ones left out with skip_occluded) and at most
    UNIT_SAMPLE_ROWS of them: millimetres after the sample are not looked at, as the atc reader does."""
    msgs = scenario(2.5)
    # everyone but person 1 occluded and in millimetres: refused as read_file refuses it, unless skip_occluded
    # leaves those rows out (of the predictor's input, of read_file's table and of the sample alike)
    occl = [(st, lt, [(tid, True, x * 1000, y * 1000, yaw) if tid != 1 else (tid, False, x, y, yaw)
                      for tid, _, x, y, yaw in rows]) for st, lt, rows in msgs]
    rec = write_ros1(tmp_path / "occl.mcap", occl)
    out = tmp_path / "occl_out.mcap"
    assert refused(replay.replay, model_path, rec, out, progress=False, **KW) == refused(mcap_tracks.read_file, rec)
    assert not out.exists()
    mcap_tracks.read_file(rec, skip_occluded=True)
    assert replay.replay(model_path, rec, out, progress=False, skip_occluded=True, **KW)["messages"] == len(msgs)
    # metres for the first 10 messages, millimetres after: refused with the default sample, accepted when the
    # sample ends before the millimetres
    mixed = msgs[:10] + scaled(msgs[10:], 1000.0)
    rec = write_ros2(tmp_path / "mixed.mcap", mixed)
    out = tmp_path / "mixed_out.mcap"
    assert "positions look like millimetres" in refused(replay.replay, model_path, rec, out, progress=False, **KW)
    assert not out.exists()
    rows = sum(len(r) for _, _, r in msgs[:10])
    monkeypatch.setattr(replay, "UNIT_SAMPLE_ROWS", rows)
    assert replay.replay(model_path, rec, out, progress=False, **KW)["messages"] == len(msgs)


def test_failure_while_writing_leaves_nothing(model_path, tmp_path, monkeypatch):
    """A message past the unit sample that does not decode stops the replay mid-write: no output, no temporary
    file, no folder made for it."""
    good = write_ros1(tmp_path / "good.mcap", scenario(2.5)[:4])
    bad, schema = garbage_second_message(good, tmp_path / "garbage.mcap")
    monkeypatch.setattr(replay, "UNIT_SAMPLE_ROWS", 1)  # the check reads message 1 only
    calls = []
    real = replay.ros_messages.process_tracked_persons
    monkeypatch.setattr(replay.ros_messages, "process_tracked_persons", lambda *a, **k: calls.append(1) or real(*a, **k))
    out = tmp_path / "out" / "pred.mcap"
    assert refused(replay.replay, model_path, bad, out, progress=False).startswith(
        f"{bad}: message 2 on {TOPIC}: cannot decode (")
    assert calls == [1]  # message 1 was replayed: the failure came while writing
    assert not out.parent.exists()
