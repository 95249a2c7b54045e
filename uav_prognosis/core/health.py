"""Online battery health: an augmented EKF for SoC, V_d, resistance and capacity.

The pack ages in two ways the prognosis must know about (eq. 4 and the resistances
of eq. 2): its usable capacity C_T = C_0 * SoH fades, and its resistances grow.
A pack configured as new but flown aged makes the plain EKF of eq. 14 drift (it
integrates the current against the wrong capacity and explains the extra sag with
a wrong SoC), and every prediction built on it is late.

``HealthEKF`` estimates both in flight with the state vector

    x = [SoC, V_d, rho, kappa]

``rho`` [1] scales the configured resistances (R_int = rho R_int0, R_d = rho R_d0:
aging raises the ohmic and the diffusion resistance together; C_d stays, so the
RC time constant grows with R_d) and ``kappa`` [1] is
C_T0 / C_T, the inverse of the capacity relative to the configured one, which
enters the SoC equation linearly (eq. 1):

    SoC_k+1 = SoC_k - kappa I dt / (3600 C_T0)
    V_d,k+1 = a V_d,k + (1 - a) rho R_d0 I,          a = exp(-dt / (rho R_d0 C_d))
    rho, kappa: random walks (slow: they change over cycles, not within a flight)
    V_batt  = OCV(SoC) - V_d - rho R_int0 I                               (eq. 2)

rho is observable from every change in the current (the instantaneous dV/dI of the
speed changes); kappa from the SoC drifting away from the one the OCV reads back,
which takes a few minutes of discharge on the sloped part of the OCV.  Compared to
the plain EKF the V_d process noise is much lower (``health_q_vd``), otherwise V_d
would soak up the slow OCV mismatch that makes kappa observable.

The filter runs on block means of voltage and current over ``block_s`` (0.5 s; every
sample is its own block when the input is slower).  A current sensor's white noise
has no counterpart in the voltage (the pack responds to the true current), so fed
sample by sample at 100 Hz -- where the true current hardly moves between samples
but the noise does -- the filter reads the ohmic term through an errors-in-variables
regression and rho comes out biased low (about -8 % with 0.3 A noise), dragging the
SoC and kappa with it.  The block mean keeps the linear V-I relation intact and cuts
the noise variance by the number of samples; between block updates the reported SoC
moves on by Coulomb counting with the estimated capacity.  It also makes the filter
cheap per sample.

Beside it, at the same block rate, runs a 2-state companion on [SoC, V_d] with kappa = rho = 1:
the SoC if the pack is as configured (``HealthState.soc_nominal``), which the model predictor's
capacity model averaging uses under that hypothesis (see ``_nominal_step``).

Like :class:`BatteryEKF` the 4x4 algebra is expanded by hand on the 10 unique
elements of the symmetric P (``p01`` = P[0, 1], ...); ``test/test_health.py``
checks it against a numpy implementation of the same equations.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .estimator_base import BLOCK_EDGE_S, Estimate, EstimatorBase, ModelState
from .estimators import BatteryEKF
from .params import BatteryParams, EstimatorParams

#: clamps keeping a bad stretch of data from driving the health states to nonsense
RHO_RANGE = (0.2, 5.0)
KAPPA_RANGE = (0.5, 3.0)
SOC_RANGE = (0.0, 1.2)
#: std of the "SoC = 1" pseudo-measurement applied when the state passes full charge
SOC_SOFT_STD = 0.005
#: a carried SoC (health state file) is used only if the first voltage of the next flight puts the
#: SoC within this of it; further off, the pack was charged or swapped in between
CARRY_SOC_MAX_DIFF = 0.15
#: SoC std added to a carried SoC (relaxation, self-discharge, the gauge's own error between flights)
CARRY_SOC_STD = 0.02
STATE_FILE_VERSION = 1
#: the no-rise rule's warm-up: this many RC time constants (R_d C_d) after the first current step
WARMUP_TAU = 1.0
#: iterate the update (IEKF) when the innovation exceeds this many standard deviations (squared)
_IEKF_GATE2 = 3.0 ** 2
_IEKF_MAX_ITER = 8


@dataclass
class HealthState:
    """The health part of the state with its covariance (what the model predictor needs)."""
    soc: float
    v_d: float
    rho: float
    kappa: float
    cov: tuple  # 3x3 covariance of (soc, rho, kappa), row-major nested tuples
    capacity_ah: float  # estimated usable capacity C_T
    capacity_std_ah: float
    r_int_ohm: float
    r_int_std_ohm: float
    r_d_ohm: float
    soh: float  # C_T / C_0 of the configured new pack
    #: SoC (and its variance) of the companion filter that takes the pack as configured (kappa = rho
    #: = 1): the state under the model predictor's "pack as configured" hypothesis
    soc_nominal: float | None = None
    soc_nominal_var: float | None = None


class HealthEKF(EstimatorBase):
    """Augmented EKF on x = [SoC, V_d, rho, kappa] (see the module docstring)."""

    kind = "ekf_health"
    #: every dynamic attribute (what a rebuild must carry: state() / restore()); the companion
    #: filter's own state goes under "nominal"
    STATE_FIELDS = ("s", "v_d", "rho", "kappa", "p00", "p01", "p02", "p03", "p11", "p12", "p13", "p22", "p23",
                    "p33", "last_innovation", "updates", "_sv", "_si", "_sii", "_st", "_sq", "_n", "_t_blk0",
                    "_dt_last", "_q", "_q_state", "_t_state", "rho_free", "kappa_free", "rise_clips", "_i_prev",
                    "_q_kappa0", "_k_sig", "_s_low", "_s_rel", "_t_rho_free", "_s_init", "_carried", "carried_soc",
                    "_flights")
    _BASE_STATE = EstimatorBase._BASE_FIELDS
    _NOMINAL_STATE = ("soc", "v_d", "p00", "p01", "p11", "last_innovation")

    def __init__(self, battery: BatteryParams, est: EstimatorParams, initial_soc: float | None = None):
        super().__init__(battery, est)
        self.s = est.initial_soc if initial_soc is None else float(initial_soc)
        self.v_d = 0.0
        self.rho = 1.0
        self.kappa = 1.0
        self.p00 = est.initial_soc_std ** 2
        self.p11 = est.initial_vd_std_v ** 2
        self.p22 = est.health_initial_r_scale_std ** 2
        self.p33 = est.health_initial_capacity_std ** 2
        self.kappa_prior_std = est.health_initial_capacity_std  # read by the model predictor's model averaging
        self.p01 = self.p02 = self.p03 = self.p12 = self.p13 = self.p23 = 0.0
        q_soc, _q_vd, r = est.effective_covariances()
        self._qs = q_soc / est.q_ref_dt_s
        self._qv = est.health_q_vd / est.q_ref_dt_s
        self._qr = est.health_q_r_scale  # per second
        self._qk = est.health_q_capacity
        self.r = r
        self.r_int0 = battery.r_int_ohm
        self.r_d0 = battery.r_d_ohm
        self.tau0 = battery.r_d_ohm * battery.c_d_f  # R_d C_d of the configured pack
        self.last_innovation = 0.0
        self._v1 = self.ocv.voltage(1.0)
        self._slope1 = self.ocv.slope(1.0)
        self.block_s = est.health_block_s
        self.updates = 0
        self._sv = self._si = self._sii = self._st = self._sq = 0.0  # block sums
        self._n = 0
        self._t_blk0 = 0.0
        self._dt_last = 0.0
        self._q = 0.0  # charge counted since the first sample [A s]
        self._q_state = 0.0  # ... up to the time of the filter state
        self._t_state = 0.0
        # observability gating (see _close_block)
        self.rho_free = False
        self.kappa_free = False
        self.rise_clips = 0
        self._i_prev = None
        self._di_min = est.health_r_min_step_c * battery.capacity_ah
        self._i_rest = est.health_rest_c * battery.capacity_ah
        self._k_err = math.sqrt(2.0) * battery.ocv_error_v * battery.cells
        self._q_kappa0 = 0.0
        self._k_sig = 0.0  # largest OCV signature [V] of the charge counted since _q_kappa0
        # no SoC rise during a discharge (see _close_block)
        self._s_low = self._s_rel = math.inf
        self._t_rho_free = None
        self._s_init = self.s  # the initial SoC, counted down (the warm-up's no-rise bound)
        self._rise_tol = est.health_soc_rise_tol
        # companion filter on [SoC, V_d]: the same equations with kappa = rho = 1, i.e. the SoC
        # under the hypothesis "the pack is as configured" (see _nominal_step)
        self._carried = None  # (soc, var, ...) of a health state file, checked at the first sample
        self.carried_soc = None  # after the first sample: whether the carried SoC was taken
        self._flights = 0
        # (eq. 14's plain EKF, fed the same block means, with its own V_d process noise)
        self.nominal = BatteryEKF(battery, est.replace(profile="custom", q_soc=q_soc, q_vd=est.health_nominal_q_vd,
                                                       r_v2=r), self.s)
        self._g_upd = -1  # block update the gate's OCV linearisation was made at
        self._g_s = self._g_e = self._g_c0 = 0.0

    @property
    def soc(self) -> float:
        """The SoC of the filter state, clamped to [0, 1] (the state ``s`` may pass 1 a little)."""
        s = self.s
        return 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)

    @soc.setter
    def soc(self, value: float) -> None:
        self.s = self.nominal.soc = float(value)  # the companion filter continues from it as well
        self._s_init = self.s

    # -- filter ------------------------------------------------------------------------------
    def predict(self, dt: float, i: float) -> None:
        rho = self.rho
        x = dt / (rho * self.tau0)
        a = math.exp(-x)
        g = -i * dt / self.capacity_as  # d SoC' / d kappa
        vinf = rho * self.r_d0 * i  # V_d settles here
        hh = (1.0 - a) * self.r_d0 * i + a * x / rho * (self.v_d - vinf)  # d V_d' / d rho
        self.s += g * self.kappa
        self.v_d = a * self.v_d + (1.0 - a) * vinf
        p00, p01, p02, p03 = self.p00, self.p01, self.p02, self.p03
        p11, p12, p13, p22, p23, p33 = self.p11, self.p12, self.p13, self.p22, self.p23, self.p33
        # P' = F P F^T + Q with F = [[1,0,0,g],[0,a,hh,0],[0,0,1,0],[0,0,0,1]]
        r0_1, r0_2, r0_3 = p01 + g * p13, p02 + g * p23, p03 + g * p33  # row 0 of F P
        self.p00 = p00 + 2.0 * g * p03 + g * g * p33 + self._qs * dt
        self.p01 = a * r0_1 + hh * r0_2
        self.p02 = r0_2
        self.p03 = r0_3
        self.p11 = a * a * p11 + 2.0 * a * hh * p12 + hh * hh * p22 + self._qv * dt
        self.p12 = a * p12 + hh * p22
        self.p13 = a * p13 + hh * p23
        self.p22 = p22 + self._qr * dt
        self.p33 = p33 + self._qk * dt

    def _ocv(self, s: float) -> tuple[float, float]:
        """OCV and its slope; linear extension above full charge."""
        if s <= 1.0:
            return self.ocv.voltage_slope(s)
        return self._v1 + self._slope1 * (s - 1.0), self._slope1

    def correct(self, v: float, i: float, r: float | None = None, var_i: float = 0.0,
                free_rho: bool = True, free_kappa: bool = True, s_max: float | None = None) -> None:
        """Measurement update with terminal voltage v, current i and (optionally) the variance
        var_i of the current's noise.

        The measured current enters H and h, the pack's response the true one; their noise
        correlates the innovation with the gain (errors in variables) and drags rho low by
        rho R_int0^2 var_i P[:, rho] / S per update.  That expected drift is added back
        (bias-compensated update, as in bias-compensated least squares).
        """
        s0, vd0, rho0 = self.s, self.v_d, self.rho
        e, c0 = self._ocv(s0)
        c2 = -self.r_int0 * i  # H = [c0, -1, c2, 0]
        r = self.r if r is None else r
        p00, p01, p02, p03 = self.p00, self.p01, self.p02, self.p03
        p11, p12, p13, p22, p23, p33 = self.p11, self.p12, self.p13, self.p22, self.p23, self.p33
        p0c = p01 - c2 * p02  # rows of P H^T without the c0 part
        p1c = p11 - c2 * p12
        p2c = p12 - c2 * p22
        p3c = p13 - c2 * p23
        y = v - (e - vd0 - rho0 * self.r_int0 * i)
        self.last_innovation = y
        s, v_d, rho = s0, vd0, rho0
        for it in range(_IEKF_MAX_ITER):
            u0 = c0 * p00 - p0c  # P H^T
            u1 = c0 * p01 - p1c
            u2 = c0 * p02 - p2c
            u3 = c0 * p03 - p3c
            S = c0 * u0 - u1 + c2 * u2 + r
            # iterated EKF: relinearise the OCV about the updated SoC while the update moves it
            # far (a wrong initial SoC puts the prior where the OCV slope is not the posterior's;
            # a single EKF step then leaves half the voltage error to rho and V_d)
            yi = y if it == 0 else v - (self._ocv(s)[0] - v_d - rho * self.r_int0 * i) \
                - (c0 * (s0 - s) - (vd0 - v_d) + c2 * (rho0 - rho))
            f = yi / S
            s_new = s0 + u0 * f
            v_d = vd0 + u1 * f
            rho = rho0 + u2 * f if free_rho else rho0
            kap = self.kappa + u3 * f if free_kappa else self.kappa
            if it == 0 and y * y < _IEKF_GATE2 * S:
                s = s_new
                break
            done = abs(s_new - s) < 1e-4
            s = min(max(s_new, 0.0), SOC_RANGE[1])
            if done:
                break
            c0 = self._ocv(s)[1]
        if var_i > 0.0:
            comp = rho0 * self.r_int0 * self.r_int0 * var_i / S
            s += comp * p02
            v_d += comp * p12
            if free_rho:
                rho += comp * p22
            if free_kappa:
                kap += comp * p23
        # P - K S K^T = P - u u^T / S (symmetric by construction, as in BatteryEKF)
        iS = 1.0 / S
        x = p00 - u0 * u0 * iS
        self.p00 = x if x > 1e-14 else 1e-14
        self.p01 = p01 - u0 * u1 * iS
        self.p02 = p02 - u0 * u2 * iS
        self.p03 = p03 - u0 * u3 * iS
        x = p11 - u1 * u1 * iS
        self.p11 = x if x > 1e-14 else 1e-14
        self.p12 = p12 - u1 * u2 * iS
        self.p13 = p13 - u1 * u3 * iS
        # a parameter the data do not constrain yet is a "consider" state (Schmidt-Kalman): its
        # estimate and variance stay, its cross-covariances update, so the SoC's variance keeps
        # the parameter's uncertainty
        if free_rho:
            x = p22 - u2 * u2 * iS
            self.p22 = x if x > 1e-14 else 1e-14
        if free_rho or free_kappa:
            self.p23 = p23 - u2 * u3 * iS
        if free_kappa:
            x = p33 - u3 * u3 * iS
            self.p33 = x if x > 1e-14 else 1e-14
        # The internal SoC may pass 1 a little (the OCV is extended linearly there; the
        # reported SoC is clamped).  Clamping the state at 1 would bias the health states: a
        # full pack sits at the bound, noise pushes the update above it half the time, and each
        # clamp leaves rho and kappa where an SoC that was then taken back had put them.
        if s_max is not None and s > s_max:
            # no SoC rise during a discharge: project the estimate onto s = s_max along the
            # posterior covariance (the states correlated with the SoC move with it; the
            # covariance stays, the constraint adds no information)
            d = (s - s_max) / self.p00
            s = s_max
            v_d -= self.p01 * d
            if free_rho:
                rho -= self.p02 * d
            if free_kappa:
                kap -= self.p03 * d
            self.rise_clips += 1
        lo, hi = SOC_RANGE
        s = lo if s < lo else (hi if s > hi else s)
        self.s = s
        self.v_d = v_d
        if s > 1.0 and SOC_SOFT_STD > 0.0:
            rho, kap = self._soft_full(rho, kap, free_rho, free_kappa)
        lo, hi = RHO_RANGE
        self.rho = lo if rho < lo else (hi if rho > hi else rho)
        lo, hi = KAPPA_RANGE
        self.kappa = lo if kap < lo else (hi if kap > hi else kap)

    def _soft_full(self, rho: float, kap: float, free_rho: bool = True, free_kappa: bool = True
                   ) -> tuple[float, float]:
        """Pseudo-measurement SoC = 1 (std SOC_SOFT_STD) when the state passed full charge.

        A soft constraint: a proper Kalman update, so the states correlated with the SoC move
        with it, where a clamp would leave them where an SoC that was then taken back had put
        them.  Needed when the pack's first response differs from the model (a cell with no
        instantaneous ohmic drop reads as 'more than full' at the first sample).
        """
        u0, u1, u2, u3 = self.p00, self.p01, self.p02, self.p03
        S = u0 + SOC_SOFT_STD * SOC_SOFT_STD
        f = (1.0 - self.s) / S
        self.s += u0 * f
        self.v_d += u1 * f
        if free_rho:
            rho += u2 * f
        if free_kappa:
            kap += u3 * f
        iS = 1.0 / S
        self.p00 = max(self.p00 - u0 * u0 * iS, 1e-14)
        self.p01 -= u0 * u1 * iS
        self.p02 -= u0 * u2 * iS
        self.p03 -= u0 * u3 * iS
        self.p11 = max(self.p11 - u1 * u1 * iS, 1e-14)
        self.p12 -= u1 * u2 * iS
        self.p13 -= u1 * u3 * iS
        if free_rho:
            self.p22 = max(self.p22 - u2 * u2 * iS, 1e-14)
        if free_rho or free_kappa:
            self.p23 -= u2 * u3 * iS
        if free_kappa:
            self.p33 = max(self.p33 - u3 * u3 * iS, 1e-14)
        return rho, kap

    def _sample_innovation(self, dt: float, v: float, i: float) -> tuple[float, float]:
        """(y, S) of one sample against the state counted on to it (the shared gate, estimators._Base).

        The OCV is linearised about the state of the last block update (recomputed once per
        block), so the gate costs a few multiplications per sample."""
        if self._g_upd != self.updates:
            self._g_upd = self.updates
            self._g_s = self.s
            self._g_e, self._g_c0 = self._ocv(self.s)
        c0 = self._g_c0
        soc = self.s - self.kappa * (self._q + self.i_last * dt - self._q_state) / self.capacity_as
        c2 = self.r_int0 * i
        y = v - (self._g_e + c0 * (soc - self._g_s) - self.v_d - self.rho * c2)
        S = c0 * c0 * self.p00 - 2.0 * c0 * self.p01 + self.p11 + c2 * c2 * self.p22 + self.r
        return y, S

    def _widen(self, y: float, S: float) -> None:
        """Inflate the SoC and V_d variances (of both filters) so the innovation y fits."""
        c0 = self._g_c0 if self._g_upd == self.updates else self._ocv(self.s)[1]
        extra = max(y * y - S, 0.0)
        ds = min(extra / (c0 * c0), 1.0) if c0 > 1e-9 else 0.0
        self.p00 += ds
        self.p11 += extra
        self.p01 = self.p02 = self.p03 = self.p12 = self.p13 = 0.0
        nom = self.nominal
        nom.p00 += ds
        nom.p11 += extra
        nom.p01 = 0.0

    def update(self, t_s: float, v: float, i: float) -> Estimate | None:
        dt = self._admit(t_s, v, i)
        if dt is None:
            return None
        if self._carried is not None:
            self._take_carried_soc(v, i)
        if self.t_last is not None and not self._gate(t_s, *self._sample_innovation(dt, v, i),
                                                      self.rho * self.r_int0):
            return None
        if dt:
            self._q += self.i_last * dt  # counted charge (ZOH, as eq. 1)
            self._dt_last = dt
        else:
            self._t_state = t_s
        if self._n == 0:
            self._t_blk0 = t_s
        self._n += 1
        self._sv += v
        self._si += i
        self._sii += i * i
        self._st += t_s
        self._sq += self._q
        # close the block when the next sample would fall past it (BLOCK_EDGE_S: not on the rounding)
        if self.t_last is None or t_s - self._t_blk0 + self._dt_last >= self.block_s - BLOCK_EDGE_S:
            self._close_block()
        self._accepted(t_s, i)
        # between filter updates the SoC moves on by Coulomb counting with the estimated capacity
        soc = self.s - self.kappa * (self._q - self._q_state) / self.capacity_as
        soc = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
        return Estimate(t_s, soc, self.p00, self.v_d,
                        self.ocv.voltage(soc) - self.v_d - self.rho * self.r_int0 * i,
                        capacity_ah=self.battery.capacity_total_ah / self.kappa,
                        r_int_ohm=self.rho * self.r_int0)

    def _close_block(self) -> None:
        """One EKF step with the block's mean voltage and current, placed at its mean sample time.

        Placing it at the block's end instead biases kappa by about 1 % early in the flight,
        while V_d is still charging.  The charge to the mean time is the mean of the counted
        charge over the block's samples (it grows linearly within a block).
        """
        n = self._n
        t_m = self._st / n
        q_m = self._sq / n
        i_m = self._si / n
        dt = t_m - self._t_state
        if dt > 0.0:
            s_before = self.s
            self.predict(dt, (q_m - self._q_state) / dt)
            self._s_rel += self.s - s_before  # the Coulomb-counting bounds move down with the count
            self._s_init += self.s - s_before
        # variance of the block's mean current from its own spread (white sensor noise)
        var_i = max(self._sii / n - i_m * i_m, 0.0) / (n - 1) if n > 1 else 0.0
        # observability gates: rho from the current's steps (dV/dI), kappa once the charge counted
        # since the start carries an OCV signature above the OCV model's own error
        if self._t_rho_free is None and self._i_prev is not None and abs(i_m - self._i_prev) >= self._di_min:
            self.rho_free = True  # (or already, from a health state file)
            self._t_rho_free = t_m  # this flight's first current step: the no-rise warm-up starts
        self._i_prev = i_m
        if not self.kappa_free:
            c0 = abs(self.ocv.slope(self.s) if self.s <= 1.0 else self._slope1)
            sig = self._k_sig = max(self._k_sig, c0 * abs(q_m - self._q_kappa0) / self.capacity_as)
            if sig > 0.0 and (self._k_err / sig) ** 2 <= self.p33:
                self.kappa_free = True
        # No SoC rise during a discharge.  Until the resistance has been seen for WARMUP_TAU RC time
        # constants (from the first current step) a first sample under load has split its sag between
        # SoC and resistance by the priors alone: the SoC may come back up, but not above the initial
        # SoC counted down (an R x3 pack at 5C read 0.16 low at its first sample).  Then: not above the
        # lowest SoC so far, nor above Coulomb counting from any earlier estimate's +2 sigma bound.
        discharging = i_m > self._i_rest
        warm = self._t_rho_free is not None and t_m - self._t_rho_free >= WARMUP_TAU * self.tau0
        s_max = None
        if discharging:
            if warm:
                self._s_low = min(self._s_low, self.s)  # the reported SoC counted down to this block
                s_max = min(self._s_low, self._s_rel) + self._rise_tol
            else:
                s_max = self._s_init + self._rise_tol
        self.correct(self._sv / n, i_m, self.r / n, var_i, self.rho_free, self.kappa_free, s_max)
        if discharging and warm:
            self._s_low = min(self._s_low, self.s)
            self._s_rel = min(self._s_rel, self.s + 2.0 * math.sqrt(self.p00))
        else:
            self._s_low, self._s_rel = self.s, self.s + 2.0 * math.sqrt(self.p00)
        self._nominal_step(dt, (q_m - self._q_state) / dt if dt > 0.0 else 0.0, self._sv / n, i_m, self.r / n)
        self._t_state = t_m
        self._q_state = q_m
        self.updates += 1
        self._sv = self._si = self._sii = self._st = self._sq = 0.0
        self._n = 0

    def _nominal_step(self, dt: float, i_dt: float, v: float, i: float, r: float) -> None:
        """Predict (charge over dt at mean current i_dt) and correct (block means v, i) the companion
        filter: this filter's equations with kappa and rho fixed at 1 (the configured pack) and
        its own V_d process noise (``health_nominal_q_vd``).

        It gives the model predictor the SoC under its "pack as configured" hypothesis.  Reading
        that SoC off the 4-state posterior by conditioning on kappa = 1 is exact only while the
        model is: where the pack differs from the model in ways it cannot express (a second,
        slower RC pair, a resistance that rises near empty) the free rho and kappa take up the
        mismatch -- on ProgPy's BatteryCircuit cell rho reads 1-2 % low from the fast dV/dI and
        kappa 1-2 % high -- and both pull the SoC low, -0.02 near empty (FE -2 % of the flight),
        which the conditioning undoes only in part.  One 2-state step per block: no cost per sample.
        """
        if dt > 0.0:
            self.nominal.predict(dt, i_dt)
        self.nominal.correct(v, i, r)

    def reported_soc(self) -> float:
        """The SoC as :meth:`update` reports it: the filter state counted on since its last block."""
        soc = self.s - self.kappa * (self._q - self._q_state) / self.capacity_as
        return 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)

    def soc_nominal(self) -> float:
        """The companion filter's SoC now (counted on from its last block), clamped to [0, 1]."""
        s = self.nominal.soc - (self._q - self._q_state) / self.capacity_as
        return 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)

    def model_state(self) -> ModelState:
        cov = np.array([[self.p00, self.p02, self.p03], [self.p02, self.p22, self.p23],
                        [self.p03, self.p23, self.p33]], dtype=float)
        return ModelState(self.reported_soc(), self.v_d, self.rho, self.kappa, cov, self.soc_nominal(),
                          self.nominal.p00, self.kappa_prior_std, self.battery.capacity_total_ah / self.kappa)

    def _restore_common(self, soc: float, v_d: float, soc_var: float | None) -> None:
        self.soc = soc  # the filter state and its companion
        self.v_d = self.nominal.v_d = v_d
        if soc_var is not None and soc_var > 0.0:
            self.p00 = self.nominal.p00 = soc_var
            self.p01 = self.p02 = self.p03 = self.nominal.p01 = 0.0
        self.nominal.t_last, self.nominal.i_last = self.t_last, self.i_last

    # -- whole state: a rebuild with new parameters continues exactly -----------------------
    def state(self) -> dict:
        """The whole dynamic state (filter, covariance, gates, block sums, clock, counters and the
        companion filter), a copy: :meth:`restore` on a new HealthEKF continues exactly."""
        import copy
        vals = {k: copy.deepcopy(getattr(self, k)) for k in self._BASE_STATE + self.STATE_FIELDS}
        vals["nominal"] = {k: getattr(self.nominal, k) for k in self._NOMINAL_STATE}
        return {"kind": self.kind, "values": vals}

    def restore(self, state: dict) -> None:
        """Continue from :meth:`state` of a HealthEKF (the parameters are this one's); from another
        kind's state only the common part (clock, counters, SoC, V_d, SoC variance)."""
        import copy
        if state.get("kind") != self.kind:
            return super().restore(state)
        vals = dict(state["values"])
        for k, v in vals.pop("nominal").items():
            setattr(self.nominal, k, v)
        for k, v in vals.items():
            setattr(self, k, copy.deepcopy(v))
        self.nominal.t_last, self.nominal.i_last = self.t_last, self.i_last

    # -- health state file: carried from one flight of a pack to the next -------------------
    def save_state(self, t_end_s: float | None = None, t_end_is_epoch: bool = False,
                   pack_id: str | None = None) -> dict:
        """The pack's health after this flight as the JSON object of the health state file
        (schema in the README, "Health state file"): absolute capacity and resistance with their
        standard deviations, the SoC at ``t_end_s`` (the stamp of the last sample), the gates."""
        h = self.health_state()
        return {"version": STATE_FILE_VERSION, "pack_id": pack_id,
                "t_end_s": None if t_end_s is None else float(t_end_s), "t_end_is_epoch": bool(t_end_is_epoch),
                "capacity_ah": h.capacity_ah, "capacity_std_ah": h.capacity_std_ah,
                "r_int_ohm": h.r_int_ohm, "r_int_std_ohm": h.r_int_std_ohm, "r_d_ohm": h.r_d_ohm,
                "soc": self.reported_soc(), "soc_std": math.sqrt(self.p00), "flights": self._flights + 1,
                "r_scale": self.rho, "r_scale_std": math.sqrt(self.p22),
                "configured_capacity_ah": self.battery.capacity_total_ah,
                "capacity_learned": self.kappa_free, "resistance_learned": self.rho_free,
                "capacity_signature_v": self._k_sig,
                "capacity_throughput_ah": abs(self._q - self._q_kappa0) / 3600.0}

    def load_state(self, d: dict, t_start_s: float | None = None, t_start_is_epoch: bool = False) -> None:
        """Start from a health state file's object (:meth:`save_state`), before the first sample.

        V_d starts at 0 (a rested pack) whatever the gap: on the real Phantom 3 chains the model's
        V_d at the end of a flight carried over the 10 s to the next one made the SoC worse (chain
        3 -> 1 -> 0: worst 0.061 against 0.033), it holds model mismatch, not only polarisation.
        ``t_start_s`` (the first sample's stamp, on the clock of the file's ``t_end_s``) is kept
        for the gap checks a caller may want; it does not change the state.

        Capacity and resistance are carried as absolute values (a changed configuration rescales
        kappa and rho), with their variances and gates; the SoC is carried only if the first
        sample's voltage agrees with it (see ``CARRY_SOC_MAX_DIFF``), and with it the charge
        counted towards the capacity gate.
        """
        if int(d.get("version", 0)) != STATE_FILE_VERSION:
            raise ValueError(f"health state file version {d.get('version')!r}: expected {STATE_FILE_VERSION}")
        if self.t_last is not None:
            raise ValueError("load_state: the estimator has already taken samples")
        cap, cap_std = float(d["capacity_ah"]), float(d["capacity_std_ah"])
        r, r_std = float(d["r_int_ohm"]), float(d["r_int_std_ohm"])
        if not (cap > 0.0 and r > 0.0 and cap_std >= 0.0 and r_std >= 0.0):
            raise ValueError("health state file: capacity_ah and r_int_ohm must be > 0, their std >= 0")
        lo, hi = KAPPA_RANGE
        self.kappa = min(max(self.battery.capacity_total_ah / cap, lo), hi)
        self.p33 = max((self.kappa * cap_std / cap) ** 2, 1e-14)
        if self.r_int0 > 0.0:
            lo, hi = RHO_RANGE
            self.rho = min(max(r / self.r_int0, lo), hi)
            self.p22 = max((r_std / self.r_int0) ** 2, 1e-14)
        self.p02 = self.p03 = self.p12 = self.p13 = self.p23 = 0.0
        self.kappa_free = bool(d.get("capacity_learned", False))
        self.rho_free = bool(d.get("resistance_learned", False))
        self._flights = int(d.get("flights", 0))
        soc = d.get("soc")
        if soc is not None and math.isfinite(float(soc)):
            self._carried = (float(soc), float(d.get("soc_std") or 0.0) ** 2 + CARRY_SOC_STD ** 2,
                             float(d.get("capacity_signature_v") or 0.0),
                             3600.0 * float(d.get("capacity_throughput_ah") or 0.0))

    def _take_carried_soc(self, v: float, i: float) -> None:
        """At the first sample: continue from the carried SoC if the voltage agrees with it."""
        soc, var, sig, q_through = self._carried
        self._carried = None
        r = self.rho * (self.r_int0 + (self.r_d0 if abs(i) > self._i_rest else 0.0))
        soc_v = self.ocv.soc_from_voltage(v + r * i) if self.ocv.monotone else soc
        self.carried_soc = abs(soc_v - soc) <= CARRY_SOC_MAX_DIFF
        if self.carried_soc:
            self.soc = soc
            self.p00 = self.nominal.p00 = var
            self.p01 = self.p02 = self.p03 = self.nominal.p01 = 0.0
            self._k_sig = sig  # the discharge goes on: so does the charge counted for the capacity gate
            self._q_kappa0 = -q_through

    # -- health read-out ---------------------------------------------------------------------
    def health_state(self) -> HealthState:
        k = self.kappa
        cap0 = self.battery.capacity_total_ah
        cap = cap0 / k
        cap_std = cap0 * math.sqrt(self.p33) / (k * k)
        cov = ((self.p00, self.p02, self.p03), (self.p02, self.p22, self.p23), (self.p03, self.p23, self.p33))
        return HealthState(self.soc, self.v_d, self.rho, k, cov, cap, cap_std, self.rho * self.r_int0,
                           math.sqrt(self.p22) * self.r_int0, self.rho * self.r_d0,
                           cap / self.battery.capacity_ah, self.soc_nominal(), self.nominal.p00)


def read_state_file(path) -> dict:
    """A health state file (JSON object of :meth:`HealthEKF.save_state`); ValueError says why not."""
    import json
    try:
        with open(path) as f:
            d = json.load(f)
    except (OSError, ValueError) as e:
        raise ValueError(f"{path}: cannot read the health state file ({e})") from None
    if not isinstance(d, dict) or d.get("version") != STATE_FILE_VERSION or not {"capacity_ah", "r_int_ohm"} <= set(d):
        raise ValueError(f"{path}: not a version {STATE_FILE_VERSION} health state file")
    return d


def write_state_file(path, d: dict) -> None:
    """Write a health state file atomically (a crash leaves the previous one)."""
    import json
    import os
    import tempfile
    path = os.fspath(path)
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), prefix=".health-", suffix=".json")
    try:
        with os.fdopen(fd, "w") as f:
            json.dump(d, f, indent=1)
            f.write("\n")
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def health_of(estimator) -> HealthState | None:
    """The health state of an estimator that has one (``ekf_health``), else None."""
    f = getattr(estimator, "health_state", None)
    return f() if f is not None else None
