cmake_minimum_required(VERSION 3.0.2)
project(ctxjax_ros)

find_package(catkin REQUIRED COMPONENTS
  message_generation
  std_msgs
  geometry_msgs
)

add_message_files(
  DIRECTORY msg
  FILES
  PredictedMode.msg
  PredictedTrajectory.msg
  PredictedTrajectories.msg
)

generate_messages(
  DEPENDENCIES
  std_msgs
  geometry_msgs
)

catkin_package(
  CATKIN_DEPENDS message_runtime rospy std_msgs geometry_msgs nav_msgs visualization_msgs spencer_tracking_msgs cohan_msgs
)

catkin_install_python(PROGRAMS scripts/ctxjax_node.py
  DESTINATION ${CATKIN_PACKAGE_BIN_DESTINATION}
)

# the numpy runtime (the files of the project's export/robot/ copied into src/), importable by the node
install(DIRECTORY src/
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION}/src
  FILES_MATCHING PATTERN "*.py"
)
install(DIRECTORY launch
  DESTINATION ${CATKIN_PACKAGE_SHARE_DESTINATION}
)
