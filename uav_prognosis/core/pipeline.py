"""The one pipeline: an estimation stage and a prognosis stage, composed offline, one per node online.

* :class:`EstimationStage` -- samples ``(t_s, v, i)`` in (time since the first sample [s], pack
  voltage [V], discharge-positive current [A]), :class:`~.estimator_base.Estimate` out, over
  the configured estimator kind (``core/estimator_base.py``).  The ``battery_estimator`` node
  wraps it.
* :class:`PrognosisStage` -- estimates in (time, SoC, its variance, V, I), predictions and
  events out, with the load tracker and the context every predictor gets
  (``core/predictor_base.py``); the model state comes from a callable (the estimator's
  :meth:`model_state` offline, the ``model_state`` message in the ``prognosis`` node).
* :class:`OnlinePipeline` -- both, stepped one sample at a time; :func:`run_offline` runs it
  over whole arrays (a simulated mission or a log).

Offline and in the nodes the same code runs per sample: the WLS sums are accumulated lazily
(buffered, folded before a fit), so stepping is as cheap as a batched path would be.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from . import ekf_rows
from .battery import OCV
from .estimator_base import Estimate, make_estimator
from .health import health_of
from .load import LoadTracker
from .params import Config
from .predictor_base import PredictContext, build_predictors
from .prognosis import Event, Prediction, PrognosisEngine


class EstimationStage:
    """The configured estimator over samples whose time is already relative to the first one."""

    def __init__(self, cfg: Config, kind: str | None = None, initial_soc: float | None = None):
        self.cfg = cfg
        self.kind = kind or cfg.estimator.kind
        self.estimator = make_estimator(cfg.battery, cfg.estimator, self.kind, initial_soc)
        self.step = self.estimator.update  # (t_s, v, i) -> Estimate | None

    def model_state(self):
        return self.estimator.model_state()


class PrognosisStage:
    """Predictions and events from a stream of estimates (times since the first estimate)."""

    def __init__(self, cfg: Config, predictors=None, orders=None, state_source=None,
                 estimator_kind: str | None = None):
        self.cfg = cfg
        if predictors is None:
            predictors = build_predictors(cfg, [f"wls{o}" for o in (orders or (cfg.prognosis.polynomial_order,))])
        self.engine = PrognosisEngine(cfg.battery, cfg.prognosis, predictors=predictors)
        # recent electrical power: the load forecast of the model predictor and the load
        # term of every prediction's bounds (core/uncertainty.py)
        self.load = LoadTracker()
        self.ocv = OCV(cfg.battery)
        self.state_source = state_source  # () -> ModelState | None, read when a prediction is due
        self.kind = estimator_kind
        self._add = self.engine.add
        self._load_add = self.load.add
        self._context = self.context

    def carry_from(self, old: "PrognosisStage") -> list[str]:
        """Continue from ``old`` after a parameter change: the load history, the events fired, the
        history of predictions and events, and each predictor's running fit where its label
        and inputs are unchanged.  Returns the labels that start afresh."""
        new, prev = self.engine, old.engine
        self.load = old.load
        self._load_add = self.load.add
        by_label = {p.label: p for p in prev.predictors}
        fresh = [p.label for p in new.predictors if not (p.label in by_label and p.carry_from(by_label[p.label]))]
        new.monitor.fired = prev.monitor.fired
        new.predictions, new.events = prev.predictions, prev.events
        if self.cfg.prognosis.update_period_s == old.cfg.prognosis.update_period_s:
            new.next_update_s = prev.next_update_s
        return fresh

    def context(self, soc: float, soc_var: float) -> PredictContext:
        ms = self.state_source() if self.state_source is not None else None
        return PredictContext(soc, soc_var, ms, self.load, self.ocv)

    def add_block(self, t_s, soc, soc_var, v, i) -> None:
        """:meth:`step` for a block of estimates (arrays) that are all quiet
        (``engine.quiet_until()``): the load tracker and the predictors take them in one step."""
        self.load.add_many(t_s, v, i)
        self.engine.add_block(t_s, soc, soc_var, v, i)

    def step(self, t_s: float, soc: float, soc_var: float, v: float, i: float) -> tuple[list[Prediction], list[Event]]:
        self._load_add(t_s, v, i)
        preds, events = self._add(t_s, soc, soc_var, v, i, self._context)
        if preds and self.kind:
            for p in preds:
                p.extra["estimator"] = self.kind
        return preds, events


@dataclass
class StepOutput:
    estimate: Estimate
    t_rel_s: float
    predictions: list[Prediction]
    events: list[Event]


class OnlinePipeline:
    """Estimation then prognosis, one sample at a time; times relative to the first usable sample."""

    def __init__(self, cfg: Config, estimator_kind: str | None = None, orders=None,
                 initial_soc: float | None = None, predictors=None):
        self.cfg = cfg
        self.estimation = EstimationStage(cfg, estimator_kind, initial_soc)
        self.kind = self.estimation.kind
        self.estimator = self.estimation.estimator
        self.prognosis = PrognosisStage(cfg, predictors, orders, self.estimator.model_state, self.kind)
        self.engine = self.prognosis.engine
        self.load = self.prognosis.load
        self.t0: float | None = None
        self.last_predictions: list[Prediction] = []
        self.last_events: list[Event] = []

    @property
    def skipped(self):
        return self.estimator.skipped

    def step_estimate(self, t_s: float, v: float, i: float) -> Estimate | None:
        """One sample through both stages; the estimate (None: skipped).  The predictions and
        events made at it are in ``last_predictions`` / ``last_events``."""
        t0 = self.t0
        if t0 is None:
            if not math.isfinite(t_s):
                self.estimator.skipped["bad_time"] += 1
                return None
            est = self.estimation.step(0.0, v, i)
            if est is None:
                return None
            self.t0 = t_s
        else:
            est = self.estimation.step(t_s - t0, v, i)
            if est is None:
                return None
        self.last_predictions, self.last_events = self.prognosis.step(est.t_s, est.soc, est.soc_var, v, i)
        return est

    def step(self, t_s: float, v: float, i: float, temperature_c: float = math.nan) -> StepOutput | None:
        """One sample; ``temperature_c`` the battery temperature [degC] if known (NaN: unknown)."""
        if temperature_c == temperature_c:
            self.estimator.set_temperature(temperature_c)
        est = self.step_estimate(t_s, v, i)
        if est is None:
            return None
        return StepOutput(est, est.t_s, self.last_predictions, self.last_events)


@dataclass
class OfflineRun:
    """The estimates of :func:`run_offline`, one row per input sample (skipped rows hold the last
    estimate, NaN before the first); ``kept`` marks the rows that gave an estimate."""
    kind: str
    kept: np.ndarray  # bool per row
    soc: np.ndarray
    soc_var: np.ndarray
    v_est: np.ndarray
    predictions: list[Prediction] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    skipped: dict = field(default_factory=dict)
    gaps: int = 0
    health: object = None  # HealthState at the end (estimator kind ekf_health), else None
    estimator: object = None  # the estimator at the end (e.g. for its health state file)
    final_soc: float | None = None  # the last estimate's SoC, at full precision
    #: (t_s, key, sentence) the estimator reported: gate failures, a widened filter, gaps
    notices: list = field(default_factory=list)
    widened: int = 0
    t_input: np.ndarray | None = None  # the input times (the caller's array, not copied)
    t0: float = math.nan  # the input time of the first estimate

    @property
    def t_s(self) -> np.ndarray:
        """Time of each row's estimate since the first estimate [s] (float64; NaN: skipped),
        computed on demand: a log of millions of rows keeps only the ``kept`` mask."""
        out = np.full(len(self.kept), np.nan)
        if self.t_input is not None:
            np.subtract(self.t_input, self.t0, out=out, where=self.kept)
        return out


def run_offline(cfg: Config, t_s, v, i, estimator_kind: str | None = None, orders=None,
                initial_soc: float | None = None, predictors=None, progress=None, health_in: dict | None = None,
                t_start_s: float | None = None, t_start_is_epoch: bool = False, temperature_c=None,
                fast_rows: bool = True) -> OfflineRun:
    """:class:`OnlinePipeline` over arrays; rows of skipped samples hold the last estimate (NaN before).

    ``health_in``: a health state file (ekf_health), the pack's state after its last flight.
    ``temperature_c`` (optional array, NaN where unknown) is the battery temperature the
    estimator's resistance follows (:func:`uav_prognosis.core.battery.resistance_factor`).
    ``fast_rows``: the default EKF's samples through :func:`.ekf_rows.run_rows` (its ``update`` bit for
    bit, many rows a call); False: every sample through ``update`` (the reference the tests compare with).
    """
    pipe = OnlinePipeline(cfg, estimator_kind, orders, initial_soc, predictors)
    if health_in is not None:
        pipe.estimator.load_state(health_in, t_start_s, t_start_is_epoch)
    step = pipe.step_estimate
    n = len(t_s)
    t_s, v, i = (np.asarray(a, dtype=float) for a in (t_s, v, i))
    temp = None
    if temperature_c is not None:
        temp = np.asarray(temperature_c, dtype=float)
        if len(temp) != n:
            raise ValueError("temperature_c must have one value per sample")
        set_temp = pipe.estimator.set_temperature
    # per sample: SoC, its variance, model voltage (NaN before the first estimate; rows of skipped
    # samples hold the last estimate) and whether the row gave an estimate; filled block by block
    # (Python floats for one block only).  The SoC, its variance and the model voltage are kept as
    # float32 (7 significant digits, far below any estimate's error) and the times are not copied
    # (``OfflineRun.t_s`` derives them from the input and ``kept``): 13 bytes per row, so a
    # 10-million-row log replays within 500 MB.
    kept = np.zeros(n, dtype=bool)
    soc, var, vest = (np.full(n, np.nan, dtype=np.float32) for _ in range(3))
    # The prognosis takes the estimates that can make no prediction and no event (before the next
    # update time, above every level not yet fired, no debounce running: ``quiet_until``) in
    # blocks (``PrognosisStage.add_block``: load tracker and predictors, bit for bit as one by
    # one); any other estimate goes through ``PrognosisStage.step`` at once, the estimator then at
    # exactly that sample (the model predictor reads its state), after the quiet ones before it.
    est_step = pipe.estimation.step
    prog = pipe.prognosis
    quiet = pipe.engine.quiet_until
    nxt = top = -math.inf
    pending = True
    t0 = None
    nan = math.nan
    ls = lv = lm = nan  # the last estimate's values (held on skipped rows; ls: the final SoC, NaN: none)
    est = pipe.estimator
    rows = ekf_rows.run_rows if (fast_rows and ekf_rows.applies(est)) else None
    chunk = 0x4000
    for k0 in range(0, n, chunk):
        if progress is not None:
            progress(k0, n)
        k1 = min(k0 + chunk, n)
        m = k1 - k0
        tl, vl, il = t_s[k0:k1].tolist(), v[k0:k1].tolist(), i[k0:k1].tolist()
        tc = temp[k0:k1].tolist() if temp is not None else None
        ks, ss, vs, ms = [False] * m, [nan] * m, [nan] * m, [nan] * m

        def feed(a: int, b: int) -> None:
            """The quiet estimates of rows a..b-1 of this block to the prognosis, in one step."""
            if b <= a:
                return
            # (np.fromiter: the same float64 values as np.array of the list, several times faster)
            if all(ks[a:b]):  # every row an estimate (the usual block): slices, no mask
                prog.add_block(t_s[k0 + a:k0 + b] - t0, np.fromiter(ss[a:b], float, b - a),
                               np.fromiter(vs[a:b], float, b - a), v[k0 + a:k0 + b], i[k0 + a:k0 + b])
                return
            sel = np.fromiter(ks[a:b], bool, b - a)
            if not sel.any():
                return
            g = k0 + a + np.flatnonzero(sel)
            prog.add_block(t_s[g] - t0, np.fromiter(ss[a:b], float, b - a)[sel],
                           np.fromiter(vs[a:b], float, b - a)[sel], v[g], i[g])

        f0 = 0  # rows f0.. of this block: estimates not yet fed to the prognosis
        k = 0
        plain = None
        while k < m:
            if rows is not None and t0 is not None and not pending:
                # the default EKF's rows path (core/ekf_rows.py: update() bit for bit, many rows a call)
                if plain is None:  # the block's values all pass the estimator's value checks (ekf_rows.plain_block)
                    plain = tc is None and ekf_rows.plain_block(est, t_s[k0:k1] - t0, v[k0:k1], i[k0:k1])
                k, hit, (ls, lv, lm) = rows(est, tl, vl, il, tc, t0, k, m, nxt, top, ks, ss, vs, ms, (ls, lv, lm),
                                            plain)
                if hit:  # row k - 1's estimate makes a prediction or an event
                    j = k - 1
                    feed(f0, j)
                    prog.step(tl[j] - t0, ss[j], vs[j], vl[j], il[j])
                    f0 = k
                    nxt, top, pending = quiet()
                continue
            if tc is not None and tc[k] == tc[k]:
                set_temp(tc[k])
            if t0 is None:  # up to the first estimate: the per-sample path (it sets the time origin)
                e = step(tl[k], vl[k], il[k])
                if e is not None:
                    t0 = pipe.t0
                    f0 = k + 1
                    nxt, top, pending = quiet()
            else:
                e = est_step(tl[k] - t0, vl[k], il[k])
                if e is not None and (e.t_s >= nxt or e.soc <= top or pending):
                    feed(f0, k)
                    prog.step(e.t_s, e.soc, e.soc_var, vl[k], il[k])
                    f0 = k + 1
                    nxt, top, pending = quiet()
            if e is not None:
                ks[k] = True
                ss[k] = ls = e.soc
                vs[k] = lv = e.soc_var
                ms[k] = lm = e.v_est_v
            else:
                ss[k], vs[k], ms[k] = ls, lv, lm
            k += 1
        feed(f0, m)
        # (a list assigned to a float32 slice converts at ~130 ns a value; np.fromiter at ~35, the same float32)
        kept[k0:k1] = ks
        soc[k0:k1], var[k0:k1], vest[k0:k1] = (np.fromiter(x, float, m) for x in (ss, vs, ms))
    return OfflineRun(pipe.kind, kept, soc, var, vest, pipe.engine.predictions, pipe.engine.events,
                      dict(pipe.skipped), pipe.estimator.gaps, health_of(pipe.estimator), pipe.estimator,
                      ls if ls == ls else None, list(pipe.estimator.notices), pipe.estimator.widened,
                      t_s, math.nan if pipe.t0 is None else pipe.t0)
