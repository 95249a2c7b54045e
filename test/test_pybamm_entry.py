"""``--truth pybamm`` through the commands a user types: ``evaluate``, ``simulate`` and ``stack``.

test_pybamm_truth.py tests the PyBaMM pack itself; these run the real command lines (in a
subprocess, as a user would) on a short flight and check that each gives an answer about the
PyBaMM pack (not the built-in simulator's), that ``stack`` through the real ROS 2 graph and
``simulate`` offline see the same solved flight, and that ``evaluate`` runs the default estimator.
"""
import json
import os
import subprocess
import sys

import pytest

pytest.importorskip("pybamm")

#: a pack taking off at 30 % SoC reaches the SVT within minutes: a short solve
SHORT = ["--truth", "pybamm", "--true-initial-soc", "0.3"]


@pytest.fixture(scope="module")
def env(tmp_path_factory):
    e = dict(os.environ)
    e["UAV_PROGNOSIS_CACHE"] = str(tmp_path_factory.mktemp("pybamm_cache"))
    e["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    return e


def _cli(env, *args, timeout=600):
    r = subprocess.run([sys.executable, "-m", "uav_prognosis.cli", *args], env=env, capture_output=True,
                       text=True, timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout)


@pytest.fixture(scope="module")
def simulated(env):
    return _cli(env, "simulate", *SHORT, "--json")


def _primary(d):
    return [p for p in d["predictions"] if p.get("primary")]


def test_simulate_flies_the_pybamm_pack(simulated, env):
    d = simulated
    # the PyBaMM pack, not the equivalent circuit: the same flight on the built-in simulator ends elsewhere
    ecm = _cli(env, "simulate", "--true-initial-soc", "0.3", "--json")
    assert d["true_fe_s"] is not None and ecm["true_fe_s"] is not None
    assert abs(d["true_fe_s"] - ecm["true_fe_s"]) > 5.0
    assert d["default_predictor"] == "model" and _primary(d)


def test_stack_through_ros2_sees_the_same_pybamm_flight(simulated, env, node_test_domain):
    e = dict(env, ROS_DOMAIN_ID=str(node_test_domain))
    d = _cli(e, "stack", *SHORT, "--real-time-factor", "100", "--json")
    assert d["complete"] and d["messages"]["lost"] == 0
    assert d["true_fe_s"] == simulated["true_fe_s"]  # the same cached solve
    assert d["samples"] == simulated["samples"]
    # through the graph (float32 BatteryState) the estimates and predictions follow the offline run closely
    assert d["soc_rmse"]["ekf"] == pytest.approx(simulated["soc_rmse"]["ekf"], abs=0.005)
    live, off = _primary(d), _primary(simulated)
    assert live and off
    by_t = {round(p["t_s"]): p["fe_s"] for p in off}
    common = [(p["fe_s"], by_t[round(p["t_s"])]) for p in live if round(p["t_s"]) in by_t]
    assert len(common) >= len(off) - 1
    for a, b in common:
        assert a == pytest.approx(b, rel=0.02)


def test_evaluate_runs_the_default_estimator_on_the_pybamm_pack(env):
    d = _cli(env, "evaluate", "--truth", "pybamm", "--scenarios", "nominal", "--seeds", "1",
             "--pybamm-sets", "Ai2020", "--jobs", "1", "--json")
    assert d["default_predictor"] == "model"
    assert d["parameters"]["estimator"] == "ekf"  # replay's and simulate's default, not ekf_health
    assert d["parameters"]["truth"] == "pybamm"
    m = d["scenarios"]["nominal"]["model"]
    assert m["true_fe_s"] > 600.0
    assert m["max_abs_error_pct_after_midpoint"] < 10.0
