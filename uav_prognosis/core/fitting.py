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

A long test (more than :data:`FIT_CHUNK_ROWS` samples) is fitted in blocks of that many rows,
so the memory stays bounded (a 10-million-row log: the log's own three columns plus a few MB):
every derived column (charge drawn, SoC, OCV basis, RC response) is computed block by block
with its running state carried across blocks (the same numbers as over the whole log), and the
least-squares problem ``[A | v]`` is reduced block by block to its triangular factor R (an
incremental QR: ``||A theta - v||^2 = ||R_A theta - r_v||^2 + rho^2``), on which the bounded
solver runs.  The minimiser is the same; only the rounding differs (on the real HPPC test of
``../shared/data/nissan_leaf``, in blocks of 1,000 rows against the whole log at once: the
resistances and tau within 1e-11 relative, the OCV lambdas 2e-9 absolute; ``test/test_fit.py``
asserts 1e-8 and 1e-7).  A shorter test is fitted at once, as before.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .battery import SOC_LOG_FLOOR
from .params import BatteryParams, ParameterError

#: ``battery.capacity_rel_std`` of a capacity measured by the test: the charge drawn at the test's rate and
#: temperature, not the flight's (a few per cent), through the cycler's current sensor; it holds while the pack
#: is as tested (an aged pack: raise it, or let the health filter's logbook track the capacity)
MEASURED_CAPACITY_REL_STD = 0.03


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
    soc: np.ndarray | None = field(repr=False)  # None: fit_ecm(keep_series=False)
    v_model: np.ndarray | None = field(repr=False)
    warnings: list = field(default_factory=list)
    capacity_measured: bool = True  # the capacity is the charge the test drew (False: the one given)

    def battery_params(self, cells: int = 1) -> BatteryParams:
        """A pack of ``cells`` such cells in series (resistances x N, C_d / N, OCV per cell); a measured
        capacity with ``battery.capacity_rel_std`` = :data:`MEASURED_CAPACITY_REL_STD`."""
        extra = {"capacity_rel_std": MEASURED_CAPACITY_REL_STD} if self.capacity_measured else {}
        return BatteryParams(cells=cells, capacity_ah=self.capacity_ah, soh=1.0, **extra,
                             r_int_ohm=self.r_int_ohm * cells, r_d_ohm=self.r_d_ohm * cells,
                             c_d_f=self.c_d_f / cells, ocv_lambdas=tuple(self.lambdas),
                             ocv_lambda_ln=self.lambda_ln, v_full_per_cell=self.v_full_per_cell,
                             v_eod_per_cell=self.v_eod_per_cell)


#: a test longer than this is fitted block by block (module docstring); also the block length
FIT_CHUNK_ROWS = 1 << 16
#: rows per QR update: OpenBLAS threads the QR of taller blocks (from about 1,000 rows), 25x the CPU per row here
_QR_ROWS = 512


def charge_drawn_ah(t_s: np.ndarray, i_a: np.ndarray) -> np.ndarray:
    """Q_k = sum_{j<k} I_j dt_j / 3600 (zero-order hold of the previous current, as the core)."""
    q = np.zeros(len(t_s))
    q[1:] = np.cumsum(i_a[:-1] * np.diff(t_s)) / 3600.0
    return q


def _charge_blocks(t: np.ndarray, i: np.ndarray, chunk: int):
    """(k0, k1, Q[k0:k1]) of :func:`charge_drawn_ah` block by block: the sum so far is the first
    term of the next block's cumulative sum (the same sequential sum as over the whole log)."""
    n, acc = len(t), 0.0
    for k0 in range(0, n, chunk):
        k1 = min(k0 + chunk, n)
        k = max(k0, 1)
        c = np.zeros(k1 - k0 + 1)
        c[0] = acc
        c[1 + k - k0:] = i[k - 1:k1 - 1] * np.diff(t[k - 1:k1])
        c = np.cumsum(c)
        acc = float(c[-1])
        yield k0, k1, c[1:] / 3600.0


def _rc_blocks(t: np.ndarray, i: np.ndarray, tau_s: float, chunk: int):
    """x[k0:k1] of :func:`rc_response` block by block (the RC state carried across blocks)."""
    n, xk = len(t), 0.0
    for k0 in range(0, n, chunk):
        k1 = min(k0 + chunk, n)
        k = max(k0, 1)
        a = np.exp(-np.diff(t[k - 1:k1]) / tau_s).tolist()
        il = i[k - 1:k1 - 1].tolist()
        x = [0.0] * (k1 - k0)
        j0 = k - k0
        for j in range(len(a)):
            ak = a[j]
            xk = ak * xk + (1.0 - ak) * il[j]
            x[j0 + j] = xk
        yield np.asarray(x)


def rc_response(t_s: np.ndarray, i_a: np.ndarray, tau_s: float) -> np.ndarray:
    """x_k of the RC pair for R_d = 1 (so V_d = R_d x), exact for a held current."""
    t, i = np.asarray(t_s, dtype=float), np.asarray(i_a, dtype=float)
    return np.concatenate(list(_rc_blocks(t, i, tau_s, max(len(t), 1)))) if len(t) else np.zeros(0)


def ocv_basis(soc: np.ndarray, order: int) -> np.ndarray:
    s = np.clip(soc, 0.0, 1.0)
    return np.column_stack([np.vander(s, order + 1, increasing=True),
                            s * np.log(np.maximum(s, SOC_LOG_FLOOR))])


def _bounds(n_ocv: int):
    return np.r_[np.full(n_ocv, -np.inf), 0.0, 1e-9], np.full(n_ocv + 2, np.inf)


def _solve(basis, i_a, x, v):
    from scipy.optimize import lsq_linear
    A = np.column_stack([basis, -i_a, -x])
    lo, hi = _bounds(basis.shape[1])
    # column scaling keeps the bounded solver well conditioned (amperes vs unit SoC powers)
    scale = np.maximum(np.sqrt(np.mean(A * A, axis=0)), 1e-12)
    res = lsq_linear(A / scale, v, bounds=(lo * scale, hi * scale), method="bvls", lsmr_tol="auto")
    theta = res.x / scale
    r = A @ theta - v
    return theta, r


def _solve_reduced(R: np.ndarray, n: int, n_ocv: int) -> tuple[np.ndarray, float]:
    """The bounded least squares of :func:`_solve` from the triangular factor R of ``[A | v]``
    (``n`` rows): (theta, sum of squared residuals)."""
    from scipy.optimize import lsq_linear
    p = R.shape[1] - 1
    Ra, rv, rho = R[:p, :p], R[:p, p], R[p, p]
    lo, hi = _bounds(n_ocv)
    # the same column scaling: the column norms of A are those of R_A (Q is orthonormal)
    scale = np.maximum(np.sqrt(np.sum(Ra * Ra, axis=0) / n), 1e-12)
    res = lsq_linear(Ra / scale, rv, bounds=(lo * scale, hi * scale), method="bvls", lsmr_tol="auto")
    theta = res.x / scale
    e = Ra @ theta - rv
    return theta, float(e @ e + rho * rho)


def _blocks(t, i, soc_of, order: int, tau_s: float, chunk: int):
    """(k0, k1, SoC, basis, x) of every block: its SoC, the OCV basis there and the RC response."""
    rc = _rc_blocks(t, i, tau_s, chunk)
    for k0, k1, q in _charge_blocks(t, i, chunk):
        soc = soc_of(q)
        yield k0, k1, soc, ocv_basis(soc, order), next(rc)


def _check_blocks(t, v, i, chunk: int) -> tuple[bool, int]:
    """(times increase and every value is finite, number of large current steps) block by block."""
    ok, i_max = True, 0.0
    for k0 in range(0, len(t), chunk):
        k1 = min(k0 + chunk, len(t))
        tb, ib = t[k0:k1], i[k0:k1]
        ok = (ok and not np.any(np.diff(t[max(k0 - 1, 0):k1]) <= 0)
              and bool(np.all(np.isfinite(tb) & np.isfinite(v[k0:k1]) & np.isfinite(ib))))
        if ok:
            i_max = max(i_max, float(np.max(ib)), -float(np.min(ib)))
    if not ok:
        return False, 0
    thr = 0.2 * max(1e-9, i_max)
    return True, sum(int(np.count_nonzero(np.abs(np.diff(i[max(k0 - 1, 0):k0 + chunk])) > thr))
                     for k0 in range(0, len(t), chunk))


def fit_ecm(t_s, v_cell, i_a, order: int = 6, tau_bounds_s=(1.0, 3000.0),
            capacity_ah: float | None = None, v_eod_per_cell: float | None = None,
            chunk_rows: int = FIT_CHUNK_ROWS, keep_series: bool = True) -> FitResult:
    """Fit the per-cell model to a test: times [s], cell voltage [V], discharge-positive current [A].

    A test longer than ``chunk_rows`` is fitted block by block (module docstring); without
    ``keep_series`` the result's ``soc`` and ``v_model`` are None (no whole-log arrays kept)."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v_cell, dtype=float)
    i = np.asarray(i_a, dtype=float)
    n = len(t)
    if not (n == len(v) == len(i)) or n < 4 * (order + 4):
        raise ParameterError(f"fit: need at least {4 * (order + 4)} samples of time, voltage and current "
                             f"(got {n})")
    if not (1 <= order <= 10):
        raise ParameterError(f"fit order = {order} is out of range: allowed [1, 10]")
    chunk = max(int(chunk_rows), 4 * (order + 4))
    ok, n_steps = _check_blocks(t, v, i, chunk)
    if not ok:
        raise ParameterError("fit: times must increase and all values be finite")
    warnings = []
    measured = capacity_ah is None
    q_min, k_full, q_last = math.inf, 0, 0.0
    for k0, _, q in _charge_blocks(t, i, chunk):
        j = int(np.argmin(q))
        if q[j] < q_min:
            q_min, k_full = float(q[j]), k0 + j
        q_last = float(q[-1])
    q_range = float(q_last - q_min)
    if capacity_ah is None:
        if q_range <= 0:
            raise ParameterError("fit: the test draws no net charge after its most-charged point; "
                                 "a pulse-discharge test is needed")
        capacity_ah = q_range
    elif capacity_ah < q_range * 0.999:
        raise ParameterError(f"fit: capacity_ah = {capacity_ah:g} Ah is less than the {q_range:.3f} Ah "
                             f"drawn in the test")

    def soc_of(q):
        return 1.0 - (q - q_min) / capacity_ah

    n_over = sum(int(np.count_nonzero(soc_of(q) > 1.0 + 1e-9)) for _, _, q in _charge_blocks(t, i, chunk))
    if n_over:
        warnings.append(f"{n_over} samples before the most-charged point lie above SoC 1 (clamped)")
    if n_steps < 2:
        raise ParameterError(f"fit: the current changes in only {n_steps} step(s): R_int cannot be told apart "
                             f"from the OCV; a pulse-discharge or HPPC test is needed")
    if n_steps < 4:
        warnings.append(f"only {n_steps} current steps in the test: R_d and C_d are poorly identified")
    from scipy.optimize import minimize_scalar
    n_ocv = order + 2
    if n <= chunk:  # the whole test at once
        soc = soc_of(charge_drawn_ah(t, i))
        basis = ocv_basis(soc, order)

        def solve(tau_s):
            theta, r = _solve(basis, i, rc_response(t, i, tau_s), v)
            return theta, float(r @ r)
    else:
        def solve(tau_s):  # [A | v] reduced block by block to its R factor (incremental QR)
            R = np.zeros((0, n_ocv + 3))
            for k0, k1, _, basis_b, x_b in _blocks(t, i, soc_of, order, tau_s, chunk):
                A = np.column_stack([basis_b, -i[k0:k1], -x_b, v[k0:k1]])
                for j in range(0, len(A), _QR_ROWS):
                    R = np.linalg.qr(np.concatenate((R, A[j:j + _QR_ROWS])), mode="r")
            return _solve_reduced(R, n, n_ocv)

    def sse(log_tau):
        return solve(math.exp(log_tau))[1]

    lo, hi = (math.log(b) for b in tau_bounds_s)
    grid = np.linspace(lo, hi, 12)  # coarse scan first: the SSE in tau can have more than one dip
    vals = [sse(g) for g in grid]
    j = int(np.argmin(vals))
    a, b = grid[max(j - 1, 0)], grid[min(j + 1, len(grid) - 1)]
    opt = minimize_scalar(sse, bounds=(a, b), method="bounded", options={"xatol": 1e-4})
    tau = math.exp(float(opt.x))
    theta, _ = solve(tau)
    lam, lam_ln = theta[: order + 1], float(theta[order + 1])
    r_int, r_d = float(theta[n_ocv]), float(theta[n_ocv + 1])
    if math.log(tau) > hi - 1e-3 or math.log(tau) < lo + 1e-3:
        warnings.append(f"the RC time constant hit its bound ({tau:.1f} s)")
    g = np.linspace(SOC_LOG_FLOOR, 1.0, 4001)
    ocv_g = ocv_basis(g, order) @ theta[:n_ocv]
    monotone = bool(np.all(np.diff(ocv_g) > 0))
    if not monotone:
        warnings.append("the fitted OCV is not monotone in SoC; try a lower --order")
    # the residuals block by block (their sums; the whole series only if asked for)
    soc_all = np.empty(n) if keep_series else None
    v_model = np.empty(n) if keep_series else None
    ss, ss_full, r_max = 0.0, 0.0, 0.0
    for k0, k1, soc_b, basis_b, x_b in _blocks(t, i, soc_of, order, tau, chunk):
        r = np.column_stack([basis_b, -i[k0:k1], -x_b]) @ theta - v[k0:k1]
        ss += float(r @ r)
        rf = r[max(k_full - k0, 0):]
        ss_full += float(rf @ rf)
        r_max = max(r_max, float(np.max(np.abs(r))))
        if keep_series:
            soc_all[k0:k1] = soc_b
            v_model[k0:k1] = v[k0:k1] + r
    v_full = float(np.round(np.max(v[max(0, k_full - 5): k_full + 6]), 3))
    v_eod = v_eod_per_cell if v_eod_per_cell is not None else float(np.round(ocv_g[0] + 0.0005, 3))
    return FitResult(capacity_ah=float(capacity_ah), r_int_ohm=r_int, r_d_ohm=r_d, c_d_f=tau / r_d,
                     tau_s=tau, lambdas=tuple(float(c) for c in lam), lambda_ln=lam_ln,
                     rmse_v=math.sqrt(ss / n), max_abs_error_v=r_max,
                     rmse_from_full_v=math.sqrt(ss_full / (n - k_full)),
                     samples=n, v_full_per_cell=max(v_full, float(ocv_g[-1])), v_eod_per_cell=v_eod,
                     monotone=monotone, order=order, soc=soc_all, v_model=v_model, warnings=warnings,
                     capacity_measured=measured)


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
