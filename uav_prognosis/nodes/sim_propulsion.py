"""``sim_propulsion``: the paper's hexarotor mission, published as ``sensor_msgs/BatteryState``.

The mission is computed at start-up by the core
(:func:`uav_prognosis.core.mission.simulate_mission`: take-off, circle with speed
changes, Li-Po ECM + BLDC/ESC propulsion, seeded noise), so the samples are exactly
those of ``uav-prognosis simulate`` with the same parameters and seed.  The node then
publishes them with header stamps from the simulation clock
(``start_stamp_s`` + t), optionally ``/clock``, and what only the simulator knows
(``~/true_soc``, ``~/true_fe``) for evaluation.

Pacing.  A steady-clock loop (period ``clock_period_s``) releases the samples whose
simulated time has come at ``real_time_factor`` (0: as fast as possible).  With
``pace_topic`` set (default ``battery_estimate``), at most ``max_in_flight`` samples
are published ahead of the last stamp seen on that topic, and each acknowledgement
releases the next: a slow graph slows the simulation instead of losing messages.
After ``pace_timeout_s`` without an acknowledgement it goes on anyway (warned).
"""
from __future__ import annotations

import bisect
import math
import time

from rclpy.clock import Clock, ClockType
from rosgraph_msgs.msg import Clock as ClockMsg
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64, String

from .. import ros_conversions as conv
from ..core.mission import Truth, simulate_mission
from ..logs.autopilot import TOPICS as AP_TOPICS
from ..logs.autopilot import autopilot_records
from .base import AdapterNode, best_effort_qos, latched_qos, reliable_qos, run_node
from .params import config_from_values
from .specs import NODES

WAITING, RUNNING, FINISHED = "waiting", "running", "finished"


class SimPropulsionNode(AdapterNode):
    INFO = NODES["sim_propulsion"]

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self._ready = False
        self.start_parameters()
        v = self.param_values()
        cfg = config_from_values(v)
        truth = Truth(v["truth.soh"], v["truth.resistance_scale"], v["truth.initial_soc"])
        t_wall = time.perf_counter()
        if v["truth.model"] == "pybamm":  # a PyBaMM pack (uav_prognosis.truth): battery.* is the estimator's belief
            from ..truth import TruthSpec, fly
            from ..truth.pybamm_truth import PybammPack
            pack = PybammPack(parameter_set=v["truth.pybamm.parameter_set"], model=v["truth.pybamm.model"],
                              ambient_c=v["truth.pybamm.ambient_c"], initial_c=v["truth.pybamm.initial_c"],
                              initial_soc=truth.initial_soc, capacity_scale=truth.soh,
                              resistance_scale=truth.resistance_scale, parallel=v["truth.pybamm.parallel"] or None)
            m = fly(cfg, TruthSpec("pybamm", truth, pack), seed=v["seed"])
        else:
            m = simulate_mission(cfg, truth, seed=v["seed"])
        self.cfg, self.mission = cfg, m
        self.get_logger().info(f"mission simulated: {len(m)} samples over {m.t_s[-1]:.1f} s, "
                               f"true FE {m.true_fe_s} s ({time.perf_counter() - t_wall:.1f} s)")
        origin = conv.s_to_ns(v["start_stamp_s"]) if v["start_stamp_s"] > 0 else time.time_ns()
        self.stamps_ns = [origin + conv.s_to_ns(t) for t in m.t_s.tolist()]  # simulation time (pacing, /clock)
        self.style = v["output_style"]
        self.groups = None  # output_style: the messages of each sample as that autopilot publishes them
        if self.style != "battery_state":
            recs = autopilot_records(m.t_s, m.voltage_v, m.current_a, self.style, receive_t0_ns=origin,
                                     cells=cfg.battery.cells, capacity_ah=cfg.battery.capacity_ah)
            self.pre = [conv.record_to_msg(r) for r in recs if r.clean_index is None]
            self.groups = [[] for _ in range(len(m))]
            self.ack_ns = [0] * len(m)  # the stamp the estimator gives each sample's estimate
            for r in recs:
                if r.clean_index is not None:
                    self.groups[r.clean_index].append(conv.record_to_msg(r))
                    if len(self.groups[r.clean_index]) == 1:
                        f = r.fields
                        self.ack_ns[r.clean_index] = f["timestamp"] * 1000 if "timestamp" in f else f["stamp_ns"]
        else:
            self.ack_ns = self.stamps_ns
        self._v, self._i, self._soc = m.voltage_v.tolist(), m.current_a.tolist(), m.soc_true.tolist()
        temp = m.sensor_temperature_c()  # a PyBaMM pack's temperature (None: the isothermal built-in pack)
        self._temp = temp.tolist() if temp is not None else None
        self.n = len(m)
        self.k = 0  # next sample to publish
        self._out = None  # the BatteryState published, refilled for each sample (publish copies it)
        self._true_soc = Float64()
        self.state = WAITING
        self.acked_ns = -1
        self._pacer = False  # pace_topic has a publisher: acknowledgements pace the simulation
        self.frame_id = v["frame_id"]
        depth = v["qos_depth"]
        if self.groups is None:
            self.pub_battery = self.create_publisher(BatteryState, "battery_state", reliable_qos(depth))
        else:  # the autopilot's topic (relative: namespaced with the vehicle) and type
            mtype = conv.px4_battery_status_type() if self.style.startswith("px4") else BatteryState
            self.pub_battery = self.create_publisher(mtype, AP_TOPICS[self.style].lstrip("/"), best_effort_qos(depth))
        self.pub_true_soc = self.create_publisher(Float64, "~/true_soc", reliable_qos(depth))
        self.pub_true_fe = self.create_publisher(Float64, "~/true_fe", latched_qos(1))
        self.pub_status = self.create_publisher(String, "~/mission_status", latched_qos(1))
        self.pub_clock = self.create_publisher(ClockMsg, "/clock", reliable_qos(10))
        self.pace_topic = v["pace_topic"]
        self.sub_pace = None
        if self.pace_topic:
            # raw: only the stamp is read (from the serialized message), no message object per sample
            self.sub_pace = self.create_subscription(BatteryState, self.pace_topic, self._on_ack,
                                                     best_effort_qos(max(depth, 1000)), raw=True)
        self.wait_subs, self.wait_down = v["wait_for_subscribers"], v["wait_for_downstream"]
        if m.true_fe_s is not None:
            self.pub_true_fe.publish(Float64(data=float(m.true_fe_s)))
        self._publish_status()
        self._steady = Clock(clock_type=ClockType.STEADY_TIME)
        self._ready = True
        self._timer = None
        self._set_timer(v["clock_period_s"])

    # ------------------------------------------------------------------ parameters
    def _configure(self, values, changed) -> None:
        self.rtf = float(values["real_time_factor"])
        self.publish_clock = bool(values["publish_clock"])
        self.paused = bool(values["paused"])
        self.max_in_flight = int(values["max_in_flight"])
        self.pace_timeout_s = float(values["pace_timeout_s"])
        if self._ready:
            self._anchor()
            if "clock_period_s" in changed:
                self._set_timer(values["clock_period_s"])

    def _set_timer(self, period_s: float) -> None:
        if self._timer is not None:
            self.destroy_timer(self._timer)
        self._timer = self.create_timer(period_s, self._tick, clock=self._steady)

    def _anchor(self) -> None:
        """(Re)start the mapping wall time -> simulated time at the next sample."""
        self.wall0 = time.monotonic()
        self.t_sim0_ns = self.stamps_ns[min(self.k, self.n - 1)]
        self.last_progress = self.wall0

    # ------------------------------------------------------------------ loop
    def _ready_to_start(self) -> bool:
        if self.paused:
            return False
        if self.pub_battery.get_subscription_count() < self.wait_subs:
            return False
        if self.wait_down and self.count_subscribers(self._pace_fqn()) - 1 < self.wait_down:
            return False
        return True

    def _pace_fqn(self) -> str:
        return self.sub_pace.topic_name if self.sub_pace is not None else ""

    def _tick(self) -> None:
        try:
            if self.state == WAITING:
                if not self._ready_to_start():
                    return
                self.state = RUNNING
                self._anchor()
                self.get_logger().info(f"publishing {self.n} samples at real-time factor {self.rtf:g}")
                self._publish_status()
            if self.state == RUNNING and not self.paused:
                # pace only when something publishes the acknowledgements (an estimator is up);
                # with nobody to acknowledge, the wall clock alone sets the pace
                self._pacer = self.sub_pace is not None and self.sub_pace.get_publisher_count() > 0
                self._pump()
                if self.publish_clock and self.k > 0:
                    self.pub_clock.publish(conv.clock(self.stamps_ns[self.k - 1]))
        except Exception as e:  # the boundary
            self.warn("internal", f"simulation loop failed: {e!r}")

    def _on_ack(self, data: bytes) -> None:
        ns = conv.cdr_stamp_ns(data)
        if ns is not None and ns > self.acked_ns:
            self.acked_ns = ns
            self.last_progress = time.monotonic()
            if self.state == RUNNING and not self.paused:
                self._pump()

    def _pump(self) -> None:
        limit = due = self.n
        now = time.monotonic()
        if self.rtf > 0:
            due = limit = bisect.bisect_right(self.stamps_ns, self.t_sim0_ns + int((now - self.wall0) * self.rtf * 1e9))
        if self._pacer:
            acked = bisect.bisect_right(self.ack_ns, self.acked_ns)
            if self.k - acked >= self.max_in_flight and now - self.last_progress > self.pace_timeout_s:
                self.warn("pace_timeout", f"no acknowledgement on {self._pace_fqn()} for {self.pace_timeout_s:g} s: "
                                          "going on without it")
                self.acked_ns = self.ack_ns[self.k - 1]
                self.last_progress = now
                acked = self.k
            limit = min(limit, acked + self.max_in_flight)
        elif self.rtf == 0:
            limit = min(limit, self.k + self.max_in_flight)
        # over a wall-clock second behind (short stalls of a loaded machine are caught up)
        if self.rtf > 0 and due - limit > self.cfg.mission.sample_rate_hz * self.rtf:
            self.warn("behind", f"the graph does not keep up with real_time_factor {self.rtf:g}: "
                                "the simulation runs slower (no sample is dropped)")
        cells, fid, cap, out = self.cfg.battery.cells, self.frame_id, self.cfg.battery.capacity_ah, self._out
        true_soc, temps = self._true_soc, self._temp
        if self.groups is not None and self.k == 0 and limit > 0:
            for msg in self.pre:  # the autopilot's "unknown" messages before its first measurement
                self.pub_battery.publish(msg)
        while self.k < limit:
            k = self.k
            if self.groups is None:
                out = conv.sim_battery_state(self.stamps_ns[k], self._v[k], self._i[k], cells, fid, cap, out,
                                             temps[k] if temps is not None else math.nan)
                self.pub_battery.publish(out)
            else:
                for msg in self.groups[k]:
                    self.pub_battery.publish(msg)
            true_soc.data = self._soc[k]
            self.pub_true_soc.publish(true_soc)
            self.k = k + 1
        self._out = out
        if self.k >= self.n and self.state == RUNNING:
            self.state = FINISHED
            self.get_logger().info(f"mission finished: {self.n} samples published")
            self._publish_status()

    def _publish_status(self) -> None:
        m = self.mission
        self.pub_status.publish(conv.status_json({
            "state": self.state, "samples_published": self.k, "samples_total": self.n,
            "true_fe_s": m.true_fe_s, "true_eod_s": m.true_eod_s, "soc_svt": m.soc_svt, "soc_eod": m.soc_eod,
            "first_stamp_ns": self.stamps_ns[0], "last_stamp_ns": self.stamps_ns[-1],
            "duration_s": float(m.t_s[-1]), "real_time_factor": self.rtf,
        }))


def main(argv=None) -> int:
    return run_node(SimPropulsionNode, argv)


if __name__ == "__main__":
    raise SystemExit(main())
