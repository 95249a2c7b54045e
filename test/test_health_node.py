"""battery_estimator with estimator.health_state_file: a pack's health carried from one node run
(flight) to the next, in a real in-process rclpy graph."""
from __future__ import annotations

import json

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.core.health import read_state_file  # noqa: E402
from uav_prognosis.core.mission import Truth, simulate_mission  # noqa: E402
from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode  # noqa: E402

T0_NS = 1_700_000_000 * conv.NS_PER_S


def _fly(ros, params, t, v, i, t0_ns):
    est = ros.add(BatteryEstimatorNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=x) for k, x in params.items()]))
    probe = ros.node()
    pub = probe.create_publisher(BatteryState, "battery_state", 1000)
    health = []
    probe.create_subscription(String, "battery_estimator/health", lambda m: health.append(json.loads(m.data)), 100)
    ros.spin_for_matches(pub)
    for k in range(len(t)):
        pub.publish(conv.sim_battery_state(t0_ns + conv.s_to_ns(t[k]), v[k], i[k], 4, "b", 11.0))
        if k % 50 == 49:
            assert ros.spin_until(lambda: est.logic.received >= k + 1, 30.0)
    assert ros.spin_until(lambda: est.logic.received == len(t), 30.0)
    return est, health


def test_health_state_file_carries_the_pack_from_one_run_to_the_next(ros, tmp_path):
    path = tmp_path / "pack1.json"
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 2.0}})
    m = simulate_mission(cfg, Truth(soh=0.85, resistance_scale=1.3), seed=4)
    n1 = int(len(m) * 0.6)
    # the simulator's OCV is the model's own: an OCV error of 5 mV lets the capacity be learned in flight
    params = {"estimator.kind": "ekf_health", "estimator.health_state_file": str(path), "battery.ocv_error_v": 0.005}
    est, _ = _fly(ros, params, m.t_s[:n1], m.voltage_v[:n1], m.current_a[:n1], T0_NS)
    h1 = est.logic.estimator.health_state()
    assert path.exists()  # written as the flight goes (at most every 10 s of stamps) ...
    ros.nodes.remove(est)
    ros.executor.remove_node(est)
    est.destroy_node()  # ... and when the node stops
    d = read_state_file(path)
    assert d["t_end_is_epoch"] and d["t_end_s"] == pytest.approx((T0_NS / 1e9) + m.t_s[n1 - 1], abs=1e-6)
    assert d["capacity_ah"] == pytest.approx(h1.capacity_ah) and abs(d["capacity_ah"] / 11.0 - 0.85) < 0.04
    assert abs(d["r_int_ohm"] / cfg.battery.r_int_ohm - 1.3) < 0.05
    # the next run of the node, seconds later: starts with the pack's capacity and resistance
    est2, health2 = _fly(ros, params, m.t_s[n1:] - m.t_s[n1], m.voltage_v[n1:], m.current_a[n1:],
                         T0_NS + conv.s_to_ns(m.t_s[n1]))
    assert ros.spin_until(lambda: len(health2) >= 1, 30.0)
    assert health2[0]["capacity_ah"] == pytest.approx(d["capacity_ah"], rel=0.02)
    assert abs(health2[0]["soh"] - 0.85) < 0.04 and abs(health2[0]["r_scale"] - 1.3) < 0.05
    assert est2.logic.estimator.carried_soc


def test_runtime_parameter_change_keeps_the_health_state(ros):
    """Issue 8's bug through the real node: ekf_health on an aged pack, a battery_estimator parameter
    changed at run time (ignore_present): SoH and resistance scale stay, the SoC goes on (not 1.00 /
    1.00 / a reset SoC), and ~/health after the change continues from before it."""
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 2.0}})
    m = simulate_mission(cfg, Truth(soh=0.85, resistance_scale=1.3), seed=5)
    n = int(len(m) * 0.5)
    params = {"estimator.kind": "ekf_health", "battery.ocv_error_v": 0.005}
    est, health = _fly(ros, params, m.t_s[:n], m.voltage_v[:n], m.current_a[:n], T0_NS)
    assert ros.spin_until(lambda: len(health) >= 1, 30.0)
    before = est.logic.estimator.state()["values"]
    h_before = est.logic.estimator.health_state()
    assert abs(h_before.soh - 0.85) < 0.04 and abs(h_before.rho - 1.3) < 0.05
    r = est.set_parameters([Parameter("ignore_present", value=True)])
    assert all(x.successful for x in r) and est.logic.settings.ignore_present
    after = est.logic.estimator.state()["values"]
    assert after == before  # the whole state: SoC, V_d, rho, kappa, covariance, gates, block sums
    h = est.logic.estimator.health_state()
    assert (h.soh, h.rho, h.soc) == (h_before.soh, h_before.rho, h_before.soc)
