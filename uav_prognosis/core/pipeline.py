"""Estimator + prognosis over a stream of samples: the one loop simulate, replay and the nodes share.

``OnlinePipeline.step(t_s, v, i)`` takes one measured sample (time in float seconds
from the message stamp, pack voltage [V], discharge-positive current [A]) and
returns the estimate plus any predictions and events made at that sample.  Times
inside are seconds since the first usable sample.

``run_offline`` runs it over whole arrays (a simulated mission or a log).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .estimators import Estimate, make_estimator
from .health import health_of
from .model_predictor import LoadTracker
from .params import Config
from .prognosis import Event, Prediction, PrognosisEngine


@dataclass
class StepOutput:
    estimate: Estimate
    t_rel_s: float
    predictions: list[Prediction]
    events: list[Event]


class OnlinePipeline:
    def __init__(self, cfg: Config, estimator_kind: str | None = None, orders=None,
                 initial_soc: float | None = None, predictors=None):
        self.cfg = cfg
        self.kind = estimator_kind or cfg.estimator.kind
        self.estimator = make_estimator(cfg.battery, cfg.estimator, self.kind, initial_soc)
        self.engine = PrognosisEngine(cfg.battery, cfg.prognosis, orders, predictors)
        self.t0: float | None = None
        # recent electrical power: the load forecast of the model predictor and the load
        # term of every prediction's bounds (core/uncertainty.py)
        self.load = LoadTracker()
        self._ctx = {"estimator": self.estimator, "load": self.load}

    @property
    def skipped(self):
        return self.estimator.skipped

    def step(self, t_s: float, v: float, i: float, temperature_c: float = math.nan) -> StepOutput | None:
        """One sample; ``temperature_c`` the battery temperature [degC] if known (NaN: unknown)."""
        if temperature_c == temperature_c:
            self.estimator.set_temperature(temperature_c)
        if self.t0 is None:
            if not math.isfinite(t_s):
                self.estimator.skipped["bad_time"] += 1
                return None
            t_first = t_s
        else:
            t_first = self.t0
        est = self.estimator.update(t_s - t_first, v, i)
        if est is None:
            return None
        if self.t0 is None:
            self.t0 = t_first
        self.load.add(est.t_s, v, i)
        preds, events = self.engine.add(est.t_s, est.soc, est.soc_var, **self._ctx)
        for p in preds:
            p.extra["estimator"] = self.kind
        return StepOutput(est, est.t_s, preds, events)


@dataclass
class OfflineRun:
    kind: str
    t_s: np.ndarray
    soc: np.ndarray
    soc_var: np.ndarray
    v_est: np.ndarray
    predictions: list[Prediction] = field(default_factory=list)
    events: list[Event] = field(default_factory=list)
    skipped: dict = field(default_factory=dict)
    gaps: int = 0
    health: object = None  # HealthState at the end (estimator kind ekf_health), else None
    estimator: object = None  # the estimator at the end (e.g. for its health state file)


def run_offline(cfg: Config, t_s, v, i, estimator_kind: str | None = None, orders=None,
                initial_soc: float | None = None, predictors=None, progress=None,
                batched: bool = True, health_in: dict | None = None,
                t_start_s: float | None = None, t_start_is_epoch: bool = False,
                temperature_c=None) -> OfflineRun:
    """Run the pipeline over arrays; rows of skipped samples hold the last estimate (NaN before).

    ``temperature_c`` (optional array, NaN where unknown) is the battery temperature the
    estimator's resistance follows (:func:`uav_prognosis.core.battery.resistance_factor`).

    ``batched`` (default) gives the prognosis engine the estimates in blocks between
    prediction times (:meth:`PrognosisEngine.add_many`) instead of one call per
    sample; the result is identical to stepping :meth:`OnlinePipeline.step`
    (``batched=False``, checked by ``test/test_replay_fastpath.py``) at about half
    the cost per sample.
    """
    pipe = OnlinePipeline(cfg, estimator_kind, orders, initial_soc, predictors)
    if health_in is not None:  # a health state file (ekf_health): the pack's state after its last flight
        pipe.estimator.load_state(health_in, t_start_s, t_start_is_epoch)
    temp = None
    if temperature_c is not None:
        temp = np.asarray(temperature_c, dtype=float).tolist()
        if len(temp) != len(t_s):
            raise ValueError("temperature_c must have one value per sample")
    if batched:
        return _run_batched(pipe, t_s, v, i, progress, temp)
    n = len(t_s)
    soc = np.full(n, np.nan)
    var = np.full(n, np.nan)
    vest = np.full(n, np.nan)
    trel = np.full(n, np.nan)
    step = pipe.step
    last = None
    tl, vl, il = (np.asarray(a, dtype=float).tolist() for a in (t_s, v, i))
    for k in range(n):
        out = step(tl[k], vl[k], il[k]) if temp is None else step(tl[k], vl[k], il[k], temp[k])
        if out is not None:
            last = out.estimate
            trel[k] = out.t_rel_s
        if last is not None:
            soc[k] = last.soc
            var[k] = last.soc_var
            vest[k] = last.v_est_v
        if progress is not None and (k & 0x3FFF) == 0:
            progress(k, n)
    return OfflineRun(pipe.kind, trel, soc, var, vest, pipe.engine.predictions, pipe.engine.events,
                      dict(pipe.skipped), pipe.estimator.gaps, health_of(pipe.estimator), pipe.estimator)


def _run_batched(pipe: OnlinePipeline, t_s, v, i, progress=None, temp=None) -> OfflineRun:
    """:meth:`OnlinePipeline.step` per sample for the estimator and the load, the engine in blocks.

    Mirrors ``step`` line for line (first finite time as t0, estimator on t - t0, load
    on the estimate's time); only the engine call is deferred to the next sample at
    which a prediction falls due, where the estimator and load are in the same state
    as the per-sample path would have them.
    """
    est_obj, engine, load_add, ctx, kind = pipe.estimator, pipe.engine, pipe.load.add, pipe._ctx, pipe.kind
    update = est_obj.update
    set_temp = est_obj.set_temperature
    n = len(t_s)
    tl, vl, il = (np.asarray(a, dtype=float).tolist() for a in (t_s, v, i))
    kept: list[int] = []
    k_t: list[float] = []
    k_soc: list[float] = []
    k_var: list[float] = []
    k_vest: list[float] = []
    # bound methods and locals: this loop is the replay's per-sample cost
    keep, put_t, put_soc, put_var, put_vest = kept.append, k_t.append, k_soc.append, k_var.append, k_vest.append
    start = 0  # first kept index not yet given to the engine
    isfinite = math.isfinite
    t_first = pipe.t0

    def flush() -> float:
        nonlocal start
        if start < len(k_t):
            preds, _ = engine.add_many(np.array(k_t[start:]), np.array(k_soc[start:]),
                                       np.array(k_var[start:]), **ctx)
            for p in preds:
                p.extra["estimator"] = kind
            start = len(k_t)
        return engine.next_update_s

    due = engine.next_update_s
    for k in range(n):
        if progress is not None and (k & 0x3FFF) == 0:
            progress(k, n)
        t = tl[k]
        if temp is not None:
            tc = temp[k]
            if tc == tc:
                set_temp(tc)
        if t_first is None:
            if not isfinite(t):
                est_obj.skipped["bad_time"] += 1
                continue
            e = update(t - t, vl[k], il[k])
            if e is None:
                continue
            t_first = pipe.t0 = t
        else:
            e = update(t - t_first, vl[k], il[k])
            if e is None:
                continue
        te = e.t_s
        load_add(te, vl[k], il[k])
        keep(k)
        put_t(te)
        put_soc(e.soc)
        put_var(e.soc_var)
        put_vest(e.v_est_v)
        if te >= due:
            due = flush()
    flush()
    soc = np.full(n, np.nan)
    var = np.full(n, np.nan)
    vest = np.full(n, np.nan)
    trel = np.full(n, np.nan)
    if kept:
        idx = np.array(kept)
        trel[idx] = k_t
        # rows of skipped samples hold the last estimate
        fill = np.full(n, -1)
        fill[idx] = np.arange(len(idx))
        fill = np.maximum.accumulate(fill)
        ok = fill >= 0
        for out, vals in ((soc, k_soc), (var, k_var), (vest, k_vest)):
            out[ok] = np.asarray(vals)[fill[ok]]
    return OfflineRun(pipe.kind, trel, soc, var, vest, engine.predictions, engine.events,
                      dict(pipe.skipped), est_obj.gaps, health_of(est_obj), est_obj)
