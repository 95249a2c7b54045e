"""Accuracy metrics of estimates and predictions."""
from __future__ import annotations

import numpy as np


def rmse(estimate, truth) -> float:
    """Root-mean-square error over the samples where both are finite."""
    e = np.asarray(estimate, dtype=float) - np.asarray(truth, dtype=float)
    e = e[np.isfinite(e)]
    return float(np.sqrt(np.mean(e * e))) if e.size else float("nan")


def relative_error(predicted, true) -> float:
    return (predicted - true) / true
