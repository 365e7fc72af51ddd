# One person's predicted trajectory (ctxjax, the thesis's PredictedTrajectory).
uint64 track_id                      # spencer_tracking_msgs/TrackedPerson track_id
geometry_msgs/PoseArray trajectory   # header: the tracker's frame and stamp; poses at stamp + k / rate, k = 1..T_pred,
                                     # z = 0, orientation along the direction of motion
string context                       # scene context: chaotic, mixed or structured; "" for a context-free model
                                     # or a constant-velocity fallback (too short a history)
