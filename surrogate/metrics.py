"""Relative-error statistics per indicator, component and distance."""

from __future__ import annotations

import numpy as np

from surrogate import domain

#: The accuracy target (DESIGN.md section 7), per cell (indicator, component, distance):
#: median and 95th percentile of the relative error over unseen scenarios
TARGET_MEDIAN = 0.015
TARGET_P95 = 0.05


def relative_error(y_true: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
    """|pred / true - 1| elementwise, for indicators in linear units (m/s)."""
    return np.abs(np.asarray(y_pred) / np.asarray(y_true) - 1.0)


def error_summary(y_true: np.ndarray, y_pred: np.ndarray) -> dict:
    """Median and 95th percentile of the relative error over scenarios, per output column
    (n, 184) -> {"median": {col: x}, "p95": {col: x}, "worst_median", "worst_p95",
    "n_scenarios"}."""
    err = relative_error(y_true, y_pred)
    med = np.median(err, axis=0)
    p95 = np.quantile(err, 0.95, axis=0)
    cols = domain.OUTPUT_COLUMNS
    return {
        "n_scenarios": int(err.shape[0]),
        "median": {c: float(x) for c, x in zip(cols, med, strict=True)},
        "p95": {c: float(x) for c, x in zip(cols, p95, strict=True)},
        "worst_median": float(med.max()),
        "worst_p95": float(p95.max()),
        "overall_median": float(np.median(err)),
    }


def conformal_factor(abs_log_err: np.ndarray, spread: np.ndarray, level: float) -> np.ndarray:
    """Split-conformal scale of the ensemble spread, per output column: the
    ceil((n + 1) level)-th smallest of |ln(pred / true)| / spread over n calibration
    scenarios (n, k) -> (k,). On new scenarios exchangeable with them, value x
    exp(+-factor x spread) then holds the truth with probability >= ``level``; ``inf`` where
    n is too small for that level (n + 1 < 1 / (1 - level))."""
    if not 0.0 < level < 1.0:
        raise ValueError(f"level = {level!r} must be in (0, 1)")
    ratio = np.asarray(abs_log_err, dtype=float) / np.maximum(np.asarray(spread, dtype=float),
                                                               1e-12)
    n = ratio.shape[0]
    k = int(np.ceil((n + 1) * level))
    if k > n:
        return np.full(ratio.shape[1], np.inf)
    return np.sort(ratio, axis=0)[k - 1]


def interval_coverage(abs_log_err: np.ndarray, half_width: np.ndarray) -> np.ndarray:
    """Fraction of scenarios, per output column, whose |ln(pred / true)| is within the
    interval's ln half-width (n, k) -> (k,)."""
    return np.mean(np.asarray(abs_log_err) <= np.asarray(half_width), axis=0)


def interval_summary(y_true: np.ndarray, y_pred: np.ndarray,
                     half_width_ln: np.ndarray | None) -> dict | None:
    """How often value x exp(+-half_width_ln) holds the true values (m/s): ``coverage``
    over all cells, ``worst_coverage`` (lowest over the columns) and ``median_factor``
    (median of exp(half-width): the interval is value x/ that); None without an interval
    (``half_width_ln`` None: an uncalibrated checkpoint)."""
    if half_width_ln is None:
        return None
    cov = interval_coverage(np.abs(np.log(np.asarray(y_pred) / np.asarray(y_true))),
                            half_width_ln)
    return {"coverage": float(cov.mean()), "worst_coverage": float(cov.min()),
            "median_factor": float(np.exp(np.median(half_width_ln)))}
