"""Every launch preset started with the real `ros2 launch` (issue 10, item 4).

`ros2 launch/run/topic/node` come from the Jazzy sources (scripts/install_ros2_cli.py, run by
`make install`); the package is built with colcon (conftest ``colcon_workspace``) and the message
packages with colcon from the wheels (``msg_packages``).  The four presets run at once, each in a
namespace and a DDS domain of its own, the simulator publishing as that autopilot does; the test
checks the graph (nodes, the autopilot's topic, the outputs) and waits for a first FE.
"""
from __future__ import annotations

import os
import pathlib
import signal
import subprocess
import sys
import time

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_msgs.msg import Float64  # noqa: E402

ROS2 = pathlib.Path(sys.executable).parent / "ros2"
pytestmark = pytest.mark.skipif(not ROS2.exists(), reason="the ros2 command line is not installed "
                                                         "(make install: scripts/install_ros2_cli.py)")

PRESETS = {  # autopilot: the topic its (simulated) autopilot publishes, relative to the namespace
    "sim": "battery_state", "px4": "fmu/out/battery_status", "mavros": "mavros/battery", "ardupilot": "ap/battery"}
SIM = """/**:
  ros__parameters:
    mission: {max_time_s: 150.0, sample_rate_hz: 5.0}
"""
ALL = """/**:
  ros__parameters:
    prognosis: {initial_delay_s: 20.0, update_period_s: 10.0}
"""


def launch_env(ws: pathlib.Path, msgs: pathlib.Path, env_for, domain: int) -> dict:
    prefix = ws / "install" / "uav_prognosis"
    site = next((prefix / "lib").glob("python3*/site-packages"))
    env = env_for(msgs, dict(os.environ))
    env.update(PYTHONPATH=os.pathsep.join([str(site), env.get("PYTHONPATH", "")]),
               AMENT_PREFIX_PATH=os.pathsep.join([str(prefix), env["AMENT_PREFIX_PATH"]]),
               PATH=f"{ROS2.parent}{os.pathsep}{env.get('PATH', '')}", ROS_DOMAIN_ID=str(domain),
               ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    return env


def stop(p: subprocess.Popen) -> str:
    if p.poll() is None:
        p.send_signal(signal.SIGINT)  # ros2 launch passes it on to its nodes
        try:
            return p.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            os.killpg(p.pid, signal.SIGKILL)
    return p.communicate()[0]


class Probe:
    """A node on one preset's domain, listening to its vehicle's flight_endurance."""

    def __init__(self, domain: int, ap: str):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node(f"launch_probe_{ap}", context=self.ctx)
        self.fe = []
        self.node.create_subscription(Float64, f"/uav_{ap}/flight_endurance", lambda m: self.fe.append(m.data),
                                      QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE))
        self.ex = rclpy.executors.SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)

    def graph(self):
        names = {f"{ns.rstrip('/')}/{n}" for n, ns in self.node.get_node_names_and_namespaces()}
        return names, dict(self.node.get_topic_names_and_types())

    def close(self):
        self.ex.shutdown()
        self.node.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def test_every_preset_runs_under_ros2_launch(colcon_workspace, msg_packages, tmp_path):
    msgs = msg_packages()
    (tmp_path / "sim.yaml").write_text(SIM)
    (tmp_path / "all.yaml").write_text(ALL)
    base = 40 + os.getpid() % 15 * 4  # four private domains in 40-99 (Linux: keep <= 101), not the tests' 10-39
    runs, probes = {}, {}
    try:
        for k, ap in enumerate(PRESETS):  # listening before anything starts: FE is not latched
            probes[ap] = Probe(base + k, ap)
        for k, ap in enumerate(PRESETS):
            env = launch_env(colcon_workspace, msgs, msg_packages.env_for, base + k)
            cmd = [str(ROS2), "launch", "uav_prognosis", "uav_prognosis.launch.py", f"autopilot:={ap}", "sim:=true",
                   f"namespace:=uav_{ap}", "real_time_factor:=10", f"params_file:={tmp_path / 'all.yaml'}",
                   f"sim_params_file:={tmp_path / 'sim.yaml'}"]
            runs[ap] = subprocess.Popen(cmd, env=env, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                                        text=True, start_new_session=True)
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not all(p.fe for p in probes.values()):
            for p in probes.values():
                p.ex.spin_once(timeout_sec=0.02)
        for ap, topic in PRESETS.items():
            pr = probes[ap]
            assert pr.fe, f"{ap}: no flight_endurance within 120 s\n" + (stop(runs[ap]) or "")[-3000:]
            nodes = {f"/uav_{ap}/{n}" for n in ("sim_propulsion", "battery_estimator", "prognosis")}
            want = {f"/uav_{ap}/{topic}", f"/uav_{ap}/battery_estimate", f"/uav_{ap}/remaining_mission_time",
                    f"/uav_{ap}/prognosis/prediction", "/diagnostics"}
            if ap == "px4":
                want.add("/uav_px4/fmu/out/battery_status_v1")  # the estimator listens to both names
            t_end = time.monotonic() + 20  # node names arrive by discovery, at times after the first data
            while time.monotonic() < t_end and not (nodes <= pr.graph()[0] and want <= set(pr.graph()[1])):
                pr.ex.spin_once(timeout_sec=0.1)
            names, topics = pr.graph()
            assert nodes <= names, sorted(names)
            assert want <= set(topics), sorted(want - set(topics))
            if ap == "px4":
                assert topics["/uav_px4/fmu/out/battery_status"] == ["px4_msgs/msg/BatteryStatus"]
            assert 0 < pr.fe[0] < 3600
        # the README's command-line check, on one preset
        env = launch_env(colcon_workspace, msgs, msg_packages.env_for, base)
        t_end = time.monotonic() + 60  # the CLI's own discovery on a loaded machine: asked again until it answers
        while True:
            r = subprocess.run([str(ROS2), "node", "list", "--spin-time", "2"], env=env, capture_output=True,
                               text=True, timeout=60)
            if "/uav_sim/battery_estimator" in r.stdout or time.monotonic() > t_end:
                break
        assert "/uav_sim/battery_estimator" in r.stdout, r.stdout + r.stderr
    finally:
        outs = {ap: stop(p) for ap, p in runs.items()}
        for p in probes.values():
            p.close()
    for ap, out in outs.items():
        assert "Traceback" not in out, f"{ap}:\n{out[-3000:]}"
