<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<!-- format 3: the condition attribute (python3-numpy below) does not exist in format 2, whose parser
     (catkin_pkg, also Noetic's) refuses the file -->
<package format="3">
  <name>ctxjax_ros</name>
  <version>0.1.0</version>
  <description>
    ctxjax people-motion prediction on the robot: subscribes to SPENCER TrackedPersons, predicts every
    person's next seconds with the exported ctxjax model (numpy only) and publishes PredictedTrajectories,
    cohan_msgs/AgentPathArray for the CoHAN planner and RViz markers; optionally cohan_msgs/TrackedAgents
    from the same tracks, so that CoHAN accepts the predicted paths.
  </description>
  <maintainer email="ctxjax@example.com">ctxjax</maintainer>
  <license>MIT</license>

  <buildtool_depend>catkin</buildtool_depend>

  <build_depend>message_generation</build_depend>
  <build_export_depend>message_runtime</build_export_depend>
  <depend>std_msgs</depend>       <!-- the .msg files use them: build, export and run -->
  <depend>geometry_msgs</depend>

  <exec_depend>message_runtime</exec_depend>
  <exec_depend>rospy</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>spencer_tracking_msgs</exec_depend>
  <exec_depend>cohan_msgs</exec_depend>
  <exec_depend condition="$ROS_PYTHON_VERSION == 3">python3-numpy</exec_depend>
</package>
