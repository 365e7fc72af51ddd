"""Evaluation table: every model and the constant-velocity baseline on the same windows (written by eval.tables)."""
from __future__ import annotations

import numpy as np
import pandas as pd

from configs.schema import EvalConfig
from eval import metrics

TRAJ_COLUMNS = ("ADE", "FDE", "miss_rate", "MaxDist", "IoU")


def evaluate(arrays: dict, predictions: dict, cfg: EvalConfig) -> pd.DataFrame:
    """predictions: {name: (pred (N,P,2), logits (N,3) or None)} -> one row per model.

    Context accuracy is over windows with a defined label; NaN for models without a context head.
    """
    rows = []
    for name, (pred, logits) in predictions.items():
        sums = metrics.trajectory_sums(pred, arrays["fut_xy"], arrays["fut_mask"], cfg.miss_threshold_m, cfg.iou_box_m)
        row = {"model": name, **metrics.finalize(sums)}
        if logits is not None:
            ok = arrays["label"] >= 0
            row["ctx_acc"] = float(np.mean(np.argmax(logits[ok], -1) == arrays["label"][ok])) if ok.any() else float("nan")
        else:
            row["ctx_acc"] = float("nan")
        row["windows"] = int(arrays["label"].shape[0])
        rows.append(row)
    return pd.DataFrame(rows)


def confusion_table(rows_true, cols_pred, row_names, col_names, row_title: str, col_title: str) -> pd.DataFrame:
    cm = metrics.context_confusion(cols_pred, rows_true, len(row_names))
    return pd.DataFrame(cm, index=pd.Index([f"{row_title}={n}" for n in row_names]),
                        columns=[f"{col_title}={n}" for n in col_names])
