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

from .battery import eod_soc, svt_soc  # noqa: F401 (re-exported: core.prognosis.svt_soc)
from .params import BatteryParams, PrognosisParams
from .predictor_base import PredictContext, Predictor
from .robust import Debouncer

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


def prediction_label(p) -> str:
    """The predictor a prediction (object or dict) comes from: "wls1", "wls2", "model", ..."""
    d = p if isinstance(p, dict) else {"method": p.method, "order": p.order, **p.extra}
    if d.get("method") == "wls":
        return f"wls{d.get('order')}"
    return str(d.get("predictor") or d.get("method"))


def mark_primary(predictions: list[dict], default: str) -> list[dict]:
    """Set ``"primary"`` on prediction dicts: true for the default predictor's (``default_predictor``)."""
    for d in predictions:
        d["primary"] = prediction_label(d) == default
    return predictions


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
    """Running weighted least squares of y against t for a polynomial of order m (eq. 13).

    Samples are buffered by :meth:`add` and folded into the running sums (``sum w tau^k``,
    ``sum w tau^k y``, ``sum w y^2``) in one vectorised step before a fit reads them
    (:meth:`normal_matrix`), bit for bit as adding them one by one would: the same products
    (w tau^k by repeated multiplication) and sequential sums (``np.add.accumulate`` adds left
    to right, unlike ``np.sum``'s pairwise reduction).  The buffer holds at most the samples
    since the last prediction.
    """

    T_SCALE = T_SCALE  # time is divided by this inside the sums (module docstring)

    def __init__(self, order: int, weighted: bool = True):
        if order < 1:
            raise ValueError(f"polynomial order must be >= 1, got {order}")
        self.order = order
        self.weighted = weighted  # False: every weight is 1 (none are stored)
        self._s = [0.0] * (2 * order + 1)  # sum w tau^k
        self._b = [0.0] * (order + 1)  # sum w tau^k y
        self._syy = 0.0
        self._n_folded = 0
        # buffered samples not yet folded in (cleared in place: bound appends stay valid)
        self._bt: list[float] = []
        self._by: list[float] = []
        self._bw: list[float] = []

    @property
    def n(self) -> int:
        return self._n_folded + len(self._bt)

    def add(self, t_s: float, y: float, w: float = 1.0) -> None:
        self._bt.append(t_s)
        self._by.append(y)
        if self.weighted:
            self._bw.append(w)
        elif w != 1.0:
            raise ValueError("WlsPolynomial(weighted=False): every weight must be 1")

    def add_many(self, t_s, y, w=None) -> None:
        """:meth:`add` for each sample in order."""
        for t, yy, ww in zip(np.asarray(t_s, dtype=float).tolist(), np.asarray(y, dtype=float).tolist(),
                             (np.ones(len(t_s)) if w is None else np.asarray(w, dtype=float)).tolist()):
            self.add(t, yy, ww)

    def _fold(self) -> None:
        if not self._bt:
            return
        tau = np.array(self._bt) / T_SCALE
        y = np.array(self._by)
        p = w = np.array(self._bw) if self.weighted else np.ones(len(tau))
        s, b = self._s, self._b
        m = self.order
        for k in range(2 * m + 1):
            s[k] = _seq_sum(s[k], p)
            if k <= m:
                b[k] = _seq_sum(b[k], p * y)
            p = p * tau
        self._syy = _seq_sum(self._syy, w * y * y)
        self._n_folded += len(self._bt)
        self._bt.clear()
        self._by.clear()
        self._bw.clear()

    @property
    def s(self) -> list[float]:
        self._fold()
        return self._s

    @property
    def b(self) -> list[float]:
        self._fold()
        return self._b

    @property
    def syy(self) -> float:
        self._fold()
        return self._syy

    def normal_matrix(self) -> tuple[np.ndarray, np.ndarray]:
        """(M, B) of the weighted normal equations M alpha = B in scaled time (eq. 13)."""
        self._fold()
        m = self.order
        M = np.array([[self._s[j + k] for k in range(m + 1)] for j in range(m + 1)])
        return M, np.array(self._b)

    def sse(self, alpha: np.ndarray) -> float:
        """Weighted sum of squared residuals of the polynomial alpha."""
        M, B = self.normal_matrix()
        return self._syy - 2.0 * float(alpha @ B) + float(alpha @ M @ alpha)

    def fit(self) -> tuple[np.ndarray, float] | None:
        """Coefficients in scaled time (lowest power first) and weighted R^2; None if singular."""
        m = self.order
        if self.n < m + 2:
            return None
        M, B = self.normal_matrix()
        try:
            alpha = np.linalg.solve(M, B)
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(alpha)):
            return None
        sw, sy = self._s[0], self._b[0]
        sst = self._syy - sy * sy / sw
        sse = self._syy - 2.0 * float(alpha @ B) + float(alpha @ M @ alpha)
        r2 = 1.0 - sse / sst if sst > 0 else (1.0 if sse <= 1e-12 * max(self._syy, 1.0) else 0.0)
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


class WlsPrognoser(Predictor):
    """Algorithm 2 for one polynomial order over one SoC stream (label ``wls<order>``)."""

    method = "wls"

    def __init__(self, p: PrognosisParams, soc_svt: float, order: int | None = None, label: str | None = None):
        self.p = p
        self.order = p.polynomial_order if order is None else order
        self.label = label or f"wls{self.order}"
        self.soc_svt = soc_svt
        self._delay = p.initial_delay_s
        self._variance = p.weighting == "variance"
        self.poly = WlsPolynomial(self.order, weighted=self._variance)
        self.last_alpha: np.ndarray | None = None
        self._put_t, self._put_y = self.poly._bt.append, self.poly._by.append

    def add(self, t_s: float, soc: float, soc_var: float = 0.0, v: float = math.nan, i: float = math.nan) -> None:
        if t_s < self._delay:
            return
        if self._variance:
            self.poly.add(t_s, soc, 1.0 / soc_var if soc_var > 0.0 else 1.0)
        else:  # the per-sample path: two appends
            self._put_t(t_s)
            self._put_y(soc)

    def add_block(self, t_s, soc, soc_var, v, i) -> None:
        """:meth:`add` for a block of estimates (times increasing): the samples past the initial
        delay go into the fit's buffer in one step."""
        j = int(np.searchsorted(t_s, self._delay, side="left"))  # t_s[j:] >= the initial delay
        if j >= len(t_s):
            return
        if self._variance:
            super().add_block(t_s[j:], soc[j:], soc_var[j:], v[j:], i[j:])
        else:
            self.poly._bt.extend(np.asarray(t_s[j:], dtype=float).tolist())
            self.poly._by.extend(np.asarray(soc[j:], dtype=float).tolist())

    def carry_from(self, old) -> bool:
        """Keep the running fit when its inputs (order, initial delay, weighting) are unchanged."""
        if not (isinstance(old, WlsPrognoser) and old.order == self.order and old._delay == self._delay
                and old._variance == self._variance):
            return False
        self.poly, self.last_alpha = old.poly, old.last_alpha
        self._put_t, self._put_y = self.poly._bt.append, self.poly._by.append
        return True

    def predict(self, t_a: float, ctx: PredictContext | None = None) -> Prediction:
        """Algorithm 2 at t_a; the context (SoC variance, load, model state, OCV) feeds the bounds."""
        soc_now = ctx.soc if ctx is not None else math.nan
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
        if pred.accepted and ctx is not None:
            from .uncertainty import attach_wls_bounds
            attach_wls_bounds(self, pred, ctx)
        return pred


def make_wls(cfg, soc_svt: float, label: str, **_options) -> WlsPrognoser:
    """Registry factory: ``wls<order>``."""
    return WlsPrognoser(cfg.prognosis, soc_svt, int(label[3:]), label)


class ThresholdMonitor:
    """Decision threshold, SVT and end-of-discharge events on the estimated SoC, debounced, each once.

    An event fires when the SoC has been at or below its level for ``event_hold_s`` and at
    least ``event_min_samples`` samples (:class:`~uav_prognosis.core.robust.Debouncer`): one
    glitch (an SoC of 0.0 in one message) neither raises an alarm nor clears a pending one.
    ``event_hold_s: 0`` and ``event_min_samples: 1`` give the undebounced behaviour.
    """

    def __init__(self, p: PrognosisParams, soc_svt: float, soc_eod: float):
        self.levels = [(EV_DECISION, p.decision_threshold_soc), (EV_SVT, soc_svt), (EV_EOD, soc_eod)]
        self._deb = {name: Debouncer(p.event_hold_s, p.event_min_samples) for name, _ in self.levels}
        self._pending = False
        self.fired = set()

    @property
    def fired(self) -> set[str]:
        return self._fired

    @fired.setter
    def fired(self, names) -> None:
        self._fired = set(names)
        self._top = max((lv for name, lv in self.levels if name not in self._fired), default=-math.inf)

    def _event(self, name: str, level: float, t_s: float, soc: float) -> Event:
        since = self._deb[name].since
        held = f", held since {since:.1f} s" if since is not None and since < t_s else ""
        return Event(t_s, name, f"estimated SoC {soc:.4f} <= {level:.4f}{held}")

    def check(self, t_s: float, soc: float) -> list[Event]:
        if soc > self._top and not self._pending:  # above every level not yet fired, nothing pending
            return []
        out = []
        for name, level in self.levels:
            if name not in self._fired and self._deb[name].update(t_s, soc <= level):
                out.append(self._event(name, level, t_s, soc))
        if out:
            self.fired = self._fired | {e.name for e in out}
        self._pending = any(d.pending for d in self._deb.values())
        return out

    def reset(self) -> None:
        self.fired = set()
        for d in self._deb.values():
            d.reset()
        self._pending = False


_NOTHING: tuple = ((), ())  # no predictions, no events


class PrognosisEngine:
    """Schedules predictions (initial delay, update period) and raises threshold events.

    Feed it ``add(t_s, soc, soc_var, v, i, context)`` for every estimate (t_s since the first
    sample); it returns the new predictions and events, if any, made at that sample.
    ``context(soc, soc_var)`` builds the :class:`PredictContext` when a prediction is due
    (None: a context with the SoC and its variance only).
    """

    def __init__(self, battery: BatteryParams, p: PrognosisParams, orders=None, predictors=None):
        self.p = p
        self.soc_svt = svt_soc(battery, p)
        self.soc_eod = eod_soc(battery)
        orders = tuple(orders) if orders else (p.polynomial_order,)
        self.predictors = list(predictors) if predictors else [WlsPrognoser(p, self.soc_svt, m) for m in orders]
        labels = [pr.label for pr in self.predictors]
        if len(set(labels)) != len(labels):
            raise ValueError(f"predictor labels {labels}: each once")
        self._adders = [pr.add for pr in self.predictors if pr.needs_samples]
        self._block_adders = [pr.add_block for pr in self.predictors if pr.needs_samples]
        self.monitor = ThresholdMonitor(p, self.soc_svt, self.soc_eod)
        self.next_update_s = max(p.update_period_s, p.initial_delay_s)
        self.predictions: list[Prediction] = []
        self.events: list[Event] = []

    @property
    def actionable(self) -> bool:
        return EV_DECISION in self.monitor.fired

    def add(self, t_s: float, soc: float, soc_var: float = 0.0, v: float = math.nan, i: float = math.nan,
            context=None) -> tuple[list[Prediction], list[Event]]:
        for add in self._adders:
            add(t_s, soc, soc_var, v, i)
        mon = self.monitor
        if soc <= mon._top or mon._pending:  # at or below a level not yet fired, or a debounce running
            events = mon.check(t_s, soc)
        elif t_s < self.next_update_s:
            return _NOTHING  # the per-sample case
        else:
            events = []
        if t_s < self.next_update_s:
            self.events.extend(events)
            return [], events
        return self._predict(t_s, soc, soc_var, events, context)

    def quiet_until(self) -> tuple[float, float, bool]:
        """(next update time, the highest level not yet fired, a debounce running): an estimate
        before that time, above that level and with no debounce running makes no prediction and
        no event, so :meth:`add_block` may take it."""
        return self.next_update_s, self.monitor._top, self.monitor._pending

    def add_block(self, t_s, soc, soc_var, v, i) -> None:
        """:meth:`add` for a block of estimates (arrays, times increasing) that are all quiet
        (:meth:`quiet_until`): only the predictors see them."""
        for add in self._block_adders:
            add(t_s, soc, soc_var, v, i)

    def _predict(self, t_s: float, soc: float, soc_var: float, events: list[Event],
                 context) -> tuple[list[Prediction], list[Event]]:
        # next due time strictly after t_s, in one step (a long gap must not loop per period)
        period = self.p.update_period_s
        self.next_update_s += (math.floor((t_s - self.next_update_s) / period) + 1) * period
        if self.next_update_s <= t_s:  # floating-point edge
            self.next_update_s += period
        ctx = context(soc, soc_var) if context is not None else PredictContext(soc, soc_var)
        preds: list[Prediction] = []
        for pr in self.predictors:
            pred = pr.predict(t_s, ctx)
            pred.actionable = self.actionable
            pred.extra["predictor"] = pr.label
            preds.append(pred)
            if pred.reason == "r2_gate":
                events.append(Event(t_s, EV_R2, f"{pred.method}{pred.order}: R^2 = {pred.r2:.4f} "
                                                f"outside [{self.p.r2_min}, 1]"))
        self.predictions.extend(preds)
        self.events.extend(events)
        return preds, events
