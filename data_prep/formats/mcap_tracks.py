"""MCAP recordings of SPENCER people tracks (spencer_tracking_msgs/TrackedPersons) -> raw-track table.

Reads the robot's own recordings, ROS 1 or ROS 2, without a ROS installation: the ``mcap`` reader
with the ROS decoders of ``mcap-ros1-support`` (schema encoding ``ros1msg``, message encoding
``ros1``) and ``mcap-ros2-support`` (``ros2msg`` / ``cdr``). The message definitions come from the
schema records in the file, so nothing has to be installed for spencer_tracking_msgs::

    spencer_tracking_msgs/TrackedPersons:  Header header; TrackedPerson[] tracks
    spencer_tracking_msgs/TrackedPerson:   uint64 track_id; bool is_occluded; bool is_matched;
        uint64 detection_id; duration age; geometry_msgs/PoseWithCovariance pose;
        geometry_msgs/TwistWithCovariance twist

PATH is one .mcap file or a folder of them (each its own scene). Rules:

- only the topic --topic (default /spencer/perception/tracked_persons) is read; its schema must
  be spencer_tracking_msgs/TrackedPersons (ROS 2 name spencer_tracking_msgs/msg/TrackedPersons).
- t = header.stamp (sec + nanosec * 1e-9, computed in integer nanoseconds) minus the earliest
  header.stamp on the topic, in seconds; the recording's log times are not used.
- id = track_id; x, y = pose.pose.position (metres, in the tracker's frame: header.frame_id,
  normally odom); heading = yaw of pose.pose.orientation, atan2(2(wz + xy), 1 - 2(y^2 + z^2))
  (0 for an all-zero quaternion). The twist and the covariances are not used.
- occluded tracks (is_occluded true: the tracker predicts them without a detection) are kept by
  default, since the robot's runtime receives them too; --skip-occluded drops those rows.
- scene = the file stem. Messages are read in log-time order; "message N" in an error counts
  the messages on the topic from 1 in that order.

Refused, with TrackFileError "<file>: <problem>": not an MCAP file (a ROS 1 .bag is named as
such); "truncated or corrupt MCAP (<why>)" for a file cut short (no closing magic) or with
unreadable records; "no topic '/x'; topics in the file: /a, /b"; a topic of another message type
or encoding; a schema that cannot be parsed; "message N on /topic: <why>" for a message that does
not decode or holds a non-finite or absurd position (|x| or |y| above 1e8 m) or a track_id beyond
int64; the same track_id twice at one header.stamp; a topic with no messages or no tracked persons
at all; "<file>: topic /t: median walking speed ... m/s ...: positions look like millimetres, not
metres" and the other speed rules of data_prep/plausibility.py (positions that are not metres).
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from mcap.reader import NonSeekingReader, make_reader
from mcap.records import Channel, Schema
from mcap.stream_reader import StreamReader
from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from data_prep import plausibility
from data_prep.plausibility import check_value
from data_prep.tracks import TrackFileError

NAME = "mcap"
HELP = "MCAP recording (ROS 1 or ROS 2) with spencer_tracking_msgs/TrackedPersons on --topic"

DEFAULT_TOPIC = "/spencer/perception/tracked_persons"
TYPE_NAMES = ("spencer_tracking_msgs/TrackedPersons", "spencer_tracking_msgs/msg/TrackedPersons")
MAGIC = b"\x89MCAP0\r\n"
_INT64_MAX = 2**63 - 1


def add_arguments(parser) -> None:
    parser.add_argument("--topic", default=DEFAULT_TOPIC,
                        help=f"topic with spencer_tracking_msgs/TrackedPersons (default: {DEFAULT_TOPIC})")
    parser.add_argument("--skip-occluded", action="store_true", default=False,
                        help="drop tracks flagged is_occluded (default: keep them, as the robot sees them)")


def corrupt_error(path: Path, why) -> TrackFileError:
    if isinstance(why, BaseException):
        why = f"{type(why).__name__}: {why}" if str(why) else type(why).__name__
    return TrackFileError(f"{path}: truncated or corrupt MCAP ({why})")


def check_container(path: Path, f) -> None:
    """The opening and closing magic; a file cut short (recorder killed, copy interrupted) lacks the latter."""
    head = f.read(len(MAGIC))
    if head != MAGIC:
        if head.startswith(b"#ROSBAG"):
            raise TrackFileError(f"{path}: a ROS 1 bag, not an MCAP file (convert it first: mcap convert IN.bag OUT.mcap)")
        if len(head) < len(MAGIC) and MAGIC.startswith(head):
            raise corrupt_error(path, f"only {len(head)} bytes")
        raise TrackFileError(f"{path}: not an MCAP file (starts with {head!r}, expected the MCAP magic {MAGIC!r})")
    size = f.seek(0, 2)
    if size < 2 * len(MAGIC):
        raise corrupt_error(path, f"only {size} bytes")
    f.seek(size - len(MAGIC))
    if f.read(len(MAGIC)) != MAGIC:
        raise corrupt_error(path, f"no closing magic at the end of its {size} bytes: the recording was cut short or not closed")
    f.seek(0)


def channels_and_schemas(path: Path, f, reader):
    """({id: Channel}, {id: Schema}, whether the summary has them), from the summary section, or from a
    linear scan of the file when it has no summary or one without the channels (both valid MCAP)."""
    try:
        summary = reader.get_summary()
    except Exception as e:  # the footer or summary section of a damaged file: any parse error
        raise corrupt_error(path, e) from None
    if summary is not None and summary.channels:
        return dict(summary.channels), dict(summary.schemas), True
    channels, schemas = {}, {}
    f.seek(0)
    try:
        for record in StreamReader(f, validate_crcs=True).records:
            if isinstance(record, Channel):
                channels[record.id] = record
            elif isinstance(record, Schema):
                schemas[record.id] = record
    except Exception as e:
        raise corrupt_error(path, e) from None
    f.seek(0)
    return channels, schemas, False


def channel_decoders(path: Path, topic: str, on_topic, schemas) -> dict:
    """{channel id: decode(bytes)} for the channels of the topic, after checking their type and encoding."""
    factories = {"ros1": (Ros1DecoderFactory(), "ros1msg"), "cdr": (Ros2DecoderFactory(), "ros2msg")}
    out = {}
    for ch in on_topic:
        schema = schemas.get(ch.schema_id)
        if schema is None:
            raise TrackFileError(f"{path}: topic '{topic}' has no schema (message encoding '{ch.message_encoding}'); "
                                 f"expected {TYPE_NAMES[0]}")
        if schema.name not in TYPE_NAMES:
            raise TrackFileError(f"{path}: topic '{topic}' carries {schema.name}, not {TYPE_NAMES[0]}")
        if ch.message_encoding not in factories:
            raise TrackFileError(f"{path}: topic '{topic}' has message encoding '{ch.message_encoding}' "
                                 f"(supported: ros1 for ROS 1, cdr for ROS 2)")
        factory, schema_encoding = factories[ch.message_encoding]
        if schema.encoding != schema_encoding:
            raise TrackFileError(f"{path}: topic '{topic}': message encoding '{ch.message_encoding}' needs a "
                                 f"'{schema_encoding}' schema, found '{schema.encoding}'")
        try:
            decoder = factory.decoder_for(ch.message_encoding, schema)
        except Exception as e:  # the message definition text from the file does not parse
            raise TrackFileError(f"{path}: topic '{topic}': cannot parse the schema {schema.name} "
                                 f"({type(e).__name__}: {e})") from None
        if decoder is None:
            raise TrackFileError(f"{path}: topic '{topic}': no decoder for {schema.name} ({ch.message_encoding})")
        out[ch.id] = decoder
    return out


def stamp_ns(stamp) -> int:
    """header.stamp in integer nanoseconds: ROS 1 (genpy Time: secs, nsecs) or ROS 2 (sec, nanosec)."""
    if hasattr(stamp, "secs"):
        return int(stamp.secs) * 1_000_000_000 + int(stamp.nsecs)
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def read_file(path, topic: str = DEFAULT_TOPIC, skip_occluded: bool = False) -> pd.DataFrame:
    """One MCAP file -> raw-track table with heading, rows in message order."""
    path = Path(path)
    if not path.is_file():
        raise TrackFileError(f"{path}: file not found")
    stamps, msg_no, ids, xs, ys, headings = [], [], [], [], [], []
    n_messages = 0
    with open(path, "rb") as f:
        check_container(path, f)
        try:
            reader = make_reader(f, validate_crcs=True)
        except Exception as e:
            raise corrupt_error(path, e) from None
        channels, schemas, indexed = channels_and_schemas(path, f, reader)
        on_topic = [ch for ch in channels.values() if ch.topic == topic]
        if not on_topic:
            topics = sorted({ch.topic for ch in channels.values()})
            raise TrackFileError(f"{path}: no topic '{topic}'; topics in the file: {', '.join(topics) or '(none)'}")
        decoders = channel_decoders(path, topic, on_topic, schemas)
        if indexed:
            messages = reader.iter_messages(topics=[topic], log_time_order=True)
        else:  # the seeking reader looks channels up in the summary; read the file front to back
            f.seek(0)
            messages = NonSeekingReader(f, validate_crcs=True).iter_messages(topics=[topic], log_time_order=True)
        while True:
            try:
                item = next(messages, None)
            except Exception as e:  # a chunk that does not decompress, a bad CRC, a cut record
                raise corrupt_error(path, e) from None
            if item is None:
                break
            _, channel, message = item
            n_messages += 1
            where = f"{path}: message {n_messages} on {topic}"
            try:
                msg = decoders[channel.id](message.data)
            except Exception as e:  # the payload does not match its schema
                raise TrackFileError(f"{where}: cannot decode ({type(e).__name__}: {e})") from None
            try:
                stamp = stamp_ns(msg.header.stamp)
                for track in msg.tracks:
                    if skip_occluded and track.is_occluded:
                        continue
                    tid = int(track.track_id)
                    if tid > _INT64_MAX:
                        raise TrackFileError(f"{where}: track_id {tid} does not fit a signed 64-bit id")
                    pos = track.pose.pose.position
                    q = track.pose.pose.orientation
                    x, y = float(pos.x), float(pos.y)
                    if not (math.isfinite(x) and math.isfinite(y)):
                        raise TrackFileError(f"{where}: track_id {tid} has a non-finite position ({x}, {y})")
                    check_value(x, "x", f"{where}: track_id {tid}", "position x")
                    check_value(y, "y", f"{where}: track_id {tid}", "position y")
                    qx, qy, qz, qw = float(q.x), float(q.y), float(q.z), float(q.w)
                    stamps.append(stamp)
                    msg_no.append(n_messages)
                    ids.append(tid)
                    xs.append(x)
                    ys.append(y)
                    headings.append(math.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz)))
            except AttributeError as e:  # a TrackedPersons definition without the fields used here
                raise TrackFileError(f"{where}: unexpected message layout ({e})") from None
    if n_messages == 0:
        raise TrackFileError(f"{path}: no messages on '{topic}'")
    if not ids:
        what = "tracked persons that are not occluded" if skip_occluded else "tracked persons"
        raise TrackFileError(f"{path}: no {what} in the {n_messages} message{'s' if n_messages != 1 else ''} on '{topic}'")
    stamp_arr = np.asarray(stamps, np.int64)
    df = pd.DataFrame({
        "scene": path.stem,
        "t": (stamp_arr - stamp_arr.min()).astype(np.float64) / 1e9,
        "id": np.asarray(ids, np.int64),
        "x": np.asarray(xs, np.float64),
        "y": np.asarray(ys, np.float64),
        "heading": np.asarray(headings, np.float64),
    })
    key = pd.DataFrame({"stamp": stamp_arr, "id": df["id"]})
    dup = key.duplicated(keep=False).to_numpy()
    if dup.any():
        first = int(np.flatnonzero(dup)[0])
        same = np.flatnonzero(dup & (stamp_arr == stamp_arr[first]) & (df["id"].to_numpy() == df["id"].iat[first]))
        nos = sorted({msg_no[i] for i in same})
        where = f"messages {nos[0]} and {nos[1]}" if len(nos) > 1 else f"message {nos[0]}"
        raise TrackFileError(f"{path}: track_id {df['id'].iat[first]} appears twice at header.stamp "
                             f"{stamp_arr[first] // 1_000_000_000}.{stamp_arr[first] % 1_000_000_000:09d} "
                             f"({where} on {topic})")
    plausibility.check_speeds(df, f"{path}: topic {topic}", "the tracker's positions must be metres (ROS REP 103)")
    return df


def read(path, topic: str = DEFAULT_TOPIC, skip_occluded: bool = False, **_) -> pd.DataFrame:
    """An MCAP file, or a folder of .mcap files (one scene each) -> raw-track table with heading."""
    path = Path(path)
    if path.is_file():
        files = [path]
    elif path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix == ".mcap" and p.is_file())
        if not files:
            raise TrackFileError(f"{path}: no .mcap files in the folder")
    else:
        raise TrackFileError(f"{path}: file or folder not found")
    return pd.concat([read_file(f, topic, skip_occluded) for f in files], ignore_index=True)
