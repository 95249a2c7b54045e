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
    STATE_FIELDS = ("soc", "_res", "_res_var")
    RESID_TAU_S = 1.0

    def __init__(self, battery: BatteryParams, est: EstimatorParams, initial_soc: float | None = None):
        super().__init__(battery, est)
        self.soc = est.initial_soc if initial_soc is None else float(initial_soc)
        self.r = est.effective_covariances()[2]
        self._res: float | None = None  # running residual
        self._res_var = 0.0  # running variance of (residual - running residual)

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
            s = self.soc - self.i_last * dt / self.capacity_as
            self.soc = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
        self._accepted(t_s, i)
        return Estimate(t_s, self.soc, 0.0, 0.0, self.ocv.voltage(self.soc) - self.battery.r_int_ohm * i)

    def model_state(self) -> ModelState:
        return configured_model_state(self.soc, 0.0)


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
    STATE_FIELDS = ("soc", "v_d", "p00", "p01", "p11", "last_innovation", "_unrested", "_rest_t0", "_unrested_on")
    #: the unrested start (estimator.unrested_prior_c) needs at least this many samples at light load
    UNRESTED_MIN_SAMPLES = 5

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
        # a start that may not be at rest (estimator.unrested_prior_c): a second filter whose V_d prior
        # is that of a pack loaded moments ago follows the light-load samples from the first on
        self._light_a = est.light_load_c * battery.capacity_ah
        sd = battery.r_d_ohm * est.unrested_prior_c * battery.capacity_ah
        self._rest_t0: float | None = None
        self._unrested = None
        self._unrested_on = False  # this filter is the unrested one until the first load
        if sd > est.initial_vd_std_v and self._light_a > 0.0:
            # the SoC read off the first voltage is as uncertain as the polarisation it ignored
            c0 = self.ocv.slope(self.soc)
            std = min(1.0, math.hypot(est.initial_soc_std, sd / c0 if c0 > 1e-9 else 1.0))
            sh = type(self)(battery, est.replace(initial_vd_std_v=sd, initial_soc_std=std, unrested_prior_c=0.0),
                            initial_soc)
            sh._unrested_on = True  # (at light load the current cannot tell the resistance: held)
            self._unrested = sh

    def update(self, t_s: float, v: float, i: float) -> Estimate | None:
        if self._unrested is None and not self._unrested_on:  # (after the start: one test per sample)
            return _Base.update(self, t_s, v, i)
        light = -self._light_a <= i <= self._light_a
        if self._unrested_on and not light:
            self._end_unrested()
        e = _Base.update(self, t_s, v, i)
        sh = self._unrested
        if sh is not None:
            e = self._follow_unrested(sh, t_s, v, i, e, light)
        return e

    def _follow_unrested(self, sh: "BatteryEKF", t_s: float, v: float, i: float, e: Estimate | None, light: bool):
        """The unrested start: while the samples from the first stay at light load, the second filter
        (V_d's prior that of a pack loaded moments ago, the SoC's widened to match) takes them too;
        once they have done so for ``unrested_rest_s`` (and ``UNRESTED_MIN_SAMPLES``) it becomes this
        filter.  Load earlier drops it: a polarisation's decay shows only over a good part of R_d C_d,
        and a shorter stretch changes nothing."""
        if not light:
            self._unrested = None
            return e
        sh.set_temperature(self.temperature_c)
        es = sh.update(t_s, v, i)
        if es is None:
            return e
        if self._rest_t0 is None:
            self._rest_t0 = es.t_s
        rest_s = es.t_s - self._rest_t0
        if rest_s < self.est.unrested_rest_s or sh.samples < self.UNRESTED_MIN_SAMPLES:
            return e
        keep = self.skipped, self.notices  # (the node counts its own skips in this Counter)
        self.restore(sh.state())  # this filter is now the unrested one (its _unrested is None)
        self.skipped, self.notices = keep
        self._notice(t_s, "unrested_start", f"the first {rest_s:.3g} s at light load read as a pack "
                                            "that may have been loaded moments ago (its polarisation decaying)")
        return Estimate(es.t_s, self.soc, self.p00, self.v_d, es.v_est_v, None, es.r_int_ohm)

    def _end_unrested(self) -> None:
        """At the first sample above light load after an unrested start: what is left of V_d's wide
        prior drops back to ``initial_vd_std_v``.  Under a load step the RC pair's own error (a real
        pack's take-off sag is faster and deeper than R_d C_d says) looks like a polarisation that was
        there before, so that part of the prior is read at rest or not at all.  The V_d row and column
        of P are scaled (a congruence: P stays positive definite, the SoC's variance is untouched)."""
        self._unrested_on = False
        v0 = self.est.initial_vd_std_v ** 2
        if self.p11 > v0:
            self._scale_vd(math.sqrt(v0 / self.p11))
        self._notice(self.t_last or 0.0, "unrested_start", f"unrested start: V_d {self.v_d:+.3f} V, SoC "
                                                           f"{self.soc:.3f} at the first load")

    def _scale_vd(self, k: float) -> None:
        """Scale V_d's row and column of P by k (a congruence: P stays positive definite, the other
        states' variances are untouched)."""
        self.p01 *= k
        self.p11 *= k * k

    def _temperature_changed(self) -> None:
        # R_int and R_d follow the temperature (C_d does not: the time constant R_d C_d scales too,
        # as the resistance scale rho does in the health filter and the model predictor)
        f = self.temp_factor
        self.r_int = f * self.battery.r_int_ohm
        self.r_d = f * self.battery.r_d_ohm
        self.tau = self.r_d * self.battery.c_d_f

    def predict(self, dt: float, i: float) -> None:
        a = math.exp(-dt / self.tau)
        self.soc -= i * dt / self.capacity_as
        self.v_d = a * self.v_d + (1.0 - a) * self.r_d * i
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
            prior = (self.soc, self.v_d, self.p00, self.p01, self.p11)
            self.predict(dt, self.i_last)
        innov = self.innovation(v, i)
        g = self._gate(t_s, innov[0], innov[1], self.r_int)
        if not g:
            if dt:  # a skipped sample leaves no trace: back to the state before it
                self.soc, self.v_d, self.p00, self.p01, self.p11 = prior
            return None
        if g == 2:
            innov = self.innovation(v, i)  # the gate has just widened P: the gain from the new P
        self.correct(v, i, innov=innov)
        self._accepted(t_s, i)
        return Estimate(t_s, self.soc, self.p00, self.v_d,
                        self.ocv.voltage(self.soc) - self.v_d - self.r_int * i)

    def model_state(self) -> ModelState:
        return configured_model_state(self.soc, self.p00, self.v_d)

    def _restore_common(self, soc: float, v_d: float, soc_var: float | None) -> None:
        self.soc, self.v_d = soc, v_d
        if soc_var is not None and soc_var > 0.0:
            self.p00, self.p01 = soc_var, 0.0


