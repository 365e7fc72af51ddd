"""Replay a robot recording through the online predictor, as the robot's node would run it, into an MCAP.

    python -m eval.replay --model context.npz --input REC.mcap --out PRED.mcap [--topic T] [--max-gap-s S]

Reads spencer_tracking_msgs/TrackedPersons from --topic (ROS 1 or ROS 2 encoding; the checks and
errors of data_prep/formats/mcap_tracks.py), runs every message in log-time order through
export.robot.ros_messages.process_tracked_persons (online.Predictor update + predict, the node's code),
and writes an MCAP in the input's encoding with, per input message, one message on each of

    /ctxjax/predicted_trajectories   ctxjax_ros/PredictedTrajectories  (export/ros/ctxjax_ros/msg)
    /ctxjax/external_agent_paths     cohan_msgs/AgentPathArray         (CoHAN's external prediction input)
    /ctxjax/markers                  visualization_msgs/MarkerArray    (RViz / Foxglove)

at the input message's log and publish time (layouts: export/robot/ros_messages.py; a mixture model's
modes, their probabilities and covariances, and its ellipse markers included). A message with an
out-of-order stamp that the predictor ignores gives no output (counted in the summary), as on the
robot. Schemas carry the full dependent definitions: ROS 1 (profile ros1, ``ros1msg``) as gendeps
writes them, dependencies after lines of 80 '=' and ``MSG: pkg/Type``, md5-compatible with the
Noetic messages; ROS 2 (profile ros2, ``ros2msg``/``cdr``) with fully qualified types, schema names
pkg/msg/Type, std_msgs/Header with builtin_interfaces/Time, and the Humble visualization_msgs/Marker.

Bad input stops with one line "error: <file>: <problem>" (exit 2) and nothing is written: the
output goes to a temporary file in the output folder, renamed when complete. Before the predictor
sees a message, check_units reads the tracked persons of the first UNIT_SAMPLE_ROWS rows (1e6, the
bound data_prep/plausibility.py gives the atc reader) and applies the speed rule of
data_prep/plausibility.py with mcap_tracks.read_file's message: a recording in millimetres (or
centimetres, kilometres, or with stamps not in seconds) is refused as "<file>: topic <topic>: median
walking speed ... m/s ...: positions look like millimetres, not metres, ...", exactly as
the converter (data_prep/formats/mcap_tracks.py) refuses it (for files within the sample).
"""
from __future__ import annotations

import argparse
import functools
import os
import re
import sys
import time
from array import array
from pathlib import Path

import numpy as np
import pandas as pd
from mcap.reader import NonSeekingReader, make_reader
from tqdm import tqdm

from data_prep import plausibility
from data_prep.formats import mcap_tracks
from data_prep.tracks import TrackFileError
from export.files import atomic_write
from export.robot import online, ros_messages
from export.robot.runtime import ModelFileError

TOPICS = {
    "predicted_trajectories": "/ctxjax/predicted_trajectories",
    "agent_paths": "/ctxjax/external_agent_paths",
    "markers": "/ctxjax/markers",
}
TYPES = {
    "predicted_trajectories": "ctxjax_ros/PredictedTrajectories",
    "agent_paths": "cohan_msgs/AgentPathArray",
    "markers": "visualization_msgs/MarkerArray",
}
SEP = "=" * 80
UNIT_SAMPLE_ROWS = plausibility.MAX_SPEED_ROWS  # tracked-person rows check_units reads at most
UNIT_HINT = "the tracker's positions must be metres (ROS REP 103)"  # mcap_tracks.read_file's

# ---------------------------------------------------------------------------------- message definitions
# One body per type, fully qualified, without comments (neither changes decoding nor the ROS 1 md5).

_MARKER_CONSTANTS = ("ARROW=0 CUBE=1 SPHERE=2 CYLINDER=3 LINE_STRIP=4 LINE_LIST=5 CUBE_LIST=6 SPHERE_LIST=7 POINTS=8 "
                     "TEXT_VIEW_FACING=9 MESH_RESOURCE=10 TRIANGLE_LIST=11 ADD=0 MODIFY=0 DELETE=2 DELETEALL=3").split()
_MARKER_HEAD = """std_msgs/Header header
string ns
int32 id
int32 type
int32 action
geometry_msgs/Pose pose
geometry_msgs/Vector3 scale
std_msgs/ColorRGBA color
{duration} lifetime
bool frame_locked
geometry_msgs/Point[] points
std_msgs/ColorRGBA[] colors"""
_MARKER_TAIL = """string text
string mesh_resource"""

COMMON = {
    "geometry_msgs/Point": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Vector3": "float64 x\nfloat64 y\nfloat64 z",
    "geometry_msgs/Quaternion": "float64 x\nfloat64 y\nfloat64 z\nfloat64 w",
    "geometry_msgs/Pose": "geometry_msgs/Point position\ngeometry_msgs/Quaternion orientation",
    "geometry_msgs/PoseArray": "std_msgs/Header header\ngeometry_msgs/Pose[] poses",
    "geometry_msgs/PoseStamped": "std_msgs/Header header\ngeometry_msgs/Pose pose",
    "nav_msgs/Path": "std_msgs/Header header\ngeometry_msgs/PoseStamped[] poses",
    "std_msgs/ColorRGBA": "float32 r\nfloat32 g\nfloat32 b\nfloat32 a",
    "visualization_msgs/MarkerArray": "visualization_msgs/Marker[] markers",
    "cohan_msgs/AgentPath": "std_msgs/Header header\nuint64 id\nnav_msgs/Path path",
    "cohan_msgs/AgentPathArray": "std_msgs/Header header\ncohan_msgs/AgentPath[] paths",
    "ctxjax_ros/PredictedTrajectory": ("uint64 track_id\ngeometry_msgs/PoseArray trajectory\nstring context\n"
                                       "float64 probability\nfloat64[] covariance\nctxjax_ros/PredictedMode[] modes"),
    "ctxjax_ros/PredictedMode": "geometry_msgs/PoseArray trajectory\nfloat64 probability\nfloat64[] covariance",
    "ctxjax_ros/PredictedTrajectories": "ctxjax_ros/PredictedTrajectory[] pred_trajs",
}
ROS1 = dict(COMMON, **{
    "std_msgs/Header": "uint32 seq\ntime stamp\nstring frame_id",
    "visualization_msgs/Marker": "\n".join(["uint8 " + c for c in _MARKER_CONSTANTS]
                                           + [_MARKER_HEAD.format(duration="duration"), _MARKER_TAIL,
                                              "bool mesh_use_embedded_materials"]),
})
ROS2 = dict(COMMON, **{
    "std_msgs/Header": "builtin_interfaces/Time stamp\nstring frame_id",
    "builtin_interfaces/Time": "int32 sec\nuint32 nanosec",
    "builtin_interfaces/Duration": "int32 sec\nuint32 nanosec",
    "visualization_msgs/Marker": "\n".join(["int32 " + c for c in _MARKER_CONSTANTS] + [
        _MARKER_HEAD.format(duration="builtin_interfaces/Duration"),
        "string texture_resource\nsensor_msgs/CompressedImage texture\nvisualization_msgs/UVCoordinate[] uv_coordinates",
        _MARKER_TAIL, "visualization_msgs/MeshFile mesh_file\nbool mesh_use_embedded_materials"]),
    "sensor_msgs/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data",
    "visualization_msgs/UVCoordinate": "float32 u\nfloat32 v",
    "visualization_msgs/MeshFile": "string filename\nuint8[] data",
})
_FIELD = re.compile(r"^(\S+?)(\[\d*\])?\s+(\w+)\s*$")  # "type[N] name"; constants ("type NAME=v") do not match


def fields(body):
    """[(type without the array suffix, array suffix or '', name)] of a definition body; constants left out."""
    out = []
    for line in body.splitlines():
        m = _FIELD.match(line.split("#", 1)[0].strip())
        if m:
            out.append((m.group(1), m.group(2) or "", m.group(3)))
    return out


def definition(type_name, ros_version):
    """Full message definition text of type_name for ROS 1 or 2: the body, then every dependency once
    (depth first, in field order) after a line of 80 '=' and 'MSG: pkg/Type', as gendeps and rosbag2 write it."""
    bodies = ROS1 if ros_version == 1 else ROS2
    order = []

    def visit(name):
        for typ, _, _ in fields(bodies[name]):
            if "/" in typ and typ not in order:
                order.append(typ)
                visit(typ)

    visit(type_name)
    return "\n".join([bodies[type_name]] + ["{}\nMSG: {}\n{}".format(SEP, d, bodies[d]) for d in order])


def ros2_name(type_name):
    """pkg/Type -> pkg/msg/Type."""
    pkg, name = type_name.split("/")
    return pkg + "/msg/" + name


@functools.lru_cache(maxsize=None)
def ros1_classes(type_name):
    """{type name: genpy class} for type_name and its dependencies (generated once per process)."""
    from mcap_ros1._vendor.genpy import dynamic as genpy_dynamic

    return genpy_dynamic.generate_dynamic(type_name, definition(type_name, 1))


# ----------------------------------------------------------------------------------------- the input

class Recording:
    """TrackedPersons on one topic of an MCAP file: checks on open (mcap_tracks' rules and errors), then
    `messages()` yields (log_time, publish_time, decoded message) in log-time order."""

    def __init__(self, path, topic=mcap_tracks.DEFAULT_TOPIC):
        self.path, self.topic = Path(path), topic
        if not self.path.is_file():
            raise TrackFileError(f"{self.path}: file not found")
        self._f = open(self.path, "rb")
        try:
            self._open()
        except BaseException:
            self._f.close()
            raise

    def _open(self):
        path, f = self.path, self._f
        mcap_tracks.check_container(path, f)
        try:
            self._reader = make_reader(f, validate_crcs=True)
        except Exception as e:
            raise mcap_tracks.corrupt_error(path, e) from None
        channels, schemas, self._indexed = mcap_tracks.channels_and_schemas(path, f, self._reader)
        on_topic = [ch for ch in channels.values() if ch.topic == self.topic]
        if not on_topic:
            topics = sorted({ch.topic for ch in channels.values()})
            raise TrackFileError(f"{path}: no topic '{self.topic}'; topics in the file: {', '.join(topics) or '(none)'}")
        self._decoders = mcap_tracks.channel_decoders(path, self.topic, on_topic, schemas)
        encodings = sorted({ch.message_encoding for ch in on_topic})
        if len(encodings) > 1:
            raise TrackFileError(f"{path}: topic '{self.topic}' mixes message encodings {', '.join(encodings)}")
        self.encoding = encodings[0]  # "ros1" or "cdr" (checked by channel_decoders)
        self.count = None  # messages on the topic, when the summary has statistics
        if self._indexed:
            stats = self._reader.get_summary().statistics
            if stats is not None and stats.channel_message_counts:
                self.count = sum(stats.channel_message_counts.get(ch.id, 0) for ch in on_topic)

    def messages(self):
        path, topic = self.path, self.topic
        if self._indexed:
            it = self._reader.iter_messages(topics=[topic], log_time_order=True)
        else:  # the seeking reader looks channels up in the summary; read the file front to back
            self._f.seek(0)
            it = NonSeekingReader(self._f, validate_crcs=True).iter_messages(topics=[topic], log_time_order=True)
        n = 0
        while True:
            try:
                item = next(it, None)
            except Exception as e:  # a chunk that does not decompress, a bad CRC, a cut record
                raise mcap_tracks.corrupt_error(path, e) from None
            if item is None:
                break
            _, channel, message = item
            n += 1
            try:
                msg = self._decoders[channel.id](message.data)
            except Exception as e:  # the payload does not match its schema
                raise TrackFileError(f"{path}: message {n} on {topic}: cannot decode ({type(e).__name__}: {e})") from None
            yield n, message.log_time, message.publish_time, msg
        if n == 0:
            raise TrackFileError(f"{path}: no messages on '{topic}'")

    def close(self):
        self._f.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def _layout_error(path, topic, n, e) -> TrackFileError:
    return TrackFileError(f"{path}: message {n} on {topic}: unexpected message layout ({type(e).__name__}: {e})")


def check_units(rec, skip_occluded=False, max_rows=None, progress=False) -> None:
    """Refuse a recording whose positions are not metres (or stamps not seconds) before anything is replayed.

    Reads the messages of `rec` (a Recording) in log-time order up to max_rows (default UNIT_SAMPLE_ROWS)
    tracked-person rows -- those the predictor gets: finite positions, occluded ones unless skip_occluded --
    and applies data_prep.plausibility.check_speeds to (t, id, x, y) as mcap_tracks.read_file does (t from
    header.stamp in integer nanoseconds, the same source and hint), so the one-line TrackFileError is
    read_file's own for a file within the sample. Kept in typed arrays (32 bytes a row: 32 MB at most);
    a message that does not decode or lacks the fields used is refused as the replay would refuse it. Costs one
    more decoding of the sample's messages (ROS 2 messages decode several times slower than ROS 1 ones, so a
    full ROS 2 sample takes a while); progress shows a bar meanwhile.
    """
    max_rows = UNIT_SAMPLE_ROWS if max_rows is None else max_rows
    path, topic, get = rec.path, rec.topic, ros_messages.field
    stamps, ids, xs, ys = array("q"), array("Q"), array("d"), array("d")
    it = rec.messages()
    bar = tqdm(unit="msg", desc=f"{path.name}: checking units", disable=not progress, leave=False)
    try:
        for n, _, _, msg in it:
            bar.update(1)
            try:
                sec, nsec = ros_messages.stamp_to_sec_nanosec(get(get(msg, "header"), "stamp"))
                ns = sec * 1_000_000_000 + nsec
                for track, _, x, y in ros_messages.kept_tracks(msg, skip_occluded):
                    tid = int(get(track, "track_id"))
                    if 0 <= tid < 2**64 and -2**63 <= ns < 2**63:  # else not a row the sample can hold
                        stamps.append(ns)
                        ids.append(tid)
                        xs.append(x)
                        ys.append(y)
            except (AttributeError, KeyError) as e:  # a TrackedPersons without the fields used
                raise _layout_error(path, topic, n, e) from None
            if len(ids) >= max_rows:
                break
    finally:
        bar.close()
        it.close()
    if len(ids) < 2:
        return
    stamp_arr = np.frombuffer(stamps, np.int64)
    df = pd.DataFrame({
        "t": (stamp_arr - stamp_arr.min()).astype(np.float64) / 1e9,
        "id": np.frombuffer(ids, np.uint64).view(np.int64),  # ids beyond int64 wrap: grouping is all that counts
        "x": np.frombuffer(xs, np.float64),
        "y": np.frombuffer(ys, np.float64),
    })
    plausibility.check_speeds(df, f"{path}: topic {topic}", UNIT_HINT, max_rows=max_rows)


# ---------------------------------------------------------------------------------------- the output

class _Ros1Out:
    def __init__(self, f):
        from mcap_ros1.writer import Writer

        self.w = Writer(f)

    def write(self, name, d, log_time, publish_time):
        msg = ros_messages.to_ros_message(d, TYPES[name], ros1_classes(TYPES[name]))
        self.w.write_message(TOPICS[name], msg, log_time=log_time, publish_time=publish_time)

    def finish(self):
        self.w.finish()


class _Ros2Out:
    def __init__(self, f):
        from mcap_ros2.writer import Writer

        self.w = Writer(f)
        self.schemas = {name: self.w.register_msgdef(ros2_name(t), definition(t, 2)) for name, t in TYPES.items()}

    def write(self, name, d, log_time, publish_time):
        self.w.write_message(TOPICS[name], self.schemas[name], d, log_time=log_time, publish_time=publish_time)

    def finish(self):
        self.w.finish()


def replay(model, input_path, out_path, topic=mcap_tracks.DEFAULT_TOPIC, max_gap_s=1.0, stale_after_s=2.0, max_tracks=200,
           history_margin_s=1.0, jump_back_s=1.0, skip_occluded=False, progress=True) -> dict:
    """Replay the recording `input_path` through the model's online predictor into the MCAP `out_path`; returns
    the summary (a dict; format_summary prints it)."""
    src, out = Path(input_path), Path(out_path)
    if out.exists() and src.exists() and out.resolve() == src.resolve():
        raise TrackFileError(f"{out}: the output would overwrite the input recording")
    predictor = online.Predictor.load(model, max_gap_s=max_gap_s, stale_after_s=stale_after_s, max_tracks=max_tracks,
                                      history_margin_s=history_margin_s)
    s = {"input": str(src), "output": str(out), "topic": topic, "messages": 0, "ticks": 0, "ignored": 0, "resets": 0,
         "model": 0, "constant_velocity": 0}
    seen, latencies = set(), []
    t_start = time.perf_counter()
    with Recording(src, topic) as rec:
        s["encoding"] = "ros1" if rec.encoding == "ros1" else "ros2"
        check_units(rec, skip_occluded, progress=progress)  # millimetres and the like: refused before anything runs or is written

        def write(tmp):
            with open(tmp, "wb") as f:
                w = _Ros1Out(f) if rec.encoding == "ros1" else _Ros2Out(f)
                bar = tqdm(total=rec.count, unit="msg", desc=src.name, disable=not progress, leave=False)
                try:
                    for n, log_time, publish_time, msg in rec.messages():
                        try:
                            tick = ros_messages.process_tracked_persons(predictor, msg, jump_back_s, skip_occluded)
                        except (AttributeError, KeyError) as e:  # a TrackedPersons without the fields used
                            raise _layout_error(src, topic, n, e) from None
                        s["messages"] += 1
                        bar.update(1)
                        s["resets"] += int(tick.reset)
                        if tick.ignored:
                            s["ignored"] += 1
                            continue
                        s["ticks"] += 1
                        latencies.append(tick.latency_s)
                        seen.update(tick.predictions)
                        for p in tick.predictions.values():
                            s[p.source] += 1
                        for name in ros_messages.OUTPUTS:
                            w.write(name, tick.outputs[name], log_time, publish_time)
                finally:
                    bar.close()
                w.finish()
            umask = os.umask(0)  # the temporary file is 0600; give the output the usual permissions
            os.umask(umask)
            os.chmod(tmp, 0o666 & ~umask)

        atomic_write(out, write)
    s["tracks_seen"] = len(seen)
    s["latency"] = ros_messages.latency_summary(latencies)
    s["seconds"] = time.perf_counter() - t_start
    return s


def format_summary(s) -> str:
    lat = s["latency"]
    return "\n".join([
        f"{s['input']}: {s['messages']} messages on {s['topic']} ({s['encoding']}), {s['tracks_seen']} tracks seen, "
        f"{s['ticks']} ticks ({s['ignored']} out-of-order messages ignored, {s['resets']} resets after the clock "
        f"jumped back)",
        f"predictions: {s['model']} by the model, {s['constant_velocity']} at constant velocity (too short a history)",
        f"per-tick latency (update + predict + conversion): p50 {lat['p50_ms']:.2f} ms, p95 {lat['p95_ms']:.2f} ms, "
        f"max {lat['max_ms']:.2f} ms",
        f"wrote {s['output']}: {', '.join(TOPICS.values())}, {s['ticks']} messages each ({s['seconds']:.1f} s)",
    ])


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m eval.replay", description=__doc__.splitlines()[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    p.add_argument("--model", required=True, help="exported model file (.npz from export/writer.py)")
    p.add_argument("--input", required=True, help="MCAP recording with spencer_tracking_msgs/TrackedPersons")
    p.add_argument("--out", required=True, help="output MCAP (same ROS version as the input)")
    p.add_argument("--topic", default=mcap_tracks.DEFAULT_TOPIC, help=f"input topic (default: {mcap_tracks.DEFAULT_TOPIC})")
    p.add_argument("--max-gap-s", type=float, default=1.0, help="longest gap interpolated within a track [s] (default 1.0)")
    p.add_argument("--stale-after-s", type=float, default=2.0, help="drop a track unseen for this long [s] (default 2.0)")
    p.add_argument("--max-tracks", type=int, default=200, help="most tracks held at once (default 200)")
    p.add_argument("--history-margin-s", type=float, default=1.0, help="history kept beyond one window [s] (default 1.0)")
    p.add_argument("--jump-back-s", type=float, default=1.0,
                   help="reset the predictor when a stamp is this much older than the latest [s] (default 1.0)")
    p.add_argument("--skip-occluded", action="store_true", help="ignore tracks flagged is_occluded")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv=None) -> int:
    a = build_parser().parse_args(argv)
    try:
        s = replay(a.model, a.input, a.out, topic=a.topic, max_gap_s=a.max_gap_s, stale_after_s=a.stale_after_s,
                   max_tracks=a.max_tracks, history_margin_s=a.history_margin_s, jump_back_s=a.jump_back_s,
                   skip_occluded=a.skip_occluded, progress=not a.no_progress)
    except (TrackFileError, ModelFileError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_summary(s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
