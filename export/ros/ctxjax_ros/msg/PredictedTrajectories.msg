# The predictions for the people of one tracker message (ctxjax, the thesis's PredictedTrajectories).
PredictedTrajectory[] pred_trajs
