"""Trajectory metrics as pure functions returning (sum, count); divide once, on the host.

All take pred, fut (N, P, 2) in metres and fut_mask (N, P); masked steps never count.
  ADE      mean Euclidean error over every valid future step of every agent (pooled; equals the
           usual mean over agents of per-agent means when all steps are valid).
  FDE      mean error at the final horizon step, over agents whose final step is valid.
  miss     fraction of those agents whose final error exceeds the threshold [m].
  MaxDist  mean over agents (with >= 1 valid step) of the largest error over their valid steps.
  IoU      mean over valid steps of the intersection over union of two axis-aligned squares of
           side `box` [m] centred on the predicted and the true point: with |dx|, |dy| the offsets,
           I = max(0, box-|dx|) * max(0, box-|dy|), U = 2 box^2 - I (continuous geometry, no "+1").
  by_horizon  per-step error sums and counts (P,).
"""
from __future__ import annotations

import numpy as np


def errors(pred, fut):
    return np.linalg.norm(np.asarray(pred, np.float64) - np.asarray(fut, np.float64), axis=-1)  # (N, P)


def ade(pred, fut, mask):
    e = errors(pred, fut)
    return float(np.sum(np.where(mask, e, 0.0))), int(np.sum(mask))


def fde(pred, fut, mask):
    e = errors(pred, fut)[:, -1]
    final = np.asarray(mask)[:, -1]
    return float(np.sum(np.where(final, e, 0.0))), int(np.sum(final))


def miss_rate(pred, fut, mask, threshold):
    e = errors(pred, fut)[:, -1]
    final = np.asarray(mask)[:, -1]
    return float(np.sum(final & (e > threshold))), int(np.sum(final))


def max_dist(pred, fut, mask):
    e = np.where(mask, errors(pred, fut), -np.inf).max(axis=1)
    has = np.asarray(mask).any(axis=1)
    return float(np.sum(np.where(has, e, 0.0))), int(np.sum(has))


def iou(pred, fut, mask, box):
    d = np.abs(np.asarray(pred, np.float64) - np.asarray(fut, np.float64))
    inter = np.prod(np.maximum(0.0, box - d), axis=-1)
    union = 2.0 * box * box - inter
    return float(np.sum(np.where(mask, inter / union, 0.0))), int(np.sum(mask))


def by_horizon(pred, fut, mask):
    e = errors(pred, fut)
    return np.sum(np.where(mask, e, 0.0), axis=0), np.sum(mask, axis=0)


def context_confusion(pred_class, label, n_classes=3):
    """(n_classes, n_classes) counts, rows = label, columns = prediction; undefined labels (-1) skipped."""
    cm = np.zeros((n_classes, n_classes), np.int64)
    ok = np.asarray(label) >= 0
    np.add.at(cm, (np.asarray(label)[ok], np.asarray(pred_class)[ok]), 1)
    return cm


def trajectory_sums(pred, fut, mask, miss_threshold, box):
    """Every trajectory metric as (sum, count)."""
    return {
        "ADE": ade(pred, fut, mask),
        "FDE": fde(pred, fut, mask),
        "miss_rate": miss_rate(pred, fut, mask, miss_threshold),
        "MaxDist": max_dist(pred, fut, mask),
        "IoU": iou(pred, fut, mask, box),
    }


def finalize(sums: dict) -> dict:
    """Divide every (sum, count); a metric with count 0 is NaN (reported as such, never as 0)."""
    return {k: (s / c if c else float("nan")) for k, (s, c) in sums.items()}
