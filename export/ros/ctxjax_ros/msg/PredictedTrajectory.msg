# One person's predicted trajectory (ctxjax, the thesis's PredictedTrajectory).
uint64 track_id                      # spencer_tracking_msgs/TrackedPerson track_id
geometry_msgs/PoseArray trajectory   # header: the tracker's frame and stamp; poses at stamp + k / rate, k = 1..T_pred,
                                     # z = 0, orientation along the direction of motion; for a mixture model the
                                     # most likely mode's mean (what CoHAN gets)
string context                       # scene context: chaotic, mixed or structured; "" for a context-free model
                                     # or a constant-velocity fallback (too short a history)
# A mixture model (several modes, each a Gaussian per predicted step); a single-trajectory model and a
# constant-velocity fallback give probability 0 and empty covariance and modes (no uncertainty given).
float64 probability                  # the most likely mode's probability, in (0, 1] (at least 1 / number of modes)
float64[] covariance                 # [m^2] 4 numbers per pose of trajectory: the 2x2 covariance of its (x, y) in the
                                     # header's frame, row-major: xx, xy, yx, yy (xy = yx), pose after pose
                                     # (4 * T_pred numbers). All four, as geometry_msgs' covariances are (full
                                     # row-major matrices): reshaped to (T_pred, 2, 2) with no packing rule to know.
PredictedMode[] modes                # every mode, in the model's order (the most likely one included: trajectory,
                                     # probability and covariance repeat it); probabilities sum to 1
