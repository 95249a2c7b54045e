"""Bounds (5 % and 95 %) on the WLS polynomial's FE and RMT.

A WLS prediction (eqs. 12-13) is uncertain for three reasons, each mapped to time
through the slope of the fitted polynomial where it crosses the SVT's SoC:

* the state: the estimated SoC now may be off by its standard deviation
  (``soc_var`` of the EKF); the whole fitted curve with it;
* the fit: the polynomial's coefficients have a covariance
  ``sigma^2 M^-1`` (M the weighted normal matrix of eq. 13, sigma^2 the weighted mean
  squared residual).  The SoC estimates are strongly correlated in time (the EKF
  output at 100 Hz is one slow curve, not independent samples), so the sample count
  is replaced by an effective one, ``n_eff = span / corr_s``.  Extrapolated far
  ahead this term grows like t^m, as it should: an early 2nd-order fit is wild;
* the load: the future mean power differs from the past one; the relative spread
  of the recent load (:meth:`LoadTracker.stats`) times the RMT;
* the model form: a polynomial extrapolates the past SoC trend, but at constant power
  the current rises as the pack sags towards the SVT (by OCV_now / OCV_svt); a straight
  line misses about half of that rise over the RMT, order m >= 2 part of it (/ m);
* the capacity, when the estimator learns it in flight (ekf_health): its relative std times
  the RMT (the fitted SoCs were counted against a capacity it has since revised).

The terms are combined in quadrature and scaled by ``z`` = 1.645 (5 % and 95 % of a
normal).  ``uav-prognosis evaluate`` measures how often the bounds hold the truth.
"""
from __future__ import annotations

import math

import numpy as np

from .predictor_base import Z90  # noqa: F401  (one Z90 for every predictor's bounds)

#: correlation time of the SoC-estimate residuals about the fitted polynomial [s]
WLS_CORR_S = 120.0
#: correlation time given to the load spread for the WLS bounds [s]: longer than the
#: model predictor's (LoadTracker.corr_s, 60 s), because a polynomial of the past SoC also
#: carries the past load's phase (a fit ending in a slow segment predicts slow)
WLS_LOAD_CORR_S = 240.0


def wls_sigma_parts(prognoser, alpha: np.ndarray, fe_s: float, t_a: float, soc_var: float = 0.0,
                    load=None, corr_s: float = WLS_CORR_S, ocv=None, soc_now: float | None = None) -> dict | None:
    """Standard deviations [s] of the FE from the state, the fit and the load (None if flat)."""
    poly = prognoser.poly
    T_SCALE = poly.T_SCALE  # the polynomial's time scale (read off it: no import of core.prognosis)
    m = poly.order
    tau = fe_s / T_SCALE
    # slope of the polynomial at the crossing [SoC per s]
    d = sum(j * alpha[j] * tau ** (j - 1) for j in range(1, m + 1)) / T_SCALE
    if not (d < 0.0):
        return None
    M, _B = poly.normal_matrix()
    sse = max(poly.sse(alpha), 0.0)
    sw = float(M[0, 0])
    sigma2 = sse / sw if sw > 0 else 0.0  # weighted mean squared residual
    span = max(t_a - prognoser.p.initial_delay_s, 1.0)
    n_eff = max(span / corr_s, 1.0)
    # Cov(alpha) = sigma^2 (X'WX)^-1 with X'WX rescaled from n samples to n_eff
    try:
        Minv = np.linalg.inv(M / sw * n_eff)
    except np.linalg.LinAlgError:
        return None
    phi = np.array([tau ** j for j in range(m + 1)])
    var_eta = float(phi @ Minv @ phi) * sigma2
    parts = {
        "state": math.sqrt(max(soc_var, 0.0)) / -d,
        "fit": math.sqrt(max(var_eta, 0.0)) / -d,
        "load": 0.0,
    }
    rmt = max(fe_s - t_a, 0.0)
    if load is not None:
        _mu, rel = load.stats(rmt, corr_s=WLS_LOAD_CORR_S)
        if math.isfinite(rel):
            parts["load"] = rel * rmt
    parts["form"] = 0.0
    if ocv is not None and soc_now is not None:
        # model form: at constant power the current rises as the OCV falls towards the SVT
        # (by E_now / E_svt); a polynomial extrapolating the past trend misses about half of
        # that rise over the RMT; order m >= 2 follows part of the curvature
        e_now, e_svt = ocv.voltage(soc_now), ocv.voltage(prognoser.soc_svt)
        if e_svt > 0:
            parts["form"] = 0.5 * max(e_now / e_svt - 1.0, 0.0) * rmt / m
    return parts


def attach_wls_bounds(prognoser, pred, ctx, z: float = Z90) -> None:
    """Add fe_lo_s, fe_hi_s, rmt_lo_s, rmt_hi_s to an accepted WLS prediction (in ``pred.extra``).

    ``ctx`` is the :class:`~.predictor_base.PredictContext` (SoC variance, load, OCV, model state).
    """
    alpha = pred.extra.get("_alpha")
    if not pred.accepted or pred.fe_s is None or alpha is None:
        return
    parts = wls_sigma_parts(prognoser, alpha, pred.fe_s, pred.t_s, ctx.soc_var, ctx.load,
                            ocv=ctx.ocv, soc_now=pred.soc)
    if parts is None:
        return
    # capacity: an estimator still learning it (ekf_health) fed the fit SoCs counted against a
    # capacity it has since revised; the discharge rate the polynomial extrapolates is uncertain
    # by the capacity's relative std
    ms = ctx.model_state
    if ms is not None and ms.capacity_estimated:
        var_k = float(ms.cov[2, 2])
        if ms.kappa and var_k > 0:
            parts["capacity"] = math.sqrt(var_k) / ms.kappa * max(pred.fe_s - pred.t_s, 0.0)
    pred.extra["_sigma_parts"] = parts
    sigma = math.sqrt(sum(v * v for v in parts.values()))
    lo = max(pred.t_s, pred.fe_s - z * sigma)
    hi = pred.fe_s + z * sigma
    pred.extra.update(fe_lo_s=lo, fe_hi_s=hi, rmt_lo_s=lo - pred.t_s, rmt_hi_s=hi - pred.t_s)


def coverage(predictions, true_fe_s: float, t_from_s: float = 0.0) -> tuple[float, int]:
    """Share of predictions (dicts or Prediction) made at or after t_from whose [fe_lo, fe_hi] holds the truth.

    Predictions without bounds count as misses (a missing bound is no bound at all).
    Returns (share, count); share is NaN when there are none.
    """
    hits = n = 0
    for p in predictions:
        d = p if isinstance(p, dict) else {**p.extra, "t_s": p.t_s, "fe_s": p.fe_s}
        if d["t_s"] < t_from_s or d.get("fe_s") is None:
            continue
        n += 1
        lo, hi = d.get("fe_lo_s"), d.get("fe_hi_s")
        if lo is not None and hi is not None and lo <= true_fe_s <= hi:
            hits += 1
    return (hits / n if n else math.nan), n
