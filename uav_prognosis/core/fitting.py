"""Identify the battery model (eqs. 1-4) from a pulse-discharge or HPPC test.

Model, per cell, with the core's discretisation (zero-order hold of the previous
current, exact RC pair, as :class:`~uav_prognosis.core.battery.LiPoBattery` and the EKF)::

    s_k   = 1 - (Q_k - Q_full) / C            Q = charge drawn [Ah], discharge positive
    x_k   = a_k x_{k-1} + (1 - a_k) I_{k-1}     a_k = exp(-dt_k / tau), tau = R_d C_d
    V_k   = sum_j lambda_j s_k^j + lambda_ln s_k ln s_k - R_int I_k - R_d x_k

SoC is referenced to the most-charged point of the test (``Q_full``, e.g. the end
of the initial CC-CV charge of an HPPC test, or its start) and the capacity C is
the charge drawn from there to the end of the test, which must end at the
end-of-discharge voltage (an HPPC test does): inside the polynomial family a
different C only rescales the SoC axis, so C is measured, not fitted.

For a fixed time constant tau the voltage is linear in
``(lambda_0..lambda_m, lambda_ln, R_int, R_d)``, solved by bounded linear least
squares (``scipy.optimize.lsq_linear``, resistances >= 0); tau is found by a
bounded scalar search on log(tau) (``scipy.optimize.minimize_scalar``): a
variable-projection fit with no starting guess to get wrong.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .battery import SOC_LOG_FLOOR
from .params import BatteryParams, ParameterError


@dataclass
class FitResult:
    capacity_ah: float
    r_int_ohm: float
    r_d_ohm: float
    c_d_f: float
    tau_s: float
    lambdas: tuple
    lambda_ln: float
    rmse_v: float  # over the whole test
    max_abs_error_v: float
    rmse_from_full_v: float  # from the most-charged point on (the pulse part of an HPPC test)
    samples: int
    v_full_per_cell: float
    v_eod_per_cell: float
    monotone: bool
    order: int
    soc: np.ndarray = field(repr=False)
    v_model: np.ndarray = field(repr=False)
    warnings: list = field(default_factory=list)

    def battery_params(self, cells: int = 1) -> BatteryParams:
        """A pack of ``cells`` such cells in series (resistances x N, C_d / N, OCV per cell)."""
        return BatteryParams(cells=cells, capacity_ah=self.capacity_ah, soh=1.0,
                             r_int_ohm=self.r_int_ohm * cells, r_d_ohm=self.r_d_ohm * cells,
                             c_d_f=self.c_d_f / cells, ocv_lambdas=tuple(self.lambdas),
                             ocv_lambda_ln=self.lambda_ln, v_full_per_cell=self.v_full_per_cell,
                             v_eod_per_cell=self.v_eod_per_cell)


def charge_drawn_ah(t_s: np.ndarray, i_a: np.ndarray) -> np.ndarray:
    """Q_k = sum_{j<k} I_j dt_j / 3600 (zero-order hold of the previous current, as the core)."""
    q = np.zeros(len(t_s))
    q[1:] = np.cumsum(i_a[:-1] * np.diff(t_s)) / 3600.0
    return q


def rc_response(t_s: np.ndarray, i_a: np.ndarray, tau_s: float) -> np.ndarray:
    """x_k of the RC pair for R_d = 1 (so V_d = R_d x), exact for a held current."""
    a = np.exp(-np.diff(t_s) / tau_s).tolist()
    il = i_a.tolist()
    x = [0.0] * len(il)
    xk = 0.0
    for k in range(1, len(il)):
        ak = a[k - 1]
        xk = ak * xk + (1.0 - ak) * il[k - 1]
        x[k] = xk
    return np.asarray(x)


def ocv_basis(soc: np.ndarray, order: int) -> np.ndarray:
    s = np.clip(soc, 0.0, 1.0)
    return np.column_stack([np.vander(s, order + 1, increasing=True),
                            s * np.log(np.maximum(s, SOC_LOG_FLOOR))])


def _solve(basis, i_a, x, v):
    from scipy.optimize import lsq_linear
    A = np.column_stack([basis, -i_a, -x])
    n_ocv = basis.shape[1]
    lo = np.r_[np.full(n_ocv, -np.inf), 0.0, 1e-9]
    hi = np.full(n_ocv + 2, np.inf)
    # column scaling keeps the bounded solver well conditioned (amperes vs unit SoC powers)
    scale = np.maximum(np.sqrt(np.mean(A * A, axis=0)), 1e-12)
    res = lsq_linear(A / scale, v, bounds=(lo * scale, hi * scale), method="bvls", lsmr_tol="auto")
    theta = res.x / scale
    r = A @ theta - v
    return theta, r


def fit_ecm(t_s, v_cell, i_a, order: int = 6, tau_bounds_s=(1.0, 3000.0),
            capacity_ah: float | None = None, v_eod_per_cell: float | None = None) -> FitResult:
    """Fit the per-cell model to a test: times [s], cell voltage [V], discharge-positive current [A]."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v_cell, dtype=float)
    i = np.asarray(i_a, dtype=float)
    if not (len(t) == len(v) == len(i)) or len(t) < 4 * (order + 4):
        raise ParameterError(f"fit: need at least {4 * (order + 4)} samples of time, voltage and current "
                             f"(got {len(t)})")
    if not (1 <= order <= 10):
        raise ParameterError(f"fit order = {order} is out of range: allowed [1, 10]")
    if np.any(np.diff(t) <= 0) or not np.all(np.isfinite(t) & np.isfinite(v) & np.isfinite(i)):
        raise ParameterError("fit: times must increase and all values be finite")
    warnings = []
    q = charge_drawn_ah(t, i)
    k_full = int(np.argmin(q))
    q_range = float(q[-1] - q[k_full])
    if capacity_ah is None:
        if q_range <= 0:
            raise ParameterError("fit: the test draws no net charge after its most-charged point; "
                                 "a pulse-discharge test is needed")
        capacity_ah = q_range
    elif capacity_ah < q_range * 0.999:
        raise ParameterError(f"fit: capacity_ah = {capacity_ah:g} Ah is less than the {q_range:.3f} Ah "
                             f"drawn in the test")
    soc = 1.0 - (q - q[k_full]) / capacity_ah
    if np.max(soc) > 1.0 + 1e-9:
        n_over = int(np.count_nonzero(soc > 1.0 + 1e-9))
        warnings.append(f"{n_over} samples before the most-charged point lie above SoC 1 (clamped)")
    basis = ocv_basis(soc, order)
    big = np.abs(np.diff(i)) > 0.2 * max(1e-9, float(np.max(np.abs(i))))
    n_steps = int(np.count_nonzero(big))
    if n_steps < 2:
        raise ParameterError(f"fit: the current changes in only {n_steps} step(s): R_int cannot be told apart "
                             f"from the OCV; a pulse-discharge or HPPC test is needed")
    if n_steps < 4:
        warnings.append(f"only {n_steps} current steps in the test: R_d and C_d are poorly identified")
    from scipy.optimize import minimize_scalar

    def sse(log_tau):
        x = rc_response(t, i, math.exp(log_tau))
        _, r = _solve(basis, i, x, v)
        return float(r @ r)

    lo, hi = (math.log(b) for b in tau_bounds_s)
    grid = np.linspace(lo, hi, 12)  # coarse scan first: the SSE in tau can have more than one dip
    vals = [sse(g) for g in grid]
    j = int(np.argmin(vals))
    a, b = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
    opt = minimize_scalar(sse, bounds=(a, b), method="bounded", options={"xatol": 1e-4})
    tau = math.exp(float(opt.x))
    x = rc_response(t, i, tau)
    theta, r = _solve(basis, i, x, v)
    n_ocv = basis.shape[1]
    lam, lam_ln = theta[: order + 1], float(theta[order + 1])
    r_int, r_d = float(theta[n_ocv]), float(theta[n_ocv + 1])
    if math.log(tau) > hi - 1e-3 or math.log(tau) < lo + 1e-3:
        warnings.append(f"the RC time constant hit its bound ({tau:.1f} s)")
    g = np.linspace(SOC_LOG_FLOOR, 1.0, 4001)
    ocv_g = ocv_basis(g, order) @ theta[:n_ocv]
    monotone = bool(np.all(np.diff(ocv_g) > 0))
    if not monotone:
        warnings.append("the fitted OCV is not monotone in SoC; try a lower --order")
    v_model = v + r
    v_full = float(np.round(np.max(v[max(0, k_full - 5): k_full + 6]), 3))
    v_eod = v_eod_per_cell if v_eod_per_cell is not None else float(np.round(ocv_g[0] + 0.0005, 3))
    return FitResult(capacity_ah=float(capacity_ah), r_int_ohm=r_int, r_d_ohm=r_d, c_d_f=tau / r_d,
                     tau_s=tau, lambdas=tuple(float(c) for c in lam), lambda_ln=lam_ln,
                     rmse_v=float(np.sqrt(np.mean(r * r))), max_abs_error_v=float(np.max(np.abs(r))),
                     rmse_from_full_v=float(np.sqrt(np.mean(r[k_full:] ** 2))),
                     samples=len(t), v_full_per_cell=max(v_full, float(ocv_g[-1])), v_eod_per_cell=v_eod,
                     monotone=monotone, order=order, soc=soc, v_model=v_model, warnings=warnings)


def model_voltage(bp: BatteryParams, t_s, i_a, soc0: float = 1.0) -> np.ndarray:
    """Terminal voltage of the core's own Li-Po model under a current profile (to check a fit)."""
    from .battery import LiPoBattery
    bat = LiPoBattery(bp, soc0=soc0)
    t = np.asarray(t_s, dtype=float)
    i = np.asarray(i_a, dtype=float)
    out = np.empty(len(t))
    for k in range(len(t)):
        if k:
            bat.step(i[k - 1], t[k] - t[k - 1])
        out[k] = bat.terminal_voltage(i[k])
    return out
