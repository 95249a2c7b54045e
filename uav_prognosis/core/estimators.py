"""SoC estimators: Coulomb counting (eq. 1) and the EKF of eq. 14 / Algorithm 1.

Both take samples ``(t_s, v_batt_v, i_draw_a)``: time in float seconds (from the
message header stamps), terminal voltage in volts, discharge-positive current in
amperes.  The sample time comes from the data, so irregular and low-rate input
works; the state is propagated with the current of the previous sample held over
the interval (zero-order hold, ``x_k^- = f(x_{k-1}, u_{k-1})`` in Algorithm 1).

The RC pair is discretised exactly (``a = exp(-Ts / (R_d C_d))``); forward Euler
as in eq. 14 is its first-order expansion and is unstable for Ts > 2 R_d C_d,
which a 1 Hz log with a gap would hit.

Unusable samples are skipped and counted in :attr:`skipped`, never folded into the
estimate: non-finite or non-positive voltage, non-finite current or time, time not
increasing, a voltage or current outside the pack's plausibility limits
(:class:`~uav_prognosis.core.robust.Plausibility`: volts per cell, C-rate), and a sample
whose innovation fails the chi-square gate (``estimator.gate_chi2``).  Failures of the
gate that last ``estimator.gate_reset_s`` mean the model, not the sample, is wrong (a
pack swap, a sustained sag): the filter is widened (its covariance inflated so the
innovation fits) and the sample folded in; :attr:`notices` says so.  A gap longer than
``estimator.max_dt_s`` is integrated but counted; clock jumps are the time base's
(:class:`~uav_prognosis.core.robust.StampGate`): re-anchored, never integrated.
"""
from __future__ import annotations

import math

from .estimator_base import Estimate, EstimatorBase, ModelState, configured_model_state, make_estimator  # noqa: F401
from .params import BatteryParams, EstimatorParams

_Base = EstimatorBase  # the shared base (kept under its old name for subclasses elsewhere)


class CoulombCounter(EstimatorBase):
    """SoC(t) = SoC(t0) - 1/(3600 C_T) * integral I dt   (eq. 1).

    Its gate: the voltage residual V - (OCV(SoC) - R_int I) of a sample against the running
    mean of the accepted residuals (time constant ``RESID_TAU_S``), with the variance of the
    measurement plus the residuals' own running spread: a wrong initial SoC or resistance
    shifts the residual slowly and passes; a spike (a glitch in V or in I) does not.
    Widening re-anchors the running residual.
    """

    kind = "coulomb"
    STATE_FIELDS = ("soc", "_res", "_res_var", "ks0")
    RESID_TAU_S = 1.0

    def __init__(self, battery: BatteryParams, est: EstimatorParams, initial_soc: float | None = None):
        super().__init__(battery, est)
        self.soc = est.initial_soc if initial_soc is None else float(initial_soc)
        self.r = est.effective_covariances()[2]
        self._res: float | None = None  # running residual
        self._res_var = 0.0  # running variance of (residual - running residual)
        self.ks0 = 0.0  # the SoC's error per unit of (true kappa - 1): the charge counted over C_T0

    def _widen(self, y: float, S: float) -> None:
        self._res = None
        self._res_var = 0.0

    def _step(self, t_s: float, v: float, i: float) -> Estimate | None:
        dt = self._admit(t_s, v, i)
        if dt is None:
            return None
        v_model = self.ocv.voltage(self.soc) - self.battery.r_int_ohm * i
        res = v - v_model
        if self._res is not None:
            y = res - self._res
            if not self._gate(t_s, y, self.r + self._res_var, self.battery.r_int_ohm):
                return None
            if self._res is not None:  # (None again when the gate just widened)
                a = 1.0 - math.exp(-dt / self.RESID_TAU_S) if dt else 1.0
                self._res += a * y
                self._res_var += a * (y * y - self._res_var)
        if self._res is None:
            self._res = res
        if dt:
            q = self.i_last * dt / self.capacity_as
            s = self.soc - q
            self.soc = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
            self.ks0 += q
        self._accepted(t_s, i)
        # the SoC variance reported: the capacity's, considered over the charge counted (as ekf_health's)
        return Estimate(t_s, self.soc, self.ks0 * self.ks0 * self._kappa_var, 0.0,
                        self.ocv.voltage(self.soc) - self.battery.r_int_ohm * i)

    def model_state(self) -> ModelState:
        return configured_model_state(self.soc, 0.0, 0.0, self.ks0, self._kappa_var)

    def _common_soc_var(self, ms: ModelState) -> float:
        return 0.0


class BatteryEKF(EstimatorBase):
    """Two-state EKF on x = [SoC, V_d] (eq. 14), written out in scalar floats.

    The 2x2 algebra is expanded by hand: the filter runs at up to 100 Hz on small
    companion computers and over whole logs in replay, and numpy's per-call
    overhead (~10 us) would dominate a 2-state update.  ``tests/test_ekf.py``
    checks it against filterpy's ExtendedKalmanFilter step by step.

    Q is given per ``q_ref_dt_s`` (paper: per Ts = 10 ms) and scaled by dt/q_ref_dt_s,
    i.e. treated as a continuous-time noise density, so 1 Hz input is not
    under-trusted 100-fold.
    """

    kind = "ekf"
    STATE_FIELDS = ("soc", "v_d", "p00", "p01", "p11", "last_innovation", "_rx", "ks0", "ks1")
    #: the unrested start (estimator.unrested_start): at least this many distinct light-load readings,
    #: a polarisation at least this many of its standard deviations, and at most 3 R_d times this C-rate
    #: times the capacity (3 sigma of the polarisation of a pack that carried a 2 C load)
    UNRESTED_MIN_SAMPLES = 5
    UNRESTED_Z = 3.0
    UNRESTED_MAX_C = 2.0
    #: the fit covers at most this many R_d C_d from the first sample: by then the relaxation it looks
    #: for is over (e^-5 of it left), and a longer light-load stretch (a gentle flight on a big pack, a
    #: long ground idle) would fit the discharge itself; the stretch is read then as at a first load
    UNRESTED_WINDOW_TAU = 5.0

    def __init__(self, battery: BatteryParams, est: EstimatorParams, initial_soc: float | None = None):
        super().__init__(battery, est)
        self.soc = est.initial_soc if initial_soc is None else float(initial_soc)
        self.v_d = 0.0
        self.p00 = est.initial_soc_std ** 2
        self.p01 = 0.0
        self.p11 = est.initial_vd_std_v ** 2
        q_soc, q_vd, r = est.effective_covariances()
        self._qs = q_soc / est.q_ref_dt_s
        self._qv = q_vd / est.q_ref_dt_s
        self.r = r
        self.r_int = battery.r_int_ohm
        self.r_d = battery.r_d_ohm
        self.tau = battery.r_d_ohm * battery.c_d_f
        self.last_innovation = 0.0
        # a start that may not be at rest (estimator.unrested_start): the light-load samples from the
        # first are fitted with the RC pair's own relaxation (see _fit_relaxation)
        self._light_a = est.light_load_c * battery.capacity_ah
        self._rx = [] if est.unrested_start and self._light_a > 0.0 else None
        self._r_sample = r  # one sample's measurement variance (the fit's floor)
        # the estimate's error per unit of (true kappa - 1), SoC and V_d: the filter's linearised
        # sensitivity to a capacity error, for the model predictor's bounds (never in the gain)
        self.ks0 = self.ks1 = 0.0

    def update(self, t_s: float, v: float, i: float) -> Estimate | None:
        if self._rx is None:  # (after the start: one test per sample)
            return _Base.update(self, t_s, v, i)
        rx = self._rx
        if rx and t_s - rx[0] > self.UNRESTED_WINDOW_TAU * self.tau and self._usable(t_s, v, i) is None:
            self._end_unrested(self.i_last)  # the window is over: read it now, as at a first load
            return _Base.update(self, t_s, v, i)
        if not -self._light_a <= i <= self._light_a and self._usable(t_s, v, i) is None:
            sp = self._spike
            if sp is not None:
                if sp.pending is None and self.t_last is not None and sp._suspect(self, v, i):
                    return _Base.update(self, t_s, v, i)  # a one-sample spike? the next sample tells
                if sp.pending is not None:  # the load a suspect began, confirmed: the idle's own current
                    self._end_unrested(self._rx[3] if self._rx else self.i_last)
                    return _Base.update(self, t_s, v, i)
            self._end_unrested(self.i_last)  # the first load: read the relaxation before this sample
            return _Base.update(self, t_s, v, i)
        e = _Base.update(self, t_s, v, i)
        if e is not None and self._rx is not None:
            self._add_relaxation(t_s, v, i)
        return e

    def restore(self, state: dict) -> None:
        super().restore(state)
        if not (self.est.unrested_start and self._light_a > 0.0):
            self._rx = None  # switched off (a run-time change, ros2 param set): at once, not at the first load

    def _add_relaxation(self, t_s: float, v: float, i: float) -> None:
        """One light-load sample into the relaxation fit's running sums (a repeated reading -- a log's
        held fields -- is not new information and is left out)."""
        rx = self._rx
        if not rx:
            rx += [t_s, t_s, v, i, 0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
        elif v == rx[2] and i == rx[3]:
            rx[1] = t_s
            return
        e = math.exp(-(t_s - rx[0]) / self.tau)
        y = v + (self.battery.r_int_ohm + self.battery.r_d_ohm) * self.temp_factor * i
        rx[1:5] = t_s, v, i, rx[4] + 1
        rx[5] += e
        rx[6] += e * e
        rx[7] += y
        rx[8] += y * e
        rx[9] += y * y
        rx[10] = e

    def _fit_relaxation(self) -> tuple[float, float, float, float, float] | None:
        """The light-load stretch fitted with V + (R_int + R_d) I = OCV - x e^(-t / (R_d C_d)) (least
        squares from the running sums): (OCV, its std, x, its std, e^(-t/R_d C_d) at the last sample),
        or None if the stretch is shorter than ``unrested_rest_s`` or has fewer than
        ``UNRESTED_MIN_SAMPLES`` distinct readings.  The residual variance is at least the configured
        measurement variance (a quantised reading can repeat a few values)."""
        rx = self._rx
        if not rx or rx[1] - rx[0] < self.est.unrested_rest_s or rx[4] < self.UNRESTED_MIN_SAMPLES:
            return None
        n, se, see, sy, sye, syy, e_last = rx[4], rx[5], rx[6], rx[7], rx[8], rx[9], rx[10]
        det = n * see - se * se  # A = [1, -e]: A^T A = [[n, -se], [-se, see]], A^T y = [sy, -sye]
        if not det > 1e-12 * n * n:
            return None
        a = (see * sy - se * sye) / det
        x = (se * sy - n * sye) / det
        ssr = syy - a * sy + x * sye  # y^T y - beta^T A^T y
        s2 = max(ssr / (n - 2), self._r_sample)
        return a, math.sqrt(s2 * see / det), x, math.sqrt(s2 * n / det), e_last

    def _end_unrested(self, i: float) -> None:
        """At the first load: if the light-load stretch from the first sample shows a polarisation
        decaying (x above ``UNRESTED_Z`` of its std: a pack loaded moments ago), the SoC is read off
        the fitted OCV and V_d is what is left of x (plus the idle current's own); the variances stay
        the filter's, V_d's at least the fit's.  A rested pack (x not significant) keeps its estimate,
        bit for bit.  ``i``: the light-load current the stretch ended with."""
        fit = self._fit_relaxation()
        span = self._rx[1] - self._rx[0] if self._rx else 0.0
        self._rx = None
        if fit is None:
            return
        a, sa, x, sx, e_last = fit
        cap = 3.0 * self.battery.r_d_ohm * self.UNRESTED_MAX_C * self.battery.capacity_ah
        if not (x > self.UNRESTED_Z * sx and x <= cap):
            return
        soc = self.ocv.soc_from_voltage(a)
        self.soc = soc
        self.v_d = x * e_last + self.r_d * i
        self.p11 = max(self.p11, (sx * e_last) ** 2)
        self.p01 = 0.0
        self.ks0 = self.ks1 = 0.0  # the SoC read afresh off the relaxed voltage
        self._after_unrested()
        self._notice(self.t_last, "unrested_start",
                     f"the first {span:.3g} s at light load show a polarisation decaying "
                     f"({x:.3f} +- {sx:.3f} V at the first sample: a pack loaded moments ago): SoC read "
                     f"off the relaxed voltage {a:.3f} V: {soc:.3f}")

    def _after_unrested(self) -> None:
        """(a subclass's cross terms of V_d go with the re-initialisation)"""

    def _temperature_changed(self) -> None:
        # R_int and R_d follow the temperature (C_d does not: the time constant R_d C_d scales too,
        # as the resistance scale rho does in the health filter and the model predictor)
        f = self.temp_factor
        self.r_int = f * self.battery.r_int_ohm
        self.r_d = f * self.battery.r_d_ohm
        self.tau = self.r_d * self.battery.c_d_f

    def predict(self, dt: float, i: float) -> None:
        a = math.exp(-dt / self.tau)
        q = i * dt / self.capacity_as
        self.soc -= q
        self.v_d = a * self.v_d + (1.0 - a) * self.r_d * i
        self.ks0 += q
        self.ks1 *= a
        self.p00 += self._qs * dt
        self.p01 *= a
        self.p11 = a * a * self.p11 + self._qv * dt

    def innovation(self, v: float, i: float, r: float | None = None) -> tuple[float, float, float, float, float]:
        """(y, S, c0, P C^T) of a measurement v at current i against the prior state (r: this
        measurement's noise variance, default the configured R; a mean of n samples has R / n)."""
        s = self.soc
        c0 = self.ocv.slope(s)  # C = [dOCV/dSoC, -1]
        h = self.ocv.voltage(s) - self.v_d - self.r_int * i
        p00, p01, p11 = self.p00, self.p01, self.p11
        pc0 = p00 * c0 - p01  # P C^T
        pc1 = p01 * c0 - p11
        S = c0 * pc0 - pc1 + (self.r if r is None else r)  # C P C^T + R
        return v - h, S, c0, pc0, pc1

    def correct(self, v: float, i: float, r: float | None = None, innov=None) -> None:
        """Measurement update with terminal voltage v and current i (r as in :meth:`innovation`)."""
        y, S, c0, pc0, pc1 = self.innovation(v, i, r) if innov is None else innov
        k0 = pc0 / S
        k1 = pc1 / S
        self.last_innovation = y
        s = self.soc + k0 * y
        self.v_d += k1 * y
        hd = c0 * self.ks0 - self.ks1  # (I - K C) on the sensitivity
        self.ks0 -= k0 * hd
        self.ks1 -= k1 * hd
        # Joseph form P = (I - K C) P (I - K C)^T + K R K^T: symmetric and positive definite
        # whatever the rounding (P - K S K^T, its algebraic equal, is not when K S K^T ~ P)
        p00, p01, p11 = self.p00, self.p01, self.p11
        r = self.r if r is None else r
        a00, a01, a10, a11 = 1.0 - k0 * c0, k0, -k1 * c0, 1.0 + k1  # I - K C, C = [c0, -1]
        b00 = a00 * p00 + a01 * p01  # (I - K C) P
        b01 = a00 * p01 + a01 * p11
        b10 = a10 * p00 + a11 * p01
        b11 = a10 * p01 + a11 * p11
        q00 = b00 * a00 + b01 * a01 + k0 * k0 * r
        q01 = b00 * a10 + b01 * a11 + k0 * k1 * r
        q11 = b10 * a10 + b11 * a11 + k1 * k1 * r
        q00 = q00 if q00 > 1e-14 else 1e-14
        q11 = q11 if q11 > 1e-14 else 1e-14
        lim = 0.999999 * math.sqrt(q00 * q11)  # keep the correlation inside (-1, 1)
        self.p00, self.p01, self.p11 = q00, (q01 if -lim < q01 < lim else math.copysign(lim, q01)), q11
        # the SoC is physically bounded; clamping keeps a bad sample from
        # driving the OCV polynomial outside its fitted range
        self.soc = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)

    def _widen(self, y: float, S: float) -> None:
        """Inflate P so that the innovation y fits (chi2 ~ 1/2), split between SoC and V_d."""
        c0 = self.ocv.slope(self.soc)
        extra = max(y * y - S, 0.0)
        self.p00 += extra / (c0 * c0) if c0 > 1e-9 else 0.0
        self.p00 = min(self.p00, 1.0)
        self.p11 += extra
        self.p01 = 0.0

    def _step(self, t_s: float, v: float, i: float) -> Estimate | None:
        dt = self._admit(t_s, v, i)
        if dt is None:
            return None
        if dt:
            prior = (self.soc, self.v_d, self.p00, self.p01, self.p11, self.ks0, self.ks1)
            self.predict(dt, self.i_last)
        innov = self.innovation(v, i)
        g = self._gate(t_s, innov[0], innov[1], self.r_int)
        if not g:
            if dt:  # a skipped sample leaves no trace: back to the state before it
                self.soc, self.v_d, self.p00, self.p01, self.p11, self.ks0, self.ks1 = prior
            return None
        if g == 2:
            innov = self.innovation(v, i)  # the gate has just widened P: the gain from the new P
        self.correct(v, i, innov=innov)
        self._accepted(t_s, i)
        return Estimate(t_s, self.soc, self.p00 + self.ks0 * self.ks0 * self._kappa_var, self.v_d,
                        self.ocv.voltage(self.soc) - self.v_d - self.r_int * i)

    def model_state(self) -> ModelState:
        return configured_model_state(self.soc, self.p00, self.v_d, self.ks0, self._kappa_var)

    def _common_soc_var(self, ms: ModelState) -> float:
        return self.p00

    def _restore_common(self, soc: float, v_d: float, soc_var: float | None) -> None:
        self.soc, self.v_d = soc, v_d
        if soc_var is not None and soc_var > 0.0:
            self.p00, self.p01 = soc_var, 0.0


