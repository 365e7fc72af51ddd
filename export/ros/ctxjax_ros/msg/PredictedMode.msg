# One mode of a person's predicted mixture (ctxjax_ros/PredictedTrajectory.modes).
geometry_msgs/PoseArray trajectory   # the mode's mean: header and poses as PredictedTrajectory.trajectory
float64 probability                  # the mode's probability (mixture weight); over a trajectory's modes they sum to 1
float64[] covariance                 # [m^2] 4 numbers per pose, row-major xx, xy, yx, yy: as PredictedTrajectory.covariance
