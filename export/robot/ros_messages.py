"""Pure conversions between ROS messages and the online predictor (export/robot/online.py); no ROS import.

Imports numpy and the standard library only; Python 3.8 syntax. The same functions serve the rospy
node on the robot (export/ros/ctxjax_ros/scripts/ctxjax_node.py: ROS 1 message objects in, dicts
filled into rospy classes by `to_ros_message` out) and the MCAP replay (eval/replay.py: messages
decoded by mcap's ROS 1 / ROS 2 decoders in, dicts written by the ROS 1 or ROS 2 MCAP writers out).

Input (attribute or dict access, ROS 1 or ROS 2):
  spencer_tracking_msgs/TrackedPersons: header (stamp: secs/nsecs in ROS 1, sec/nanosec in ROS 2;
  frame_id), tracks[] (track_id, is_occluded, pose.pose.position, pose.pose.orientation, ...).
  `tracked_persons_to_update` -> (stamp [s] float, [(track_id int, x, y, heading)]), heading = yaw
  of the pose quaternion, atan2(2(wz + xy), 1 - 2(y^2 + z^2)) (0 for an all-zero quaternion), as
  data_prep/formats/mcap_tracks.py reads them. Rows with a non-finite x or y are dropped.
  `tracked_persons_to_tracked_agents` also reads pose.covariance and twist (twist.linear,
  twist.angular, covariance) of the same rows.

Output dicts (plain dicts, lists, ints, floats and strings; the field names of the ROS messages):
  every header is {"stamp": {"sec", "nanosec"}, "frame_id"} in the tracker's frame (header.frame_id
  of the input) at the input's header stamp; a ROS 1 Header's seq is left to its default (0).
  Stamps are written in the ROS 2 layout {"sec", "nanosec"}: the ROS 2 MCAP writer takes them as
  they are, and `to_ros_message` turns them into secs/nsecs for ROS 1 time fields.

  predictions_to_predicted_trajectories -> ctxjax_ros/PredictedTrajectories (the thesis's message):
    {"pred_trajs": [{"track_id", "trajectory": geometry_msgs/PoseArray {"header", "poses": [pose]},
                     "context": "chaotic" | "mixed" | "structured" | "" (None: context-free or CV)[,
                     "probability", "covariance", "modes"]}]}
    The last three only for a mixture model's prediction (one with mode_weights, modes and mode_covs:
    online.TrackPrediction): "probability" the most likely mode's weight (the mode of "trajectory"),
    "covariance" its covariances as 4 floats per pose, row-major [xx, xy, yx, yy], pose after pose (m^2,
    the header's frame), "modes" every mode in the model's order, the most likely included: [{"trajectory":
    PoseArray as above of the mode's mean, "probability", "covariance" (the same layout)}]. Without modes
    the keys are left out and the message fields keep their defaults (0, [], []): a single-trajectory
    model's dicts are those of before the mixture fields.
  predictions_to_agent_path_array -> cohan_msgs/AgentPathArray (CoHAN's external prediction input):
    {"header", "paths": [{"header", "id": track_id, "path": nav_msgs/Path {"header",
                          "poses": [geometry_msgs/PoseStamped {"header": {stamp = that step's
                          prediction time, frame_id}, "pose"}]}}]}; xy only: a mixture model's most
    likely mode (CoHAN takes one path per agent), the same for every model
  tracked_persons_to_tracked_agents -> cohan_msgs/TrackedAgents (the SPENCER -> CoHAN bridge, from the
  input message, not the predictions): {"header": the input's, "agents": [{"track_id", "type": 1
  (AgentType.HUMAN), "name": "human<track_id>", "segments": [{"type": 1 (TrackedSegmentType.TORSO),
  "pose": {"pose": {"position", "orientation"}, "covariance"}, "twist": {"twist": {"linear",
  "angular"}, "covariance"}}]}]}, the tracker's values as they are. TrackedAgent.state and
  TrackedSegment.accel are left to their defaults (CoHAN's planner derives an agent's state from its
  motion; the tracker has no acceleration).
  predictions_to_marker_array -> visualization_msgs/MarkerArray:
    {"markers": [DELETEALL, then one LINE_STRIP per track through its predicted positions,
                 ns "ctxjax", id = track_id mod 2^31 (Marker.id is int32), 5 cm wide, coloured by
                 context (CONTEXT_COLOURS; grey for None), then the mixture markers below]}; the
                 DELETEALL first removes the markers of tracks that vanished since the last tick.
    Mixture markers (predictions with covs / modes; none for single-trajectory models and constant
    velocity, whose markers stay as they were): per track, in track order, first one closed LINE_STRIP
    per ELLIPSE_EVERY-th predicted step, counted back from the last (steps 3, 6, 9, 12 of 12: every
    1.2 s at 2.5 Hz; an ellipse at every step costs 4x the markers, which dominated a mixture model's
    tick), around the most likely mode's mean, the 90 % ellipse of that step's Gaussian
    ((p - mu)^T S^-1 (p - mu) = ELLIPSE_RADIUS^2, ELLIPSE_RADIUS = sqrt(-2 ln 0.1) = 2.1460, the chi-square
    quantile of 2 degrees of freedom; ELLIPSE_SEGMENTS = 24 segments, 2 cm wide, the track's colour at
    alpha 0.6), then one LINE_STRIP per other mode with a probability >= MODE_MIN_WEIGHT (0.01) through
    its mean, 1.5 cm wide, the track's colour at alpha = its probability / the most likely mode's. All
    in ns "ctxjax" (so that the one DELETEALL clears them: RViz 2 scopes a DELETEALL to its ns), with
    the ids -1, -2, ... in this order (after every track's line): negative, so they never meet a
    line's id (>= 0), and each (track, mode, ellipse) has its own, within int32.
  pose: {"position": {"x", "y", "z": 0}, "orientation": {"x": 0, "y": 0, "z": sin(yaw/2), "w": cos(yaw/2)}},
    yaw along the direction of motion: step k >= 1 faces from point k-1 to point k, step 0 faces as
    step 1; a step that does not move (< 1e-6 m) keeps the heading of the step before it (the first
    moving step's heading for leading ones; 0 when the prediction stands still throughout).
  Prediction stamps: the header stamp plus each step's offset from it rounded to the microsecond
    (float64 seconds near 1.7e9 resolve only ~0.24 us; the rounding gives exact stamps on the grid).

Predictions are TrackPrediction namedtuples from online.Predictor.predict() (or any objects or
dicts with t (T,) absolute stamps [s], xy (T, 2) [m], context str | None, and optionally a mixture
model's covs (T, 2, 2), modes (K, T, 2), mode_weights (K,), mode_covs (K, T, 2, 2); None or absent
without), as a mapping {track_id: prediction} in its order (the tracker's order).

`process_tracked_persons` is one tick of the node and the replay: message -> predictor update +
predict -> the three output dicts, with the tick's latency.
"""
from __future__ import print_function

import collections
import gc
import math
import time
from collections.abc import Mapping

import numpy as np

NS = "ctxjax"
LINE_WIDTH_M = 0.05
MARKER_ID_MOD = 2 ** 31  # visualization_msgs/Marker.id is int32
ELLIPSE_LEVEL = 0.9  # the ellipse markers enclose this probability of each step's Gaussian
ELLIPSE_RADIUS = math.sqrt(-2.0 * math.log(1.0 - ELLIPSE_LEVEL))  # Mahalanobis radius: sqrt(chi2_2(0.9)) = 2.1460
ELLIPSE_SEGMENTS = 24  # an ellipse marker is a closed LINE_STRIP of this many segments (ELLIPSE_SEGMENTS + 1 points)
ELLIPSE_EVERY = 3  # an ellipse at every this-many-th predicted step, counted back from the last one
ELLIPSE_WIDTH_M = 0.02
ELLIPSE_ALPHA = 0.6
MODE_WIDTH_M = 0.015  # the other modes' lines
MODE_MIN_WEIGHT = 0.01  # modes less probable than this get no line (they stay in PredictedTrajectory.modes)
LINE_STRIP, ADD, DELETEALL = 4, 0, 3  # visualization_msgs/Marker constants
CONTEXT_COLOURS = {  # (r, g, b, a) per context class; None: context-free model or constant velocity
    "chaotic": (0.90, 0.15, 0.15, 1.0),
    "mixed": (1.00, 0.65, 0.00, 1.0),
    "structured": (0.15, 0.70, 0.25, 1.0),
    None: (0.60, 0.60, 0.60, 1.0),
}
AGENT_TYPE_HUMAN = 1  # cohan_msgs/AgentType.HUMAN: CoHAN gives type 1 the human radius, any other the robot's
SEGMENT_TORSO = 1  # cohan_msgs/TrackedSegmentType.TORSO: the segment CoHAN reads an agent's pose and velocity from
STILL_M = 1e-6  # a predicted step shorter than this has no direction of its own
PRIMITIVES = frozenset(["bool", "byte", "char", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64",
                        "uint64", "float32", "float64", "string"])


def field(obj, name):
    """Field of a message: dict key or attribute."""
    if isinstance(obj, Mapping):
        return obj[name]
    return getattr(obj, name)


# ------------------------------------------------------------------------------------------ stamps

def stamp_to_sec_nanosec(stamp):
    """A stamp -> (sec, nanosec) ints.

    Accepts float seconds, a ROS 1 time (secs, nsecs: rospy/genpy Time), a ROS 2 time (sec, nanosec),
    a dict with either pair of keys, or a (sec, nanosec) tuple; time objects are copied exactly, float
    seconds rounded to the microsecond (all that float64 holds of a unix time).
    """
    if isinstance(stamp, tuple) and len(stamp) == 2:
        sec, nsec = stamp
    elif isinstance(stamp, Mapping):
        sec, nsec = (stamp["secs"], stamp["nsecs"]) if "secs" in stamp else (stamp["sec"], stamp["nanosec"])
    elif hasattr(stamp, "secs"):
        sec, nsec = stamp.secs, stamp.nsecs
    elif hasattr(stamp, "sec"):
        sec, nsec = stamp.sec, stamp.nanosec
    else:
        s = float(stamp)
        if not math.isfinite(s):
            raise ValueError("stamp {!r} is not finite".format(stamp))
        sec = math.floor(s)
        nsec = int(round((s - sec) * 1e6)) * 1000  # s - sec is exact; float64 near 1.7e9 s holds ~0.24 us
        if nsec >= 1000000000:
            sec, nsec = sec + 1, nsec - 1000000000
        return int(sec), nsec
    return int(sec), int(nsec)


def stamp_to_float(stamp):
    """A stamp (any form stamp_to_sec_nanosec takes) -> seconds as float."""
    sec, nsec = stamp_to_sec_nanosec(stamp)
    return sec + nsec * 1e-9


def _stamp_dict(sec, nsec):
    return {"sec": int(sec), "nanosec": int(nsec)}


def _header(frame_id, sec, nsec):
    return {"stamp": _stamp_dict(sec, nsec), "frame_id": str(frame_id)}


def _offset_stamp(sec, nsec, offset_s):
    """(sec, nsec) + offset_s rounded to the microsecond -> (sec, nsec)."""
    total = sec * 1000000000 + nsec + int(round(offset_s * 1e6)) * 1000
    return total // 1000000000, total % 1000000000


# ------------------------------------------------------------------------------------------- input

def yaw_from_quaternion(x, y, z, w):
    """Yaw [rad] of a quaternion: atan2(2(wz + xy), 1 - 2(y^2 + z^2)); 0 for an all-zero quaternion."""
    return math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def quaternion_from_yaw(yaw):
    """A rotation by yaw about z as {"x", "y", "z", "w"}."""
    return {"x": 0.0, "y": 0.0, "z": math.sin(0.5 * yaw), "w": math.cos(0.5 * yaw)}


def frame_id_of(msg):
    """header.frame_id of a message (the tracker's frame, normally odom)."""
    return str(field(field(msg, "header"), "frame_id"))


def kept_tracks(msg, skip_occluded):
    """(track, pose, x, y) of the tracks of a TrackedPersons that the predictor gets: a finite x and y,
    and not occluded if skip_occluded. One rule for the update and for the CoHAN agents, so that every
    predicted path has its agent."""
    for track in field(msg, "tracks"):
        if skip_occluded and field(track, "is_occluded"):
            continue
        pose = field(field(track, "pose"), "pose")
        pos = field(pose, "position")
        x, y = float(field(pos, "x")), float(field(pos, "y"))
        if math.isfinite(x) and math.isfinite(y):
            yield track, pose, x, y


def tracked_persons_to_update(msg, skip_occluded=False):
    """spencer_tracking_msgs/TrackedPersons -> (stamp [s], [(track_id, x, y, heading)]) for Predictor.update.

    Rows with a non-finite x or y are dropped; occluded tracks (predicted by the tracker without a
    detection) are kept unless skip_occluded.
    """
    stamp = stamp_to_float(field(field(msg, "header"), "stamp"))
    rows = []
    for track, pose, x, y in kept_tracks(msg, skip_occluded):
        q = field(pose, "orientation")
        heading = yaw_from_quaternion(float(field(q, "x")), float(field(q, "y")), float(field(q, "z")), float(field(q, "w")))
        rows.append((int(field(track, "track_id")), x, y, heading))
    return stamp, rows


def _vector(v, names):
    return {k: float(field(v, k)) for k in names}


def tracked_persons_to_tracked_agents(msg, skip_occluded=False):
    """spencer_tracking_msgs/TrackedPersons -> cohan_msgs/TrackedAgents dict (layout: module docstring).

    CoHAN uses an external path only when its id is the track_id of an agent on its /tracked_agents,
    and nothing else turns SPENCER tracks into CoHAN agents: this gives CoHAN the tracker's people
    with the ids of the predicted paths, at the input's stamp and frame. The tracks are those
    tracked_persons_to_update keeps (the same skip_occluded), each one human with one torso segment
    carrying the tracker's pose and velocity (CoHAN's planner reads both from the torso).
    """
    header = field(msg, "header")
    sec, nsec = stamp_to_sec_nanosec(field(header, "stamp"))
    agents = []
    for track, pose, _, _ in kept_tracks(msg, skip_occluded):
        tid = int(field(track, "track_id"))
        pose_cov, twist_cov = field(track, "pose"), field(track, "twist")
        twist = field(twist_cov, "twist")
        agents.append({"track_id": tid, "type": AGENT_TYPE_HUMAN, "name": "human{}".format(tid), "segments": [{
            "type": SEGMENT_TORSO,
            "pose": {"pose": {"position": _vector(field(pose, "position"), "xyz"),
                              "orientation": _vector(field(pose, "orientation"), "xyzw")},
                     "covariance": [float(c) for c in field(pose_cov, "covariance")]},
            "twist": {"twist": {"linear": _vector(field(twist, "linear"), "xyz"),
                                "angular": _vector(field(twist, "angular"), "xyz")},
                      "covariance": [float(c) for c in field(twist_cov, "covariance")]},
        }]})
    return {"header": _header(frame_id_of(msg), sec, nsec), "agents": agents}


# ------------------------------------------------------------------------------------------ output

def _items(preds):
    """Predictions as (track_id, prediction) pairs: a mapping in its order, or an iterable of predictions."""
    if isinstance(preds, Mapping):
        return list(preds.items())
    return [(field(p, "track_id"), p) for p in preds]


def _xy(pred):
    xy = np.asarray(field(pred, "xy"), np.float64).reshape(-1, 2)
    return xy


def headings_along_path(xy):
    """Yaw (T,) facing the direction of motion along predicted positions xy (T, 2) (rules: module docstring)."""
    return headings_along_paths(np.asarray(xy, np.float64).reshape(1, -1, 2))[0]


def headings_along_paths(xy):
    """headings_along_path of each of N paths xy (N, T, 2) at once -> (N, T) (the same rule, vectorised)."""
    xy = np.asarray(xy, np.float64)
    n, t = xy.shape[0], xy.shape[1]
    out = np.zeros((n, t))
    if t < 2 or n == 0:
        return out
    d = np.diff(xy, axis=1)  # (N, T-1, 2): step k+1 from point k to k+1
    moving = np.hypot(d[..., 0], d[..., 1]) >= STILL_M
    seg = np.arctan2(d[..., 1], d[..., 0])
    # the last moving step at or before each step; leading still steps take the first moving step
    idx = np.maximum.accumulate(np.where(moving, np.arange(t - 1)[None, :], -1), axis=1)
    idx = np.where(idx < 0, np.argmax(moving, axis=1)[:, None], idx)
    out[:, 1:] = np.where(moving.any(axis=1)[:, None], np.take_along_axis(seg, idx, axis=1), 0.0)
    out[:, 0] = out[:, 1]
    return out


def _pose(x, y, yaw):
    return {"position": {"x": float(x), "y": float(y), "z": 0.0}, "orientation": quaternion_from_yaw(float(yaw))}


def pose_rows(xy, yaw):
    """(T, 7) float64 rows x, y, z = 0, qx = 0, qy = 0, qz = sin(yaw / 2), qw = cos(yaw / 2) of the poses along xy
    (T, 2) facing yaw (T,), in geometry_msgs/Pose's field order: _poses' values and ros1_wire's bytes."""
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    rows = np.zeros((xy.shape[0], 7), np.float64)
    rows[:, 0:2] = xy
    yaw = np.asarray(yaw, np.float64).reshape(-1).tolist()
    rows[:, 5] = [math.sin(0.5 * h) for h in yaw]  # math, as quaternion_from_yaw
    rows[:, 6] = [math.cos(0.5 * h) for h in yaw]
    return rows


def _poses(xy, yaw=None):
    """Pose dicts along xy (T, 2), facing yaw (T,) (default headings_along_path(xy)); the values of _pose, built
    inline from pose_rows (a mixture's modes make thousands per tick)."""
    yaw = headings_along_path(xy) if yaw is None else yaw
    return [{"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}
            for x, y, z, qx, qy, qz, qw in pose_rows(xy, yaw).tolist()]


def optional_field(obj, name):
    """Field of a message or prediction, None where it has none (a dict without the key, an object without it)."""
    if isinstance(obj, Mapping):
        return obj.get(name)
    return getattr(obj, name, None)


def mixture_of(pred):
    """(weights (K,), means (K, T, 2), covs (K, T, 2, 2), best) of a mixture model's prediction (float64; best = the
    index of the most likely mode), or None for one without modes (single-trajectory model, constant velocity)."""
    weights, means, covs = (optional_field(pred, k) for k in ("mode_weights", "modes", "mode_covs"))
    if weights is None or means is None or covs is None:
        return None
    weights = np.asarray(weights, np.float64).reshape(-1)
    k = weights.shape[0]
    means = np.asarray(means, np.float64).reshape(k, -1, 2)
    covs = np.asarray(covs, np.float64).reshape(k, -1, 2, 2)
    return weights, means, covs, int(np.argmax(weights))


def covariance_list(covs):
    """(T, 2, 2) covariances -> [xx, xy, yx, yy] per step, row-major, step after step (4 T floats)."""
    return np.asarray(covs, np.float64).reshape(-1).tolist()


def predictions_to_predicted_trajectories(preds, frame_id, stamp):
    """Predictions -> ctxjax_ros/PredictedTrajectories dict (layout: module docstring)."""
    sec, nsec = stamp_to_sec_nanosec(stamp)
    out = []
    for tid, p in _items(preds):
        context = field(p, "context")
        d = {"track_id": int(tid), "trajectory": {"header": _header(frame_id, sec, nsec), "poses": _poses(_xy(p))},
             "context": "" if context is None else str(context)}
        mix = mixture_of(p)
        if mix is not None:  # without modes the fields keep their defaults: 0, [], []
            weights, means, covs, best = mix
            d["probability"] = float(weights[best])
            d["covariance"] = covariance_list(covs[best])
            yaw = headings_along_paths(means)
            d["modes"] = [{"trajectory": {"header": _header(frame_id, sec, nsec), "poses": _poses(means[k], yaw[k])},
                           "probability": float(weights[k]), "covariance": covariance_list(covs[k])}
                          for k in range(weights.shape[0])]
        out.append(d)
    return {"pred_trajs": out}


def predictions_to_agent_path_array(preds, frame_id, stamp):
    """Predictions -> cohan_msgs/AgentPathArray dict; each PoseStamped carries its prediction time."""
    sec, nsec = stamp_to_sec_nanosec(stamp)
    t0 = sec + nsec * 1e-9
    paths = []
    for tid, p in _items(preds):
        t = np.asarray(field(p, "t"), np.float64).reshape(-1)
        poses = []
        for tk, pose in zip(t.tolist(), _poses(_xy(p))):
            poses.append({"header": _header(frame_id, *_offset_stamp(sec, nsec, tk - t0)), "pose": pose})
        paths.append({"header": _header(frame_id, sec, nsec), "id": int(tid),
                      "path": {"header": _header(frame_id, sec, nsec), "poses": poses}})
    return {"header": _header(frame_id, sec, nsec), "paths": paths}


def marker_colour(context):
    r, g, b, a = CONTEXT_COLOURS.get(context, CONTEXT_COLOURS[None])
    return {"r": r, "g": g, "b": b, "a": a}


def ellipse_points(mean, cov, radius=ELLIPSE_RADIUS, segments=ELLIPSE_SEGMENTS):
    """Points (..., segments + 1, 2) of the ellipses (p - mean)^T cov^-1 (p - mean) = radius^2 of means (..., 2) and
    covariances (..., 2, 2) (symmetric positive semi-definite), each closed (its last point is its first):
    mean + radius (sqrt(l1) cos a e1 + sqrt(l2) sin a e2), a = 2 pi j / segments, from the major axis's tip, with
    the eigenvalues l1 >= l2 (l2 < 0 from rounding clipped to 0) and eigenvectors e1 = (cos th, sin th),
    e2 = (-sin th, cos th), th = atan2(2 sxy, sxx - syy) / 2 (the 2x2 eigen decomposition in closed form)."""
    cov = np.asarray(cov, np.float64)
    mean = np.asarray(mean, np.float64)
    sxx, sxy, syy = cov[..., 0, 0], 0.5 * (cov[..., 0, 1] + cov[..., 1, 0]), cov[..., 1, 1]
    half, dev = 0.5 * (sxx + syy), np.hypot(0.5 * (sxx - syy), sxy)
    r1, r2 = radius * np.sqrt(half + dev), radius * np.sqrt(np.maximum(half - dev, 0.0))
    th = 0.5 * np.arctan2(2.0 * sxy, sxx - syy)
    c, s = np.cos(th)[..., None], np.sin(th)[..., None]
    a = 2.0 * np.pi * np.arange(segments + 1) / segments
    a[-1] = 0.0  # exactly closed
    u, v = r1[..., None] * np.cos(a), r2[..., None] * np.sin(a)  # (..., S + 1) along e1, e2
    return np.stack([mean[..., 0:1] + c * u - s * v, mean[..., 1:2] + s * u + c * v], axis=-1)


def _points(xy):
    return [{"x": x, "y": y, "z": 0.0} for x, y in np.asarray(xy, np.float64).reshape(-1, 2).tolist()]


def _line(header, mid, width, colour, xy):
    return {"header": header, "ns": NS, "id": mid, "type": LINE_STRIP, "action": ADD, "pose": _pose(0.0, 0.0, 0.0),
            "scale": {"x": width, "y": 0.0, "z": 0.0}, "color": colour, "points": _points(xy)}


def ellipse_steps(n_steps):
    """Indices of the predicted steps that get an ellipse marker: every ELLIPSE_EVERY-th, the last one included."""
    return np.arange(n_steps - 1, -1, -ELLIPSE_EVERY)[::-1]


def marker_lines(preds, radius=None):
    """The LINE_STRIPs of predictions_to_marker_array after its DELETEALL, in order: [(marker id, width [m], colour
    {"r", "g", "b", "a"}, points (n, 2) [m])] (one list for the dicts here and the ROS 1 wire writer, ros1_wire.py).
    radius: the ellipses' Mahalanobis radius, one number or one per predicted step (recalibrate.OnlineRecalibrator's
    sqrt(radius2(ELLIPSE_LEVEL))); None: ELLIPSE_RADIUS."""
    lines = []
    extra = []  # ellipses and other modes, after every track's line: ids -1, -2, ... in this order
    for tid, p in _items(preds):
        colour = marker_colour(field(p, "context"))
        xy = _xy(p)
        lines.append((int(tid) % MARKER_ID_MOD, LINE_WIDTH_M, colour, xy))
        covs = optional_field(p, "covs")
        if covs is not None:
            covs = np.asarray(covs, np.float64).reshape(-1, 2, 2)
            faint = dict(colour, a=colour["a"] * ELLIPSE_ALPHA)
            steps = ellipse_steps(covs.shape[0])
            r = ELLIPSE_RADIUS
            if radius is not None:
                r = np.broadcast_to(np.asarray(radius, np.float64), (covs.shape[0],))[steps]
            for pts in ellipse_points(xy[steps], covs[steps], r):  # (len(steps), S + 1, 2)
                extra.append((ELLIPSE_WIDTH_M, faint, pts))
        mix = mixture_of(p)
        if mix is not None:
            weights, means, _, best = mix
            for k in range(weights.shape[0]):
                if k != best and weights[k] >= MODE_MIN_WEIGHT:
                    alpha = colour["a"] * min(1.0, float(weights[k] / weights[best]))
                    extra.append((MODE_WIDTH_M, dict(colour, a=alpha), means[k]))
    return lines + [(-1 - i, width, colour, xy) for i, (width, colour, xy) in enumerate(extra)]


def predictions_to_marker_array(preds, frame_id, stamp, radius=None):
    """Predictions -> visualization_msgs/MarkerArray dict: DELETEALL, then a LINE_STRIP per track; for a mixture
    model's prediction also its ellipses and other modes (layout: module docstring; the lines and radius:
    marker_lines)."""
    sec, nsec = stamp_to_sec_nanosec(stamp)
    markers = [{"header": _header(frame_id, sec, nsec), "ns": NS, "id": 0, "action": DELETEALL}]
    for mid, width, colour, xy in marker_lines(preds, radius):
        markers.append(_line(_header(frame_id, sec, nsec), mid, width, colour, xy))
    return {"markers": markers}


# ------------------------------------------------------------------------------- ROS 1 message trees

def _lookup(classes, name):
    if callable(classes) and not isinstance(classes, Mapping):
        cls = classes(name)
    else:
        cls = classes.get(name)
    if cls is None:
        raise KeyError("no message class for {}".format(name))
    return cls


_PRIMITIVE, _MESSAGE, _PRIMITIVE_ARRAY, _MESSAGE_ARRAY, _TIME = range(5)
_PLANS = {}  # message class -> {field: (kind, type)}: _fill's reading of its slots, once per class
_FLAT = {}  # message class -> whether every field is a primitive (_flat)


def _plan(cls):
    plan = _PLANS.get(cls)
    if plan is None:
        plan = {}
        for key, typ in zip(cls.__slots__, cls._slot_types):
            if typ in ("time", "duration"):
                plan[key] = (_TIME, typ)
            elif typ.endswith("]"):
                base = typ[:typ.index("[")]
                plan[key] = (_PRIMITIVE_ARRAY, base) if base in PRIMITIVES else (_MESSAGE_ARRAY, base)
            else:
                plan[key] = (_PRIMITIVE, typ) if typ in PRIMITIVES else (_MESSAGE, typ)
        _PLANS[cls] = plan
    return plan


def _flat(cls):
    """True for a message class of primitive fields only (Point, Quaternion, ColorRGBA)."""
    flat = _FLAT.get(cls)
    if flat is None:
        flat = _FLAT[cls] = all(kind == _PRIMITIVE for kind, _ in _plan(cls).values())
    return flat


def _fill_flat(msg, d):
    """_fill of a _flat message."""
    plan = _plan(type(msg))
    for key, value in d.items():
        if key not in plan:
            raise KeyError("{} has no field {!r} (fields: {})".format(msg._type, key, ", ".join(msg.__slots__)))
        setattr(msg, key, value)
    return msg


def _fill(msg, d, classes):
    plan = _plan(type(msg))
    for key, value in d.items():
        kind, typ = plan.get(key, (None, None))
        if kind is None:
            raise KeyError("{} has no field {!r} (fields: {})".format(msg._type, key, ", ".join(msg.__slots__)))
        if kind == _PRIMITIVE:
            setattr(msg, key, value)
        elif kind == _MESSAGE:
            sub = getattr(msg, key, None)
            if sub is None:
                sub = _lookup(classes, typ)()
                setattr(msg, key, sub)
            if _flat(type(sub)):
                _fill_flat(sub, value)
            else:
                _fill(sub, value, classes)
        elif kind == _MESSAGE_ARRAY:
            cls = _lookup(classes, typ)
            if _flat(cls):  # points, colours: no recursion per element (thousands per tick with a mixture)
                setattr(msg, key, [_fill_flat(cls(), v) for v in value])
            else:
                setattr(msg, key, [_fill(cls(), v, classes) for v in value])
        elif kind == _PRIMITIVE_ARRAY:
            setattr(msg, key, list(value))
        else:
            sec, nsec = stamp_to_sec_nanosec(value)
            t = getattr(msg, key, None)
            if t is None:
                t = _lookup(classes, typ)()
                setattr(msg, key, t)
            t.secs, t.nsecs = sec, nsec
    return msg


def to_ros_message(d, msg_type, classes):
    """Fill a ROS 1 message (rospy / genpy class tree) from a dict made here.

    msg_type: the message class, or its type name ("visualization_msgs/MarkerArray"); classes: a
    mapping {type name: class} (or a callable name -> class) with at least the element types of
    arrays of messages ("geometry_msgs/Pose", ...): nested single messages are the instances the
    class constructors make. Fields not in the dict keep their defaults; a key that is not a field
    of the message is a KeyError.
    """
    cls = _lookup(classes, msg_type) if isinstance(msg_type, str) else msg_type
    return _fill(cls(), d, classes)


# ------------------------------------------------------------------------------------------ a tick

OUTPUTS = ("predicted_trajectories", "agent_paths", "markers")
CONVERTERS = {"predicted_trajectories": predictions_to_predicted_trajectories,
              "agent_paths": predictions_to_agent_path_array,
              "markers": predictions_to_marker_array}

Tick = collections.namedtuple("Tick", ["stamp", "frame_id", "n_tracks", "predictions", "outputs", "reset", "ignored",
                                       "latency_s"])
Tick.__doc__ = """One tracker message through the predictor: stamp [s], frame_id, n_tracks (rows given to
update), predictions ({id: TrackPrediction}), outputs ({name in OUTPUTS: message dict}; {} when ignored),
reset (the predictor was reset first: the clock jumped back), ignored (an out-of-order stamp the
predictor ignored: nothing to publish), latency_s (update + predict + conversion)."""


def process_tracked_persons(predictor, msg, jump_back_s=1.0, skip_occluded=False, clock=time.perf_counter,
                            writers=None, recalibrator=None):
    """One tick: TrackedPersons -> predictor.update + predict -> the three output dicts.

    A stamp more than jump_back_s older than the predictor's latest (a bag replayed again, a
    simulator restart) resets the predictor first; a slightly older one (out of order) is ignored by
    the predictor, and the tick has no outputs. The outputs carry the input's header stamp and frame.
    writers: {name in OUTPUTS: fn(predictions, frame_id, stamp)} instead of CONVERTERS, e.g. ros1_wire.WRITERS
    (the outputs then are the ROS 1 bytes of the same messages).
    recalibrator: a recalibrate.OnlineRecalibrator (a mixture model's): it observes the rows and records the
    predictions, and the ellipse markers are drawn at its recalibrated ELLIPSE_LEVEL (the trajectories and
    covariances handed on are unchanged); reset with the predictor.
    """
    t0 = clock()
    header = field(msg, "header")
    stamp_obj = field(header, "stamp")
    stamp, rows = tracked_persons_to_update(msg, skip_occluded)
    frame_id = frame_id_of(msg)
    latest = predictor.latest_stamp
    reset = latest is not None and stamp < latest - jump_back_s
    if reset:
        predictor.reset()
        if recalibrator is not None:
            recalibrator.reset()
    n_ignored = predictor.n_ignored
    predictor.update(stamp, rows)
    ignored = predictor.n_ignored != n_ignored
    preds = {} if ignored else predictor.predict()
    writers = CONVERTERS if writers is None else writers
    extra = {name: {} for name in OUTPUTS}
    if recalibrator is not None and not ignored:
        recalibrator.observe(stamp, rows)
        recalibrator.record(preds)
        extra["markers"] = {"radius": np.sqrt(recalibrator.radius2(ELLIPSE_LEVEL))}
    outputs = {} if ignored else {name: writers[name](preds, frame_id, stamp_obj, **extra[name]) for name in OUTPUTS}
    return Tick(stamp, frame_id, len(rows), preds, outputs, reset, ignored, clock() - t0)


def settle_heap():
    """Collect, then move every object alive now out of the cyclic garbage collector's sight (gc.freeze, Python
    >= 3.7; a collect only before). Call once when the node is set up: a mixture model's tick makes thousands of
    short-lived dicts and message objects, and every few ticks their allocations trigger a full collection that
    walks the whole heap (the model, numpy, rospy, the message classes) -- in the bench it took a 20-person K = 6
    tick from ~40 ms to ~110-150 ms at the 95th percentile. The tick's own objects are freed by reference counting
    (no cycles), so nothing is kept that would not be. Returns the number of objects frozen (0 without freeze)."""
    gc.collect()
    freeze = getattr(gc, "freeze", None)
    if freeze is None:  # pragma: no cover - Python < 3.7
        return 0
    freeze()
    return gc.get_freeze_count()


def latency_summary(latencies_s):
    """Per-tick latencies [s] -> {"n", "p50_ms", "p95_ms", "max_ms"} (zeros for none)."""
    a = np.asarray(list(latencies_s), np.float64) * 1e3
    if a.size == 0:
        return {"n": 0, "p50_ms": 0.0, "p95_ms": 0.0, "max_ms": 0.0}
    return {"n": int(a.size), "p50_ms": float(np.percentile(a, 50)), "p95_ms": float(np.percentile(a, 95)),
            "max_ms": float(a.max())}
