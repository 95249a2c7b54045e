"""The plain EKF with the pack resistance learned in flight (``estimator.adapt_resistance``).

Real packs are not the configured model: the default resistances are those of the 11 Ah
reference pack, a 4.4 Ah DJI pack sags about twice as much, and a cold or worn pack more.
Eq. 14's EKF with a resistance that is too low reads the extra sag as charge gone (on the
Phantom 3 flight ``phantom3_5`` the SoC fell 0.47 -> 0.16 in a minute while the gauge went
51 -> 45 %).  This filter adds one state, the resistance scale rho (R_int and R_d are the
configured values times rho times the temperature factor of :func:`resistance_factor`):

    x = [SoC, V_d, rho]
    SoC' = SoC - I dt / (3600 C_T)
    V_d' = a V_d + (1 - a) rho f(T) R_d I,       a = exp(-dt / (R_d C_d))
    rho' = rho                                   (random walk, ``r_scale_q`` per second)
    V    = OCV(SoC) - V_d - rho f(T) R_int I

What separates a resistance error from a SoC error is the current changing (take-off,
hover vs. forward flight, landing): a SoC error offsets the voltage by the same amount at
every current, a resistance error in proportion to the current.  The initial SoC comes
with its own standard deviation (``replay`` uses a tighter one when it comes from a
resting voltage), so the take-off's sag goes into rho rather than into the SoC.  rho is
bounded to [``r_scale_min``, ``r_scale_max``].  The correction runs on block means of V and
I over ``adapt_block_s`` (measurement variance R / samples in the block): the current
sensor's noise in the regressor of rho would otherwise bias rho low (errors in variables)
and the SoC with it.  While the SoC's standard deviation is above ``adapt_soc_std_gate``
(an initial SoC nobody measured, the default 0.3) rho is held: the filter first finds the
SoC as eq. 14's EKF does, then learns the resistance.  The blocks are fixed cells of ``adapt_block_s`` on the time since the
first sample, so a sample's block depends on its own stamp only: a block that began at the
first sample after the last one closed (as before) let one sample more or less at the start
re-group every later sample (at 1 Hz a "1 s" block was two or three samples, in a phase the
first samples set).  A block is corrected when a sample of a later cell arrives, before the
state is propagated to it (the correction is at the block's last sample, as it was).

Current steps: a low-rate log's voltage and current are not read at one instant (a DJI
log's voltage already shows the next reading's current), so a block's mean voltage at a
current step is off by up to rho (R_int + R_d) dI / n (a one-reading shift of the step dI
between this block's mean current and the last one's, over the block's n samples).  Such a
block teaches rho and V_d as if its voltage were uncertain by that shift, and the SoC as if
by ``adapt_step_sigmas`` times it (the SoC's gain uses the larger innovation variance, the
covariance follows the Joseph form for the gains used): a resistance error is corrected
within seconds of steady flight, a SoC error stays (the SoC is barely observable in steady
flight); a 10x current at the take-off (plausible while rho is unknown) no longer teaches rho
all of its sag either.  On the 1 Hz Phantom 3 flights one skewed take-off
sample moved the SoC by up to 0.04, and one rest sample more or less changed how much, so
the FE a minute later moved by up to 10 %.

While rho is unknown: a SoC that came measured (``initial_soc_std`` at most ``adapt_soc_std_gate``:
``replay``'s resting voltage) learns from a block as if its voltage were uncertain by
``adapt_unknown_r_sigmas`` times rho's standard deviation times (R_int + R_d) times the block's
current or the next reading's, the larger (a low-rate log's voltage may already show the next
reading's current): what the resistance still unknown can make of the voltage.  The linear update
credits the SoC with part of a take-off's sag that rho explains a few blocks later; at 1 Hz a DJI
take-off sample whose current field was held while its voltage showed the next reading's 8 A kicked
the SoC by 0.024.  The term vanishes as rho is learnt.  And the ground idle before the first load
(block currents at most ``light_load_c``) does not correct the SoC at all: that SoC was read off its
voltage, so its readings share its error (the OCV's, the relaxation's, one
quantisation step of the reading) and are no new information; V_d and rho learn from them.  (Each
idle reading was its own correction: one of two or three less moved the SoC by 0.004 and, at 1 Hz
where the flight barely re-teaches the SoC, the FE a minute later by 1.5 %.)  An initial SoC nobody
measured is found from the voltage first, as in eq. 14's EKF, without either; a health state carried
in (``ekf_health`` ``load_state``) knows the pack, its idle is new information.

Transients: one RC pair is a coarse picture of a real pack after a current step (a second,
faster pair, diffusion, the ESCs' own filtering): on the real flights the take-off's sag
settles faster and deeper than R_d C_d says, and a filter that trusts the model there moves
the SoC by several per cent in ten seconds while the charge counted moves by 0.005
(``phantom3_6``: 0.505 -> 0.450 while the gauge went 51 -> 50 %).  The model's error after a
current change is taken proportional to the sag of that change: the measurement standard
deviation of a block gets ``transient_noise`` * rho f(T) (R_int + R_d) * (I_block - I_slow)
added in quadrature, where I_slow is the block current's exponential mean over R_d C_d, once
the SoC is known: its standard deviation below ``adapt_soc_std_gate``, and either the initial
SoC came with one at most that (``replay``'s resting voltage) or the filter has had R_d C_d
to find an unknown one from the voltage (the take-off's sag then teaches the SoC, as in eq.
14's EKF).  In steady flight the term vanishes; during a step the voltage still teaches rho
and V_d (their prior is wide) but barely the SoC.  Off by default (``transient_noise`` 0): it
helps the real DJI flights (``bench/bench_flights.py``) and hurts the PyBaMM high-resistance
pack, whose hard sag it then teaches rho more slowly (``bench/bench_pybamm.py --config``).

Scalar floats as :class:`BatteryEKF` (3x3, 6 unique covariance terms, expanded by hand).
"""
from __future__ import annotations

import math

import numpy as np

from .battery import resistance_factor
from .estimator_base import BLOCK_EDGE_S, ModelState, capacity_considered_cov
from .estimators import BatteryEKF, Estimate
from .params import BatteryParams, EstimatorParams

#: iterated update: at most this many linearisations, when the innovation exceeds this many
#: (squared) standard deviations of its prediction
IEKF_MAX_ITER = 6
IEKF_INNOVATION_SIGMA2 = 9.0


class ResistanceEKF(BatteryEKF):
    """EKF on x = [SoC, V_d, rho] (see the module docstring)."""

    STATE_FIELDS = BatteryEKF.STATE_FIELDS + ("rho", "p02", "p12", "p22", "ks2", "r_int", "r", "_bn", "_bv", "_bi", "_bt0",
                                          "_bcell", "_ib_prev", "_step_e1", "_step_e2", "_idle",
                                          "_i_slow", "_tr_t", "_tr_from", "_cap_ev")
    #: estimator.capacity_evidence applies (ekf_health learns the capacity itself)
    CAPACITY_EVIDENCE = True

    def __init__(self, battery: BatteryParams, est: EstimatorParams, initial_soc: float | None = None):
        super().__init__(battery, est, initial_soc)
        self.rho = 1.0
        self.p02 = 0.0
        self.p12 = 0.0
        self.p22 = est.initial_r_scale_std ** 2
        self.ks2 = 0.0  # rho's error per unit of (true kappa - 1) (ks0, ks1: BatteryEKF)
        self._qr = est.r_scale_q
        self.rho_min, self.rho_max = est.r_scale_min, est.r_scale_max
        self.r_int0, self.r_d0 = battery.r_int_ohm, battery.r_d_ohm
        self._block_s = est.adapt_block_s
        self._gate_var = est.adapt_soc_std_gate ** 2
        self._r0 = self.r
        self._bn, self._bv, self._bi, self._bt0 = 0, 0.0, 0.0, 0.0
        self._bcell = None  # the open block's cell (index of adapt_block_s since the first sample)
        self._ib_prev = None  # the last corrected block's mean current
        self._step_k2 = est.adapt_step_sigmas ** 2
        self._step_e1 = self._step_e2 = 0.0  # the block's extra innovation variance: rho and V_d's, the SoC's
        # (only for an initial SoC that came measured, with a standard deviation at most the gate: one
        # nobody measured is found from the voltage first, the take-off's sag teaching it as in eq. 14)
        self._unknown_r_k = est.adapt_unknown_r_sigmas if est.initial_soc_std <= est.adapt_soc_std_gate else 0.0
        # the ground idle before the first load, whose voltage that initial SoC was read off (see _close_block)
        self._idle = self._unknown_r_k > 0.0
        self._g_n, self._g_s, self._g_e, self._g_c0 = -1, None, 0.0, 0.0  # the gate's OCV linearisation
        self._tr_k = est.transient_noise * (battery.r_int_ohm + battery.r_d_ohm)
        self._i_slow, self._tr_t = None, 0.0  # block current's mean over R_d C_d, its stamp
        # from when on (stamp) the term applies: at once when the initial SoC came with a standard
        # deviation below the gate (a resting voltage), else once the filter has had R_d C_d to find it
        self._tr_from = None
        self._tr_wait = 0.0 if est.initial_soc_std <= est.adapt_soc_std_gate else self.tau
        self._cap_ev = None  # in-flight capacity evidence (estimator.capacity_evidence, core/capacity_evidence.py)
        if est.capacity_evidence and self.CAPACITY_EVIDENCE:
            from .capacity_evidence import CapacityEvidence
            self._cap_ev = CapacityEvidence(battery)

    def restore(self, state: dict) -> None:
        super().restore(state)
        # this configuration's estimator.capacity_evidence (a run-time parameter change keeps the windows)
        if not (self.est.capacity_evidence and self.CAPACITY_EVIDENCE):
            self._cap_ev = None
        elif getattr(self, "_cap_ev", None) is None:
            from .capacity_evidence import CapacityEvidence
            self._cap_ev = CapacityEvidence(self.battery)

    def predict(self, dt: float, i: float) -> None:
        a = math.exp(-dt / self.tau)
        f = self.temp_factor
        b = (1.0 - a) * f * self.r_d0 * i  # dV_d'/drho
        s = self.soc - i * dt / self.capacity_as
        # between corrections (block means) the SoC must stay physical as well
        self.soc = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
        self.v_d = a * self.v_d + b * self.rho
        self.ks0 += i * dt / self.capacity_as
        self.ks1 = a * self.ks1 + b * self.ks2
        p01, p02, p11, p12, p22 = self.p01, self.p02, self.p11, self.p12, self.p22
        self.p00 += self._qs * dt
        self.p01 = a * p01 + b * p02
        self.p11 = a * a * p11 + 2.0 * a * b * p12 + b * b * p22 + self._qv * dt
        self.p12 = a * p12 + b * p22
        self.p22 = p22 + self._qr * dt

    def correct(self, v: float, i: float) -> None:
        s0, vd0, rho0 = self.soc, self.v_d, self.rho
        f = self.temp_factor
        c2 = -f * self.r_int0 * i  # C = [dOCV/dSoC, -1, -f R_int I]
        if self.p00 > self._gate_var:
            # the SoC is not known well enough to tell sag from charge gone: rho is held (a
            # known constant for this update, its cross terms dropped) until the SoC converges
            self.p02 = self.p12 = 0.0
            c2_gain = 0.0
        else:
            c2_gain = 1.0
        p00, p01, p02, p11, p12, p22 = self.p00, self.p01, self.p02, self.p11, self.p12, self.p22
        s, vd, rho = s0, vd0, rho0
        # at a current step (once the SoC is known): the innovation variance S + e1 (the one-reading
        # shift's square) for rho and V_d, S + e2 (adapt_step_sigmas^2 times it) for the SoC
        e1, e2 = (self._step_e1, self._step_e2) if c2_gain else (0.0, 0.0)
        # iterated EKF: the OCV is re-linearised at the updated SoC while the SoC is uncertain (a
        # wrong initial SoC: the OCV's slope at full charge is 2x that at 80 %) or the innovation
        # is large against its own uncertainty; one pass otherwise
        for it in range(IEKF_MAX_ITER):
            c0 = self.ocv.slope(s)
            h = self.ocv.voltage(s) - vd + c2 * rho
            u0 = p00 * c0 - p01 + p02 * c2  # P C^T
            u1 = p01 * c0 - p11 + p12 * c2
            u2 = (p02 * c0 - p12 + p22 * c2) * c2_gain
            S = c0 * u0 - u1 + c2 * u2 + self.r
            y = v - h - (c0 * (s0 - s) - (vd0 - vd) + c2 * (rho0 - rho))
            if it == 0:
                self.last_innovation = y
                if e2 or (c2_gain and y * y < IEKF_INNOVATION_SIGMA2 * S):
                    S += e1
                    g = y / S
                    s, vd, rho = s0 + u0 * y / (S - e1 + e2), vd0 + u1 * g, rho0 + u2 * g
                    break
            g = y / S
            s_new = s0 + u0 * g
            vd, rho = vd0 + u1 * g, rho0 + u2 * g
            s_new = 0.0 if s_new < 0.0 else (1.0 if s_new > 1.0 else s_new)
            done = abs(s_new - s) < 1e-6
            s = s_new
            if done:
                break
        self.v_d = vd
        # the sensitivity to a capacity error through this update, (I - K H) d, H = [c0, -1, c2] (rho's error
        # is in the voltage whether or not the gain moves rho)
        hd = (c0 * self.ks0 - self.ks1 + c2 * self.ks2) / S
        self.ks0 -= u0 * hd * S / (S - e1 + e2)  # (the SoC's gain at a current step: u0 / (S0 + e2))
        self.ks1 -= u1 * hd
        self.ks2 -= u2 * hd
        self._last_gain = (g, c0, c2 * c2_gain, S, u0, u1, u2)  # for a subclass's extra states (ekf_health)
        inv = 1.0 / S
        # Joseph form for the gains used (K_soc = u0 / (S0 + e2), the others u / S, S = S0 + e1 the
        # innovation variance with the step's shift): only p00 differs from the standard update
        se = S - e1 + e2
        self.p00 = max(p00 - u0 * u0 / se * (2.0 - S / se), 1e-14)
        self.p01 = p01 - u0 * u1 * inv
        self.p02 = p02 - u0 * u2 * inv
        self.p11 = max(p11 - u1 * u1 * inv, 1e-14)
        self.p12 = p12 - u1 * u2 * inv
        self.p22 = max(p22 - u2 * u2 * inv, 1e-14)
        if s > 1.0:
            # above full charge: project the state onto SoC = 1 along its covariance (the
            # conditional mean), so V_d and rho take their share; clamping the SoC alone would
            # let every positive innovation pull rho down while the SoC cannot follow (a bias)
            d = (s - 1.0) / self.p00
            self.v_d -= self.p01 * d
            rho -= self.p02 * d
            s = 1.0
            self._last_proj = d
            kd = self.ks0 / self.p00  # the sensitivity projected alike: at full charge the SoC is known
            self.ks1 -= self.p01 * kd
            self.ks2 -= self.p02 * kd
            self.ks0 = 0.0
        self.soc = 0.0 if s < 0.0 else s
        self.rho = self.rho_min if rho < self.rho_min else (self.rho_max if rho > self.rho_max else rho)
        self.r_int = f * self.rho * self.r_int0  # what v_est and the node's health report use

    def _after_unrested(self) -> None:
        self.p12 = 0.0

    def _transient_noise(self, t_s: float, i_block: float) -> None:
        """Add the RC model's error after a current change to this block's measurement variance."""
        if self._i_slow is None:
            self._i_slow = i_block
            self._tr_from = t_s + self._tr_wait
        else:
            self._i_slow += (1.0 - math.exp(-max(t_s - self._tr_t, 0.0) / self.tau)) * (i_block - self._i_slow)
        self._tr_t = t_s
        if self.p00 <= self._gate_var and t_s >= self._tr_from:  # (an unknown SoC is found first)
            d = self._tr_k * self.temp_factor * self.rho * (i_block - self._i_slow)
            self.r += d * d

    def _sample_innovation(self, v: float, i: float) -> tuple[float, float]:
        """(y, S) of one sample against the state now (the shared innovation gate, estimators._Base),
        with the sample's own measurement variance; the OCV is linearised once per block."""
        if self._g_n != self._bt0 or self._g_s is None:  # once per block
            self._g_n, self._g_s = self._bt0, self.soc
            self._g_e, self._g_c0 = self.ocv.voltage(self.soc), self.ocv.slope(self.soc)
        c0 = self._g_c0
        c2 = -self.temp_factor * self.r_int0 * i
        y = v - (self._g_e + c0 * (self.soc - self._g_s) - self.v_d + c2 * self.rho)
        S = (c0 * c0 * self.p00 - 2.0 * c0 * self.p01 + self.p11 + c2 * c2 * self.p22
             + 2.0 * c0 * c2 * self.p02 - 2.0 * c2 * self.p12 + self._r0)
        return y, S

    def _widen(self, y: float, S: float) -> None:
        super()._widen(y, S)
        self.p02 = self.p12 = 0.0  # (rho keeps its variance; the cross terms go with the widening)
        self._g_s = None

    def _close_block(self, t_s: float, i_next: float | None = None) -> None:
        """Correct on the open block's means (the state is at its last sample, ``t_s``; ``i_next``: the
        current of the later cell's sample that closes it, None when it closes at once)."""
        n = self._bn
        self.r = self._r0 / n
        ib = self._bi / n
        e1 = 0.0
        if self._step_k2 and self._ib_prev is not None:
            # a current step between blocks: its one-reading shift, (rho (R_int + R_d) dI / n)^2
            d = self.temp_factor * self.rho * (self.r_int0 + self.r_d0) * (ib - self._ib_prev) / n
            e1 = d * d
        e2 = self._step_k2 * e1
        if self._unknown_r_k:
            # what the resistance's own uncertainty can do to this block's voltage, at its current or the
            # next reading's (a low-rate log's voltage may already show it): the SoC must not take the part
            # of the sag that rho (still unknown at the take-off) will explain
            i_at = abs(ib) if i_next is None else max(abs(ib), abs(i_next))
            d = self._unknown_r_k * math.sqrt(self.p22) * self.temp_factor * (self.r_int0 + self.r_d0) * i_at
            e2 += d * d
            if self._idle:
                if abs(ib) <= self._light_a:
                    # the ground idle before the first load: the initial SoC was read off its voltage, so its
                    # readings share that reading's error (the OCV's, the relaxation's, a quantisation step)
                    # and are no new information on the SoC (V_d and rho learn from them).  (A first sample
                    # under load is corrected: left as the prior's, the SoC's wide std let a 20 % low voltage
                    # at 0.9 s of the Phantom 4 Pro through the innovation gate, 4.7 % FE.)
                    e2 = math.inf
                if abs(ib) > self._light_a or (i_next is not None and abs(i_next) > self._light_a):
                    self._idle = False
        self._step_e1, self._step_e2 = e1, e2
        self._ib_prev = ib
        if self._tr_k:
            self._transient_noise(t_s, ib)
        self.correct(self._bv / n, ib)
        if self._cap_ev is not None:
            self._cap_ev.block(t_s, self._bv / n, ib, self.temp_factor, self.soc, self.rho, self.p22,
                               self.p00 <= self._gate_var)
        self._bn, self._bv, self._bi = 0, 0.0, 0.0

    def _step(self, t_s: float, v: float, i: float) -> Estimate | None:
        dt = self._admit(t_s, v, i)
        if dt is None:
            return None
        # the blocks are cells of adapt_block_s since the first sample (BLOCK_EDGE_S: a stamp on a
        # cell edge belongs to the later cell whatever its rounding); a sample of a later cell
        # completes the open block, corrected at its last sample (the state is not propagated yet)
        cell = math.floor((t_s + BLOCK_EDGE_S) / self._block_s) if self._block_s > 0.0 else None
        if self._bn and cell != self._bcell:
            self._close_block(self.t_last, i)
        if self.t_last is not None and not self._gate(t_s, *self._sample_innovation(v, i),
                                                      self.temp_factor * self.rho * self.r_int0):
            return None
        if dt:
            self.predict(dt, self.i_last)
        # the correction runs on block means of V and I: the current's sensor noise in the
        # regressor of rho (errors in variables) would bias rho low and the SoC with it
        if self._bn == 0:
            self._bt0 = t_s
            self._bcell = cell
        self._bn += 1
        self._bv += v
        self._bi += i
        if cell is None or self.samples == 0:  # every sample (adapt_block_s 0); the first at once
            self._close_block(t_s)
        self._accepted(t_s, i)
        f = self.temp_factor
        # the SoC variance reported includes the capacity's, considered (model_state's cov[0, 0]; never in the gain)
        return Estimate(t_s, self.soc, self.p00 + self._considered_capacity_var(), self.v_d,
                        self.ocv.voltage(self.soc) - self.v_d - f * self.rho * self.r_int0 * i,
                        r_int_ohm=self.r_int)

    def _considered_capacity_var(self) -> float:
        """The SoC variance the capacity's prior adds, considered (ekf_health: its own consider term instead)."""
        return self.ks0 * self.ks0 * self._kappa_var

    def _cov3(self) -> np.ndarray:
        f = self.temp_factor
        return capacity_considered_cov(self.p00, self.p02 * f, self.p22 * f * f, self.ks0, self.ks2 * f,
                                       self._kappa_var)

    def model_state(self) -> ModelState:
        """rho (times the temperature factor) for the model predictor; the capacity as configured, with
        its prior uncertainty (``battery.capacity_rel_std``) considered through the filter's sensitivity
        to it.  (:meth:`health_state`'s numbers, built directly: the node publishes it with every estimate.)"""
        ev = self._cap_ev.posterior if self._cap_ev is not None else None
        if ev is not None:
            return self._evidence_model_state(*ev)
        return ModelState(self.soc, self.v_d, self.rho * self.temp_factor, 1.0, self._cov3())

    def _evidence_model_state(self, kappa: float, var: float) -> ModelState:
        """The model state with the capacity measured in flight (estimator.capacity_evidence): kappa (the drain
        rate) and its variance; the SoC and rho stay the filter's (the measurement comes from the same voltage
        the filter's SoC has followed: moving the SoC by its considered sensitivity, ks0 (kappa - 1), as well
        counts it twice, and measured worse: simulator nominal 0.96 -> 2.32 %, PyBaMM Ai2020 nominal 4.06 ->
        4.98 %)."""
        f = self.temp_factor
        cov = capacity_considered_cov(self.p00, self.p02 * f, self.p22 * f * f, self.ks0, self.ks2 * f, var)
        return ModelState(self.soc, self.v_d, self.rho * f, kappa, cov)

    def model_state_row(self) -> tuple:
        """:meth:`model_state`'s numbers without the arrays (the node sends them with every estimate)."""
        if type(self).model_state is not ResistanceEKF.model_state or (
                self._cap_ev is not None and self._cap_ev.posterior is not None):
            return super().model_state_row()  # a subclass's model state, or the capacity measured in flight
        f = self.temp_factor
        v, d0 = self._kappa_var, self.ks0
        d2 = self.ks2 * f
        return (self.soc, self.v_d, self.rho * f, 1.0, self.p00 + d0 * d0 * v, self.p02 * f + d0 * d2 * v, -d0 * v,
                self.p22 * f * f + d2 * d2 * v, -d2 * v, v, None, None, None, None)  # (= _cov3, by hand)

    def health_state(self):
        """rho (times the temperature factor) for the model predictor; the capacity as configured, its
        standard deviation the prior's (``battery.capacity_rel_std``: not learnt)."""
        from .estimator_base import HealthState
        f = self.temp_factor
        rho = self.rho * f
        cap = self.battery.capacity_total_ah
        cov = tuple(tuple(float(x) for x in row) for row in self._cov3())
        return HealthState(self.soc, self.v_d, rho, 1.0, cov, cap, cap * math.sqrt(self._kappa_var),
                           rho * self.r_int0, math.sqrt(self.p22) * f * self.r_int0, rho * self.r_d0,
                           self.battery.soh)


def make_ekf(battery: BatteryParams, est: EstimatorParams, initial_soc: float | None = None) -> BatteryEKF:
    """Registry factory of kind "ekf": the plain EKF, or with ``estimator.adapt_resistance`` the EKF
    that also tracks the resistance scale (here, so core/estimators.py does not import this module)."""
    if est.adapt_resistance:
        return ResistanceEKF(battery, est, initial_soc)
    return BatteryEKF(battery, est, initial_soc)


__all__ = ["ResistanceEKF", "make_ekf", "resistance_factor"]
