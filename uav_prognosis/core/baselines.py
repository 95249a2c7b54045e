"""Baselines to compare the prognosis against: what flight stacks do today.

``Px4StyleBaseline`` follows the approach of PX4's battery library (described from
its documented behaviour, not ported code):

* voltage-based SoC: the cell voltage compensated for the load drop
  (V / N + R_cell I, R the configured ohmic + RC resistance), low-passed, mapped *linearly* between
  an empty and a charged cell voltage.  PX4's defaults are 3.6 V and 4.05 V; here, unless
  given, they are the least-squares straight line through the configured OCV curve
  (SoC 0.05-1), i.e. a PX4 set up as well as its linear model allows;
* blended with Coulomb counting: every sample the SoC moves a little towards the
  voltage-based one, with a weight 0.03 (1 - SoC_v) that grows as the pack empties,
  then the counted charge is taken off; it never exceeds the Coulomb-counted SoC;
* time remaining = charge left / current averaged with a first-order 50 s filter.

PX4 counts the time to an empty pack; to compare like with like, the charge left
here is the charge down to the SoC of the SVT (the same threshold as every other
predictor), so ``FE = t + (SoC - SoC_svt) C / I_avg``.
"""
from __future__ import annotations

import math

import numpy as np

from .battery import OCV
from .params import BatteryParams
from .predictor_base import PredictContext, Predictor
from .prognosis import Prediction


class Px4StyleBaseline:
    method = "px4"
    order = 0

    def __init__(self, battery: BatteryParams, soc_svt: float, v_empty: float | None = None,
                 v_charged: float | None = None,
                 current_tau_s: float = 50.0, voltage_tau_s: float = 1.0, update_period_s: float = 60.0,
                 first_prediction_s: float = 60.0):
        self.cells = battery.cells
        # the steady-state resistance (ohmic + RC): what PX4's resistance estimate (RLS on V
        # against I) or a tuned BAT_R_INTERNAL sees over seconds; the ohmic part alone leaves
        # the RC drop (~0.13 V per cell here) in the voltage and the SoC reads 0.25 low
        self.r_cell = (battery.r_int_ohm + battery.r_d_ohm) / battery.cells
        self.capacity_as = 3600.0 * battery.capacity_total_ah
        self.soc_svt = soc_svt
        if v_empty is None or v_charged is None:
            soc = np.linspace(0.05, 1.0, 200)
            v = OCV(battery).voltage_array(soc) / battery.cells
            slope, v0 = np.polyfit(soc, v, 1)  # v = v0 + slope soc
            v_empty, v_charged = float(v0), float(v0 + slope)
        self.v_empty, self.v_charged = v_empty, v_charged
        self.tau_i, self.tau_v = current_tau_s, voltage_tau_s
        self.period = update_period_s
        self.next_s = first_prediction_s
        self.t_last = None
        self.soc = None
        self.q_as = 0.0  # counted charge
        self.v_f = None
        self.i_avg = None
        self.predictions: list[Prediction] = []

    def _soc_v(self) -> float:
        x = (self.v_f - self.v_empty) / (self.v_charged - self.v_empty)
        return 0.0 if x < 0.0 else (1.0 if x > 1.0 else x)

    def update(self, t_s: float, v: float, i: float) -> None:
        if not (math.isfinite(t_s) and math.isfinite(v) and math.isfinite(i)) or v <= 0:
            return
        if self.t_last is not None and t_s <= self.t_last:
            return
        vc = v / self.cells + (self.r_cell * i if i > 0 else 0.0)
        if self.t_last is None:
            self.v_f = vc
            self.i_avg = max(i, 0.0)
            self.soc = self._soc_v()
            self.soc0 = self.soc
            self.t_last = t_s
            return
        dt = t_s - self.t_last
        self.t_last = t_s
        a = dt / (self.tau_v + dt)
        self.v_f += a * (vc - self.v_f)
        b = dt / (self.tau_i + dt)
        self.i_avg += b * (max(i, 0.0) - self.i_avg)
        dq = i * dt
        self.q_as += dq
        soc_v = self._soc_v()
        w = 0.03 * (1.0 - soc_v)
        s = (1.0 - w) * self.soc + w * soc_v - dq / self.capacity_as
        self.soc = max(0.0, min(s, self.soc0 - self.q_as / self.capacity_as))
        if t_s >= self.next_s:
            while self.next_s <= t_s:
                self.next_s += self.period
            self.predictions.append(self.predict(t_s))

    def predict(self, t_s: float) -> Prediction:
        left = max(self.soc - self.soc_svt, 0.0) * self.capacity_as
        rmt = left / max(self.i_avg, 1e-6)
        return Prediction(t_s, self.method, self.order, t_s + rmt, rmt, None, True, self.soc,
                          extra={"predictor": "px4"})


class Px4Predictor(Predictor):
    """Adapter: the PX4-style baseline as a predictor of the common protocol (label ``px4``).

    It sees the measured voltage and current of every estimate (its own SoC, not the
    estimator's) and predicts when the prognosis engine asks, on the engine's schedule.
    """

    method = "px4"
    order = 0

    def __init__(self, battery: BatteryParams, soc_svt: float, label: str = "px4", **kwargs):
        self.label = label
        self.baseline = Px4StyleBaseline(battery, soc_svt, first_prediction_s=math.inf, **kwargs)

    def add(self, t_s: float, soc: float, soc_var: float = 0.0, v: float = math.nan, i: float = math.nan) -> None:
        self.baseline.update(t_s, v, i)

    def predict(self, t_a: float, ctx: PredictContext) -> Prediction:
        if self.baseline.soc is None:
            return Prediction(t_a, self.method, self.order, None, None, None, False, math.nan, "no_samples")
        return self.baseline.predict(t_a)


def make_px4(cfg, soc_svt: float, label: str, **_options) -> Px4Predictor:
    """Registry factory: ``px4``."""
    return Px4Predictor(cfg.battery, soc_svt, label)
