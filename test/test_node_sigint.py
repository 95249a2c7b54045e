"""Ctrl-C stops a node executable cleanly under either executor (README "Running": ros2 run/launch).

A Ctrl-C in the terminal of ``ros2 launch`` (or ``ros2 run``) reaches a node twice: the terminal
sends SIGINT to the whole process group and launch passes one on to each node.  Under the
EventsExecutor Python's default handler raised KeyboardInterrupt inside a call from rclpy's C++
(a QoS event handler's ``__exit__``), where it cannot pass: "terminate called after throwing an
instance of 'pybind11::error_already_set'", the process aborted (exit -6: no ``destroy_node``, no
health state file written at the stop), or (the second signal after the handler was restored)
died of SIGINT (exit -2), also when one more came while Python finalised (default handler again).
"""
from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time

import pytest

pytest.importorskip("rclpy")

from sensor_msgs.msg import BatteryState  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.nodes.base import best_effort_qos, reliable_qos  # noqa: E402

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _msg(k: int) -> BatteryState:
    m = BatteryState()
    m.header.stamp = conv.ns_to_stamp(1_000_000_000 + k * 10_000_000)
    m.voltage = 16.4 - 1e-4 * k
    m.current = -10.0 - 2.0 * math.sin(k / 50)
    m.present = True
    m.cell_voltage = [m.voltage / 4] * 4
    return m


@pytest.mark.parametrize("executor", ["events", "single"])
def test_ctrl_c_stops_battery_estimator_cleanly(executor, ros):
    env = dict(os.environ, UAV_PROGNOSIS_EXECUTOR=executor, ROS_DOMAIN_ID=str(ros.domain_id),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH", "")])))
    probe = ros.node("sigint_probe")
    pub = probe.create_publisher(BatteryState, "battery_state", best_effort_qos(100))
    got = []
    probe.create_subscription(BatteryState, "battery_estimate", got.append, reliable_qos(1000))
    p = subprocess.Popen([sys.executable, "-m", "uav_prognosis.nodes.battery_estimator"], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    out = []
    reader = threading.Thread(target=lambda: out.extend(p.stdout), daemon=True)
    reader.start()
    try:
        ros.spin_for_matches(pub, 1, timeout_s=30)
        k = 0
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and len(got) < 200:  # the node busy with a stream when stopped
            pub.publish(_msg(k))
            k += 1
            ros.executor.spin_once(timeout_sec=0.002)
        assert len(got) >= 200, "".join(out)
        for _ in range(50):  # still streaming when the two SIGINTs arrive
            pub.publish(_msg(k))
            k += 1
        os.killpg(p.pid, signal.SIGINT)  # the terminal's, to the process group
        p.send_signal(signal.SIGINT)     # and the one ros2 launch passes on
        deadline = time.monotonic() + 30
        rc = None
        while rc is None and time.monotonic() < deadline:  # and more, while it stops and exits
            try:
                rc = p.wait(timeout=0.01)
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGINT)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        reader.join(timeout=5)
    text = "".join(out)
    assert rc == 0, f"exit {rc}\n{text[-3000:]}"
    assert "terminate called" not in text and "Traceback" not in text, text[-3000:]
    assert "callback failed" not in text, text[-3000:]  # a callback under way at the stop is no failure


def test_ctrl_c_stops_uav_prognosis_stack(node_test_domain):
    """`uav-prognosis stack` (and `demo`, what `make demo` runs) stops on Ctrl-C with "interrupted", exit 130,
    on the EventsExecutor too (a guard: the nodes' executables needed a fix for it, this command does not)."""
    env = dict(os.environ, ROS_DOMAIN_ID=str(node_test_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONUNBUFFERED="1", PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH", "")])))
    p = subprocess.Popen([sys.executable, "-c", "import sys; from uav_prognosis.cli import main; sys.exit(main())",
                          "stack", "--real-time-factor", "20", "--domain-id", str(node_test_domain)], env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    lines = []
    try:
        for line in p.stdout:  # until the first FE update: the graph is running
            lines.append(line)
            if line.startswith("t ="):
                break
        assert lines and lines[-1].startswith("t ="), "".join(lines)
        p.send_signal(signal.SIGINT)
        rest, _ = p.communicate(timeout=30)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    text = "".join(lines) + rest
    assert p.returncode == 130 and "interrupted" in rest, text[-3000:]
    assert "svt_reached" not in text and "Traceback" not in text, text[-3000:]
