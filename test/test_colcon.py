"""`colcon build` builds the package as an ament_python package and its node executables run.

colcon here is the PyPI one in the venv (colcon-core, colcon-ros, colcon-python-setup-py);
the package sources are copied into a fresh workspace so the build leaves the checkout alone.
"""
from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
NODES = ("sim_propulsion", "battery_estimator", "prognosis")
COLCON = pathlib.Path(sys.executable).parent / "colcon"

pytestmark = pytest.mark.skipif(not COLCON.exists(), reason="colcon is not installed in this environment "
                                                            "(pip install '.[test]')")


@pytest.fixture(scope="module")
def workspace(colcon_workspace):
    """The package built with colcon (conftest: once per session, shared with the launch tests)."""
    return colcon_workspace


def _install_env(ws: pathlib.Path, domain: int) -> dict:
    prefix = ws / "install" / "uav_prognosis"
    site = next((prefix / "lib").glob("python3*/site-packages"))
    return dict(os.environ, PYTHONPATH=f"{site}{os.pathsep}{os.environ.get('PYTHONPATH', '')}",
                AMENT_PREFIX_PATH=f"{prefix}{os.pathsep}{sys.prefix}",
                ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))


def test_colcon_installs_the_executables_where_ros2_run_looks(workspace, node_test_domain):
    prefix = workspace / "install" / "uav_prognosis"
    for n in NODES:
        exe = prefix / "lib" / "uav_prognosis" / n
        assert exe.is_file() and os.access(exe, os.X_OK), exe
        r = subprocess.run([str(exe), "--help"], env=_install_env(workspace, node_test_domain), cwd=workspace,
                           capture_output=True, text=True, timeout=60)
        assert r.returncode == 0, r.stderr
        assert r.stdout.startswith(f"{n}:") and "parameters" in r.stdout
    share = prefix / "share" / "uav_prognosis"
    for f in ("package.xml", "launch/uav_prognosis.launch.py", *[f"config/{n}.yaml" for n in NODES]):
        assert (share / f).is_file(), f
    assert (prefix / "share" / "ament_index" / "resource_index" / "packages" / "uav_prognosis").is_file()
    # with the install's environment, the installed copy is imported (not the checkout)
    site = next((prefix / "lib").glob("python3*/site-packages"))
    r = subprocess.run([sys.executable, "-c", "import uav_prognosis.nodes.prognosis as m; print(m.__file__)"],
                       env=_install_env(workspace, node_test_domain), cwd=workspace, capture_output=True, text=True)
    assert r.stdout.strip().startswith(str(site)), r.stdout + r.stderr


def test_installed_battery_estimator_runs_on_a_private_domain(workspace, ros):
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import BatteryState
    exe = workspace / "install" / "uav_prognosis" / "lib" / "uav_prognosis" / "battery_estimator"
    p = subprocess.Popen([str(exe), "--ros-args", "-p", "battery.capacity_ah:=5.0"],
                         env=_install_env(workspace, ros.domain_id), cwd=workspace, stdout=subprocess.PIPE,
                         stderr=subprocess.STDOUT, text=True)
    try:
        probe = ros.node("colcon_probe")
        got = []
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        probe.create_subscription(BatteryState, "battery_estimate", got.append, qos)
        pub = probe.create_publisher(BatteryState, "battery_state", qos)
        ros.spin_for_matches(pub, timeout_s=30)
        k = 0

        def publish_and_check():
            nonlocal k
            m = BatteryState(voltage=16.4, current=-12.0, present=True)
            k += 1
            m.header.stamp.sec = 1_700_000_000 + k
            pub.publish(m)
            return len(got) >= 3
        assert ros.spin_until(publish_and_check, 30), "no battery_estimate from the installed executable"
        assert 0.0 < got[-1].percentage <= 1.0 and got[-1].capacity == pytest.approx(5.0)
    finally:
        p.send_signal(signal.SIGINT)
        out = p.communicate(timeout=15)[0]
    assert p.returncode == 0, out
