"""``make foxglove`` (scripts/install_foxglove.py) on a machine that cannot reach the npm registry, and stopped
with Ctrl-C while npm runs: one line, a non-zero exit, and no staging folder left behind (each one held a
half-made node_modules: a new one per attempt); a staging folder of a process that no longer runs (SIGKILL)
goes at the next install.  Real npm against a local port that refuses, and one that accepts and never answers."""
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SCRIPT = REPO / "scripts" / "install_foxglove.py"
pytestmark = pytest.mark.skipif(__import__("shutil").which("npm") is None, reason="npm not found")


def _env(tmp_path, port):
    return {**os.environ, "npm_config_registry": f"http://127.0.0.1:{port}/", "npm_config_fetch_retries": "0",
            "npm_config_fetch_timeout": "60000", "npm_config_cache": str(tmp_path / "npm-cache"),
            "npm_config_update_notifier": "false"}


def _dead_pid():
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def _leftovers(tmp_path):
    return sorted(p.name for p in tmp_path.iterdir() if p.name.startswith("foxglove"))


def test_an_install_without_the_registry_says_so_and_leaves_nothing(tmp_path):
    with socket.socket() as s:  # a port nothing listens on: connection refused
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    stale = tmp_path / f"foxglove.partial-{_dead_pid()}"
    (stale / "node_modules").mkdir(parents=True)
    r = subprocess.run([sys.executable, str(SCRIPT), str(tmp_path / "foxglove")], env=_env(tmp_path, port),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1, (r.returncode, r.stderr)
    assert "Traceback" not in r.stderr and "install_foxglove: npm ci failed" in r.stderr, r.stderr
    assert _leftovers(tmp_path) == []


def _sigint_default():
    """SIGINT at its default in the child, as a terminal's job has it (a CI started in the background
    inherits it ignored, and the Ctrl-C below would then never reach npm)."""
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def test_ctrl_c_while_npm_installs_leaves_nothing(tmp_path):
    srv = socket.socket()
    srv.bind(("127.0.0.1", 0))
    srv.listen(8)
    srv.settimeout(0.2)
    p = subprocess.Popen([sys.executable, str(SCRIPT), str(tmp_path / "foxglove")], env=_env(tmp_path, srv.getsockname()[1]),
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                         preexec_fn=_sigint_default)
    held = []
    try:
        deadline = time.monotonic() + 120
        while not held and time.monotonic() < deadline and p.poll() is None:  # npm asks the registry: it runs
            try:
                held.append(srv.accept()[0])
            except socket.timeout:
                pass
        assert held, "npm never reached the registry"
        assert _leftovers(tmp_path) == [f"foxglove.partial-{p.pid}"]
        os.killpg(p.pid, signal.SIGINT)  # the terminal's Ctrl-C: the whole foreground group
        _, err = p.communicate(timeout=120)
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
        for c in held:
            c.close()
        srv.close()
    assert p.returncode == 130, (p.returncode, err)
    assert "Traceback" not in err and "interrupted" in err, err
    assert _leftovers(tmp_path) == []
