"""Flight-endurance prognosis: WLS polynomial of the estimated SoC (eqs. 12-13, Algorithm 2).

The fit ``eta(t) = sum_j alpha_j t^j`` is computed from running weighted sums
(``sum w t^k`` and ``sum w t^k y``), so adding a sample is O(m) and a prediction
never re-reads the history: the node's memory stays flat over a long flight.
Time is scaled by ``T_SCALE`` inside the sums to keep the normal equations
well-conditioned.

All times are seconds since the first sample of the mission.  FE is the first
time after ``t_a`` at which eta reaches the SoC of the safety voltage threshold
(SVT, given in volts per cell and mapped to SoC through the OCV); RMT = FE - t_a.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import numpy as np

from .battery import OCV
from .params import BatteryParams, PrognosisParams

T_SCALE = 1000.0

# event names (stable: nodes publish them, summaries list them)
EV_DECISION = "decision_threshold_crossed"
EV_SVT = "svt_reached"
EV_EOD = "end_of_discharge_reached"
EV_R2 = "r2_gate_failed"


@dataclass
class Prediction:
    t_s: float
    method: str
    order: int
    fe_s: float | None
    rmt_s: float | None
    r2: float | None
    accepted: bool
    soc: float
    reason: str = ""  # why not accepted: "r2_gate", "no_crossing", "too_few_samples"
    actionable: bool = False  # made after the decision threshold was crossed
    extra: dict = field(default_factory=dict)

    def to_dict(self) -> dict:
        d = asdict(self)
        extra = d.pop("extra")
        d.update({k: v for k, v in extra.items() if not k.startswith("_")})  # "_x": in-memory only
        return d


@dataclass
class Event:
    t_s: float
    name: str
    detail: str = ""

    def to_dict(self) -> dict:
        return {"t_s": self.t_s, "name": self.name, "detail": self.detail}


def _seq_sum(start: float, values: np.ndarray) -> float:
    """start + v0 + v1 + ... added left to right (as a running Python sum would)."""
    return float(np.add.accumulate(np.concatenate(([start], values)))[-1])


class WlsPolynomial:
    """Running weighted least squares of y against t for a polynomial of order m (eq. 13)."""

    def __init__(self, order: int):
        if order < 1:
            raise ValueError(f"polynomial order must be >= 1, got {order}")
        self.order = order
        self.s = [0.0] * (2 * order + 1)  # sum w tau^k
        self.b = [0.0] * (order + 1)  # sum w tau^k y
        self.syy = 0.0
        self.n = 0

    def add(self, t_s: float, y: float, w: float = 1.0) -> None:
        tau = t_s / T_SCALE
        p = w
        s, b = self.s, self.b
        m = self.order
        for k in range(2 * m + 1):
            s[k] += p
            if k <= m:
                b[k] += p * y
            p *= tau
        self.syy += w * y * y
        self.n += 1

    def add_many(self, t_s: np.ndarray, y: np.ndarray, w: np.ndarray) -> None:
        """The same sums as :meth:`add` for each sample in order, bit for bit: the same
        products (w tau^k by repeated multiplication) and sequential sums (``np.add.accumulate``
        adds left to right, unlike ``np.sum``'s pairwise reduction)."""
        if len(t_s) == 0:
            return
        tau = t_s / T_SCALE
        p = w
        s, b = self.s, self.b
        m = self.order
        for k in range(2 * m + 1):
            s[k] = _seq_sum(s[k], p)
            if k <= m:
                b[k] = _seq_sum(b[k], p * y)
            p = p * tau
        self.syy = _seq_sum(self.syy, w * y * y)
        self.n += len(t_s)

    def fit(self) -> tuple[np.ndarray, float] | None:
        """Coefficients in scaled time (lowest power first) and weighted R^2; None if singular."""
        m = self.order
        if self.n < m + 2:
            return None
        M = np.array([[self.s[j + k] for k in range(m + 1)] for j in range(m + 1)])
        B = np.array(self.b)
        try:
            alpha = np.linalg.solve(M, B)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(alpha)):
            return None
        sw, sy = self.s[0], self.b[0]
        sst = self.syy - sy * sy / sw
        sse = self.syy - 2.0 * float(alpha @ B) + float(alpha @ M @ alpha)
        r2 = 1.0 - sse / sst if sst > 0 else (1.0 if sse <= 1e-12 * max(self.syy, 1.0) else 0.0)
        return alpha, float(min(max(r2, -1e9), 1.0))

    @staticmethod
    def evaluate(alpha: np.ndarray, t_s) -> np.ndarray:
        return np.polyval(alpha[::-1], np.asarray(t_s, dtype=float) / T_SCALE)


def first_crossing(alpha: np.ndarray, level: float, t_from_s: float, horizon_s: float) -> float | None:
    """First t >= t_from with eta(t) = level, within the horizon; t_from if already at or below."""
    if WlsPolynomial.evaluate(alpha, t_from_s) <= level:
        return t_from_s
    c = alpha.copy()
    c[0] -= level
    roots = np.roots(c[::-1])
    tau_a = t_from_s / T_SCALE
    tau_h = (t_from_s + horizon_s) / T_SCALE
    best = None
    for r in roots:
        if abs(r.imag) > 1e-9 * max(1.0, abs(r.real)):
            continue
        x = r.real
        if tau_a < x <= tau_h and (best is None or x < best):
            best = x
    return None if best is None else best * T_SCALE


class WlsPrognoser:
    """Algorithm 2 for one polynomial order over one SoC stream."""

    method = "wls"

    def __init__(self, p: PrognosisParams, soc_svt: float, order: int | None = None):
        self.p = p
        self.order = p.polynomial_order if order is None else order
        self.soc_svt = soc_svt
        self.poly = WlsPolynomial(self.order)
        self.last_alpha: np.ndarray | None = None

    def add(self, t_s: float, soc: float, soc_var: float = 0.0) -> None:
        if t_s < self.p.initial_delay_s:
            return
        w = 1.0
        if self.p.weighting == "variance" and soc_var > 0.0:
            w = 1.0 / soc_var
        self.poly.add(t_s, soc, w)

    def add_many(self, t_s: np.ndarray, soc: np.ndarray, soc_var: np.ndarray) -> None:
        """:meth:`add` for each sample in order (see :meth:`WlsPolynomial.add_many`)."""
        keep = t_s >= self.p.initial_delay_s
        t, y, var = t_s[keep], soc[keep], soc_var[keep]
        w = np.ones(len(t))
        if self.p.weighting == "variance":
            pos = var > 0.0
            w[pos] = 1.0 / var[pos]
        self.poly.add_many(t, y, w)

    def predict(self, t_a: float, soc_now: float, **context) -> Prediction:
        """Algorithm 2 at t_a; ``context`` (soc_var, load, ...) feeds the bounds (core/uncertainty.py)."""
        fit = self.poly.fit()
        if fit is None:
            return Prediction(t_a, self.method, self.order, None, None, None, False, soc_now,
                              "too_few_samples")
        alpha, r2 = fit
        self.last_alpha = alpha
        if not (self.p.r2_min <= r2 <= 1.0):
            return Prediction(t_a, self.method, self.order, None, None, r2, False, soc_now, "r2_gate")
        fe = first_crossing(alpha, self.soc_svt, t_a, self.p.horizon_s)
        if fe is None:
            pred = Prediction(t_a, self.method, self.order, None, None, r2, False, soc_now, "no_crossing")
        else:
            pred = Prediction(t_a, self.method, self.order, fe, fe - t_a, r2, True, soc_now)
        pred.extra["_alpha"] = alpha
        if pred.accepted:
            from .uncertainty import attach_wls_bounds
            attach_wls_bounds(self, pred, **context)
        return pred


class ThresholdMonitor:
    """Decision threshold, SVT and end-of-discharge events on the estimated SoC (each once)."""

    def __init__(self, p: PrognosisParams, soc_svt: float, soc_eod: float):
        self.levels = [(EV_DECISION, p.decision_threshold_soc), (EV_SVT, soc_svt), (EV_EOD, soc_eod)]
        self.fired: set[str] = set()

    def check(self, t_s: float, soc: float) -> list[Event]:
        out = []
        for name, level in self.levels:
            if name not in self.fired and soc <= level:
                self.fired.add(name)
                out.append(Event(t_s, name, f"estimated SoC {soc:.4f} <= {level:.4f}"))
        return out

    def check_many(self, t_s: np.ndarray, soc: np.ndarray) -> list[Event]:
        """:meth:`check` for each sample in order: events sorted by sample, then by level."""
        found = []
        for j, (name, level) in enumerate(self.levels):
            if name in self.fired:
                continue
            hit = np.nonzero(soc <= level)[0]
            if hit.size:
                k = int(hit[0])
                found.append((k, j, name, level))
        out = []
        for k, _, name, level in sorted(found):
            self.fired.add(name)
            out.append(Event(float(t_s[k]), name, f"estimated SoC {float(soc[k]):.4f} <= {level:.4f}"))
        return out

    def reset(self) -> None:
        self.fired.clear()


def svt_soc(battery: BatteryParams, prognosis: PrognosisParams) -> float:
    """SoC at which the OCV equals the SVT (volts per cell) -- the paper's Fig. 11."""
    return OCV(battery).soc_from_cell_voltage(prognosis.svt_v_per_cell)


def eod_soc(battery: BatteryParams) -> float:
    return OCV(battery).soc_from_cell_voltage(battery.v_eod_per_cell)


def _takes_context(fn) -> bool:
    import inspect
    try:
        return any(q.kind is inspect.Parameter.VAR_KEYWORD for q in inspect.signature(fn).parameters.values())
    except (TypeError, ValueError):
        return False


class PrognosisEngine:
    """Schedules predictions (initial delay, update period) and raises threshold events.

    Feed it ``add(t_s, soc, soc_var)`` for every estimate (t_s since the first sample);
    it returns the new predictions and events, if any, made at that sample.
    """

    def __init__(self, battery: BatteryParams, p: PrognosisParams, orders=None, predictors=None):
        self.p = p
        self.soc_svt = svt_soc(battery, p)
        self.soc_eod = eod_soc(battery)
        orders = tuple(orders) if orders else (p.polynomial_order,)
        self.predictors = list(predictors) if predictors else [WlsPrognoser(p, self.soc_svt, m) for m in orders]
        # context (estimator, load, soc_var) goes only to predictors whose predict takes it
        self._takes_context = [_takes_context(pr.predict) for pr in self.predictors]
        self.monitor = ThresholdMonitor(p, self.soc_svt, self.soc_eod)
        self.next_update_s = max(p.update_period_s, p.initial_delay_s)
        self.predictions: list[Prediction] = []
        self.events: list[Event] = []

    @property
    def actionable(self) -> bool:
        return EV_DECISION in self.monitor.fired

    def add(self, t_s: float, soc: float, soc_var: float = 0.0, **context) -> tuple[list[Prediction], list[Event]]:
        for pr in self.predictors:
            pr.add(t_s, soc, soc_var)
        events = self.monitor.check(t_s, soc)
        return self._schedule(t_s, soc, soc_var, events, context)

    def add_many(self, t_s, soc, soc_var, **context) -> tuple[list[Prediction], list[Event]]:
        """:meth:`add` for each of many samples, with the same result, in one vectorized step.

        A prediction may fall due only at the last sample (``context`` describes the
        state there): the caller flushes its buffer when ``t_s >= next_update_s``.
        Predictors without ``add_many`` get ``add`` per sample.
        """
        t = np.asarray(t_s, dtype=float)
        y = np.asarray(soc, dtype=float)
        var = np.asarray(soc_var, dtype=float)
        if len(t) == 0:
            return [], []
        if len(t) > 1 and t[-2] >= self.next_update_s:
            raise ValueError("add_many: a prediction falls due before the last sample; flush at next_update_s")
        for pr in self.predictors:
            many = getattr(pr, "add_many", None)
            if many is not None:
                many(t, y, var)
            else:
                for a, b, c in zip(t.tolist(), y.tolist(), var.tolist()):
                    pr.add(a, b, c)
        events = self.monitor.check_many(t, y)
        return self._schedule(float(t[-1]), float(y[-1]), float(var[-1]), events, context)

    def _schedule(self, t_s: float, soc: float, soc_var: float, events: list[Event],
                  context: dict) -> tuple[list[Prediction], list[Event]]:
        preds: list[Prediction] = []
        if t_s >= self.next_update_s:
            # next due time strictly after t_s, in one step (a long gap must not loop per period)
            period = self.p.update_period_s
            self.next_update_s += (math.floor((t_s - self.next_update_s) / period) + 1) * period
            if self.next_update_s <= t_s:  # floating-point edge
                self.next_update_s += period
            for pr, ctx_ok in zip(self.predictors, self._takes_context):
                pred = pr.predict(t_s, soc, soc_var=soc_var, **context) if ctx_ok else pr.predict(t_s, soc)
                pred.actionable = self.actionable
                preds.append(pred)
                if pred.reason == "r2_gate":
                    events.append(Event(t_s, EV_R2, f"{pred.method}{pred.order}: R^2 = {pred.r2:.4f} "
                                                    f"outside [{self.p.r2_min}, 1]"))
        self.predictions.extend(preds)
        self.events.extend(events)
        return preds, events
