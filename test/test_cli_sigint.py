"""Ctrl-C in the first moments of a command: one ``interrupted`` line, exit 130, nothing written.

The console script imports ``uav_prognosis.cli`` before it calls ``main``; the commands' imports
(numpy, the readers, ...) took about 0.2 s there, outside ``main``'s ``try``, so a SIGINT in that
window printed a KeyboardInterrupt traceback.  Here the signal is sent while the process is loading
numpy's extension module (seen in ``/proc/PID/maps``), which is inside that window whatever the
machine's load, and also the place where an extension's initialisation can turn the
KeyboardInterrupt into an ImportError of its own.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FLIGHT = os.path.join(ROOT, "..", "shared", "data", "flights", "dji_mini2", "flight.csv")
SCRIPT = os.path.join(os.path.dirname(sys.executable), "uav-prognosis")

pytestmark = pytest.mark.skipif(not os.path.isdir("/proc/self"), reason="needs /proc")


def _sigint_default():
    """In the child before exec: SIGINT at its default, as a terminal's foreground job has it.  A shell
    starts background jobs (``.ci/run &``, nohup'd CI) with SIGINT ignored, which every child inherits and
    Python then keeps (no KeyboardInterrupt at all): the test would see the command run to its end."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _command(name: str, out: str) -> list[str]:
    return {"convert": ["convert", FLIGHT, out, "--capacity-ah", "2.25", "--cells", "2"],
            "replay": ["replay", FLIGHT, "--capacity-ah", "2.25", "--cells", "2", "--out", out, "--no-progress"],
            "fit": ["fit", FLIGHT, "--out", out],
            "simulate": ["simulate", "--out", out]}[name]


def _loading_numpy(pid: int, marks=("_multiarray_umath",)) -> bool:
    try:
        with open(f"/proc/{pid}/maps") as f:
            maps = f.read()
    except OSError:
        return False
    return any(m in maps for m in marks)


@pytest.mark.parametrize("command", ["convert", "replay", "fit", "simulate"])
def test_ctrl_c_while_the_command_loads_is_one_line(command, tmp_path):
    if not os.path.exists(FLIGHT):
        pytest.skip("shared flight data not present")
    # the console script as installed (it does `from uav_prognosis.cli import main; sys.exit(main())`)
    exe = [SCRIPT] if os.path.exists(SCRIPT) else [
        sys.executable, "-c", "import sys; from uav_prognosis.cli import main; sys.exit(main())"]
    out = tmp_path / "out"
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH", "")])))
    p = subprocess.Popen(exe + _command(command, str(out)), env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
    try:
        deadline = time.monotonic() + 60
        while not _loading_numpy(p.pid) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.0005)
        assert p.poll() is None and _loading_numpy(p.pid), "numpy never loaded, or the command ended first"
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 130, f"exit {p.returncode}\n{stderr[-3000:]}"
    assert stderr.strip() == "interrupted", stderr[-3000:]
    assert not out.exists() and list(tmp_path.iterdir()) == [], list(tmp_path.iterdir())


def _console_script(name: str) -> str:
    """What setup.py's console script ``name`` runs: ``from MODULE import FUNC; sys.exit(FUNC())``."""
    import re
    text = open(os.path.join(ROOT, "setup.py")).read()
    module, func = re.search(rf'"{name} = ([\w.]+):(\w+)"', text).groups()
    return f"import sys; from {module} import {func}; sys.exit({func}())"


@pytest.mark.parametrize("node", ["battery_estimator", "prognosis", "sim_propulsion", "bag_player"])
def test_ctrl_c_while_a_node_executable_loads_is_a_clean_stop(node, node_test_domain):
    """The node executables (as setup.py installs them) import rclpy and numpy for ~0.7 s first: a SIGINT
    then (``ros2 launch`` stopped at once) is a clean stop, exit 0 as a running node's, no traceback."""
    pytest.importorskip("rclpy")
    env = dict(os.environ, ROS_DOMAIN_ID=str(node_test_domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH", "")])))
    p = subprocess.Popen([sys.executable, "-c", _console_script(node)], env=env, stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, preexec_fn=_sigint_default)
    try:
        deadline = time.monotonic() + 60
        marks = ("_multiarray_umath", "_rclpy_pybind11")
        while not _loading_numpy(p.pid, marks) and p.poll() is None and time.monotonic() < deadline:
            time.sleep(0.0005)
        assert p.poll() is None, "the executable ended before it loaded numpy or rclpy"
        p.send_signal(signal.SIGINT)
        stdout, stderr = p.communicate(timeout=60)
    finally:
        if p.poll() is None:
            p.kill()
            p.communicate()
    assert p.returncode == 0, f"exit {p.returncode}\n{stderr[-3000:]}"
    assert "Traceback" not in stderr and "Error" not in stderr, stderr[-3000:]
