<?xml version="1.0"?>
<!-- ctxjax people-motion prediction: SPENCER TrackedPersons in; PredictedTrajectories, CoHAN AgentPathArray and
     RViz markers out (and, with publish_tracked_agents, CoHAN TrackedAgents), all in the tracker's frame at the
     tracker's stamps.
     roslaunch ctxjax_ros predictor.launch model:=/path/to/context.npz [publish_tracked_agents:=true] -->
<launch>
  <arg name="model" doc="exported ctxjax model file (.npz), e.g. runs/robot/export/context.npz"/>
  <arg name="input_topic" default="/spencer/perception/tracked_persons" doc="spencer_tracking_msgs/TrackedPersons"/>
  <arg name="trajectories_topic" default="/ctxjax/predicted_trajectories" doc="ctxjax_ros/PredictedTrajectories"/>
  <!-- CoHAN 2.0 reads cohan_msgs/AgentPathArray on the private topic external_agent_paths of its agent_path_predict
       node (its ~external_paths_sub_topic parameter), and uses them only when its behaviour tree sets
       predict_type="external" and only for ids that are track_ids on its /tracked_agents -->
  <arg name="agent_paths_topic" default="/agent_path_predict/external_agent_paths" doc="cohan_msgs/AgentPathArray"/>
  <arg name="markers_topic" default="/ctxjax/markers" doc="visualization_msgs/MarkerArray"/>
  <arg name="max_gap_s" default="1.0" doc="longest gap interpolated within a track [s]"/>
  <arg name="stale_after_s" default="2.0" doc="a track unseen for this long is dropped [s]"/>
  <arg name="max_tracks" default="200" doc="most tracks held at once"/>
  <arg name="history_margin_s" default="1.0" doc="history kept beyond one observation window [s]"/>
  <arg name="jump_back_s" default="1.0" doc="reset when a stamp is this much older than the latest (bag loop) [s]"/>
  <arg name="skip_occluded" default="false" doc="ignore tracks the tracker flags is_occluded"/>
  <arg name="report_every_s" default="10.0" doc="period of the latency summary in the log [s]"/>
  <arg name="recalibrate" default="false" doc="mixture models: draw the ellipses at the level learnt online to hold 90 %"/>
  <!-- the SPENCER -> CoHAN bridge: off unless nothing else publishes CoHAN's /tracked_agents -->
  <arg name="publish_tracked_agents" default="false" doc="publish the SPENCER tracks as cohan_msgs/TrackedAgents"/>
  <arg name="tracked_agents_topic" default="/tracked_agents" doc="cohan_msgs/TrackedAgents (publish_tracked_agents)"/>

  <node pkg="ctxjax_ros" type="ctxjax_node.py" name="ctxjax_predictor" output="screen" required="true">
    <!-- the numpy runtime files copied into the package's src folder (README.md) -->
    <env name="PYTHONPATH" value="$(find ctxjax_ros)/src:$(optenv PYTHONPATH)"/>
    <param name="model" type="str" value="$(arg model)"/>
    <param name="max_gap_s" type="double" value="$(arg max_gap_s)"/>
    <param name="stale_after_s" type="double" value="$(arg stale_after_s)"/>
    <param name="max_tracks" type="int" value="$(arg max_tracks)"/>
    <param name="history_margin_s" type="double" value="$(arg history_margin_s)"/>
    <param name="jump_back_s" type="double" value="$(arg jump_back_s)"/>
    <param name="skip_occluded" type="bool" value="$(arg skip_occluded)"/>
    <param name="report_every_s" type="double" value="$(arg report_every_s)"/>
    <param name="publish_tracked_agents" type="bool" value="$(arg publish_tracked_agents)"/>
    <param name="recalibrate" type="bool" value="$(arg recalibrate)"/>
    <remap from="tracked_persons" to="$(arg input_topic)"/>
    <remap from="predicted_trajectories" to="$(arg trajectories_topic)"/>
    <remap from="external_agent_paths" to="$(arg agent_paths_topic)"/>
    <remap from="markers" to="$(arg markers_topic)"/>
    <remap from="tracked_agents" to="$(arg tracked_agents_topic)"/>
  </node>
</launch>
