"""PX4, MAVROS and ArduPilot battery streams as they really publish, through the real nodes (issue 10).

Every stream carries the same flight as a clean single-pack BatteryState stream plus what the
autopilot adds (unknown markers, a second pack interleaved, PX4's µs-since-boot timestamps,
ArduPilot's boot-time -> GPS-time switch); the nodes must give the clean stream's SoC and FE.
PX4's ``px4_msgs`` is built with colcon from the PyPI wheels (``px4_msgs_install`` fixture).
"""
from __future__ import annotations

import math
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402
from std_msgs.msg import Float64, Float64MultiArray  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.core.mission import simulate_mission  # noqa: E402
from uav_prognosis.core.packcheck import PackCheck  # noqa: E402
from uav_prognosis.core.params import BatteryParams, Config  # noqa: E402
from uav_prognosis.logs.autopilot import autopilot_records, clean_records  # noqa: E402
from uav_prognosis.nodes.base import ThrottledWarnings  # noqa: E402
from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode, EstimatorLogic, EstimatorSettings  # noqa: E402
from uav_prognosis.nodes.params import config_from_values  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisLogic, PrognosisNode, PrognosisSettings  # noqa: E402
from uav_prognosis.nodes.specs import NODES  # noqa: E402

RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
BEST_EFFORT = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT)
PROG = {"prognosis.initial_delay_s": 30.0, "prognosis.update_period_s": 60.0}


@pytest.fixture(scope="module")
def flight():
    """Six minutes of the paper's mission at 1 Hz (PX4's and ArduPilot's battery rate)."""
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 1.0, "max_time_s": 360.0}})
    m = simulate_mission(cfg, seed=2)
    return m.t_s, m.voltage_v, m.current_a


def _values(node: str, **over) -> dict:
    return {**{s.name: s.default for s in NODES[node].specs()}, **over}


def logic_reference(msgs, prog: dict | None):
    """SoC (and FE with ``prog``) of a message list through the nodes' own logic, without a graph."""
    from rclpy.serialization import deserialize_message, serialize_message
    msgs = [deserialize_message(serialize_message(m), type(m)) for m in msgs]  # float32 as on the wire
    quiet = ThrottledWarnings(lambda s: None)
    v = _values("battery_estimator")
    est = EstimatorLogic(config_from_values(v), EstimatorSettings.from_values(v), quiet)
    outs = [o for o in (est.on_battery_state(m, lambda: 0) for m in msgs) if o is not None]
    if prog is None:
        return [o.soc for o in outs], None
    v = _values("prognosis", **prog)
    pl = PrognosisLogic(config_from_values(v), PrognosisSettings.from_values(v), quiet)
    # what the graph's prognosis gets: battery_estimate and, before it, the estimator's battery_model_state
    est2 = EstimatorLogic(config_from_values(_values("battery_estimator")), EstimatorSettings.from_values(
        _values("battery_estimator")), quiet)
    fes = []
    for m in msgs:
        pubs = dict(est2.messages(m, lambda: 0))
        if "battery_estimate" not in pubs:
            continue
        pl.on_model_state(deserialize_message(serialize_message(pubs["battery_model_state"]), Float64MultiArray),
                          lambda: 0)
        p = pl.on_battery_estimate(deserialize_message(serialize_message(pubs["battery_estimate"]), BatteryState),
                                   lambda: 0)
        if p is not None and p.fe_s is not None:
            fes.append(p.fe_s)
    return [o.soc for o in outs], fes


@pytest.fixture(scope="module")
def reference(flight):
    """SoC and FE of the clean single-pack stream."""
    return logic_reference([conv.record_to_msg(r) for r in clean_records(*flight)], PROG)


# --------------------------------------------------------------------------- conversions
def test_mavros_unknown_markers_become_unknown():
    m = BatteryState(voltage=65.535, current=0.01, percentage=-0.01, present=True)
    s = conv.battery_state_to_sample(m)
    assert math.isnan(s.voltage_v) and math.isnan(s.i_draw_a) and set(s.sentinels) == {"voltage", "current"}
    s = conv.battery_state_to_sample(BatteryState(voltage=16.2, current=-10.0, present=True))
    assert s.voltage_v == pytest.approx(16.2) and s.i_draw_a == pytest.approx(10.0) and not s.sentinels


def test_pack_keys_and_reported_cells():
    assert conv.pack_key(BatteryState(location="id1")) == "1"  # MAVROS
    m = BatteryState()
    m.header.frame_id = "0"
    assert conv.pack_key(m) == "0"  # ArduPilot AP_DDS instance
    assert conv.pack_key(m, "none") == ""
    assert conv.reported_cells(16.0, [16.0]) is None  # ArduPilot's one fake "cell" = the pack
    assert conv.reported_cells(16.0, [4.0] * 4) == 4
    sel = conv.PackSelector("")
    assert [sel(k) for k in ("1", "0", "1")] == [True, False, True] and sel.chosen == "1"
    assert conv.pack_topic_token("id 1") == "pack_id_1"


def test_clock_switch_keeps_the_time_line():
    c = conv.ClockSwitch(conv.s_to_ns(1e6))
    boot = [25_000_000_000 + k * 1_000_000_000 for k in range(3)]
    gps = [1_733_000_028 * 10**9 + k * 10**9 for k in range(3)]
    mapped = []
    for raw in boot + gps:
        mapped.append(c.map(raw))
        c.commit(raw)
    assert np.all(np.diff(mapped) == 10**9) and c.switches == 1


def test_pack_check_says_what_is_wrong():
    b = BatteryParams()  # 4S 11 Ah
    pc = PackCheck(b)
    assert pc.update(16.4, 4, 11.0) == []
    pc = PackCheck(b)
    for _ in range(5):
        probs = pc.update(24.6)  # a 6S pack
    assert probs and "per cell" in probs[0] and "6-8 cells would fit" in probs[0]
    assert any("reports 6 cells" in p for p in PackCheck(b).update(16.4, 6))
    assert any("design_capacity 5 Ah" in p for p in PackCheck(b).update(16.4, None, 5.0))


# --------------------------------------------------------------------------- through the graph
def drive(ros, est, pub, msgs, batch: int = 25):
    """Publish in batches the best-effort input queue holds; wait until the node saw each batch."""
    seen0 = sum(est.selector.seen.values())
    for k in range(0, len(msgs), batch):
        for m in msgs[k:k + batch]:
            pub(m).publish(m) if callable(pub) else pub.publish(m)
        n = seen0 + min(k + batch, len(msgs))
        assert ros.spin_until(lambda: sum(est.selector.seen.values()) >= n, 10.0), \
            f"estimator saw {sum(est.selector.seen.values()) - seen0} of {n - seen0} messages"


def graph(ros, remap: str | None = None, prognosis: bool = True, **params):
    args = ["--ros-args", "-r", f"battery_state:={remap}"] if remap else None
    est = ros.add(BatteryEstimatorNode(context=ros.context, cli_args=args, parameter_overrides=[
        Parameter(k, value=v) for k, v in params.items()]))
    pro = ros.add(PrognosisNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in PROG.items()])) if prognosis else None
    probe = ros.node()
    socs, fes = [], []
    probe.stamps = []

    def on_estimate(m):
        socs.append(m.percentage)
        probe.stamps.append(conv.stamp_to_ns(m.header.stamp))
    probe.create_subscription(BatteryState, "battery_estimate", on_estimate, RELIABLE)
    probe.create_subscription(Float64, "flight_endurance", lambda m: fes.append(m.data), RELIABLE)
    return est, pro, probe, socs, fes


def check_same_as_clean(ros, est, pro, socs, fes, reference):
    ref_soc, ref_fe = reference
    assert ros.spin_until(lambda: len(socs) >= len(ref_soc) and len(fes) >= len(ref_fe), 15.0), \
        (len(socs), len(ref_soc), len(fes), len(ref_fe))
    assert np.array_equal(np.float32(socs), np.float32(ref_soc))
    assert fes == pytest.approx(ref_fe, rel=0, abs=1e-9) and len(ref_fe) >= 4


@pytest.mark.parametrize("style,topic", [("mavros", "/mavros/battery"), ("ardupilot", "/ap/battery")])
def test_battery_state_autopilots_give_the_clean_flights_answers(ros, flight, reference, style, topic):
    recs = autopilot_records(*flight, style)
    est, pro, probe, socs, fes = graph(ros, remap=topic)
    pub = probe.create_publisher(BatteryState, topic, BEST_EFFORT)
    ros.spin_for_matches(pub)
    assert ros.spin_until(lambda: pro.sub.get_publisher_count() >= 1)
    drive(ros, est, pub, [conv.record_to_msg(r) for r in recs])
    check_same_as_clean(ros, est, pro, socs, fes, reference)
    assert sorted(est.selector.seen) == ["0", "1"] and est.selector.chosen == "0"
    lg = est.logic
    if style == "mavros":
        assert lg.estimator.skipped["unknown_marker"] == 3  # 65.535 V / +0.01 A before BATTERY_STATUS
    else:
        assert lg.resets["clock_switch"] == 1 and pro.logic.resets["clock_switch"] == 1


def test_per_pack_mode_estimates_each_pack_on_its_own_topic(ros, flight):
    recs = autopilot_records(*flight, "ardupilot")
    est, _, probe, socs, _ = graph(ros, remap="/ap/battery", prognosis=False, **{"pack.mode": "per_pack"})
    got = {"0": [], "1": []}
    for key in got:
        probe.create_subscription(BatteryState, f"pack_{key}/battery_estimate",
                                  lambda m, key=key: got[key].append(m.percentage), RELIABLE)
    pub = probe.create_publisher(BatteryState, "/ap/battery", BEST_EFFORT)
    ros.spin_for_matches(pub)
    drive(ros, est, pub, [conv.record_to_msg(r) for r in recs])
    n = len(flight[0])
    assert ros.spin_until(lambda: len(got["0"]) >= n and len(got["1"]) >= n and len(socs) >= n, 10.0)
    for key in got:  # each pack alone, as its own clean stream
        own = [conv.record_to_msg(r) for r in recs if r.pack == key and r.clean_index is not None]
        ref_soc, _ = logic_reference(own, None)
        assert np.array_equal(np.float32(got[key]), np.float32(ref_soc))
    assert socs == got["0"]  # the selected (first) pack also on battery_estimate
    assert not np.allclose(got["0"][-1], got["1"][-1], atol=1e-3)  # two different packs


def test_wrong_pack_is_a_diagnostics_error_and_no_estimate(ros, flight):
    recs = autopilot_records(*flight, "ardupilot", second_pack=False)
    est, _, probe, socs, _ = graph(ros, remap="/ap/battery", prognosis=False,
                                   **{"battery.cells": 6, "diagnostics_period_s": 0.1})
    diags = []
    probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, RELIABLE)
    pub = probe.create_publisher(BatteryState, "/ap/battery", BEST_EFFORT)
    ros.spin_for_matches(pub)
    drive(ros, est, pub, [conv.record_to_msg(r) for r in recs[:40]])

    def error_seen():
        return any(st.level == conv.DIAG_ERROR and "per cell" in st.message for a in diags for st in a.status
                   if st.name == est.diag_name)
    assert ros.spin_until(error_seen, 5.0)
    assert socs == [] and est.logic.estimator.skipped["pack_mismatch"] > 0


def test_input_that_stops_goes_stale_and_slow_input_warns(ros, flight):
    recs = clean_records(*flight)[:20]
    est, _, probe, socs, _ = graph(ros, prognosis=False, **{"diagnostics_period_s": 0.05,
                                                            "diagnostics.stale_s": 0.5,
                                                            "diagnostics.min_rate_hz": 5.0})
    diags = []
    probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, RELIABLE)
    pub = probe.create_publisher(BatteryState, "battery_state", BEST_EFFORT)
    ros.spin_for_matches(pub)
    levels = lambda: [st.level for a in diags for st in a.status if st.name == est.diag_name]  # noqa: E731
    assert ros.spin_until(lambda: conv.DIAG_STALE in levels(), 5.0)  # nothing yet
    for r in recs[:10]:  # about 3 Hz: below min_rate_hz
        pub.publish(conv.record_to_msg(r))
        t_end = time.monotonic() + 0.3
        ros.spin_until(lambda: time.monotonic() > t_end, 1.0)
    diags.clear()
    assert ros.spin_until(lambda: conv.DIAG_WARN in levels(), 2.0), levels()
    diags.clear()
    assert ros.spin_until(lambda: levels() and levels()[-1] == conv.DIAG_STALE, 3.0)  # input stopped
    st = [st for a in diags for st in a.status if st.name == est.diag_name][-1]
    vals = conv.diagnostic_values(DiagnosticArray(status=[st]))
    assert float(vals["age_s"]) > 0.5 and "no battery input for" in st.message


# --------------------------------------------------------------------------- PX4 through px4_msgs
@pytest.mark.parametrize("style", ["px4", "px4_v1"])
def test_px4_battery_status_gives_the_clean_flights_answers(ros, msg_packages, flight, reference, style):
    """px4_msgs/BatteryStatus built from PX4's BatteryStatus.msg, on both topic names, two packs (id 1, 2)."""
    msg_packages("px4_msgs")
    from px4_msgs.msg import BatteryStatus
    recs = autopilot_records(*flight, style)
    est, pro, probe, socs, fes = graph(ros, **{"input.type": "px4_battery_status"})
    assert sorted(s.topic_name for s in est.subs) == ["/fmu/out/battery_status", "/fmu/out/battery_status_v1"]
    # as PX4's uXRCE-DDS bridge offers it: best effort + transient local
    qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.BEST_EFFORT,
                     durability=rclpy.qos.DurabilityPolicy.TRANSIENT_LOCAL)
    pub = probe.create_publisher(BatteryStatus, recs[0].topic, qos)
    ros.spin_for_matches(pub)
    assert ros.spin_until(lambda: pro.sub.get_publisher_count() >= 1)
    msgs = [conv.record_to_msg(r) for r in recs]
    assert isinstance(msgs[0], BatteryStatus)
    drive(ros, est, pub, msgs)
    check_same_as_clean(ros, est, pro, socs, fes, reference)
    assert sorted(est.selector.seen) == ["1", "2"] and est.selector.chosen == "1"
    assert est.logic.estimator.skipped["bad_voltage"] == 3  # voltage_v 0 = unknown before the data
    # PX4's µs since boot are the estimates' stamps
    assert probe.stamps == [r.fields["timestamp"] * 1000 for r in recs if r.pack == "1" and r.clean_index is not None]


# --------------------------------------------------------------------------- bags played into the nodes
@pytest.mark.parametrize("style", ["px4", "mavros", "ardupilot"])
def test_autopilot_bag_played_into_the_nodes_gives_the_clean_flights_answers(ros, msg_packages, flight, reference,
                                                                             tmp_path, style):
    """The bag written the way the autopilot publishes, played by bag_player (its stored bytes)."""
    from uav_prognosis.logs.rosbag import write_autopilot_bag
    from uav_prognosis.nodes.bag_player import BagPlayerNode
    msg_packages()  # px4_msgs for the PX4 bag
    bag = tmp_path / style
    recs = autopilot_records(*flight, style)
    write_autopilot_bag(bag, recs)
    over = {"input.type": "px4_battery_status"} if style.startswith("px4") else {}
    over["input_queue_depth"] = 2 * len(recs)  # played 100x faster than flown: the best-effort queue holds it all
    est, pro, probe, socs, fes = graph(ros, remap=None if style.startswith("px4") else recs[0].topic, **over)
    player = ros.add(BagPlayerNode(bag, rate=100.0, clock=False, wait_for_subscribers_s=10.0, context=ros.context))
    assert ros.spin_until(lambda: player.done, 60.0), f"played {player.played}/{player.total}"
    check_same_as_clean(ros, est, pro, socs, fes, reference)
    assert sum(est.selector.seen.values()) == len(recs)  # nothing lost on the best-effort input
