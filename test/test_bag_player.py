"""bag_player: a bag played into battery_estimator + prognosis under use_sim_time gives replay's FE/RMT.

Real in-process rclpy graph on a domain of this test's own (40-59), loopback discovery
only, SingleThreadedExecutor, condition waits with deadlines.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from conftest import RosGraph  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from std_msgs.msg import Float64, String  # noqa: E402

from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.log_replay import replay_log  # noqa: E402
from uav_prognosis.logs import read_log  # noqa: E402
from uav_prognosis.logs.rosbag import write_battery_bag  # noqa: E402
from uav_prognosis.logs.synthetic import synthetic_flight  # noqa: E402
from uav_prognosis.nodes.bag_player import BagPlayerNode  # noqa: E402
from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisNode  # noqa: E402

DOMAIN = 40 + os.getpid() % 20  # the data helper's range
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
T0_S = 1_700_000_000.0
SETTINGS = {"battery.capacity_ah": 11.0, "battery.cells": 4, "estimator.initial_soc": 0.97,
            "prognosis.update_period_s": 20.0, "prognosis.initial_delay_s": 10.0,
            # played faster than flown into a best-effort input: a queue that holds the whole bag, so a
            # loaded machine's late timer tick (a burst) loses nothing
            "input_queue_depth": 2000,
            "prognosis.default_predictor": "wls2"}  # the node's and replay's WLS must agree exactly


@pytest.fixture
def graph():
    g = RosGraph(DOMAIN)  # conftest's graph helper, on this test's own domain
    try:
        yield g
    finally:
        g.close()


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    p = tmp_path_factory.mktemp("player") / "flight"
    log = synthetic_flight(150, 5, soc0=0.97, seed=11, t0_s=T0_S)
    write_battery_bag(p, log, "mcap")
    return p


def offline(bag):
    cfg = Config().with_overrides({"battery": {"capacity_ah": 11.0, "cells": 4},
                                   "prognosis": {"update_period_s": 20.0, "initial_delay_s": 10.0,
                                                 "default_predictor": "wls2"}})
    log = read_log(bag)
    _, s = replay_log(log, cfg, 0.97)
    return log, s


def test_played_bag_gives_the_offline_replay_fe_rmt(graph, bag):
    log, s = offline(bag)
    ref = [p for p in s["predictions"] if p["primary"]]
    assert len(ref) >= 5 and any(p["fe_s"] is not None for p in ref)
    params = [Parameter(k, value=v) for k, v in SETTINGS.items()] + [Parameter("use_sim_time", value=True)]
    est = graph.add(BatteryEstimatorNode(context=graph.context, parameter_overrides=params))
    pro = graph.add(PrognosisNode(context=graph.context, parameter_overrides=params))
    probe = graph.node("probe")
    rel = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    preds, fe, rmt, clock = [], [], [], []
    probe.create_subscription(String, "prognosis/prediction", lambda m: preds.append(json.loads(m.data)), rel)
    probe.create_subscription(Float64, "flight_endurance", lambda m: fe.append(m.data), rel)
    probe.create_subscription(Float64, "remaining_mission_time", lambda m: rmt.append(m.data), rel)
    probe.create_subscription(Clock, "/clock", lambda m: clock.append(m.clock.sec * 10**9 + m.clock.nanosec), rel)
    player = graph.add(BagPlayerNode(bag, rate=50.0, wait_for_subscribers_s=10.0, context=graph.context))
    assert graph.spin_until(lambda: player.done, 30.0), f"played {player.played}/{player.total}"
    primary = lambda: [p for p in preds if p["primary"]]  # noqa: E731
    assert graph.spin_until(lambda: len(primary()) >= len(ref) and est.logic.published == len(log), 10.0), \
        (dict(est.logic.estimator.skipped), est.logic.received, len(primary()), len(ref), est.logic.published,
         len(log))
    got = primary()
    assert len(got) == len(ref)
    for g, r in zip(got, ref):
        assert g["t_s"] == pytest.approx(r["t_s"], abs=1e-9)  # same stamps -> same times
        assert (g["fe_s"] is None) == (r["fe_s"] is None) and g["order"] == r["order"]
        if r["fe_s"] is not None:
            # the estimate crosses the graph as BatteryState.percentage, a float32: the first fit
            # (10 s of data) moves by 0.07 s when the offline SoC is rounded to float32 as well
            assert g["fe_s"] == pytest.approx(r["fe_s"], abs=0.05, rel=1e-4)
            assert g["rmt_s"] == pytest.approx(r["rmt_s"], abs=0.05, rel=1e-4)
    accepted = [r for r in ref if r["fe_s"] is not None]
    np.testing.assert_allclose(fe, [r["fe_s"] for r in accepted], atol=0.05, rtol=1e-4)
    # remaining_mission_time: each accepted RMT, then counted down every second of the flight until the next
    step = np.diff(rmt)
    fresh = [0] + [k + 1 for k, d in enumerate(step) if not -1.2 < d < -0.99]
    np.testing.assert_allclose([rmt[k] for k in fresh], [r["rmt_s"] for r in accepted], atol=0.05, rtol=1e-4)
    assert len(rmt) > 5 * len(accepted)
    # /clock carried the bag's time, and the sim-time nodes follow it
    last_ns = int(round((log.t0_s + log.duration_s) * 1e9))
    assert graph.spin_until(lambda: clock and abs(clock[-1] - last_ns) < 1000, 5.0), (clock[-3:], last_ns)
    assert all(a <= b for a, b in zip(clock, clock[1:]))
    assert graph.spin_until(lambda: abs(pro.get_clock().now().nanoseconds - last_ns) < 1000, 5.0)


def test_rate_factor_sets_the_wall_time(graph, bag):
    probe = graph.node("probe2")
    got = []
    probe.create_subscription(Clock, "/clock", lambda m: got.append(time.monotonic()),
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    n_done = []
    from sensor_msgs.msg import BatteryState
    probe.create_subscription(BatteryState, "battery_state", lambda m: n_done.append(1),
                              QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    player = graph.add(BagPlayerNode(bag, rate=100.0, topics=["battery_state"], wait_for_subscribers_s=10.0,
                                     context=graph.context))
    t0 = time.monotonic()
    assert graph.spin_until(lambda: player.done, 20.0)
    wall = time.monotonic() - t0
    assert 0.9 * 150.0 / 100.0 <= wall < 6.0  # 150 s of bag at 100x: about 1.5 s
    assert graph.spin_until(lambda: len(n_done) == player.total, 5.0)


def test_executable_bad_bag_is_one_error_line(tmp_path):
    (tmp_path / "notabag").mkdir()
    exe = os.path.join(os.path.dirname(sys.executable), "bag_player")
    if not os.path.exists(exe):
        pytest.skip("bag_player console script not installed (pip install -e .)")
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    r = subprocess.run([exe, str(tmp_path / "notabag")], capture_output=True, text=True, timeout=60, env=env)
    assert r.returncode == 2 and "error:" in r.stderr and "Traceback" not in r.stderr


def test_executable_plays_into_another_process(graph, bag, tmp_path):
    exe = os.path.join(os.path.dirname(sys.executable), "bag_player")
    if not os.path.exists(exe):
        pytest.skip("bag_player console script not installed (pip install -e .)")
    from sensor_msgs.msg import BatteryState
    probe = graph.node("probe3")
    got, clock = [], []
    rel = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    probe.create_subscription(BatteryState, "uav7/battery_state", lambda m: got.append(m), rel)
    probe.create_subscription(Clock, "/clock", lambda m: clock.append(m), rel)
    env = dict(os.environ, ROS_DOMAIN_ID=str(DOMAIN), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    p = subprocess.Popen([exe, str(bag), "--rate", "50", "--wait-for-subscribers", "15",
                          "--ros-args", "-r", "__ns:=/uav7"], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True)
    try:
        ok = graph.spin_until(lambda: len(got) >= 751, 40.0)
        rc = p.wait(timeout=20)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    assert rc == 0 and ok, (len(got), p.stderr.read() if p.stderr else "")
    log = read_log(bag)
    np.testing.assert_allclose([-m.current for m in got], log.current_a, rtol=1e-6)  # bytes as recorded
    assert clock  # and /clock stays global: not namespaced


def test_main_shuts_its_executor_down(bag, monkeypatch):
    """``bag_player`` (as ``ros2 run``) left its executor to the garbage collector, which ran it after rclpy's
    shutdown: "Exception ignored in Executor.__del__ ... InvalidHandle" and a traceback at every exit."""
    from uav_prognosis.nodes import bag_player as bp
    made = []

    class Recording(bp.SingleThreadedExecutor):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            self.was_shut_down = False
            made.append(self)

        def shutdown(self, *a, **k):
            self.was_shut_down = True
            return super().shutdown(*a, **k)

    monkeypatch.setattr(bp, "SingleThreadedExecutor", Recording)
    monkeypatch.setenv("ROS_DOMAIN_ID", str(DOMAIN))
    assert bp.main(["bag_player", str(bag), "--rate", "1000", "--no-clock"]) == 0
    assert len(made) == 1 and made[0].was_shut_down
