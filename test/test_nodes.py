"""The nodes in real in-process rclpy graphs: estimates, parameters, QoS, sim time, latching, bad input."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402
from std_msgs.msg import Float64, String  # noqa: E402

from uav_prognosis import param_files  # noqa: E402
from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.core.estimators import make_estimator  # noqa: E402
from uav_prognosis.core.mission import simulate_mission  # noqa: E402
from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisNode  # noqa: E402
from uav_prognosis.nodes.sim_propulsion import SimPropulsionNode  # noqa: E402
from uav_prognosis.nodes.specs import NODES  # noqa: E402

T0_NS = 1_700_000_000 * conv.NS_PER_S
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)


def f32(x: float) -> float:
    return float(np.float32(x))


def battery_msg(t_ns: int | None, v: float, i_draw: float, present: bool = True) -> BatteryState:
    """A BatteryState as a driver would send it: current negative while discharging."""
    m = BatteryState()
    if t_ns is not None:
        m.header.stamp.sec, m.header.stamp.nanosec = divmod(t_ns, conv.NS_PER_S)
    m.voltage = float(v)
    m.current = -float(i_draw) if not math.isnan(i_draw) else math.nan
    m.present = present
    m.cell_voltage = [float(v) / 4] * 4
    return m


@pytest.fixture(scope="module")
def flight():
    """30 s of the paper's mission at 10 Hz from the core simulator (measured V, discharge-positive I)."""
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 10.0, "max_time_s": 30.0}})
    m = simulate_mission(cfg, seed=1)
    return m.t_s, m.voltage_v, m.current_a


class Inbox:
    """Messages received on one topic."""

    def __init__(self, node, msg_type, topic, qos=RELIABLE):
        self.msgs = []
        self.sub = node.create_subscription(msg_type, topic, self.msgs.append, qos)


def estimator_rig(ros, qos=RELIABLE, **overrides):
    """battery_estimator with a probe publishing battery_state and listening to battery_estimate."""
    est = ros.add(BatteryEstimatorNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in overrides.items()]))
    probe = ros.node()
    pub = probe.create_publisher(BatteryState, "battery_state", qos)
    out = Inbox(probe, BatteryState, "battery_estimate")
    ros.spin_for_matches(pub)
    assert ros.spin_until(lambda: est.pub_estimate.get_subscription_count() >= 1)
    return est, probe, pub, out


def test_estimator_publishes_the_core_estimate_with_input_stamps(ros, flight):
    est, probe, pub, out = estimator_rig(ros)
    soc = Inbox(probe, Float64, "battery_estimator/soc")
    t, v, i = flight
    n = 120
    stamps = [T0_NS + conv.s_to_ns(x) for x in t[:n]]
    for k in range(n):
        pub.publish(battery_msg(stamps[k], v[k], i[k]))
        if k % 10 == 9:
            ros.spin_until(lambda: len(out.msgs) >= k + 1, 5.0)
    assert ros.spin_until(lambda: len(out.msgs) == n and len(soc.msgs) == n)
    # the reference: the core estimator on the same (float32-rounded) samples, times from the first stamp
    cfg = Config()
    ref = make_estimator(cfg.battery, cfg.estimator)
    for k, m in enumerate(out.msgs):
        e = ref.update((stamps[k] - stamps[0]) / 1e9, f32(v[k]), f32(i[k]))
        assert conv.stamp_to_ns(m.header.stamp) == stamps[k]
        assert m.percentage == pytest.approx(e.soc, abs=1e-6)
        assert soc.msgs[k].data == pytest.approx(e.soc, abs=1e-6)
        assert m.capacity == pytest.approx(cfg.battery.capacity_total_ah, rel=1e-6)
        assert m.charge == pytest.approx(e.soc * cfg.battery.capacity_total_ah, rel=1e-5)
        assert m.voltage == pytest.approx(f32(v[k]))
        assert m.current == pytest.approx(-f32(i[k]))  # passed through: still negative while discharging
        assert m.current < 0
    assert out.msgs[-1].percentage < out.msgs[0].percentage  # it discharges


def test_best_effort_publisher_is_received(ros, flight):
    est, probe, pub, out = estimator_rig(ros, qos=BEST_EFFORT)
    t, v, i = flight
    for k in range(20):
        pub.publish(battery_msg(T0_NS + conv.s_to_ns(t[k]), v[k], i[k]))
        ros.spin_until(lambda: len(out.msgs) >= k + 1, 2.0)
    assert len(out.msgs) == 20


def test_out_of_range_parameters_are_refused_with_a_reason(ros):
    est = ros.add(BatteryEstimatorNode(context=ros.context))
    pro = ros.add(PrognosisNode(context=ros.context))
    cases = [
        (est, Parameter("estimator.initial_soc", value=1.5), "estimator.initial_soc"),
        (est, Parameter("battery.capacity_ah", value=0.0), "battery.capacity_ah"),  # open end: the core refuses
        (est, Parameter("estimator.kind", value="kalman"), "estimator.kind"),
        (est, Parameter("pack_swap_samples", value=0), "pack_swap_samples"),
        (pro, Parameter("prognosis.r2_min", value=2.0), "prognosis.r2_min"),
        (pro, Parameter("prognosis.additional_orders", value=[1, 7]), "prognosis.additional_orders"),
        (pro, Parameter("battery.v_eod_per_cell", value=4.4), "v_eod_per_cell"),  # cross-field check
    ]
    for node, p, needle in cases:
        before = node.get_parameter(p.name).value
        r = node.set_parameters([p])[0]
        assert not r.successful, p.name
        assert needle in r.reason, r.reason
        assert node.get_parameter(p.name).value == before
    assert est.logic.cfg.estimator.initial_soc == 1.0 and est.logic.cfg.battery.capacity_ah == 11.0
    # read-only: refused by rclpy itself
    r = est.set_parameters([Parameter("input_queue_depth", value=5)])[0]
    assert not r.successful and "read-only" in r.reason.lower()


def test_parameter_change_is_applied_at_run_time(ros, flight):
    est, probe, pub, out = estimator_rig(ros)
    t, v, i = flight
    stamps = [T0_NS + conv.s_to_ns(x) for x in t]
    for k in range(10):
        pub.publish(battery_msg(stamps[k], v[k], i[k]))
        assert ros.spin_until(lambda: len(out.msgs) == k + 1, 5.0)
    r = est.set_parameters([Parameter("estimator.kind", value="coulomb"),
                            Parameter("battery.capacity_ah", value=5.0)])
    assert all(x.successful for x in r)
    soc_before = out.msgs[-1].percentage
    pub.publish(battery_msg(stamps[10], v[10], i[10]))
    assert ros.spin_until(lambda: len(out.msgs) == 11, 5.0)
    # Coulomb counting (eq. 1) on the new capacity, continuing from the running SoC
    expected = soc_before - f32(i[9]) * (stamps[10] - stamps[9]) / 1e9 / (3600 * 5.0)
    assert out.msgs[-1].percentage == pytest.approx(expected, abs=1e-7)
    assert out.msgs[-1].capacity == pytest.approx(5.0)


def test_use_sim_time_unset_stamp_falls_back_to_clock(ros, flight):
    est = ros.add(BatteryEstimatorNode(context=ros.context,
                                       parameter_overrides=[Parameter("use_sim_time", value=True)]))
    probe = ros.node()
    clock = probe.create_publisher(Clock, "/clock", RELIABLE)
    pub = probe.create_publisher(BatteryState, "battery_state", RELIABLE)
    out = Inbox(probe, BatteryState, "battery_estimate")
    ros.spin_for_matches(pub)
    ros.spin_for_matches(clock)
    t_sim = 1234 * conv.NS_PER_S + 500
    assert ros.spin_until(lambda: (clock.publish(conv.clock(t_sim)) or True)
                          and est.get_clock().now().nanoseconds == t_sim)
    pub.publish(battery_msg(None, 16.0, 20.0))
    assert ros.spin_until(lambda: len(out.msgs) == 1)
    assert conv.stamp_to_ns(out.msgs[0].header.stamp) == t_sim
    t_sim2 = t_sim + conv.NS_PER_S
    assert ros.spin_until(lambda: (clock.publish(conv.clock(t_sim2)) or True)
                          and est.get_clock().now().nanoseconds == t_sim2)
    pub.publish(battery_msg(None, 16.0, 20.0))
    assert ros.spin_until(lambda: len(out.msgs) == 2)
    assert conv.stamp_to_ns(out.msgs[1].header.stamp) == t_sim2
    assert est.warn.counts["unset_stamp"] == 2  # counted twice, said once


def _soc_msg(t_ns: int, soc: float) -> BatteryState:
    m = BatteryState()
    m.header.stamp = conv.ns_to_stamp(t_ns)
    m.percentage = soc
    m.present = True
    return m


def test_latched_event_reaches_a_late_subscriber_and_diagnostics(ros):
    pro = ros.add(PrognosisNode(context=ros.context, parameter_overrides=[  # SoC-only input: the WLS answers
        Parameter("prognosis.initial_delay_s", value=0.0), Parameter("prognosis.update_period_s", value=5.0),
        Parameter("prognosis.default_predictor", value="wls2")]))
    probe = ros.node()
    pub = probe.create_publisher(BatteryState, "battery_estimate", RELIABLE)
    diag = Inbox(probe, DiagnosticArray, "/diagnostics")
    fe = Inbox(probe, Float64, "flight_endurance")
    rmt = Inbox(probe, Float64, "remaining_mission_time")
    pred = Inbox(probe, String, "prognosis/prediction")
    ros.spin_for_matches(pub)
    # a straight discharge from 0.705 at 1 %/s: crosses the decision threshold (0.6) at t = 11 s
    n = 31
    for k in range(n):
        pub.publish(_soc_msg(T0_NS + k * conv.NS_PER_S, 0.705 - 0.01 * k))
        ros.spin_until(lambda: pro.logic.received == k + 1, 5.0)
    assert pro.logic.received == n
    assert ros.spin_until(lambda: len(fe.msgs) >= 6 and len(diag.msgs) >= 1)
    # the late subscriber, TRANSIENT_LOCAL: it still gets the event
    late = Inbox(probe, String, "prognosis_event",
                 QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                            durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert ros.spin_until(lambda: len(late.msgs) >= 1)
    ev = json.loads(late.msgs[0].data)
    # debounced: reported once the condition has held prognosis.event_hold_s
    hold = pro.logic.cfg.prognosis.event_hold_s
    assert ev["name"] == "decision_threshold_crossed" and ev["t_s"] == pytest.approx(11.0 + hold)
    assert "held since 11.0 s" in ev["detail"]
    # a line: FE where the line meets SoC(SVT)
    soc_svt = pro.logic.engine.soc_svt
    t_svt = (0.705 - soc_svt) / 0.01
    assert fe.msgs[-1].data == pytest.approx(t_svt, rel=1e-6)
    assert rmt.msgs[-1].data == pytest.approx(t_svt - 30.0, rel=1e-6)
    preds = [json.loads(m.data) for m in pred.msgs]
    assert {p["order"] for p in preds} == {1, 2}
    assert all(p["fe_s"] >= p["t_s"] for p in preds if p["fe_s"] is not None)
    kv = conv.diagnostic_values(diag.msgs[-1])
    for k in ("fe_s", "rmt_s", "soc", "r2"):
        assert k in kv
    assert float(kv["fe_s"]) == pytest.approx(t_svt, rel=1e-4)
    # RMT ~34 s is below rmt_warn_s (120 s): WARN; lowered at run time: OK on the next report
    assert diag.msgs[-1].status[0].level == conv.DIAG_WARN and "RMT" in diag.msgs[-1].status[0].message
    assert pro.set_parameters([Parameter("rmt_warn_s", value=10.0)])[0].successful
    n_diag = len(diag.msgs)
    assert ros.spin_until(lambda: len(diag.msgs) > n_diag)
    assert diag.msgs[-1].status[0].level == conv.DIAG_OK


def test_prognosis_parameter_change_keeps_or_restarts_the_fit(ros):
    """r2_min/update period change at run time: the fit is kept; a new order: that fit starts afresh."""
    over = [Parameter("prognosis.initial_delay_s", value=0.0), Parameter("prognosis.update_period_s", value=5.0),
            Parameter("prognosis.default_predictor", value="wls2")]  # the WLS fit is what is tested
    a = ros.add(PrognosisNode(context=ros.context, parameter_overrides=over))
    ref = PrognosisNode(context=ros.context, parameter_overrides=over, namespace="ref")
    ros.add(ref)

    def feed(node, k):  # a gently curved discharge, fed through the node's callback path
        return node.logic.messages(_soc_msg(T0_NS + k * conv.NS_PER_S, 0.95 - 0.004 * k - 2e-5 * k * k),
                                   node.now_ns)
    for k in range(20):
        feed(a, k), feed(ref, k)
    r = a.set_parameters([Parameter("prognosis.r2_min", value=0.5), Parameter("prognosis.update_period_s",
                                                                              value=2.0)])
    assert all(x.successful for x in r) and a.logic.cfg.prognosis.r2_min == 0.5
    times_a, times_ref = [], []
    for k in range(20, 31):
        for node, times in ((a, times_a), (ref, times_ref)):
            for topic, m in feed(node, k):
                if topic == "~/prediction" and json.loads(m.data)["primary"]:
                    times.append((json.loads(m.data)["t_s"], json.loads(m.data)["fe_s"]))
    assert [t for t, _ in times_ref] == [20.0, 25.0, 30.0]
    assert [t for t, _ in times_a] == [21.0, 23.0, 25.0, 27.0, 29.0]  # one new period after the last estimate
    assert dict(times_a)[25.0] == pytest.approx(dict(times_ref)[25.0], rel=1e-12)  # the same fit, kept
    assert a.set_parameters([Parameter("prognosis.polynomial_order", value=3)])[0].successful
    assert a.warn.counts["fit_restarted"] == 1
    assert [p.order for p in a.logic.engine.predictors] == [3, 1]
    assert a.logic.engine.predictors[0].poly.n == 0 and a.logic.engine.predictors[1].poly.n == 31


def test_bad_input_is_skipped_and_the_node_keeps_running(ros, flight):
    est, probe, pub, out = estimator_rig(ros)
    t, v, i = flight
    s = [T0_NS + conv.s_to_ns(x) for x in t]
    seq = [
        (battery_msg(s[0], v[0], i[0]), True),
        (battery_msg(s[1], math.nan, i[1]), False),
        (battery_msg(s[2], math.inf, i[2]), False),
        (battery_msg(s[3], 0.0, i[3]), False),
        (battery_msg(s[4], -12.0, i[4]), False),
        (battery_msg(s[5], v[5], math.nan), False),  # unmeasured current
        (battery_msg(s[6], v[6], i[6], present=False), False),
        (battery_msg(s[7], v[7], i[7]), True),
        (battery_msg(s[7], v[7], i[7]), False),  # duplicate stamp
        (battery_msg(s[6], v[6], i[6]), False),  # out of order, 0.1 s back
        (battery_msg(s[8], v[8], i[8]), True),
    ]
    for k, (m, _) in enumerate(seq):
        pub.publish(m)
        ros.spin_until(lambda: est.logic.received == k + 1, 5.0)
    expected = sum(ok for _, ok in seq)
    assert ros.spin_until(lambda: len(out.msgs) == expected)
    for m in out.msgs:
        assert 0.0 <= m.percentage <= 1.0 and math.isfinite(m.voltage) and m.voltage > 0
    for key in ("bad_voltage", "current_unmeasured", "not_present", "stale_stamp"):
        assert est.warn.counts[key] >= 1, key
    # a bag restarted: the stamps jump back by more than time_jump_reset_s -> restart from initial_soc
    for k in range(9, 30):
        pub.publish(battery_msg(s[k], v[k], i[k]))
    assert ros.spin_until(lambda: len(out.msgs) == expected + 21)
    # ... and stay back: believed after stamp_confirm_samples more (one stamp back alone is skipped)
    n_conf = est.logic.settings.stamp_confirm_samples
    for k in range(n_conf + 1):
        pub.publish(battery_msg(s[k], v[k], i[k]))
    assert ros.spin_until(lambda: len(out.msgs) == expected + 22)
    assert est.logic.resets["time_jump"] == 1
    # back at the start of the flight: a fresh estimator from estimator.initial_soc
    assert est.logic.estimator.samples == 1 and conv.stamp_to_ns(out.msgs[-1].header.stamp) == s[n_conf]


def test_pack_swap_reinitialises_the_soc(ros):
    """Half-empty pack replaced by a full one in flight: the voltage jumps up by ~2 V and stays."""
    est, probe, pub, out = estimator_rig(ros, **{"estimator.initial_soc": 0.5})
    ocv = est.logic.ocv
    r = est.logic.r_int
    i_draw = 20.0
    v_half = ocv.voltage(0.5) - r * i_draw
    v_full = ocv.voltage(0.98) - r * i_draw
    k = 0
    for v in [v_half] * 20 + [v_full] * 20:
        pub.publish(battery_msg(T0_NS + k * 10**8, v, i_draw))
        k += 1
        ros.spin_until(lambda: est.logic.received == k, 5.0)
    # the swap must last pack_swap_hold_s (1 s = 10 samples here); until then the new voltage fails
    # the estimator's innovation gate: those samples are skipped, counted, not published
    held = est.logic.estimator.skipped["innovation_gate"]
    assert 3 <= held <= 11
    assert ros.spin_until(lambda: len(out.msgs) == 40 - held)
    assert out.msgs[19].percentage == pytest.approx(0.5, abs=0.02)
    assert est.logic.resets["pack_swap"] == 1
    assert out.msgs[-1].percentage == pytest.approx(0.98, abs=0.03)


def test_sim_propulsion_publishes_battery_state_as_the_spec_says(ros):
    sim = ros.add(SimPropulsionNode(context=ros.context, parameter_overrides=[
        Parameter("mission.sample_rate_hz", value=10.0), Parameter("mission.max_time_s", value=20.0),
        Parameter("real_time_factor", value=0.0), Parameter("pace_topic", value=""),
        Parameter("publish_clock", value=True), Parameter("start_stamp_s", value=1.7e9)]))
    probe = ros.node()
    bs = Inbox(probe, BatteryState, "battery_state")
    soc = Inbox(probe, Float64, "sim_propulsion/true_soc")
    clock = Inbox(probe, Clock, "/clock", QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT))
    status = Inbox(probe, String, "sim_propulsion/mission_status",
                   QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                              durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert ros.spin_until(lambda: sim.state == "finished" and len(bs.msgs) == sim.n and len(soc.msgs) == sim.n)
    m = sim.mission
    assert sim.n == len(m.t_s) == 201
    for k in (0, 50, 200):
        msg = bs.msgs[k]
        assert conv.stamp_to_ns(msg.header.stamp) == 1_700_000_000 * conv.NS_PER_S + conv.s_to_ns(m.t_s[k])
        assert msg.voltage == pytest.approx(f32(m.voltage_v[k]))
        assert msg.current == pytest.approx(-f32(m.current_a[k]))  # negative while discharging
        assert msg.current < 0 and msg.present
        assert msg.power_supply_technology == BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
        assert len(msg.cell_voltage) == 4 and sum(msg.cell_voltage) == pytest.approx(msg.voltage, rel=1e-5)
        assert soc.msgs[k].data == pytest.approx(m.soc_true[k])
    assert ros.spin_until(lambda: len(clock.msgs) >= 1 and status.msgs
                          and json.loads(status.msgs[-1].data)["state"] == "finished")
    assert conv.stamp_to_ns(clock.msgs[-1].clock) <= conv.stamp_to_ns(bs.msgs[-1].header.stamp)


def test_real_time_factor_paces_the_simulation(ros):
    import time
    sim = ros.add(SimPropulsionNode(context=ros.context, parameter_overrides=[
        Parameter("mission.sample_rate_hz", value=10.0), Parameter("mission.max_time_s", value=20.0),
        Parameter("real_time_factor", value=20.0), Parameter("pace_topic", value="")]))
    probe = ros.node()
    bs = Inbox(probe, BatteryState, "battery_state")
    assert ros.spin_until(lambda: sim.state == "running", 5.0)
    t0 = time.monotonic()
    assert ros.spin_until(lambda: sim.state == "finished", 10.0)
    wall = time.monotonic() - t0
    assert wall >= 20.0 / 20.0 * 0.9  # 20 simulated seconds at 20x: not faster than 1 s
    assert ros.spin_until(lambda: len(bs.msgs) == sim.n)


def test_node_yaml_files_match_the_descriptors():
    for name in NODES:
        text = (param_files.CONFIG_DIR / f"{name}.yaml").read_text()
        assert text == param_files.node_yaml(name), (
            f"config/{name}.yaml is out of date: run  {param_files.REGENERATE}")


@pytest.mark.parametrize("ns", [None, "/uav1"])
def test_params_file_loads_into_the_node(ros, tmp_path, ns):
    """config/<node>.yaml is keyed /**: it applies under -r __ns:=/uav1 too."""
    import yaml
    d = yaml.safe_load((param_files.CONFIG_DIR / "prognosis.yaml").read_text())
    d["/**"]["ros__parameters"]["prognosis"]["r2_min"] = 0.95
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(d))
    ctx = rclpy.Context()
    remap = ["-r", f"__ns:={ns}"] if ns else []
    rclpy.init(context=ctx, domain_id=ros.domain_id, args=["x", "--ros-args", "--params-file", str(f), *remap])
    try:
        node = PrognosisNode(context=ctx, start_parameter_services=False)
        assert node.get_namespace() == (ns or "/")
        assert node.get_parameter("prognosis.r2_min").value == 0.95
        assert node.logic.cfg.prognosis.r2_min == 0.95
        desc = node.describe_parameter("battery.capacity_ah")
        assert desc.floating_point_range[0].to_value == 1000 and "Ah" in desc.description
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_the_callbacks_fast_paths_equal_the_plain_conversions():
    """The per-message shortcuts (battery_estimator's in-place estimate, the simulator's refilled message,
    the pacing's stamp read from the serialized bytes, the prognosis' V/I read) give the plain
    conversions' results exactly."""
    from rclpy.serialization import deserialize_message, serialize_message

    def wire(m):
        return serialize_message(m)
    inputs = []
    for k, (v, i, temp, cells) in enumerate([(16.4, -15.0, math.nan, []), (15.9, -30.5, math.inf, [3.9, math.inf]),
                                             (65.535, 0.01, 21.0, [4.0] * 4), (16.0, math.nan, -math.inf, [])]):
        m = BatteryState(voltage=v, current=i, temperature=temp, present=k != 1, cell_voltage=cells,
                         cell_temperature=[math.nan] * len(cells), location=f"id{k}", design_capacity=11.0)
        m.header.stamp = conv.ns_to_stamp(1_700_000_000_123_456_789 + k * 10_000_000)
        m.header.frame_id = "pack"
        inputs.append(m)
    for m in inputs:
        src = deserialize_message(wire(m), BatteryState)
        copied = conv.estimate_to_battery_state(src, 1_700_000_000_999_000_001, 0.42, 10.5, 11.0)
        in_place = conv.estimate_to_battery_state(src, 1_700_000_000_999_000_001, 0.42, 10.5, 11.0, src)
        assert in_place is src and wire(in_place) == wire(copied)
        for stamp in (m.header.stamp, conv.ns_to_stamp(0)):
            m.header.stamp = stamp
            assert conv.cdr_stamp_ns(wire(m)) == conv.stamp_to_ns(stamp)
        s = conv.battery_state_to_sample(m)
        got, want = conv.battery_state_vi(m), (s.voltage_v, s.i_draw_a)
        assert [str(x) for x in got] == [str(x) for x in want]
    out = None
    for k, (v, i) in enumerate([(16.4, 15.0), (15.1, -0.5), (14.0, 0.0)]):
        fresh = conv.sim_battery_state(1_700_000_000 * conv.NS_PER_S + k, v, i, 4, "sim", 11.0)
        out = conv.sim_battery_state(1_700_000_000 * conv.NS_PER_S + k, v, i, 4, "sim", 11.0, out)
        assert wire(out) == wire(fresh)
