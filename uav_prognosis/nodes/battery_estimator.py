"""``battery_estimator``: SoC estimate from ``battery_state``, published on ``battery_estimate``.

A thin adapter: :class:`EstimatorLogic` turns each BatteryState into a core sample
(:mod:`uav_prognosis.ros_conversions`), feeds the core estimator
(:func:`uav_prognosis.core.estimators.make_estimator`, EKF of eq. 14 or Coulomb
counting of eq. 1) and turns the estimate back into messages; the Node around it
only wires topics and parameters.  The logic is usable without a running graph
(the property test drives it directly).  The node's ``battery_state`` subscription is raw: the
CDR bytes are read by ``ros_conversions.battery_state_of`` (a BatteryStateCDR, or the deserialized
message for what its reader does not read) and the estimate and model state go out serialized,
the same fields as the typed path (``test/test_raw_battery_state.py``).

With ``estimator.kind: ekf_health`` (core/health.py) the usable capacity found in flight
goes out as ``battery_estimate.capacity``, and ``~/health`` (String JSON, at most 1 Hz)
carries capacity_ah, capacity_std_ah, soh, r_int_ohm, r_int_std_ohm and r_scale.

Bad input never stops the node; each kind is reported once, then at most every 10 s:

- ``present = false``: skipped (``ignore_present`` for drivers that leave it unset);
  the first sample after the pack is back is checked for a pack swap.
- voltage NaN/inf/<= 0, current inf: skipped.  Current NaN (the message spec's
  "unmeasured"): skipped, the model needs the current to propagate.
- stamp unset (0/0): the node clock instead, warned once.
- duplicate or older stamp: skipped; older by ``time_jump_reset_s`` or more (a bag
  restarted): the estimator restarts from ``estimator.initial_soc``.
- pack swapped in flight: the voltage corrected for the ohmic drop (V + R_int I) jumps
  up by ``pack_swap_v_per_cell`` per cell and stays there for ``pack_swap_samples``
  samples (one after ``present = false``): the SoC is re-initialised from the OCV.
"""
from __future__ import annotations

import json
import math
import os
import time
from collections import Counter
from dataclasses import dataclass
from typing import Any, Callable

from diagnostic_msgs.msg import DiagnosticArray
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64, Float64MultiArray, String

from .. import ros_conversions as conv
from ..core.battery import OCV
from ..core.estimator_base import make_estimator
from ..core.health import health_of, read_state_file, write_state_file
from ..core.packcheck import PackCheck, PackCheckSettings
from ..core.params import Config
from ..core.robust import SENTINELS, Debouncer
from .base import (
    AdapterNode,
    RateMonitor,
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

#: estimator.health_state_file is rewritten at most this often (stamps), and when the node stops
HEALTH_FILE_PERIOD_NS = 10_000_000_000
#: stamps after this are UNIX time (2001-09-09), earlier ones a clock since boot
EPOCH_NS = 1_000_000_000 * conv.NS_PER_S


#: published only while somebody subscribes (each costs as much as the estimate)
PLOT_ONLY = frozenset(("~/soc", "~/voltage_model"))


@dataclass(frozen=True)
class EstimatorSettings:
    ignore_present: bool = False
    time_jump_reset_s: float = 1.0
    pack_swap_v_per_cell: float = 0.3
    pack_swap_samples: int = 3
    clock_switch_s: float = 60.0
    pack_check: PackCheckSettings = PackCheckSettings()
    pack_check_withhold: bool = True
    stamp_confirm_samples: int = 3
    pack_swap_hold_s: float = 1.0

    @classmethod
    def from_values(cls, v: dict[str, Any]) -> "EstimatorSettings":
        pc = PackCheckSettings(bool(v["pack_check.enabled"]), float(v["pack_check.capacity_tolerance"]))
        return cls(bool(v["ignore_present"]), float(v["time_jump_reset_s"]), float(v["pack_swap_v_per_cell"]),
                   int(v["pack_swap_samples"]), float(v["clock_switch_s"]), pc, bool(v["pack_check.withhold"]),
                   int(v["stamp_confirm_samples"]), float(v["pack_swap_hold_s"]))


@dataclass(slots=True)
class EstimateOutput:
    msg: BatteryState  # battery_estimate
    soc: float
    v_model_v: float


class EstimatorLogic:
    """BatteryState in, battery_estimate out: conversions + core estimator + bad-input policy."""

    def __init__(self, cfg: Config, settings: EstimatorSettings, warn: ThrottledWarnings,
                 info: Callable[[str], Any] = lambda s: None, error: ThrottledWarnings | None = None):
        self.warn = warn
        self.error = error if error is not None else warn  # the pack check: loud (ERROR level)
        self.typed = None  # uav_prognosis_msgs classes when the typed outputs are on
        # the node: the input message (its own, fresh from the take) becomes the estimate, only the
        # estimate's fields written (a copy into another message costs 3x); else a new message
        self.in_place = False
        self.info = info
        self.resets: Counter = Counter()
        self._ms_msg = None
        self.received = 0
        self.published = 0
        self._apply(cfg, settings)
        self.estimator = make_estimator(cfg.battery, cfg.estimator)
        self._load_health_file()
        self._restart_clock()

    def _apply(self, cfg: Config, settings: EstimatorSettings) -> None:
        self.cfg = cfg
        self.settings = settings
        self.ocv = OCV(cfg.battery)
        self.r_int = cfg.battery.r_int_ohm
        self.capacity_total_ah = cfg.battery.capacity_total_ah
        self.jump_ns = conv.s_to_ns(settings.time_jump_reset_s)
        self.swap_v = settings.pack_swap_v_per_cell * cfg.battery.cells
        self.pack_check = PackCheck(cfg.battery, settings.pack_check)
        tb = (settings.time_jump_reset_s, settings.clock_switch_s, settings.stamp_confirm_samples)
        if getattr(self, "timebase", None) is None:
            self.timebase = TimeBase("battery_state", self.warn, *tb)
        else:  # a run-time change keeps the time line
            self.timebase.configure(*tb)

    def _restart_clock(self) -> None:
        self.last_ns: int | None = None
        self.last_t_s: float | None = None
        self._swap = Debouncer(self.settings.pack_swap_hold_s, self.settings.pack_swap_samples, strict=True)
        self.level_v: float | None = None  # smoothed V + R_int I before any suspected jump
        self.was_absent = False
        self._health_t: float | None = None  # time of the last ~/health message

    def reconfigure(self, cfg: Config, settings: EstimatorSettings) -> None:
        new = make_estimator(cfg.battery, cfg.estimator)
        new.restore(self.estimator.state_with_common())  # the whole state (core/estimator_base.py)
        self.estimator = new
        self._apply(cfg, settings)

    def _load_health_file(self) -> None:
        """estimator.health_state_file (ekf_health): start from the pack's last flight, if the file is there."""
        self._health_file_ns: int | None = None
        self._health_in: dict | None = None
        path = self.cfg.estimator.health_state_file
        if not path or not hasattr(self.estimator, "load_state") or not os.path.exists(path):
            return
        try:
            self._health_in = read_state_file(path)  # applied at the first sample (its stamp)
            self.info(f"health state from {path}")
        except ValueError as e:
            self.warn.once("health_file", f"estimator.health_state_file: {e}; starting from the configured pack")

    def save_health_file(self) -> None:
        """Write estimator.health_state_file (ekf_health, once it has taken samples)."""
        path = self.cfg.estimator.health_state_file
        est = self.estimator
        if not path or not hasattr(est, "save_state") or est.t_last is None or self.last_ns is None:
            return
        try:
            write_state_file(path, est.save_state(t_end_s=self.last_ns / 1e9, t_end_is_epoch=self.last_ns > EPOCH_NS))
        except OSError as e:
            self.warn("health_file_write", f"estimator.health_state_file: cannot write {path}: {e}")

    def reset(self, why: str, initial_soc: float | None = None) -> None:
        skipped = self.estimator.skipped
        self.estimator = make_estimator(self.cfg.battery, self.cfg.estimator, initial_soc=initial_soc)
        self.estimator.skipped = skipped
        self.resets[why] += 1
        self._restart_clock()

    def _pack_swapped(self, t_s: float, v_comp: float) -> bool:
        """A jump up of the voltage corrected for the ohmic drop that persists: a new pack.

        V + R_int I is continuous through load steps (the model's ohmic drop) and drifts
        slowly with the SoC and V_d; a fresh pack makes it jump by ~0.5 V per cell.  Only
        plausible samples get here, and the jump must hold for ``pack_swap_hold_s`` and
        ``pack_swap_samples`` samples in a row (one sample after ``present = false``): one
        glitch never re-initialises the SoC.
        """
        if self.level_v is None:
            self.level_v = v_comp
            return False
        up = v_comp - self.level_v > self.swap_v
        if up and self.was_absent:
            return True
        if self._swap.update(t_s, up):
            return True
        if not up:
            self.level_v += 0.2 * (v_comp - self.level_v)
        return False

    @property
    def soc(self) -> float:
        return self.estimator.soc

    def messages(self, msg: BatteryState, now_ns: Callable[[], int]) -> list[tuple[str, Any]]:
        """What the node publishes for one input: (topic, message) pairs -- never a NaN."""
        out = self.on_battery_state(msg, now_ns)
        if out is None:
            return []
        return [("battery_estimate", out.msg), *self.after_estimate(out)]

    def after_estimate(self, out: EstimateOutput, plot=PLOT_ONLY) -> list[tuple[str, Any]]:
        """What follows ``battery_estimate`` (the node publishes that first): the model state, the
        plot topics in ``plot`` (the node: those somebody subscribes to) and, once a second, the health."""
        # the estimator's model state at full precision, same stamp: the prognosis stage's input (serialized
        # when the estimate is: a raw subscription's input)
        if type(out.msg) is bytes:
            ms = conv.model_state_cdr(self.last_ns, self.estimator.model_state_row())
        else:
            ms = self._ms_msg = conv.model_state_msg(self.last_ns, self.estimator.model_state(), self._ms_msg)
        pubs: list[tuple[str, Any]] = [("battery_model_state", ms)]
        if plot:
            for topic, x in (("~/soc", out.soc), ("~/voltage_model", out.v_model_v)):
                if topic in plot:
                    m = conv.float64(x)
                    if m is not None:
                        pubs.append((topic, m))
        # ekf_health only: capacity and resistance found in flight (looked at once a second: it costs)
        if self._health_t is not None and 0.0 <= self.last_t_s - self._health_t < 1.0 \
                or getattr(self.estimator, "health_state", None) is None:  # (health_of's test: None for most)
            return pubs
        h = health_of(self.estimator)
        if h is not None:
            self._health_t = self.last_t_s
            vals = {"stamp_s": self.last_ns / 1e9, "capacity_ah": h.capacity_ah, "capacity_std_ah": h.capacity_std_ah,
                    "soh": h.soh, "r_int_ohm": h.r_int_ohm, "r_int_std_ohm": h.r_int_std_ohm,
                    "r_scale": h.rho}
            if all(math.isfinite(v) for v in vals.values()):
                pubs.append(("~/health", String(data=json.dumps(vals))))
                if self.typed is not None:
                    pubs.append(("~/health_msg", conv.health_msg(self.typed[2], self.last_ns, h)))
            if self._health_file_ns is None or self.last_ns - self._health_file_ns >= HEALTH_FILE_PERIOD_NS:
                self._health_file_ns = self.last_ns
                self.save_health_file()
        return pubs

    def on_battery_state(self, msg: BatteryState, now_ns: Callable[[], int]) -> EstimateOutput | None:
        """One input: a BatteryState, or a :class:`uav_prognosis.ros_conversions.BatteryStateCDR` (the node's raw
        subscription; the same conversions read it, and the estimate and model state come out serialized).

        Written for the common sample (once per message in the node: the checks inline, each one's rare
        case in its own method); every check is the one described above, in the same order."""
        self.received += 1
        s = msg.sample if type(msg) is conv.BatteryStateCDR else conv.battery_state_to_sample(msg)
        if not s.present and not self.settings.ignore_present:
            self.warn("not_present", "battery_state: present = false, samples skipped until the pack is back")
            self.was_absent = True
            return None
        v, i = s.voltage_v, s.i_draw_a
        est = self.estimator
        if s.sentinels or not (0.0 < v < math.inf and -math.inf < i < math.inf):
            return self._unusable(s, v, i)
        # volts per cell and C-rate of the configured pack, then the drivers' markers (Plausibility.why_not)
        pl = est.plausibility
        if not (pl.v_min <= v <= pl.v_max and -pl.i_max <= i <= pl.i_max) or v in SENTINELS \
                or (i if i >= 0.0 else -i) in SENTINELS:
            return self._implausible(v, i)
        v_comp = v + self.r_int * i  # the voltage corrected for the ohmic drop
        if self.pack_check.update(v_comp, s.cells, s.design_capacity_ah) and self._pack_mismatch():
            return None
        t = self.timebase.plain(s.stamp_ns)  # the shared stamp gate (nodes/base.py): a plain sample
        if t is None:
            t = self._admit_unusual(s.stamp_ns, now_ns)
            if t is None:
                return None
            est = self.estimator
        lv = self.level_v
        if lv is not None and v_comp - lv <= self.swap_v and self._swap.since is None:
            self.level_v = lv + 0.2 * (v_comp - lv)  # (_pack_swapped's plain case: no jump up, none pending)
        elif self._pack_swapped(t, v_comp):
            soc0 = self.ocv.soc_from_voltage(v_comp)
            self.warn("pack_swap", f"battery_state: voltage jumped up {v_comp - self.level_v:.2f} V "
                                   f"and stayed (new pack?): SoC re-initialised to {soc0:.3f} from the voltage")
            self.reset("pack_swap", initial_soc=soc0)
            est = self.estimator
        self.was_absent = False
        raw = s.stamp_ns
        if raw is None:
            raw = now_ns()
        if self._health_in is not None and est.t_last is None:
            # the pack's last flight (estimator.health_state_file), from the first sample's stamp on
            est.load_state(self._health_in, raw / 1e9, raw > EPOCH_NS)
            self._health_in = None
        temp = s.temperature_c
        if temp == temp:  # BatteryState.temperature: the resistance follows it
            est.set_temperature(temp)
        e = est.update(t, v, i)
        if est.notices:
            self._report_notices()
        if e is None:  # the core refused it (counted in estimator.skipped)
            return None
        if s.stamp_ns is None:
            raw = now_ns()
        self.last_ns, self.last_t_s = raw, t
        cap = e.capacity_ah  # estimated in flight by ekf_health; else the configured C_T
        if cap is None or not (0.0 < cap < math.inf):
            cap = self.capacity_total_ah
        soc = e.soc
        if type(msg) is conv.BatteryStateCDR:
            out = msg.estimate(raw, soc, cap, self.cfg.battery.capacity_ah)
        else:
            out = conv.estimate_to_battery_state(msg, raw, soc, cap, self.cfg.battery.capacity_ah,
                                                 msg if self.in_place else None)
        self.published += 1
        return EstimateOutput(out, soc, e.v_est_v)

    def _unusable(self, s: conv.BatterySample, v: float, i: float) -> None:
        """A sample with a driver's 'unknown' number, or a voltage/current that is no number to estimate from."""
        skipped = self.estimator.skipped
        if s.sentinels:
            self.warn("unknown_marker", f"battery_state: {' and '.join(s.sentinels)} carry the driver's 'unknown' "
                                        "number (MAVROS before BATTERY_STATUS: 65.535 V, +0.01 A): skipped")
            skipped["unknown_marker"] += 1
        elif not (math.isfinite(v) and v > 0.0):
            self.warn("bad_voltage", f"battery_state: voltage {v!r} V is not a positive finite number: skipped")
            skipped["bad_voltage"] += 1
        elif math.isnan(i):
            self.warn("current_unmeasured", "battery_state: current unmeasured (NaN): skipped, "
                                            "the estimator needs the current")
            skipped["bad_current"] += 1
        else:
            self.warn("bad_current", f"battery_state: current {-i!r} A is not finite: skipped")
            skipped["bad_current"] += 1
        return None

    def _implausible(self, v: float, i: float) -> None:
        """Outside the configured pack's plausibility limits, or a driver's marker (estimator.plausible)."""
        pl = self.estimator.plausibility
        why = pl.why_not(v, i)
        self.warn(why, f"battery_state: {v:.6g} V, {i:.6g} A is not a measurement of this pack "
                       f"({pl.describe(self.cfg.battery.cells, self.cfg.battery.capacity_ah)}): skipped")
        self.estimator.skipped[why] += 1
        return None

    def _pack_mismatch(self) -> bool:
        """The pack check found problems: said loudly; True when the sample is withheld (pack_check.withhold)."""
        self.error("pack_mismatch", "battery_state does not look like the configured pack: "
                   + "; ".join(self.pack_check.problems)
                   + (" -- no estimate until it does (pack_check.withhold)" if self.settings.pack_check_withhold
                      else ""))
        if self.settings.pack_check_withhold:
            self.estimator.skipped["pack_mismatch"] += 1
            return True
        return False

    def _admit_unusual(self, stamp_ns: int | None, now_ns: Callable[[], int]) -> float | None:
        """The stamp gate's decision for a stamp that is not a plain next one (unset, duplicate, a jump)."""
        d = self.timebase.admit(stamp_ns, now_ns)
        if d.t_s is None:
            self.estimator.skipped[d.reason] += 1
            return None
        if d.reason == "restart":  # the stamps went back and stayed: a bag played again
            self.reset("time_jump")
        elif d.reason == "clock_switch":  # a forward jump that the next samples confirmed
            self.resets["clock_switch"] += 1
        return d.t_s

    def _report_notices(self) -> None:
        """The estimator's notices (innovation gate, filter widened, gaps) as throttled warnings."""
        notes = self.estimator.notices
        if notes:
            for _t, key, text in notes:
                self.warn(key, f"battery_state: {text}")
            notes.clear()

    def counters(self) -> dict:
        """Every skipped input and every restart, by kind (the diagnostics' values)."""
        e = self.estimator
        return {**{f"skipped_{k}": n for k, n in sorted(e.skipped.items()) if n},
                **{f"stamps_{k}": n for k, n in sorted(self.timebase.counts.items())
                   if n or k == "messages_missing_est"},
                **{f"restarts_{k}": n for k, n in sorted(self.resets.items()) if n},
                "filter_widened": e.widened, "gaps": e.gaps,
                "skipped_other_pack": getattr(self, "skipped_other_pack", 0)}


class BatteryEstimatorNode(AdapterNode):
    INFO = NODES["battery_estimator"]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.logic: EstimatorLogic | None = None
        self.logics: dict[str, EstimatorLogic] = {}  # pack.mode per_pack: one estimator per pack id
        self._values: dict[str, Any] = {}
        self.start_parameters()
        v = self.param_values()
        self.errors = ThrottledWarnings(self.get_logger().error)
        self.logic.error = self.errors
        self.selector = conv.PackSelector(v["pack.select"])
        self.pack_keying = v["pack.key"]
        self.per_pack = v["pack.mode"] == "per_pack"
        self.input_type = v["input.type"]
        self._out_depth = int(v["output_qos_depth"])
        # TRANSIENT_LOCAL: a subscriber that matches late (another process still discovering
        # this one, a restarted prognosis) can still get the estimates it missed
        self.pub_estimate = self.create_publisher(BatteryState, "battery_estimate", latched_qos(self._out_depth))
        self.pubs = {"battery_estimate": self.pub_estimate,
                     "battery_model_state": self.create_publisher(Float64MultiArray, "battery_model_state",
                                                                  latched_qos(self._out_depth)),
                     "~/health": self.create_publisher(String, "~/health", reliable_qos(10))}
        # the plot topics go out only while somebody subscribes: the matched events keep the set (a
        # per-message get_subscription_count costs more than a third of the estimate's own work)
        self._plot_subs: dict[str, int] = {}
        self._plot: frozenset = frozenset()
        for t in PLOT_ONLY:
            self.pubs[t] = self.create_publisher(Float64, t, reliable_qos(100), **self._matched_events(t))
            self._plot_subs[t] = self.pubs[t].get_subscription_count()
        self._plot = frozenset(t for t, c in self._plot_subs.items() if c)
        self.pack_pubs: dict[str, dict[str, Any]] = {}
        self.typed = typed_outputs(v["typed_outputs"])
        self.logic.typed = self.typed
        self.logic.in_place = True
        if self.typed is not None:
            self.pubs["~/health_msg"] = self.create_publisher(self.typed[2], "~/health_msg", reliable_qos(10))
        self.pub_diag = self.create_publisher(DiagnosticArray, "/diagnostics", reliable_qos(10))
        self.rate = RateMonitor()
        depth = best_effort_qos(v["input_queue_depth"])
        if self.input_type == "px4_battery_status":
            px4_type = conv.px4_battery_status_type()  # imported here only: the package runs without px4_msgs
            self.subs = [self.create_subscription(px4_type, t, self._on_px4, depth, **self.lost_events())
                         for t in conv.PX4_TOPICS]
        else:
            # raw: the CDR bytes are read by ros_conversions (no message object each way; the estimate and
            # the model state go out serialized); what it does not read goes through the typed path
            self.subs = [self.create_subscription(BatteryState, "battery_state", self._on_battery_state, depth,
                                                  raw=True, **self.lost_events())]
        self.stale_s = float(v["diagnostics.stale_s"])
        self.min_rate_hz = float(v["diagnostics.min_rate_hz"])
        period = float(v["diagnostics_period_s"])
        self.diag_timer = self.create_timer(period, self._publish_diagnostics) if period > 0 else None
        self.diag_name = f"{self.get_fully_qualified_name().lstrip('/')}: input"
        self.get_logger().info(f"estimating with {self.logic.cfg.estimator.kind} "
                               f"({self.logic.cfg.estimator.profile} profile) from "
                               f"{', '.join(s.topic_name for s in self.subs)} ({self.input_type}), "
                               f"pack {self.selector.select or 'first seen'} ({v['pack.mode']})")

    def _matched_events(self, topic: str) -> dict:
        try:
            from rclpy.event_handler import PublisherEventCallbacks
        except ImportError:  # pragma: no cover - older rclpy: the plot topics always go out
            self._plot_subs[topic] = 1
            return {}
        return {"event_callbacks": PublisherEventCallbacks(matched=lambda info: self._on_matched(topic, info))}

    def _on_matched(self, topic: str, info) -> None:
        self._plot_subs[topic] = int(info.current_count)
        self._plot = frozenset(t for t, c in self._plot_subs.items() if c)

    def destroy_node(self):
        """Stop: the health state file gets the pack's last state (estimator.health_state_file)."""
        for lg in {id(x): x for x in (self.logic, *self.logics.values()) if x is not None}.values():
            lg.save_health_file()
        return super().destroy_node()

    def _configure(self, values, changed) -> None:
        cfg = config_from_values(values)
        settings = EstimatorSettings.from_values(values)
        self._values = dict(values)
        if self.logic is None:
            self.logic = EstimatorLogic(cfg, settings, self.warn, self.get_logger().info)
        else:
            for lg in {id(x): x for x in (self.logic, *self.logics.values())}.values():
                lg.reconfigure(cfg, settings)

    def _logic_for(self, key: str) -> EstimatorLogic:
        lg = self.logics.get(key)
        if lg is None:
            if not self.logics:
                lg = self.logic  # the first pack keeps the node's estimator
            else:
                lg = EstimatorLogic(config_from_values(self._values), EstimatorSettings.from_values(self._values),
                                    self.warn, self.get_logger().info, self.errors)
                lg.typed = self.typed
                lg.in_place = True
            self.logics[key] = lg
            tok = conv.pack_topic_token(key)
            self.pack_pubs[key] = {
                "battery_estimate": self.create_publisher(BatteryState, f"{tok}/battery_estimate",
                                                          latched_qos(self._out_depth)),
                "battery_model_state": self.create_publisher(Float64MultiArray, f"{tok}/battery_model_state",
                                                             latched_qos(self._out_depth)),
                "~/soc": self.create_publisher(Float64, f"{tok}/soc", reliable_qos(100)),
                "~/voltage_model": self.create_publisher(Float64, f"{tok}/voltage_model", reliable_qos(100)),
                "~/health": self.create_publisher(String, f"{tok}/health", reliable_qos(10))}
            if self.typed is not None:
                self.pack_pubs[key]["~/health_msg"] = self.create_publisher(self.typed[2], f"{tok}/health_msg",
                                                                            reliable_qos(10))
            self.get_logger().info(f"pack {key!r}: estimates on {self.pack_pubs[key]['battery_estimate'].topic_name}")
        return lg

    def _handle(self, msg: BatteryState) -> None:
        key = conv.pack_key(msg, self.pack_keying)
        selected = self.selector(key)
        if not selected and not self.per_pack:
            self.logic.skipped_other_pack = getattr(self.logic, "skipped_other_pack", 0) + 1
            return
        self.rate.tick(key, time.monotonic())
        if self.per_pack:
            lg = self._logic_for(key)
            outs = lg.messages(msg, self.now_ns)
            for topic, m in outs:
                self.pack_pubs[key][topic].publish(m)
            if selected:  # the selected pack also on the plain topics (one prognosis per vehicle)
                for topic, m in outs:
                    self.pubs[topic].publish(m)
        else:
            lg = self.logic
            out = lg.on_battery_state(msg, self.now_ns)
            if out is None:
                return
            self.pub_estimate.publish(out.msg)  # first: nothing else is built before the estimate is out
            pubs = self.pubs
            for topic, m in lg.after_estimate(out, self._plot):
                pubs[topic].publish(m)

    def _on_battery_state(self, data: bytes) -> None:
        try:
            self._handle(conv.battery_state_of(data))
        except Exception as e:  # the boundary: never let one message stop the node
            self.callback_failed("battery_state", e)

    def _on_px4(self, msg) -> None:
        try:
            self._handle(conv.px4_to_battery_state(msg))
        except Exception as e:
            self.callback_failed("battery_status", e)

    def diagnostic(self, now_s: float) -> tuple[bytes, str, dict]:
        """Level, message and values of the input status (also used by the tests)."""
        key = self.selector.chosen
        lg = self.logics.get(key, self.logic) if key is not None else self.logic
        rate, age = self.rate.rate_hz(key, now_s), self.rate.age_s(key, now_s)
        pc = lg.pack_check
        vals = {"pack": key or "", "packs_seen": ",".join(sorted(self.selector.seen)),
                "rate_hz": rate, "age_s": age, "received": lg.received, "published": lg.published,
                "v_per_cell": pc.v_per_cell, "cells_configured": lg.cfg.battery.cells,
                "cells_reported": pc.cells_reported, "design_capacity_ah": pc.design_capacity_ah,
                "capacity_configured_ah": lg.cfg.battery.capacity_ah, "soc": lg.soc if lg.published else None,
                "clock_switches": lg.resets["clock_switch"], "messages_lost": self.lost,
                **lg.counters()}
        if not pc.ok:
            return conv.DIAG_ERROR, "pack does not match the configuration: " + "; ".join(pc.problems), vals
        if age is None:
            return conv.DIAG_STALE, "no battery input yet", vals
        if age > self.stale_s:
            return conv.DIAG_STALE, f"no battery input for {age:.1f} s", vals
        if rate is not None and rate < self.min_rate_hz:
            return conv.DIAG_WARN, f"battery input slow: {rate:.2f} Hz", vals
        if lg.published == 0:
            return conv.DIAG_WARN, "no estimate yet", vals
        return conv.DIAG_OK, f"SoC {lg.soc:.3f}", vals

    def _publish_diagnostics(self) -> None:
        level, message, vals = self.diagnostic(time.monotonic())
        self.pub_diag.publish(conv.diagnostic_array(self.now_ns(), self.diag_name, self.get_namespace(), level,
                                                    message, vals))


def main(argv=None) -> int:
    return run_node(BatteryEstimatorNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
