"""The models' names in every eval table and figure, their export kinds and colours: one set for eval/.

Two names stand for the last-step constant-velocity baseline (eval.baselines.constant_velocity): CV where it
is the only constant-velocity row (the main job's table, the benchmark, eval.horizons, the ablation), CV_LAST
where the mean-displacement one stands beside it (eval.report, eval.robustness).
"""
from __future__ import annotations

CV = "constant velocity"
CV_LAST = "constant velocity (last step)"
CV_MEAN = "constant velocity (mean)"
LS = "least-squares line"
KALMAN = "Kalman filter"
FREE = "context-free"
CTX = "context-based"
BEST_OF = ", best of "  # a mixture model's best-of-K row: "<model>, best of K" (benchmark, robustness)

NETWORKS = (CTX, FREE)  # the trained models, in the ablation's row order
KIND_NAMES = {"context": CTX, "free": FREE}  # model kind (config models, export/<kind>.npz) -> name
EXPORTS = {FREE: "free", CTX: "context"}  # name -> kind, in the order the report and horizons load them
REPORT_MODELS = (CV_LAST, CV_MEAN, LS, FREE, CTX)  # eval.report's rows
HORIZON_MODELS = (CV, FREE, CTX)  # eval.horizons' rows
COLORS = {CV: "tab:orange", CV_LAST: "tab:orange", CV_MEAN: "tab:olive", LS: "tab:purple", FREE: "tab:blue",
          CTX: "tab:red"}
