"""Issue 12 through the nodes' own logic (no graph) and one burst through DDS: one bad message
never raises an alarm, restarts, re-initialises the SoC or fools the time base; every skipped
input and lost message is counted in the diagnostics."""
from __future__ import annotations

import math

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.core.mission import simulate_mission  # noqa: E402
from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.nodes.base import ThrottledWarnings  # noqa: E402
from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode, EstimatorLogic, EstimatorSettings  # noqa: E402
from uav_prognosis.nodes.params import config_from_values  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisLogic, PrognosisSettings  # noqa: E402
from uav_prognosis.nodes.specs import NODES  # noqa: E402

T0_NS = 1_700_000_000 * conv.NS_PER_S
PROG = {"prognosis.initial_delay_s": 30.0, "prognosis.update_period_s": 60.0}


def _values(node: str, **over) -> dict:
    return {**{s.name: s.default for s in NODES[node].specs()}, **over}


def _msg(t_ns, v, i_draw) -> BatteryState:
    m = BatteryState()
    if t_ns is not None:
        m.header.stamp = conv.ns_to_stamp(t_ns)
    m.voltage, m.current, m.present = float(v), -float(i_draw), True
    return m


@pytest.fixture(scope="module")
def flight():
    """Ten minutes of the paper's mission at 2 Hz."""
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 2.0, "max_time_s": 600.0}})
    m = simulate_mission(cfg, seed=1)
    return m.t_s, m.voltage_v, m.current_a


def run_logic(msgs, **est_over):
    """battery_estimator -> prognosis logic: (estimator logic, prognosis logic, FEs, events)."""
    quiet = ThrottledWarnings(lambda s: None)
    v = _values("battery_estimator", **est_over)
    est = EstimatorLogic(config_from_values(v), EstimatorSettings.from_values(v), quiet)
    v = _values("prognosis", **PROG)
    pro = PrognosisLogic(config_from_values(v), PrognosisSettings.from_values(v), quiet)
    fes, events = [], []
    clock = iter(range(10**6))
    for m in msgs:
        o = est.on_battery_state(m, lambda: T0_NS + next(clock))
        if o is None:
            continue
        p = pro.on_battery_estimate(o.msg, lambda: T0_NS)
        if p is not None:
            fes += [p.fe_s] if p.fe_s is not None else []
            events += [e.name for e in p.events]
    return est, pro, fes, events


def clean(flight):
    t, v, i = flight
    return [_msg(T0_NS + int(round(tk * 1e9)), vk, ik) for tk, vk, ik in zip(t, v, i)]


@pytest.fixture(scope="module")
def reference(flight):
    return run_logic(clean(flight))


def test_one_bad_sample_or_stamp_changes_nothing(flight, reference):
    _, _, fe_ref, ev_ref = reference
    t, v, i = flight
    k = 400  # 200 s into the flight
    cases = {
        "3.4e38 V": lambda m: setattr(m, "voltage", 3.4e38),
        "1e6 V": lambda m: setattr(m, "voltage", 1e6),
        "-1e6 A": lambda m: setattr(m, "current", 1e6),
        "0.001 V": lambda m: setattr(m, "voltage", 0.001),
        "65.535 V": lambda m: setattr(m, "voltage", 65.535),
        "unset stamp": lambda m: setattr(m.header, "stamp", conv.ns_to_stamp(0)),
        "sec = 1": lambda m: setattr(m.header, "stamp", conv.ns_to_stamp(conv.NS_PER_S)),
        "a year ahead": lambda m: setattr(m.header, "stamp", conv.ns_to_stamp(T0_NS + int(3.2e7 * 1e9))),
    }
    for name, mutate in cases.items():
        msgs = clean(flight)
        mutate(msgs[k])
        est, pro, fes, events = run_logic(msgs)
        assert events == ev_ref, name
        assert len(fes) == len(fe_ref) and np.allclose(fes, fe_ref, rtol=0.01), name
        assert max(fes) < 1e4, name  # never the 97,319,737 s of issue 12
        assert not est.resets and not pro.resets.get("soc_jump") and not pro.resets.get("time_jump"), name
        c = est.counters()
        assert sum(n for key, n in c.items() if key.startswith(("skipped_", "stamps_"))) >= 1, (name, c)


def test_one_zero_percentage_raises_no_alarm_and_no_restart(flight, reference):
    _, pro_ref, _, ev_ref = reference
    quiet = ThrottledWarnings(lambda s: None)
    v = _values("prognosis", **PROG)
    pro = PrognosisLogic(config_from_values(v), PrognosisSettings.from_values(v), quiet)
    socs = np.linspace(0.95, 0.7, 1200)
    events = []
    for k, s in enumerate(socs):
        m = BatteryState()
        m.header.stamp = conv.ns_to_stamp(T0_NS + k * conv.NS_PER_S // 2)
        m.percentage = 0.0 if k == 600 else float(s)
        p = pro.on_battery_estimate(m, lambda: T0_NS)
        events += [e.name for e in p.events] if p else []
    assert events == [] and not pro.resets
    assert pro.skipped["soc_outlier"] == 1
    vals = pro.diagnostic()[2]
    assert vals["skipped_soc_outlier"] == 1


def test_clock_switch_loses_nothing_and_a_sustained_back_jump_restarts(flight, reference):
    _, _, fe_ref, ev_ref = reference
    msgs = clean(flight)
    for m in msgs[300:]:  # boot time -> GPS time: ~1.7e9 s forward
        ns = conv.stamp_to_ns(m.header.stamp) + int(1.7e9) * conv.NS_PER_S
        m.header.stamp = conv.ns_to_stamp(ns)
    est, pro, fes, events = run_logic(msgs)
    assert events == ev_ref and np.allclose(fes, fe_ref, rtol=1e-3)
    assert est.resets["clock_switch"] == 1 and pro.resets["clock_switch"] == 1
    assert est.counters()["stamps_time_jump_forward"] == 1


def test_pack_swap_needs_a_sustained_jump(flight):
    t, v, i = flight
    msgs = clean(flight)
    msgs[400].voltage = msgs[400].voltage + 3.0  # one high sample: no new pack
    est, _, _, _ = run_logic(msgs)
    assert not est.resets
    msgs = clean(flight)
    for m in msgs[400:]:  # a fuller pack from 200 s on
        m.voltage = m.voltage + 0.35 * 4
    est, pro, _, _ = run_logic(msgs)
    assert est.resets["pack_swap"] == 1


def test_burst_faster_than_the_node_is_counted(ros):
    """Messages the input queue drops (KEEP_LAST overflow, not reported by Fast DDS as lost) are
    estimated from the gaps in the stamps and shown in the diagnostics."""
    est = ros.add(BatteryEstimatorNode(context=ros.context, parameter_overrides=[
        Parameter("input_queue_depth", value=5)]))
    probe = ros.node()
    pub = probe.create_publisher(BatteryState, "battery_state", QoSProfile(depth=5000,
                                                                          reliability=ReliabilityPolicy.RELIABLE))
    ros.spin_for_matches(pub)
    n = 3000
    for k in range(3):  # the time base learns the sample interval first
        pub.publish(_msg(T0_NS + k * 10**7, 16.4 - 1e-5 * k, 20.0))
        assert ros.spin_until(lambda: est.logic.received == k + 1, 5.0)
    for k in range(3, n):  # then 100 Hz stamps, published as fast as Python goes
        pub.publish(_msg(T0_NS + k * 10**7, 16.4 - 1e-5 * k, 20.0))
    last = T0_NS + (n - 1) * 10**7
    assert ros.spin_until(lambda: est.logic.last_ns == last, 20.0)
    received = est.logic.received
    missing = est.logic.timebase.counts["messages_missing_est"]
    vals = est.diagnostic(0.0)[2]
    assert vals["stamps_messages_missing_est"] == missing
    assert missing > 0 and received + missing == n  # every message accounted for
    assert math.isfinite(est.logic.soc)
