"""Online battery health: the default EKF plus the pack's capacity, learned only where observable.

``HealthEKF`` (``estimator.kind: ekf_health``) *is* the default estimator,
:class:`~.ekf_adaptive.ResistanceEKF` on [SoC, V_d, rho] (rho scales R_int and R_d, learnt from
the current's steps), with one more state, ``kappa`` = C_T0 / C_T (the configured over the usable
capacity), which enters the SoC equation linearly (eq. 1):

    SoC_k+1 = SoC_k - kappa I dt / (3600 C_T0)
    kappa: random walk (``health_q_capacity``; it changes over cycles, not within a flight)

Until the data constrain the capacity, kappa is a known constant of the filter (no cross
covariance, the SoC equation uses the capacity as configured or as carried from the pack's last
flight): the filter then gives exactly the default EKF's numbers, by construction.  Its gate
opens once the charge counted since the SoC was last known carries an OCV signature
|dOCV/dSoC| dQ / C_T0 above what the OCV model's own error can explain at the prior's width
(``sqrt(2) battery.ocv_error_v cells / health_initial_capacity_std``; ``ocv_error_v`` per
chemistry preset: lipo/liion 0.01 V, lihv 0.04 V per cell, not fitted).  At the opening the
SoC's dependence on kappa over that charge enters the covariance (P_s,kappa = -dQ/C_T0 P_kappa,
P_ss += (dQ/C_T0)^2 P_kappa) and from then on the voltage updates move kappa with the SoC.

Between flights (the health state file, ``replay --health-in/--health-out``, the ``batch``
logbook) the capacity has a second, cross-flight estimate: the SoC read from the rested pack's
OCV at the start of a flight, the same at the start of a later flight after a rest, and the charge
counted between them give C = dQ / dSoC, with a standard deviation from the OCV error at both ends
and the current sensor's gain error (:meth:`HealthEKF._cross_flight_capacity`), fused with the
carried capacity as a Kalman update of kappa.

The "pack as configured" hypothesis of the model predictor's capacity averaging is the posterior
conditioned on kappa = 1 (``soc_nominal``): while the gate is closed (and no other capacity is
carried) that is the filter itself, i.e. the default EKF.
"""
from __future__ import annotations

import math

import numpy as np

from .ekf_adaptive import ResistanceEKF
from .estimator_base import HealthState, ModelState  # noqa: F401 (HealthState: re-exported)
from .params import BatteryParams, EstimatorParams

#: clamps keeping a bad stretch of data from driving the health states to nonsense
RHO_RANGE = (0.2, 5.0)
KAPPA_RANGE = (0.5, 3.0)
#: a carried SoC (health state file) is used only if the first voltage of the next flight puts the
#: SoC within this of it; further off, the pack was charged or swapped in between
CARRY_SOC_MAX_DIFF = 0.15
#: SoC std added to a carried SoC (relaxation, self-discharge, the gauge's own error between flights)
CARRY_SOC_STD = 0.02
STATE_FILE_VERSION = 1
#: a pack is taken as rested at a flight's first sample after this long without load [s]
REST_MIN_S = 120.0
#: a flight's first sample reads the rested OCV (less R_int I) at currents up to this [C] (idle)
REST_MAX_C = 0.25
#: relative std of the counted charge (current sensor gain) in the cross-flight capacity estimate
CURRENT_GAIN_STD = 0.03


class HealthEKF(ResistanceEKF):
    """The default EKF (:class:`ResistanceEKF`) plus the capacity state kappa (module docstring)."""

    kind = "ekf_health"
    CAPACITY_EVIDENCE = False  # (it learns the capacity itself)
    STATE_FIELDS = ResistanceEKF.STATE_FIELDS + (
        "kappa", "p03", "p13", "p23", "p33", "capacity_as", "_qr", "_qv", "kappa_free", "rho_free", "_q", "_q_kappa0",
        "_k_sig", "_carried", "carried_soc", "_flights", "_rest0", "cross_flight")

    def __init__(self, battery: BatteryParams, est: EstimatorParams, initial_soc: float | None = None):
        super().__init__(battery, est, initial_soc)
        self.kappa = 1.0
        self.p03 = self.p13 = self.p23 = 0.0
        self.p33 = est.health_initial_capacity_std ** 2
        self.kappa_prior_std = est.health_initial_capacity_std  # read by the model predictor's model averaging
        self._qk = est.health_q_capacity
        self._qr_slow = est.health_q_r_scale  # random walks of rho and V_d once the capacity gate is open
        self._qv_slow = est.health_q_vd / est.q_ref_dt_s
        self._c0_as = self.capacity_as  # the configured capacity [A s]
        self.kappa_free = False
        self.rho_free = False
        self._q = 0.0  # charge counted since the first sample [A s]
        self._q_kappa0 = 0.0  # ... where the capacity gate's count starts
        self._k_sig = 0.0  # largest OCV signature [V] of the charge counted since _q_kappa0
        self._k_err = math.sqrt(2.0) * battery.ocv_error_v * battery.cells
        self._i_rest = est.health_rest_c * battery.capacity_ah
        self._carried = None  # a health state file's (soc, var, signature, throughput, rest), at the first sample
        self.carried_soc = None  # after the first sample: whether the carried SoC was taken
        self._flights = 0
        # the chain's first rested-OCV reading: (SoC, variance, charge counted [A s] at it, capacity and its
        # std then [Ah]: the prior the cross-flight estimate over the whole span is fused with)
        self._rest0 = None
        self.cross_flight = None  # the last cross-flight capacity measurement (dict), if any
        self._last_proj = 0.0

    def restore(self, state: dict) -> None:
        super().restore(state)
        self.capacity_as = self._c0_as / self.kappa  # this configuration's capacity, scaled
        if self.kappa_free:
            self._slow()

    # -- filter ------------------------------------------------------------------------------
    def predict(self, dt: float, i: float) -> None:
        self._q += i * dt
        if not self.kappa_free:
            return super().predict(dt, i)
        # kappa's rows of F P F^T + Q, F = [[1,0,0,g],[0,a,b,0],[0,0,1,0],[0,0,0,1]]
        g = -i * dt / self._c0_as
        a = math.exp(-dt / self.tau)
        b = (1.0 - a) * self.temp_factor * self.r_d0 * i
        p03, p13, p23, p33 = self.p03, self.p13, self.p23, self.p33
        super().predict(dt, i)
        self.p00 += 2.0 * g * p03 + g * g * p33
        self.p01 += g * (a * p13 + b * p23)
        self.p02 += g * p23
        self.p03 = p03 + g * p33
        self.p13 = a * p13 + b * p23
        self.p33 = p33 + self._qk * dt

    def correct(self, v: float, i: float) -> None:
        if self.p00 <= self._gate_var:
            self.rho_free = True
        if not self.kappa_free:
            self._capacity_gate()
            if not self.kappa_free:
                return super().correct(v, i)
        dq = self._q - self._q_kappa0  # the signature goes on growing (kappa_var's floor)
        self._k_sig = max(self._k_sig, abs(self.ocv.slope(self.soc)) * abs(dq) / self._c0_as)
        p03, p13, p23 = self.p03, self.p13, self.p23
        self._last_proj = 0.0
        super().correct(v, i)
        g, c0, c2, S, u0, u1, u2 = self._last_gain
        if c2 == 0.0:
            p23 = 0.0  # rho held for this update (a known constant): its cross terms dropped
        u3 = c0 * p03 - p13 + c2 * p23  # P[3, :] H^T, H = [c0, -1, c2, 0]
        iS = 1.0 / S
        self.p03 = p03 - u0 * u3 * iS
        self.p13 = p13 - u1 * u3 * iS
        self.p23 = p23 - u2 * u3 * iS
        self.p33 = max(self.p33 - u3 * u3 * iS, 1e-14)
        kap = self.kappa + u3 * g - self.p03 * self._last_proj  # (with the projection onto SoC = 1)
        lo, hi = KAPPA_RANGE
        self.kappa = lo if kap < lo else (hi if kap > hi else kap)
        self.capacity_as = self._c0_as / self.kappa

    def _capacity_gate(self) -> None:
        """Open the capacity gate once the counted charge's OCV signature exceeds the OCV error at
        the prior's width; the SoC's dependence on kappa over that charge enters the covariance."""
        dq = self._q - self._q_kappa0
        c0 = abs(self.ocv.slope(self.soc))
        sig = self._k_sig = max(self._k_sig, c0 * abs(dq) / self._c0_as)
        if sig > 0.0 and (self._k_err / sig) ** 2 <= self.p33:
            self._slow()
            self.p00, self.p03 = self._consider()
            self.kappa_free = True
            self.p13 = self.p23 = 0.0

    def _slow(self) -> None:
        """With the capacity gate open: a slow resistance and a slow V_d (random walks
        ``health_q_r_scale``, ``health_q_vd``), so neither soaks up the slow OCV drift that tells
        the capacity."""
        self._qr, self._qv = self._qr_slow, self._qv_slow

    def _widen(self, y: float, S: float) -> None:
        super()._widen(y, S)
        self.p03 = self.p13 = 0.0

    def _after_unrested(self) -> None:
        super()._after_unrested()
        self.p13 = 0.0

    def update(self, t_s: float, v: float, i: float):
        if self.t_last is None and self.plausible(v, i) is None:  # the first sample
            if self._carried is not None:
                self._take_carried_soc(v, i)
            elif self._rest0 is None:
                self._note_rest(v, i)
        e = super().update(t_s, v, i)
        if e is None:
            return None
        e.capacity_ah = self._c0_as / 3600.0 / self.kappa
        if not self.kappa_free:
            g = (self._q - self._q_kappa0) / self._c0_as
            e.soc_var += g * g * self.p33  # the capacity's uncertainty, considered (not in the gain)
        return e

    # -- read-outs ---------------------------------------------------------------------------
    def _soc_given_nominal(self) -> tuple[float, float]:
        """SoC and its variance conditioned on kappa = 1 (the pack as configured)."""
        p00, p03 = self._consider()
        if self.p33 <= 0.0 or p03 == 0.0:
            return self.soc, p00
        s = self.soc + p03 / self.p33 * (1.0 - self.kappa)
        return min(max(s, 0.0), 1.0), max(p00 - p03 * p03 / self.p33, 1e-14)

    def _consider(self) -> tuple[float, float]:
        """(P_ss, P_s,kappa) with kappa's uncertainty over the charge counted since the SoC was last
        known: while the gate is closed a "consider" parameter, in the reported SoC variance and
        the model predictor's covariance, never in the filter's gain (what the gate's opening
        puts into the filter)."""
        if self.kappa_free:
            return self.p00, self.p03
        g = -(self._q - self._q_kappa0) / self._c0_as
        return self.p00 + g * g * self.p33, g * self.p33

    def kappa_var(self) -> float:
        """kappa's variance as reported: the filter's, but not below what the OCV model's error allows
        over the signature seen, (sqrt(2) ocv_error_v cells / signature)^2 -- the filter takes every
        block's voltage as independent, the OCV (and model) error is one systematic curve."""
        if self.kappa_free and self._k_sig > 0.0:
            return max(self.p33, (self._k_err / self._k_sig) ** 2)
        return self.p33

    def _cov3(self) -> np.ndarray:
        f = self.temp_factor
        p00, p03 = self._consider()
        return np.array([[p00, self.p02 * f, p03], [self.p02 * f, self.p22 * f * f, self.p23 * f],
                         [p03, self.p23 * f, self.kappa_var()]], dtype=float)

    def model_state(self) -> ModelState:
        s0, v0 = self._soc_given_nominal()
        return ModelState(self.soc, self.v_d, self.rho * self.temp_factor, self.kappa, self._cov3(), s0, v0,
                          self.kappa_prior_std, self._c0_as / 3600.0 / self.kappa)

    def _considered_capacity_var(self) -> float:
        return 0.0  # (its own: kappa's prior over the charge counted, added in update)

    def _common_soc_var(self, ms: ModelState) -> float:
        return ms.soc_var  # (its own consider term included, as before)

    def health_state(self) -> HealthState:
        k = self.kappa
        cap0 = self.battery.capacity_total_ah
        cap = cap0 / k
        cap_std = cap0 * math.sqrt(self.kappa_var()) / (k * k)
        f = self.temp_factor
        rho = self.rho * f
        s0, v0 = self._soc_given_nominal()
        cov = tuple(tuple(float(x) for x in row) for row in self._cov3())
        return HealthState(self.soc, self.v_d, rho, k, cov, cap, cap_std, rho * self.r_int0,
                           math.sqrt(self.p22) * f * self.r_int0, rho * self.r_d0,
                           cap / self.battery.capacity_ah, s0, v0)

    def _restore_common(self, soc: float, v_d: float, soc_var: float | None) -> None:
        super()._restore_common(soc, v_d, soc_var)
        if soc_var is not None and soc_var > 0.0:
            self.p03 = self.p13 = 0.0

    # -- health state file: carried from one flight of a pack to the next -------------------
    def save_state(self, t_end_s: float | None = None, t_end_is_epoch: bool = False,
                   pack_id: str | None = None) -> dict:
        """The pack's health after this flight as the JSON object of the health state file
        (schema in the README, "Health state file"): absolute capacity and resistance (at the
        reference temperature) with their standard deviations, the SoC at ``t_end_s`` (the stamp of
        the last sample), the gates, and the last rested-OCV reading with the charge counted since
        (the cross-flight capacity estimate's start)."""
        cap0 = self.battery.capacity_total_ah
        d = {"version": STATE_FILE_VERSION, "pack_id": pack_id,
             "t_end_s": None if t_end_s is None else float(t_end_s), "t_end_is_epoch": bool(t_end_is_epoch),
             "capacity_ah": cap0 / self.kappa, "capacity_std_ah": cap0 * math.sqrt(self.kappa_var()) / self.kappa ** 2,
             "r_int_ohm": self.rho * self.r_int0, "r_int_std_ohm": math.sqrt(self.p22) * self.r_int0,
             "r_d_ohm": self.rho * self.r_d0,
             "soc": self.soc, "soc_std": math.sqrt(self.p00), "flights": self._flights + 1,
             "r_scale": self.rho, "r_scale_std": math.sqrt(self.p22),
             "configured_capacity_ah": cap0,
             "capacity_learned": self.kappa_free, "resistance_learned": self.rho_free,
             "capacity_signature_v": self._k_sig,
             "capacity_throughput_ah": abs(self._q - self._q_kappa0) / 3600.0}
        if self._rest0 is not None:
            s, var, q0, c_pr, c_pr_sd = self._rest0
            d.update(rest_soc=s, rest_soc_std=math.sqrt(var), since_rest_ah=(self._q - q0) / 3600.0,
                     rest_prior_capacity_ah=c_pr, rest_prior_capacity_std_ah=c_pr_sd)
        if self.cross_flight is not None:
            d["cross_flight_capacity"] = self.cross_flight
        return d

    _carried_rest_s = None  # the gap before this flight [s] when the state file says (class default)

    def load_state(self, d: dict, t_start_s: float | None = None, t_start_is_epoch: bool = False) -> None:
        """Start from a health state file's object (:meth:`save_state`), before the first sample.

        Capacity and resistance are carried as absolute values (a changed configuration rescales
        kappa and rho), with their variances and gates; the SoC is carried only if the first
        sample's voltage agrees with it (see ``CARRY_SOC_MAX_DIFF``), and with it the charge
        counted towards the capacity gate.  V_d starts at 0.  ``t_start_s`` (the first sample's
        stamp, on the clock of the file's ``t_end_s``) gives the rest before this flight: after
        ``REST_MIN_S`` the first voltage is a rested OCV, the end point of a cross-flight
        capacity estimate from the file's last rested reading.
        """
        if int(d.get("version", 0)) != STATE_FILE_VERSION:
            raise ValueError(f"health state file version {d.get('version')!r}: expected {STATE_FILE_VERSION}")
        if self.t_last is not None:
            raise ValueError("load_state: the estimator has already taken samples")
        self._rx = None  # the carried state knows the gap; no unrested start on top of it
        self._idle = False  # (the SoC is the carried one, or read by _rested_soc: the idle is new information)
        cap, cap_std = float(d["capacity_ah"]), float(d["capacity_std_ah"])
        r, r_std = float(d["r_int_ohm"]), float(d["r_int_std_ohm"])
        if not (cap > 0.0 and r > 0.0 and cap_std >= 0.0 and r_std >= 0.0):
            raise ValueError("health state file: capacity_ah and r_int_ohm must be > 0, their std >= 0")
        lo, hi = KAPPA_RANGE
        self.kappa = min(max(self.battery.capacity_total_ah / cap, lo), hi)
        self.p33 = max((self.kappa * cap_std / cap) ** 2, 1e-14)
        self.capacity_as = self._c0_as / self.kappa
        if self.r_int0 > 0.0:
            lo, hi = RHO_RANGE
            self.rho = min(max(r / self.r_int0, lo), hi)
            self.p22 = max((r_std / self.r_int0) ** 2, 1e-14)
        self.p02 = self.p03 = self.p12 = self.p13 = self.p23 = 0.0
        self.kappa_free = bool(d.get("capacity_learned", False))
        if self.kappa_free:
            self._slow()
        self.rho_free = bool(d.get("resistance_learned", False))
        self._flights = int(d.get("flights", 0))
        gap = None
        if t_start_s is not None and d.get("t_end_s") is not None \
                and bool(d.get("t_end_is_epoch", False)) == bool(t_start_is_epoch):
            gap = float(t_start_s) - float(d["t_end_s"])
        self._carried_rest_s = gap
        soc = d.get("soc")
        if soc is not None and math.isfinite(float(soc)):
            rest = None
            if d.get("rest_soc") is not None:
                rest = (float(d["rest_soc"]), float(d["rest_soc_std"]) ** 2, 3600.0 * float(d["since_rest_ah"]),
                        float(d.get("rest_prior_capacity_ah", cap)), float(d.get("rest_prior_capacity_std_ah", cap_std)))
            self._carried = (float(soc), float(d.get("soc_std") or 0.0) ** 2 + CARRY_SOC_STD ** 2,
                             float(d.get("capacity_signature_v") or 0.0),
                             3600.0 * float(d.get("capacity_throughput_ah") or 0.0), rest)

    def _rested_soc(self, v: float, i: float) -> tuple[float, float] | None:
        """SoC and variance read from the first sample of a rested pack through the OCV (at the
        first sample V_d is 0: the voltage is the OCV less R_int I): the OCV error and the
        resistance's uncertainty over the slope; None where the OCV cannot be inverted or the
        current is more than an idle one (``REST_MAX_C``)."""
        if not self.ocv.monotone or abs(i) > REST_MAX_C * self.battery.capacity_ah:
            return None
        r = self.rho * self.temp_factor * self.r_int0
        s = self.ocv.soc_from_voltage(v + r * i)
        slope = self.ocv.slope(min(max(s, 0.02), 1.0))
        if slope <= 1e-6:
            return None
        e_v = self.battery.ocv_error_v * self.battery.cells
        e_r = math.sqrt(self.p22) * self.temp_factor * self.r_int0 * i
        return s, (e_v * e_v + e_r * e_r) / (slope * slope)

    def _note_rest(self, v: float, i: float) -> None:
        """At a flight's first sample: remember a rested-OCV SoC reading (the start of the next
        cross-flight capacity estimate) if the pack was at rest: a flight without a state file
        (nothing says it was not), else after at least ``REST_MIN_S`` since the file's last sample."""
        gap = self._carried_rest_s
        if gap is not None and gap < REST_MIN_S:
            return
        r = self._rested_soc(v, i)
        if r is not None:
            self._rest0 = (r[0], r[1], self._q) + self._capacity_now()

    def _capacity_now(self) -> tuple[float, float]:
        cap0 = self.battery.capacity_total_ah
        return cap0 / self.kappa, cap0 * math.sqrt(self.p33) / self.kappa ** 2

    def _take_carried_soc(self, v: float, i: float) -> None:
        """At the first sample: continue from the carried SoC if the voltage agrees with it; after
        a rest, fuse the cross-flight capacity estimate (:meth:`_cross_flight_capacity`)."""
        soc, var, sig, q_through, rest = self._carried
        self._carried = None
        r = self.rho * (self.r_int0 + (self.r_d0 if abs(i) > self._i_rest else 0.0))
        soc_v = self.ocv.soc_from_voltage(v + r * i) if self.ocv.monotone else soc
        self.carried_soc = abs(soc_v - soc) <= CARRY_SOC_MAX_DIFF
        if not self.carried_soc:
            self._note_rest(v, i)  # charged (or another pack): a new start
            return
        gap = self._carried_rest_s
        rested = self._rested_soc(v, i) if (gap is not None and gap >= REST_MIN_S) else None
        if rest is not None:
            self._rest0 = (rest[0], rest[1], -rest[2]) + rest[3:]  # the count since the chain's first reading goes on
        if rested is not None:
            if rest is not None and not self.kappa_free:
                self._cross_flight_capacity(rest, rested)
            s, sv = rested
            # the carried (counted) SoC and the rested OCV's: two readings of the same SoC
            w = var / (var + sv)
            soc, var = soc + w * (s - soc), var * sv / (var + sv)
            if rest is None:
                self._rest0 = (s, sv, 0.0) + self._capacity_now()
        self.soc = soc
        self.p00 = var
        self.p01 = self.p02 = self.p03 = 0.0
        self._k_sig = sig  # the discharge goes on: so does the charge counted for the capacity gate
        self._q_kappa0 = -q_through

    def _cross_flight_capacity(self, rest: tuple, rested: tuple) -> None:
        """C = dQ / dSoC between the chain's first rested-OCV reading and this one with the charge
        counted between (the classic cross-flight capacity estimate), fused with the capacity before
        that span (a Kalman update of kappa = C_T0 / C, the measurement's std from both OCV readings
        and the current gain): the span grows with the chain, each estimate replaces the last."""
        s_a, var_a, dq_as, c_pr, c_pr_sd = rest
        s_b, var_b = rested
        ds = s_a - s_b
        if dq_as <= 0.0 or ds <= 0.0:
            return
        k_m = ds * self._c0_as / dq_as  # kappa measured
        var_m = k_m * k_m * ((var_a + var_b) / (ds * ds) + CURRENT_GAIN_STD ** 2)
        cap0 = self.battery.capacity_total_ah
        k = min(max(cap0 / c_pr, KAPPA_RANGE[0]), KAPPA_RANGE[1])
        p = max((k * c_pr_sd / c_pr) ** 2, 1e-14)
        gain = p / (p + var_m)
        kap = k + gain * (k_m - k)
        lo, hi = KAPPA_RANGE
        self.kappa = lo if kap < lo else (hi if kap > hi else kap)
        self.p33 = max(p * var_m / (p + var_m), 1e-14)
        self.capacity_as = self._c0_as / self.kappa
        self.cross_flight = {"capacity_ah": cap0 / k_m, "capacity_std_ah": cap0 * math.sqrt(var_m) / (k_m * k_m),
                             "delta_soc": ds, "charge_ah": dq_as / 3600.0}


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
