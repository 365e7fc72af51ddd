#!/usr/bin/env python3
"""ctxjax_node: SPENCER TrackedPersons -> ctxjax online predictions -> three topics (ROS 1, rospy, Python 3.8).

Subscribes  tracked_persons         spencer_tracking_msgs/TrackedPersons
Publishes   predicted_trajectories  ctxjax_ros/PredictedTrajectories (with a mixture model: each person's modes,
                                    their probabilities and per-step covariances)
            external_agent_paths    cohan_msgs/AgentPathArray (CoHAN's external prediction input; the most
                                    likely mode only)
            markers                 visualization_msgs/MarkerArray (DELETEALL, then a LINE_STRIP per person;
                                    with a mixture model also the 90 % ellipses and the other modes)
            tracked_agents          cohan_msgs/TrackedAgents, only with ~publish_tracked_agents
(relative names: remap them, as launch/predictor.launch does; CoHAN 2.0 reads the paths on its
agent_path_predict node's private topic, /agent_path_predict/external_agent_paths by default, and
its agents on /tracked_agents). Every message is one tick: the tracker's tracks go to
online.Predictor.update, then predict, and the outputs carry the input's header stamp and frame_id.
The conversions are export/robot/ros_messages.py (tested in the project, with the MCAP replay
eval/replay.py running the same code on recordings); the node writes the three outputs as ROS 1 bytes
straight from the predictions (export/robot/ros1_wire.py, byte for byte what genpy makes of the
ros_messages dicts, ~3x faster a tick with a mixture model) and publishes them as they are. Once set up
it freezes its heap out of the garbage collector's full passes (ros_messages.settle_heap).

CoHAN uses a path only if its id is the track_id of an agent on /tracked_agents. Nothing else turns
SPENCER tracks into CoHAN agents, so ~publish_tracked_agents (false) publishes the tracker's people,
with the ids of the paths, as cohan_msgs/TrackedAgents before the paths of each tick; leave it off
when something else already publishes /tracked_agents.

Private parameters: ~model (exported .npz, required), ~max_gap_s (1.0), ~stale_after_s (2.0),
~max_tracks (200), ~history_margin_s (1.0), ~jump_back_s (1.0: a stamp that much older than the
latest resets the predictor, e.g. a bag loop), ~skip_occluded (false), ~report_every_s (10.0:
period of the latency line in the log; every tick's latency is logged at debug level),
~publish_tracked_agents (false: the SPENCER -> CoHAN bridge above), ~recalibrate (false: with a mixture model,
draw the ellipse markers at the level whose regions held 90 % of this robot's latest outcomes, learnt online
from the tracks, export/robot/recalibrate.py; the trajectories and covariances published are unchanged).

Needs the files of the project's export/robot/ folder (online.py, ros_messages.py and what they import) importable: the launch file puts the
package's src/ folder (where README.md says to copy them) on PYTHONPATH; run by rosrun, the node
looks there too.
"""
from __future__ import print_function

import os
import sys
import time

import rospy
from cohan_msgs.msg import AgentPath, AgentPathArray
from ctxjax_ros.msg import PredictedMode, PredictedTrajectories, PredictedTrajectory
from geometry_msgs.msg import Point, Pose, PoseStamped
from spencer_tracking_msgs.msg import TrackedPersons
from visualization_msgs.msg import Marker, MarkerArray

# the element types of the message arrays the outputs fill (to_ros_message makes one per element)
CLASSES = {c._type: c for c in (PredictedTrajectories, PredictedTrajectory, PredictedMode, AgentPathArray, AgentPath,
                                Pose, PoseStamped, MarkerArray, Marker, Point)}
OUTPUT_CLASSES = {"predicted_trajectories": PredictedTrajectories, "agent_paths": AgentPathArray,
                  "markers": MarkerArray}
OUTPUT_TOPICS = {"predicted_trajectories": "predicted_trajectories", "agent_paths": "external_agent_paths",
                 "markers": "markers"}


def import_runtime():
    """(online, ros_messages, ros1_wire, recalibrate) from PYTHONPATH, else from the package's src/ folder."""
    try:
        import online
        import recalibrate
        import ros1_wire
        import ros_messages
    except ImportError:
        try:
            import rospkg
            src = os.path.join(rospkg.RosPack().get_path("ctxjax_ros"), "src")
        except Exception:  # rospkg missing or the package not on ROS_PACKAGE_PATH
            src = os.path.join(os.path.dirname(os.path.abspath(__file__)), os.pardir, "src")
        sys.path.insert(0, src)
        try:
            import online
            import recalibrate
            import ros1_wire
            import ros_messages
        except ImportError as e:
            raise ImportError("{} (copy the files of export/robot/ into {}; "
                              "see the package README.md)".format(e, src)) from None
    return online, ros_messages, ros1_wire, recalibrate


class PredictorNode(object):
    def __init__(self, online, ros_messages, ros1_wire, recalibrate=None):
        self.rm = ros_messages
        self.wire = ros1_wire  # the three outputs written as ROS 1 bytes, published as they are (ros1_wire.wire)
        model = rospy.get_param("~model")
        self.jump_back_s = float(rospy.get_param("~jump_back_s", 1.0))
        self.skip_occluded = bool(rospy.get_param("~skip_occluded", False))
        self.report_every_s = float(rospy.get_param("~report_every_s", 10.0))
        self.agents_pub = None
        if bool(rospy.get_param("~publish_tracked_agents", False)):
            # imported only for the bridge: nothing else in the node uses them
            from cohan_msgs.msg import TrackedAgent, TrackedAgents, TrackedSegment
            self.agents_classes = dict(CLASSES, **{c._type: c for c in (TrackedAgents, TrackedAgent, TrackedSegment)})
            self.agents_pub = rospy.Publisher("tracked_agents", TrackedAgents, queue_size=1)
        self.predictor = online.Predictor.load(
            model, max_gap_s=float(rospy.get_param("~max_gap_s", 1.0)),
            stale_after_s=float(rospy.get_param("~stale_after_s", 2.0)),
            max_tracks=int(rospy.get_param("~max_tracks", 200)),
            history_margin_s=float(rospy.get_param("~history_margin_s", 1.0)))
        m = self.predictor.model
        rospy.loginfo("ctxjax: %s model %s, %g Hz, %d observed + %d predicted steps", m.kind, model, m.rate_hz,
                      m.t_obs, m.t_pred)
        self.recalibrator = None
        if bool(rospy.get_param("~recalibrate", False)):
            self.recalibrator = recalibrate.OnlineRecalibrator(m.t_pred, m.rate_hz)
            rospy.loginfo("ctxjax: ellipse markers recalibrated online from the tracks")
        self.pubs = {name: rospy.Publisher(OUTPUT_TOPICS[name], OUTPUT_CLASSES[name], queue_size=1)
                     for name in ros_messages.OUTPUTS}
        self.latencies = []
        self.last_report = time.time()
        # the model, rospy and the classes out of the garbage collector's full passes (ros_messages.settle_heap),
        # before the first tick
        frozen = ros_messages.settle_heap()
        rospy.loginfo("ctxjax: %d objects of the set-up heap frozen out of full garbage collections", frozen)
        # queue_size 1: when a tick is slower than the tracker, the oldest message is dropped (the
        # predictor takes any rate); the large buffer keeps rospy from truncating big TrackedPersons
        self.sub = rospy.Subscriber("tracked_persons", TrackedPersons, self.on_tracks, queue_size=1,
                                    buff_size=2 ** 24)

    def on_tracks(self, msg):
        tick = self.rm.process_tracked_persons(self.predictor, msg, self.jump_back_s, self.skip_occluded,
                                               writers=self.wire.WRITERS, recalibrator=self.recalibrator)
        if tick.reset:
            rospy.logwarn("ctxjax: stamp %.3f jumped back by more than %g s: predictor reset", tick.stamp,
                          self.jump_back_s)
        if tick.ignored:
            rospy.logwarn_throttle(5.0, "ctxjax: ignored a message with an out-of-order stamp %.3f (latest %.3f)"
                                   % (tick.stamp, self.predictor.latest_stamp))
            return
        t0 = time.perf_counter()
        if self.agents_pub is not None:  # before the paths, so that CoHAN knows their ids when they come
            agents = self.rm.tracked_persons_to_tracked_agents(msg, self.skip_occluded)
            self.agents_pub.publish(self.rm.to_ros_message(agents, "cohan_msgs/TrackedAgents", self.agents_classes))
        for name in self.rm.OUTPUTS:
            self.pubs[name].publish(self.wire.wire(OUTPUT_CLASSES[name], tick.outputs[name]))
        latency = tick.latency_s + time.perf_counter() - t0
        self.latencies.append(latency)
        n_cv = sum(1 for p in tick.predictions.values() if p.source != "model")
        rospy.logdebug("ctxjax: tick %.3f: %d tracks in, %d predicted (%d constant velocity), %.2f ms", tick.stamp,
                       tick.n_tracks, len(tick.predictions), n_cv, latency * 1e3)
        now = time.time()
        if now - self.last_report >= self.report_every_s:
            s = self.rm.latency_summary(self.latencies)
            rospy.loginfo("ctxjax: %d ticks in %.0f s, per-tick latency p50 %.2f ms, p95 %.2f ms, max %.2f ms; "
                          "%d tracks held", s["n"], now - self.last_report, s["p50_ms"], s["p95_ms"], s["max_ms"],
                          self.predictor.n_tracks)
            self.latencies = []
            self.last_report = now


def main():
    rospy.init_node("ctxjax_predictor")
    try:
        PredictorNode(*import_runtime())
    except (ImportError, KeyError, ValueError, IOError) as e:  # no runtime, no ~model, a bad model file
        rospy.logfatal("ctxjax: %s", e)
        sys.exit(1)
    rospy.spin()


if __name__ == "__main__":
    main()
