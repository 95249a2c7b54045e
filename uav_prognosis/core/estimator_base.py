"""The estimator protocol and the one registry of estimator kinds.

Every SoC estimator (``estimator.kind``) derives from :class:`EstimatorBase` and offers:

* ``update(t_s, v, i) -> Estimate | None`` -- one sample (time [s], pack voltage [V],
  discharge-positive current [A]); None when the sample is skipped (counted in ``skipped``);
* ``state() -> dict`` / ``restore(state)`` -- the whole dynamic state (filter states,
  covariance, clocks, block sums, counters), so a rebuild with new parameters (a run-time
  parameter change) or a restart continues exactly where the old estimator was;
* ``model_state() -> ModelState`` -- what the predictors need: SoC, V_d, capacity,
  resistance scale, their covariance and the capacity prior.

The registry of kinds is :mod:`.estimator_registry` (re-exported here): :func:`make_estimator`,
the ``estimator.kind`` choices of ``core/params.py``, the CLI choices and every display label
come from it.  Adding a kind is one new module with the class plus one ``register_estimator``
line there.
"""
from __future__ import annotations

import copy
import math
from collections import Counter
from dataclasses import dataclass

import numpy as np

from .robust import SENTINELS, current_step_var, sentinel

#: a block of samples (the block means of the adaptive-resistance EKF and ekf_health: fixed cells of
#: ``estimator.adapt_block_s`` on the time since the first sample) ends this much before its nominal
#: edge: on a regular stream (the simulator, a 10 Hz driver) samples fall on the cell edges, and
#: without it the stamps' rounding (float seconds against integer nanoseconds: 1e-13 s; microseconds
#: in a log: 5e-7 s) decided which cell the sample at the edge joined -- a sample moved between blocks
#: moves the SoC by ~1e-4 (the FE by up to 2 %, live against offline).  Half-way between microsecond ticks.
BLOCK_EDGE_S = 2.5e-6


@dataclass
class Estimate:
    t_s: float
    soc: float
    soc_var: float
    v_d: float
    v_est_v: float  # model terminal voltage with the posterior state
    # estimated in flight by the "ekf_health" estimator (core/health.py); None: not estimated
    capacity_ah: float | None = None  # usable capacity C_T
    r_int_ohm: float | None = None  # ohmic resistance R_int


@dataclass
class ModelState:
    """What a model-based predictor starts from: the estimator's posterior.

    ``rho`` scales the configured resistances, ``kappa`` = C_T0 / C_T (the configured over the
    estimated usable capacity); ``cov`` is the 3x3 covariance of (SoC, rho, kappa).
    ``kappa_prior_std`` is the prior std of kappa when the estimator learns the capacity in
    flight (None: the capacity is the configured one, not estimated); ``soc_nominal`` /
    ``soc_nominal_var`` the SoC if the pack is as configured (kappa = 1), from an estimator that
    gives one (ekf_health: its posterior conditioned on kappa = 1), else None.
    """
    soc: float
    v_d: float
    rho: float
    kappa: float
    cov: np.ndarray
    soc_nominal: float | None = None
    soc_nominal_var: float | None = None
    kappa_prior_std: float | None = None
    capacity_ah: float | None = None  # estimated usable capacity C_T (None: the configured one)

    @property
    def soc_var(self) -> float:
        return float(self.cov[0, 0])

    @property
    def capacity_estimated(self) -> bool:
        return self.kappa_prior_std is not None

    def row(self) -> tuple:
        """The numbers: (soc, v_d, rho, kappa, cov00, cov01, cov02, cov11, cov12, cov22, kappa_prior_std,
        soc_nominal, soc_nominal_var, capacity_ah) (:meth:`EstimatorBase.model_state_row`)."""
        c = self.cov.tolist()
        return (self.soc, self.v_d, self.rho, self.kappa, c[0][0], c[0][1], c[0][2], c[1][1], c[1][2], c[2][2],
                self.kappa_prior_std, self.soc_nominal, self.soc_nominal_var, self.capacity_ah)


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
    #: SoC (and its variance) if the pack is as configured (kappa = 1): the posterior conditioned on it
    soc_nominal: float | None = None
    soc_nominal_var: float | None = None


def capacity_considered_cov(soc_var: float, p_sr: float, r_var: float, d_soc: float, d_rho: float,
                            kappa_var: float) -> np.ndarray:
    """3x3 covariance of (SoC, rho, kappa) of an estimator that does not learn the capacity, with the
    capacity's prior uncertainty considered (``battery.capacity_rel_std``; never in the filter's gain).

    ``d_soc``, ``d_rho``: the estimate's error per unit of (true kappa - 1), the filter's linearised
    sensitivity to a capacity error (the charge counted pushes the SoC off by dQ/C_T0 per unit of
    kappa, each voltage update takes back its gain's share): the truth is SoC - d_soc (kappa - 1),
    rho - d_rho (kappa - 1), so a smaller capacity means both a lower SoC now and a faster drain."""
    v = kappa_var if kappa_var > 0.0 else 0.0
    return np.array(((soc_var + d_soc * d_soc * v, p_sr + d_soc * d_rho * v, -d_soc * v),
                     (p_sr + d_soc * d_rho * v, r_var + d_rho * d_rho * v, -d_rho * v),
                     (-d_soc * v, -d_rho * v, v)))


def configured_model_state(soc: float, soc_var: float, v_d: float = 0.0, d_soc: float = 0.0,
                           kappa_var: float = 0.0) -> ModelState:
    """The model state of an estimator that learns neither capacity nor resistance (``kappa_var``: the
    capacity's prior relative variance, considered with the SoC's sensitivity ``d_soc`` to it)."""
    return ModelState(soc, v_d, 1.0, 1.0,
                      capacity_considered_cov(soc_var if soc_var > 0.0 else 0.0, 0.0, 0.0, d_soc, 0.0, kappa_var))


class EstimatorBase:
    """Base of every estimator: time handling, sample admission, skip accounting, state().

    Subclasses set ``kind``, list their dynamic attributes in ``STATE_FIELDS`` (the base adds
    its own clock and counters) and implement ``update`` and ``model_state``.
    """

    kind = ""
    #: dynamic attributes of the subclass (everything a rebuild must carry)
    STATE_FIELDS: tuple[str, ...] = ()
    _BASE_FIELDS = ("t_last", "i_last", "samples", "gaps", "skipped", "temperature_c", "temp_factor",
                    "widened", "_fail_t0", "_fail_n", "max_chi2", "notices", "_i_step_var", "_dv_di", "_spike")

    def __init__(self, battery, est):
        from .battery import OCV
        from .robust import Plausibility
        self.battery = battery
        self.est = est
        self.capacity_as = 3600.0 * battery.capacity_total_ah
        self._kappa_var = battery.capacity_rel_std ** 2  # the capacity's prior, considered (model_state)
        self.ocv = OCV(battery)
        # plausibility limits of the configured pack and the innovation gate (core/robust.py)
        self.plausibility = pl = Plausibility.of(battery, est)
        self._vlo, self._vhi, self._imax = pl.v_min, pl.v_max, pl.i_max
        self._gate2 = est.gate_chi2
        self._fail_t0: float | None = None
        self._fail_n = 0
        self.widened = 0
        self.max_chi2 = 0.0  # largest normalised innovation folded in (diagnostics)
        # the running mean square of the current's changes between readings (core/robust.py::
        # current_step_var): the current at the instant of the voltage is uncertain by that much
        self._i_step_var = 0.0
        self._dv_di = battery.r_int_ohm  # the resistance the gate last used (SpikeHold)
        from .robust import SpikeHold
        self._spike = SpikeHold() if est.spike_hold else None
        self.notices: list[tuple[float, str, str]] = []  # (t_s, key, sentence), drained by the caller
        self.skipped: Counter = Counter()
        self.gaps = 0
        self.samples = 0
        self.t_last: float | None = None
        self.i_last = 0.0
        self.temperature_c = math.nan
        self.temp_factor = 1.0  # resistance at the battery temperature / at r_ref_temp_c

    def set_temperature(self, temp_c: float) -> None:
        """The battery temperature [degC] from now on (NaN: unknown, the reference temperature)."""
        if temp_c == self.temperature_c or (temp_c != temp_c and self.temperature_c != self.temperature_c):
            return
        from .battery import resistance_factor
        self.temperature_c = temp_c
        self.temp_factor = resistance_factor(self.battery, temp_c)
        self._temperature_changed()

    def _temperature_changed(self) -> None:
        pass

    # -- protocol ------------------------------------------------------------------------------
    def update(self, t_s: float, v: float, i: float) -> Estimate | None:
        """One sample; None when it is skipped (:class:`~uav_prognosis.core.robust.SpikeHold`: a
        one-sample current spike that reverts is undone at the next sample)."""
        if self._spike is None:
            return self._step(t_s, v, i)
        return self._spike.update(self, t_s, v, i)

    def _step(self, t_s: float, v: float, i: float) -> Estimate | None:  # pragma: no cover - abstract
        raise NotImplementedError

    def model_state(self) -> ModelState:  # pragma: no cover - abstract
        raise NotImplementedError

    def model_state_row(self) -> tuple:
        """:meth:`model_state` as plain numbers (:meth:`ModelState.row`), for a caller that sends it with
        every sample (a subclass may give them without building the arrays)."""
        return self.model_state().row()

    def state(self) -> dict:
        """The whole dynamic state (a deep copy: later updates do not change it)."""
        names = self._BASE_FIELDS + tuple(self.STATE_FIELDS)
        return {"kind": self.kind, "fields": tuple(self.STATE_FIELDS),
                "values": {k: copy.deepcopy(getattr(self, k)) for k in names}}

    def restore(self, state: dict) -> None:
        """Continue from ``state`` (of :meth:`state`).  From an estimator of another kind only
        the common part is carried: clock, counters, SoC, V_d and the SoC variance."""
        vals = state["values"]
        if state.get("kind") == self.kind and type(self).STATE_FIELDS == tuple(state.get("fields", ())):
            for k, v in vals.items():
                setattr(self, k, copy.deepcopy(v))
            self._fix_spike()
            if self.temp_factor != 1.0:
                self._temperature_changed()  # this configuration's resistances at that temperature
            return
        for k in self._BASE_FIELDS:
            if k in vals:
                setattr(self, k, copy.deepcopy(vals[k]))
        self._fix_spike(same_kind=False)
        if self.temp_factor != 1.0:
            self._temperature_changed()
        common = state.get("common") or {}
        self._restore_common(common.get("soc", self.soc), common.get("v_d", 0.0), common.get("soc_var"))

    def _fix_spike(self, same_kind: bool = True) -> None:
        """After a restore: this configuration's spike check (estimator.spike_hold), a pending one
        only from a state of the same kind."""
        from .robust import SpikeHold
        sp = getattr(self, "_spike", None)
        if not self.est.spike_hold:
            self._spike = None
        elif not isinstance(sp, SpikeHold):
            self._spike = SpikeHold()
        elif not same_kind:
            sp.pending = None

    def _restore_common(self, soc: float, v_d: float, soc_var: float | None) -> None:
        self.soc = soc

    def state_with_common(self) -> dict:
        """:meth:`state` plus the part every kind understands (for a change of kind)."""
        st = self.state()
        ms = self.model_state()
        st["common"] = {"soc": ms.soc, "v_d": ms.v_d, "soc_var": self._common_soc_var(ms)}
        return st

    def _common_soc_var(self, ms: ModelState) -> float:
        """The SoC variance a change of kind carries (the filter's own: a considered capacity term, which
        the next kind considers again from its own count, is left out)."""
        return ms.soc_var

    # -- sample admission (shared by every kind) ------------------------------------------------
    #: at least this many consecutive gate failures (and estimator.gate_reset_s) before widening
    GATE_RESET_MIN_SAMPLES = 3
    #: notices kept for the caller to drain (a flight that never drains them stays bounded)
    MAX_NOTICES = 1000

    def _usable(self, t_s: float, v: float, i: float) -> str | None:
        if not (math.isfinite(t_s)):
            return "bad_time"
        if not math.isfinite(v) or v <= 0.0:
            return "bad_voltage"
        if not math.isfinite(i):
            return "bad_current"
        if self.t_last is not None and t_s <= self.t_last:
            return "non_increasing_time"
        if not (self._vlo <= v <= self._vhi):
            return "implausible_voltage"
        if not (-self._imax <= i <= self._imax):
            return "implausible_current"
        if (v if v >= 0.0 else -v) in SENTINELS or (i if i >= 0.0 else -i) in SENTINELS:
            return sentinel(v, i)
        return None

    def plausible(self, v: float, i: float) -> str | None:
        """None if (v, i) could be a measurement of this pack, else why not (the skip reason)."""
        if not math.isfinite(v) or v <= 0.0:
            return "bad_voltage"
        if not math.isfinite(i):
            return "bad_current"
        return self.plausibility.why_not(v, i)

    def _notice(self, t_s: float, key: str, text: str) -> None:
        if len(self.notices) < self.MAX_NOTICES:
            self.notices.append((t_s, key, text))

    def _admit(self, t_s: float, v: float, i: float) -> float | None:
        """Check a sample: None if it is skipped (and counted), else the time since the last
        accepted sample (0.0 for the first; later ones are > 0, time must increase; a gap
        longer than ``max_dt_s`` is counted and noticed).  Jumps of the clock never get here
        as a gap: the time base (:class:`~uav_prognosis.core.robust.StampGate`) re-anchors them."""
        why = self._usable(t_s, v, i)
        if why:
            self.skipped[why] += 1
            return None
        if self.t_last is None:
            return 0.0
        dt = t_s - self.t_last
        if dt > self.est.max_dt_s:
            self.gaps += 1
            self._notice(t_s, "gap", f"{dt:.3g} s without a usable sample (integrated with the last current)")
        return dt

    def _gate(self, t_s: float, y: float, S: float, dv_di: float = 0.0) -> int:
        """The chi-square innovation gate: 1 to fold the sample in, 2 if so after widening, 0 to skip.

        ``S`` is the filter's innovation variance; ``dv_di`` the sensitivity of the terminal voltage
        to the current [V/A] (the pack's ohmic resistance): the gate adds ``dv_di**2`` times the
        current's own step variance (:func:`~uav_prognosis.core.robust.current_step_var`), since
        voltage and current are not sampled at one instant (a DJI log's held 1 Hz battery
        readings, a driver's separate filters): at a genuine load step the voltage may already
        show a current the current sample does not.

        A failure is skipped and counted; failures lasting ``gate_reset_s`` (and at least
        GATE_RESET_MIN_SAMPLES) mean the model, not the sample, is wrong: the filter is widened
        (:meth:`_widen`), the sample let in, and a notice says so.
        """
        if dv_di:
            S += dv_di * dv_di * self._i_step_var
            self._dv_di = dv_di
        c2 = y * y / S if S > 0.0 else math.inf
        if c2 <= self._gate2:
            self._fail_n = 0
            if c2 > self.max_chi2:
                self.max_chi2 = c2
            return 1
        if self._fail_n == 0:
            self._fail_t0 = t_s
        self._fail_n += 1
        if self._fail_n >= self.GATE_RESET_MIN_SAMPLES and t_s - self._fail_t0 >= self.est.gate_reset_s:
            self._widen(y, S)
            self.widened += 1
            self._notice(t_s, "filter_widened",
                         f"{self._fail_n} samples over {t_s - self._fail_t0:.3g} s failed the innovation gate "
                         f"(last innovation {y:+.3g} V, chi2 {c2:.3g} > {self._gate2:g}): the model, not the "
                         "sample, is wrong (pack swap? sustained sag?): filter widened")
            self._fail_n = 0
            return 2
        self.skipped["innovation_gate"] += 1
        if self._fail_n == 1:
            self._notice(t_s, "innovation_gate", f"innovation {y:+.3g} V (chi2 {c2:.3g} > {self._gate2:g}): "
                                                 "sample skipped")
        return 0

    def _widen(self, y: float, S: float) -> None:  # pragma: no cover - every gated estimator defines it
        raise NotImplementedError

    def _accepted(self, t_s: float, i: float) -> None:
        if self.t_last is not None and i != self.i_last:  # (imported at module level: this runs per sample)
            self._i_step_var = current_step_var(self._i_step_var, i - self.i_last)
        self.t_last = t_s
        self.i_last = i
        self.samples += 1

    def reset_time(self) -> None:
        """Forget the last stamp (after a jump back in time the next sample restarts the clock)."""
        self.t_last = None


# the registry lives in a module of its own that imports nothing of the package (core/params.py
# reads the kinds from it; this module imports core/battery.py, which imports core/params.py)
from .estimator_registry import (  # noqa: E402,F401
    ESTIMATOR_KINDS,
    EstimatorKind,
    estimator_column,
    estimator_kinds,
    estimator_label,
    make_estimator,
    register_estimator,
)
