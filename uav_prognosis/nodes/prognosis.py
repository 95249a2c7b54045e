"""``prognosis``: flight endurance and remaining mission time from ``battery_estimate``.

A thin adapter over :class:`uav_prognosis.core.prognosis.PrognosisEngine` (WLS
polynomial of the estimated SoC, eqs. 12-13, Algorithm 2; R^2 gate; decision
threshold, SVT and end-of-discharge events).  :class:`PrognosisLogic` does the
conversions and the bad-input policy; the Node wires topics and parameters.

Times are seconds since the first estimate this node received (after start-up or
a restart).  Published:

- ``flight_endurance``, ``remaining_mission_time`` (Float64, s): the default predictor's
  (``prognosis.default_predictor``: ``model``, else ``wls1``/``wls2``) accepted predictions only,
  so never NaN and never an FE before the time it was made; ``"primary": true`` on ``~/prediction``.
- ``~/prediction`` (String, JSON): every prediction of every order, accepted or not,
  with its 5 % / 95 % bounds ``fe_lo_s``, ``fe_hi_s`` (core/uncertainty.py).
- the model-based predictor's (method ``model``; with ``model.enabled`` also when it is not the
  default) predictions on ``~/prediction`` too: the battery model from battery_estimate's SoC and capacity (ekf_health
  estimates it in flight) and the sag it shows, under the recent average power.
- ``~/flight_endurance_bounds`` (Float64MultiArray ``[fe_lo_s, fe_s, fe_hi_s]``): the default
  predictor's accepted FE with its bounds; the load term of the bounds comes from the power
  (voltage x current) of ``battery_estimate``.
- ``prognosis_event`` (String, JSON, TRANSIENT_LOCAL, last 10).
- ``/diagnostics`` (DiagnosticArray): at each update and every ``diagnostics_period_s``.

Bad input: SoC NaN or outside [0, 1]: skipped; unset stamp: node clock (warned once);
duplicate/older stamp: skipped; older by ``time_jump_reset_s``: restart; SoC rising by
``soc_jump_reset`` (a new pack): restart.
"""
from __future__ import annotations

import math
import time
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray
from rclpy.clock import Clock, ClockType
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64, Float64MultiArray, String

from .. import ros_conversions as conv
from ..core.model_predictor import ObservedState
from ..core.params import Config
from ..core.pipeline import PrognosisStage
from ..core.predictor_base import build_predictors
from ..core.prognosis import EV_DECISION, EV_EOD, EV_SVT, Event, Prediction, prediction_label
from ..core.robust import Debouncer
from .base import (
    AdapterNode,
    ThrottledWarnings,
    TimeBase,
    best_effort_qos,
    latched_qos,
    reliable_qos,
    run_node,
    typed_outputs,
)
from .params import config_from_values
from .specs import NODES

#: diagnostics keys: how many publishers each input subscription has matched
INPUT_PUBLISHERS_KEY = "battery_estimate publishers"
STATE_PUBLISHERS_KEY = "battery_model_state publishers"

EVENT_HISTORY = 10
MODEL_STATE_KEEP = 512  # battery_model_state messages kept for pairing
MODEL_STATE_WAIT = 50  # estimates held at most while their model state is on the way


@dataclass(frozen=True)
class PrognosisSettings:
    additional_orders: tuple = (1,)
    time_jump_reset_s: float = 1.0
    soc_jump_reset: float = 0.1
    rmt_warn_s: float = 120.0
    model_enabled: bool = False  # the model-based predictor beside the WLS orders
    model_soc_std: float = 0.02
    model_capacity_std_rel: float = 0.03
    clock_switch_s: float = 60.0
    rmt_period_s: float = 1.0
    stale_s: float = 5.0
    stamp_confirm_samples: int = 3

    @classmethod
    def from_values(cls, v: dict[str, Any]) -> "PrognosisSettings":
        return cls(tuple(int(x) for x in v["prognosis.additional_orders"]), float(v["time_jump_reset_s"]),
                   float(v["soc_jump_reset"]), float(v["rmt_warn_s"]), bool(v["model.enabled"]),
                   float(v["model.soc_std"]), float(v["model.capacity_std_rel"]), float(v["clock_switch_s"]),
                   float(v["rmt_period_s"]), float(v["diagnostics.stale_s"]), int(v["stamp_confirm_samples"]))


@dataclass
class PrognosisOutput:
    stamp_ns: int
    t0_ns: int
    predictions: list[tuple[Prediction, bool]] = field(default_factory=list)  # (prediction, primary)
    events: list[Event] = field(default_factory=list)
    fe_s: float | None = None  # the primary order's accepted FE, if one was made now
    rmt_s: float | None = None
    fe_lo_s: float | None = None  # its 5 % and 95 % bounds (core/uncertainty.py)
    fe_hi_s: float | None = None


class PrognosisLogic:
    """battery_estimate in; predictions, events and the diagnostics state out."""

    def __init__(self, cfg: Config, settings: PrognosisSettings, warn: ThrottledWarnings,
                 info: Callable[[str], Any] = lambda s: None):
        self.warn = warn
        self.info = info
        self.diag_name = "uav_prognosis: prognosis"  # the node sets its own names
        self.hardware_id = ""
        self.typed = None  # uav_prognosis_msgs classes when the typed outputs are on
        self.clock_s: Callable[[], float] = time.monotonic  # input age (stale input)
        self.resets: Counter = Counter()
        self.skipped: Counter = Counter()
        self.received = 0
        self.used = 0
        self.without_model_state = 0  # estimates predicted from the observed state (no battery_model_state)
        self.lost = 0  # the node's message-lost count (rclpy event), for the diagnostics
        self.cfg = cfg
        self.settings = settings
        self._model_states: OrderedDict = OrderedDict()  # stamp_ns -> battery_model_state values
        self._pending: deque = deque()  # estimates waiting for their model state
        self.model_state_seen = False
        # the node's: battery_model_state has a publisher matched, so one will come for this estimate too
        # (the first estimate of a graph across processes can arrive before the first model state)
        self.model_state_expected: Callable[[], bool] = lambda: False
        # the node's: (battery_estimate, battery_model_state) publishers matched, for the diagnostics
        self.input_publishers: Callable[[], tuple[int, int]] | None = None
        self._ms_now = None
        self.stage = self._new_stage(cfg, settings)
        self.timebase = TimeBase("battery_estimate", warn, settings.time_jump_reset_s, settings.clock_switch_s,
                                 settings.stamp_confirm_samples)
        self._restart_clock()

    @staticmethod
    def orders(cfg: Config, settings: PrognosisSettings) -> tuple[int, ...]:
        primary = cfg.prognosis.polynomial_order
        return (primary, *dict.fromkeys(o for o in settings.additional_orders if o != primary))

    @property
    def engine(self):
        return self.stage.engine

    @property
    def load(self):
        return self.stage.load

    def _new_stage(self, cfg: Config, settings: PrognosisSettings) -> PrognosisStage:
        # the state the model predictor and the bounds start from: what battery_estimate carries
        prior = cfg.estimator.health_initial_capacity_std if cfg.estimator.kind == "ekf_health" else None
        self.observed = ObservedState(cfg.battery, settings.model_soc_std, settings.model_capacity_std_rel,
                                      kappa_prior_std=prior)
        self.default_label = cfg.prognosis.default_predictor
        labels = [f"wls{o}" for o in self.orders(cfg, settings)]
        if settings.model_enabled or self.default_label == "model":
            labels.append("model")
        if self.default_label not in labels:  # e.g. wls1 without that order configured: the primary order
            self.default_label = labels[0]
        return PrognosisStage(cfg, build_predictors(cfg, labels), state_source=self._state_now)

    def _restart_clock(self) -> None:
        self.t0_ns: int | None = None
        self.t0_s: float | None = None  # time base at the engine's start (its t = 0)
        # an SoC far from the last used one is suspect until it lasts (a new pack), strictly in a row
        p = self.cfg.prognosis
        self._soc_change = Debouncer(p.event_hold_s, p.event_min_samples, strict=True)
        self.last_ns: int | None = None
        self.last_soc: float | None = None
        self.last_t_s: float | None = None
        self.last_primary: Prediction | None = None
        self.last_capacity_ah: float | None = None
        self.design_capacity_ah: float | None = None
        self.rmt_fe_s: float | None = None  # the last accepted FE, counted down on remaining_mission_time
        self.rmt_last_t_s = 0.0
        self.last_rx_s: float | None = None  # monotonic wall time of the last estimate (stale input)

    def reconfigure(self, cfg: Config, settings: PrognosisSettings) -> None:
        """Apply new parameters; the running fit is kept when its inputs are unchanged."""
        old, new = self.stage, self._new_stage(cfg, settings)
        fresh = new.carry_from(old)
        if self.last_t_s is not None and cfg.prognosis.update_period_s != self.cfg.prognosis.update_period_s:
            new.engine.next_update_s = self.last_t_s + cfg.prognosis.update_period_s
        self.timebase.configure(settings.time_jump_reset_s, settings.clock_switch_s, settings.stamp_confirm_samples)
        if fresh and self.t0_ns is not None:
            self.warn("fit_restarted", f"prognosis: fit of {fresh} starts afresh from the next estimate")
        self.stage, self.cfg, self.settings = new, cfg, settings

    def reset(self, why: str) -> None:
        self.stage = self._new_stage(self.cfg, self.settings)
        self.resets[why] += 1
        self._restart_clock()

    # -- the estimator's model state (battery_model_state), paired with battery_estimate by stamp ----
    def on_model_state(self, msg, now_ns: Callable[[], int]) -> list[tuple[str, Any]]:
        """A ``battery_model_state``: kept for the estimate of the same stamp; publishes what the
        estimates that were waiting for it give."""
        r = conv.model_state_values(msg)
        if r is None:
            self.warn("bad_model_state", "battery_model_state: not the documented layout: ignored")
            return []
        self.model_state_seen = True
        self._model_states[r[0]] = r[1]
        while len(self._model_states) > MODEL_STATE_KEEP:
            self._model_states.popitem(last=False)
        return self._drain(now_ns)

    def messages(self, msg: BatteryState, now_ns: Callable[[], int]) -> list[tuple[str, Any]]:
        """What the node publishes for one estimate: (topic, message) pairs -- never a NaN.

        Once the estimator's ``battery_model_state`` is seen, an estimate waits (at most
        MODEL_STATE_WAIT estimates) for the model state of its stamp, so the prognosis stage gets
        exactly what it gets offline (``replay``); without it, the state observed from
        battery_estimate (ObservedState) stands in."""
        if not self.model_state_seen and not self._pending and not self.model_state_expected():
            return self._process(msg, now_ns)
        self._pending.append(msg)
        return self._drain(now_ns)

    def _drain(self, now_ns) -> list[tuple[str, Any]]:
        pubs: list[tuple[str, Any]] = []
        while self._pending:
            st = conv.stamp_to_ns(self._pending[0].header.stamp)
            if st in self._model_states or st is None or len(self._pending) > MODEL_STATE_WAIT:
                pubs += self._process(self._pending.popleft(), now_ns)
            else:
                break
        return pubs

    def _state_now(self):
        return conv.model_state_of(self._ms_now) if self._ms_now is not None else self.observed.model_state()

    def _process(self, msg: BatteryState, now_ns: Callable[[], int]) -> list[tuple[str, Any]]:
        out = self.on_battery_estimate(msg, now_ns)
        if out is None:
            return []
        pubs: list[tuple[str, Any]] = [("~/prediction", conv.prediction_json(p, out.stamp_ns, out.t0_ns, primary))
                                       for p, primary in out.predictions]
        if self.typed is not None:
            typed = [(conv.prediction_msg(self.typed[0], p, out.stamp_ns, out.t0_ns, primary), primary)
                     for p, primary in out.predictions]
            pubs += [("~/prediction_msg", m) for m, _ in typed]
            # the default predictor's alone: a plot of its bounds without a message filter (PlotJuggler)
            pubs += [("~/primary_prediction", m) for m, primary in typed if primary]
        if out.fe_s is not None:
            fe, rmt = conv.float64(out.fe_s), conv.float64(out.rmt_s)
            if fe is not None and rmt is not None:
                pubs += [("flight_endurance", fe), ("remaining_mission_time", rmt)]
                self.rmt_fe_s, self.rmt_last_t_s = out.fe_s, self.last_t_s
            b = (out.fe_lo_s, out.fe_s, out.fe_hi_s)
            if all(x is not None and math.isfinite(x) for x in b):
                pubs.append(("~/flight_endurance_bounds", Float64MultiArray(data=[float(x) for x in b])))
        elif (self.rmt_fe_s is not None and self.settings.rmt_period_s > 0
              and self.last_t_s - self.rmt_last_t_s >= self.settings.rmt_period_s):
            # between predictions: the last accepted FE counted down on the estimates' time line
            self.rmt_last_t_s = self.last_t_s
            pubs.append(("remaining_mission_time", conv.float64(max(0.0, self.rmt_fe_s - self.last_t_s))))
        for ev in out.events:
            self.info(f"event {ev.name} at t = {ev.t_s:.1f} s: {ev.detail}")
            pubs.append(("prognosis_event", conv.event_json(ev, out.stamp_ns, out.t0_ns)))
            if self.typed is not None:
                pubs.append(("prognosis_event_msg", conv.event_msg(self.typed[1], ev, out.stamp_ns)))
        if out.predictions or out.events:
            pubs.append(("/diagnostics", self.diagnostics_msg(now_ns)))
        return pubs

    def diagnostics_msg(self, now_ns: Callable[[], int]) -> DiagnosticArray:
        level, message, vals = self.diagnostic()
        stamp = self.last_ns if self.last_ns is not None else now_ns()
        return conv.diagnostic_array(stamp, self.diag_name, self.hardware_id, level, message, vals)

    def on_battery_estimate(self, msg: BatteryState, now_ns: Callable[[], int]) -> PrognosisOutput | None:
        self.received += 1
        self.last_rx_s = self.clock_s()
        s = conv.battery_estimate_to_soc(msg)
        soc = s.soc
        if not (math.isfinite(soc) and 0.0 <= soc <= 1.0):
            self.warn("bad_soc", f"battery_estimate: percentage {soc!r} is not an SoC in [0, 1]: skipped")
            self.skipped["bad_soc"] += 1
            return None
        self._ms_now = self._model_states.pop(s.stamp_ns, None) if s.stamp_ns is not None else None
        d = self.timebase.admit(s.stamp_ns, now_ns)  # the shared stamp gate (nodes/base.py)
        if d.t_s is None:
            self.skipped[d.reason] += 1
            return None
        if d.reason == "restart":
            self.reset("time_jump")
        elif d.reason == "clock_switch":  # a forward jump the next estimates confirmed
            self.resets["clock_switch"] += 1
        if self.last_soc is not None:
            jump = abs(soc - self.last_soc) >= self.settings.soc_jump_reset
            if self._soc_change.update(d.t_s, jump):
                if soc > self.last_soc:
                    self.warn("soc_jump", f"battery_estimate: SoC rose {self.last_soc:.3f} -> {soc:.3f} and stayed "
                                          "(new pack?): prognosis restarted")
                    self.reset("soc_jump")
                else:
                    self.warn("soc_drop", f"battery_estimate: SoC fell {self.last_soc:.3f} -> {soc:.3f} and stayed: "
                                          "taken")
                    self._soc_change.reset()
            elif jump:
                self.warn("soc_outlier", f"battery_estimate: SoC {soc:.3f} far from the last {self.last_soc:.3f}: "
                                         "skipped unless it lasts")
                self.skipped["soc_outlier"] += 1
                return None
        stamp = s.stamp_ns if s.stamp_ns is not None else now_ns()
        if self.t0_s is None:
            self.t0_s = d.t_s
            self.t0_ns = stamp
        t = d.t_s - self.t0_s
        eng = self.engine
        period = eng.p.update_period_s
        if t - eng.next_update_s > 2 * period:
            # a long gap (or a node-clock fallback far from the stamps): the engine would step its
            # schedule one period at a time; jump to the same place (one prediction is made now)
            eng.next_update_s += (int((t - eng.next_update_s) // period) - 1) * period
        v, i = conv.battery_state_vi(msg)
        cap, dcap = float(msg.capacity), float(msg.design_capacity)
        self.last_capacity_ah = cap if math.isfinite(cap) and cap > 0 else None
        self.design_capacity_ah = dcap if math.isfinite(dcap) and dcap > 0 else None
        self.observed.update(t, soc, self.last_capacity_ah, v, i)
        # the SoC variance is the assumed model.soc_std: battery_estimate carries none
        ms = self._ms_now
        if ms is not None:  # the estimator's own SoC and variance at full precision
            preds, events = self.stage.step(t, ms[2], ms[3], v, i)
        else:
            self.without_model_state += 1
            preds, events = self.stage.step(t, soc, self.observed.p00, v, i)
        self.last_ns, self.last_soc, self.last_t_s = stamp, soc, t
        self.used += 1
        # stamps as received; the flight's start in the current clock (stamp_s - t0_stamp_s = t_s)
        out = PrognosisOutput(stamp, stamp - conv.s_to_ns(t), events=list(events))
        for p in preds:
            if p.fe_s is not None and not (math.isfinite(p.fe_s) and p.fe_s >= p.t_s):
                # the core guarantees FE >= t_a; a violation must not reach a pilot
                p.accepted, p.fe_s, p.rmt_s, p.reason = False, None, None, "invalid"
            primary = prediction_label(p) == self.default_label  # prognosis.default_predictor
            out.predictions.append((p, primary))
            if primary:
                self.last_primary = p
                if p.accepted and p.fe_s is not None:
                    out.fe_s, out.rmt_s = p.fe_s, p.rmt_s
                    out.fe_lo_s, out.fe_hi_s = p.extra.get("fe_lo_s"), p.extra.get("fe_hi_s")
        return out

    def diagnostic(self) -> tuple[bytes, str, dict]:
        """(level, message, key-values) of the current state."""
        fired = self.engine.monitor.fired
        p = self.last_primary
        vals = {
            "fe_s": p.fe_s if p and p.accepted else None,
            "fe_lo_s": p.extra.get("fe_lo_s") if p and p.accepted else None,
            "fe_hi_s": p.extra.get("fe_hi_s") if p and p.accepted else None,
            "rmt_s": p.rmt_s if p and p.accepted else None,
            "soc": self.last_soc,
            "r2": p.r2 if p else None,
            "order": p.order if p else None,
            "t_s": self.last_t_s,
            "prediction_t_s": p.t_s if p else None,
            "actionable": EV_DECISION in fired,
            "estimates_received": self.received,
            "estimates_used": self.used,
            "estimates_without_model_state": self.without_model_state,
            "estimates_skipped": sum(self.skipped.values()),
            "restarts": sum(self.resets.values()),
            **{f"skipped_{k}": n for k, n in sorted(self.skipped.items()) if n},
            **{f"stamps_{k}": n for k, n in sorted(self.timebase.counts.items()) if n or k == "messages_missing_est"},
            **{f"restarts_{k}": n for k, n in sorted(self.resets.items()) if n},
            "messages_lost": self.lost,
            # battery_estimate.capacity: the usable capacity ekf_health estimates in flight
            "capacity_ah": self.last_capacity_ah,
            "soh": (self.last_capacity_ah / self.design_capacity_ah
                    if self.last_capacity_ah and self.design_capacity_ah else None),
        }
        age = None if self.last_rx_s is None else self.clock_s() - self.last_rx_s
        vals["input_age_s"] = age
        if self.input_publishers is not None:
            # an estimate taken before battery_model_state has matched is predicted without its model state:
            # a graph can start its source once both read >= 1 (nodes/graph.py)
            vals[INPUT_PUBLISHERS_KEY], vals[STATE_PUBLISHERS_KEY] = self.input_publishers()
        if EV_EOD in fired:
            return conv.DIAG_ERROR, "end of discharge reached", vals
        if EV_SVT in fired:
            return conv.DIAG_ERROR, "safety voltage threshold reached: land", vals
        if age is None:
            return conv.DIAG_STALE, "no battery_estimate yet", vals
        if age > self.settings.stale_s:
            return conv.DIAG_STALE, f"no battery_estimate for {age:.1f} s: FE/RMT are not updated", vals
        if p is None:
            return conv.DIAG_OK, "waiting for the first prediction", vals
        if not p.accepted:
            return conv.DIAG_WARN, f"no valid prediction ({p.reason})", vals
        if p.rmt_s is not None and p.rmt_s < self.settings.rmt_warn_s:
            return conv.DIAG_WARN, f"RMT {p.rmt_s:.0f} s below {self.settings.rmt_warn_s:.0f} s", vals
        return conv.DIAG_OK, f"FE {p.fe_s:.0f} s, RMT {p.rmt_s:.0f} s", vals


class PrognosisNode(AdapterNode):
    INFO = NODES["prognosis"]
    RUN_TIME_REFUSED = {
        "battery.capacity_rel_std": "battery.capacity_rel_std is battery_estimator's: the FE bounds take the "
                                    "capacity's std from its battery_model_state (without one, from "
                                    "model.capacity_std_rel), so set it there: ros2 param set "
                                    "{ns}/battery_estimator battery.capacity_rel_std VALUE"}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.logic: PrognosisLogic | None = None
        self._diag_timer = None
        self.start_parameters()
        v = self.param_values()
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", reliable_qos(10))
        self.pubs = {
            "flight_endurance": self.create_publisher(Float64, "flight_endurance", reliable_qos(10)),
            "remaining_mission_time": self.create_publisher(Float64, "remaining_mission_time", reliable_qos(10)),
            "prognosis_event": self.create_publisher(String, "prognosis_event", latched_qos(EVENT_HISTORY)),
            "~/prediction": self.create_publisher(String, "~/prediction", reliable_qos(100)),
            "~/flight_endurance_bounds": self.create_publisher(Float64MultiArray, "~/flight_endurance_bounds",
                                                               reliable_qos(10)),
            "/diagnostics": self.pub_diag,
        }
        self.logic.typed = typed_outputs(v["typed_outputs"])
        if self.logic.typed is not None:
            P, E, _ = self.logic.typed
            self.pubs["~/prediction_msg"] = self.create_publisher(P, "~/prediction_msg", reliable_qos(100))
            self.pubs["~/primary_prediction"] = self.create_publisher(P, "~/primary_prediction", reliable_qos(100))
            self.pubs["prognosis_event_msg"] = self.create_publisher(E, "prognosis_event_msg",
                                                                     latched_qos(EVENT_HISTORY))
        qos = {"reliable": reliable_qos, "best_effort": best_effort_qos, "transient_local": latched_qos}
        self.sub = self.create_subscription(BatteryState, "battery_estimate", self._on_estimate,
                                            qos[v["input_qos"]](v["input_queue_depth"]), **self.lost_events())
        # the estimator's model state (same stamps): the prognosis stage's exact input (see on_model_state)
        self.sub_state = self.create_subscription(Float64MultiArray, "battery_model_state", self._on_model_state,
                                                  qos[v["input_qos"]](v["input_queue_depth"]))
        self.logic.model_state_expected = lambda: self.sub_state.get_publisher_count() >= 1
        self.logic.input_publishers = lambda: (self.sub.get_publisher_count(), self.sub_state.get_publisher_count())
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._set_diag_timer(v["diagnostics_period_s"])

    def _configure(self, values, changed) -> None:
        cfg = config_from_values(values)
        settings = PrognosisSettings.from_values(values)
        if self.logic is None:
            self.logic = PrognosisLogic(cfg, settings, self.warn, self.get_logger().info)
            self.logic.diag_name = f"uav_prognosis: {self.get_fully_qualified_name()}"
        else:
            self.logic.reconfigure(cfg, settings)
        if "diagnostics_period_s" in changed and hasattr(self, "_steady"):
            self._set_diag_timer(values["diagnostics_period_s"])
        self.logic.hardware_id = values["hardware_id"] or self.get_namespace()

    def _set_diag_timer(self, period_s: float) -> None:
        if self._diag_timer is not None:
            self.destroy_timer(self._diag_timer)
            self._diag_timer = None
        if period_s > 0:
            self._diag_timer = self.create_timer(period_s, self.publish_diagnostics, clock=self._steady)

    def publish_diagnostics(self) -> None:
        try:
            self.pub_diag.publish(self.logic.diagnostics_msg(self.now_ns))
        except Exception as e:  # the boundary
            self.warn("internal", f"diagnostics failed: {e!r}")

    def _on_message_lost(self, info) -> None:
        super()._on_message_lost(info)
        self.logic.lost = self.lost

    def _on_model_state(self, msg) -> None:
        try:
            for topic, m in self.logic.on_model_state(msg, self.now_ns):
                self.pubs[topic].publish(m)
        except Exception as e:  # the boundary
            self.callback_failed("battery_model_state", e)

    def _on_estimate(self, msg: BatteryState) -> None:
        try:
            for topic, m in self.logic.messages(msg, self.now_ns):
                self.pubs[topic].publish(m)
        except Exception as e:  # the boundary: never let one message stop the node
            self.callback_failed("battery_estimate", e)


def main(argv=None) -> int:
    return run_node(PrognosisNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
