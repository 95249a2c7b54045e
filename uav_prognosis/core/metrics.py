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


def gauge_step_times(t_s, gauge, step_pct: int = 5) -> dict[int, float]:
    """{percent: first time the gauge (fraction 0..1) is at or below it} for the multiples of
    ``step_pct`` from the first gauge reading down to the lowest (a DJI-style ``first_at_or_below``)."""
    t = np.asarray(t_s, dtype=float)
    g = np.asarray(gauge, dtype=float)
    ok = np.isfinite(g) & np.isfinite(t)
    first = int(np.argmax(ok)) if ok.size else 0
    if not ok.size or not ok[first]:
        return {}
    # one array of the log's length: the percent, rounded, +inf where unknown, as its running minimum;
    # the first time at or below p is where that minimum first is (a log of 10M rows: 80 MB, not 400)
    pct = np.multiply(g, 100.0)
    np.round(pct, 6, out=pct)
    pct[~ok] = np.inf
    del ok
    top = int(np.floor(pct[first] / step_pct)) * step_pct
    np.minimum.accumulate(pct, out=pct)
    low = -pct  # non-decreasing: searchsorted finds the first index at or below p
    del pct
    out = {}
    for p in range(top, -1, -step_pct):
        k = int(np.searchsorted(low, -p, side="left"))
        if k >= low.size:
            break
        out[p] = float(t[k])
    return out


def soc_vs_gauge_steps(t_s, soc, steps: dict[int, float]) -> dict[int, float | None]:
    """Estimate minus gauge at each gauge step time ({percent: error}, None before the first estimate)."""
    t = np.asarray(t_s, dtype=float)
    s = np.asarray(soc, dtype=float)
    ok = np.isfinite(t) & np.isfinite(s)
    if not ok.all():  # (without unknowns, as a log's usually is, no copies of its length)
        t, s = t[ok], s[ok]
    del ok
    out = {}
    for p, ts in steps.items():
        k = int(np.searchsorted(t, ts, side="right")) - 1
        out[p] = None if k < 0 else float(s[k] - p / 100.0)
    return out


# -- prognostics metrics (Saxena, Celaya, Saha, Saha, Goebel: "Metrics for offline evaluation of
# prognostic performance", Int. J. of PHM 1(1), 2010) ------------------------------------------
#
# A run gives predictions (t_i, FE_i) of one event with a known true time ``t_eol`` (here: the
# truth reaching the SVT).  RUL at t_i is FE_i - t_i, the true RUL r*_i = t_eol - t_i.
# Predictions without an FE (R^2 gate, no crossing) are misses: they never count as accurate.

def _series(predictions, t_eol: float):
    """Sorted (t, fe) pairs before the end of life; fe is None for a miss."""
    out = []
    for p in predictions:
        d = p if isinstance(p, dict) else {"t_s": p.t_s, "fe_s": p.fe_s}
        if d["t_s"] < t_eol:
            out.append((float(d["t_s"]), None if d.get("fe_s") is None else float(d["fe_s"])))
    out.sort(key=lambda x: x[0])
    return out


def prognostic_horizon(predictions, t_eol: float, alpha: float = 0.05) -> float:
    """PH = t_eol - t_i, t_i the first prediction time from which on every prediction lies within
    t_eol +- alpha * t_eol (Saxena et al. sec. 6.1: alpha-bounds around the true EoL).  0 if none."""
    s = _series(predictions, t_eol)
    t_first = None
    for t, fe in s:
        ok = fe is not None and abs(fe - t_eol) <= alpha * t_eol
        if ok and t_first is None:
            t_first = t
        elif not ok:
            t_first = None
    return 0.0 if t_first is None else t_eol - t_first


def _at_lambda(predictions, t_eol: float, lam: float, t0: float):
    """The last prediction made at or before t_lambda = t0 + lam (t_eol - t0)."""
    t_lam = t0 + lam * (t_eol - t0)
    best = None
    for t, fe in _series(predictions, t_eol):
        if t <= t_lam + 1e-9:
            best = (t, fe)
    return best


def alpha_lambda(predictions, t_eol: float, alpha: float = 0.2, lam: float = 0.5, t0: float = 0.0) -> bool:
    """alpha-lambda accuracy (sec. 6.2): at t_lambda the predicted RUL lies within (1 +- alpha) r*."""
    p = _at_lambda(predictions, t_eol, lam, t0)
    if p is None or p[1] is None:
        return False
    t, fe = p
    r_true = t_eol - t
    return abs((fe - t) - r_true) <= alpha * r_true


def relative_accuracy(predictions, t_eol: float, lam: float = 0.5, t0: float = 0.0) -> float:
    """RA at t_lambda (sec. 6.3): 1 - |r* - r| / r*; NaN if there is no prediction with an FE."""
    p = _at_lambda(predictions, t_eol, lam, t0)
    if p is None or p[1] is None:
        return float("nan")
    t, fe = p
    r_true = t_eol - t
    return 1.0 - abs(r_true - (fe - t)) / r_true


def cumulative_relative_accuracy(predictions, t_eol: float) -> float:
    """CRA (sec. 6.4): RA averaged over all predictions before the EoL (equal weights; misses
    count as RA = 0)."""
    ras = []
    for t, fe in _series(predictions, t_eol):
        r_true = t_eol - t
        ras.append(0.0 if fe is None else 1.0 - abs(r_true - (fe - t)) / r_true)
    return float(np.mean(ras)) if ras else float("nan")


def convergence(predictions, t_eol: float, t_p: float | None = None) -> float:
    """Convergence (sec. 6.5): distance [s] from (t_p, 0) to the centroid of the area under the
    absolute FE error curve |FE_i - t_eol| (seconds against seconds); smaller converges sooner.
    Misses are left out."""
    s = [(t, abs(fe - t_eol)) for t, fe in _series(predictions, t_eol) if fe is not None]
    if len(s) < 2:
        return float("nan")
    t = np.array([x[0] for x in s] + [t_eol])
    m = np.array([x[1] for x in s])
    dt = np.diff(t)
    area = float(np.sum(dt * m))
    if area <= 0:
        return 0.0
    xc = float(np.sum((t[1:] ** 2 - t[:-1] ** 2) * m)) / (2.0 * area)
    yc = float(np.sum(dt * m * m)) / (2.0 * area)
    t_p = t[0] if t_p is None else t_p
    return float(np.hypot(xc - t_p, yc))
