"""Shared test set-up.

DDS safety: every test process keeps discovery on loopback and, unless the caller
chose one, runs on a private ROS_DOMAIN_ID derived from the process id (10-33:
the ROS-nodes range is 10-39; 34-37 are the `stack` command's default, 38 the benchmark's).  Tests that start rclpy use the ``ros`` fixture: its own
``rclpy.Context`` on that domain, a SingleThreadedExecutor, condition waits with
deadlines (never fixed sleeps), and teardown of everything it created.
"""
from __future__ import annotations

import os
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("ROS_DOMAIN_ID", str(10 + os.getpid() % 24))
os.environ.setdefault("MPLBACKEND", "Agg")

import pytest  # noqa: E402

#: the domain the node tests use, whatever ROS_DOMAIN_ID says (10-33 belong to them)
NODE_TEST_DOMAIN = 10 + os.getpid() % 24


def pytest_configure(config):
    # importing any ROS message type makes lark emit a DeprecationWarning (sre_parse)
    config.addinivalue_line("filterwarnings", "ignore:module .sre_:DeprecationWarning")


class RosGraph:
    """One in-process graph: context, executor, nodes; torn down by the fixture."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        self.domain_id = domain_id
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain_id)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.nodes = []

    def add(self, node):
        self.nodes.append(node)
        self.executor.add_node(node)
        return node

    def node(self, name: str = "test_probe", **kwargs):
        from rclpy.node import Node
        return self.add(Node(name, context=self.context, **kwargs))

    def spin_until(self, predicate, timeout_s: float = 10.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate():
                return True
            self.executor.spin_once(timeout_sec=0.02)
        return bool(predicate())

    def spin_for_matches(self, publisher, n: int = 1, timeout_s: float = 10.0) -> None:
        assert self.spin_until(lambda: publisher.get_subscription_count() >= n, timeout_s), \
            f"no subscriber matched {publisher.topic_name} within {timeout_s} s"

    def close(self):
        import rclpy
        for n in reversed(self.nodes):
            self.executor.remove_node(n)
            n.destroy_node()
        self.executor.shutdown()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def ros():
    g = RosGraph(NODE_TEST_DOMAIN)
    try:
        yield g
    finally:
        g.close()


@pytest.fixture
def node_test_domain() -> int:
    return NODE_TEST_DOMAIN


def _build_msgs_module():
    import importlib.util
    import pathlib
    path = pathlib.Path(__file__).resolve().parents[1] / "scripts" / "build_msgs.py"
    spec = importlib.util.spec_from_file_location("uavp_build_msgs", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="session")
def msg_packages():
    """Builds the message packages (px4_msgs, uav_prognosis_msgs, composition_interfaces) once per session,
    in one colcon run.

    Cached in build/msgs while the sources are unchanged.  ``msg_packages()`` returns the install
    prefix with the packages importable in this process; it skips only when the build tools are
    absent (``make install`` installs them); a failing build is an error.
    """
    mod = _build_msgs_module()
    built = {}

    def get(*_names):
        if "install" not in built:
            missing = mod.missing_tools()
            if missing:
                pytest.skip("cannot build ROS message packages here, missing: " + ", ".join(missing))
            install = mod.build(mod.ALL, out=mod.DEFAULT_OUT)
            mod.load_in_process(install)
            built["install"] = install
        return built["install"]

    get.env_for = mod.env_for
    return get


@pytest.fixture(scope="session")
def colcon_workspace(tmp_path_factory):
    """``colcon build`` of this package in a fresh workspace (sources copied: the checkout stays clean)."""
    import pathlib
    import shutil
    import subprocess
    import sys
    root = pathlib.Path(__file__).resolve().parents[1]
    colcon = pathlib.Path(sys.executable).parent / "colcon"
    if not colcon.exists():
        pytest.skip("colcon is not installed in this environment (pip install '.[test]')")
    ws = tmp_path_factory.mktemp("colcon_ws")
    src = ws / "src" / "uav_prognosis"
    src.mkdir(parents=True)
    for f in ("setup.py", "setup.cfg", "package.xml", "README.md"):
        if (root / f).exists():
            shutil.copy2(root / f, src / f)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.egg-info")
    for d in ("resource", "uav_prognosis", "config", "launch"):
        shutil.copytree(root / d, src / d, ignore=ignore)
    env = dict(os.environ, PATH=f"{colcon.parent}{os.pathsep}{os.environ.get('PATH', '')}")
    r = subprocess.run([str(colcon), "build", "--base-paths", "src", "--event-handlers", "console_direct+"],
                       cwd=ws, env=env, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return ws
