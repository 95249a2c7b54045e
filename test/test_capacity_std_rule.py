"""``battery.capacity_rel_std`` follows the capacity it was given with (``core/params.capacity_layer``).

``fit`` writes a measured capacity with 0.03; a capacity typed in by hand later (``replay --config fit.yaml
--capacity-ah X``, ``-p battery.capacity_ah:=X`` after the fit's params file, ``ros2 param set ...
battery.capacity_ah X``) is only a label again: 0.12, unless the same layer states capacity_rel_std.
"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest
import yaml

from uav_prognosis.cli import main
from uav_prognosis.core.params import CAPACITY_REL_STD_LABEL, capacity_layer, config_from_dict

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
FLIGHT = os.path.join(ROOT, "..", "shared", "data", "flights", "dji_mini2", "flight.csv")
FIT = {"battery": {"capacity_ah": 2.0, "capacity_rel_std": 0.03}}  # as `fit` writes a measured capacity


def test_a_later_layer_with_a_new_capacity_and_no_std_gets_the_label_default():
    fit = config_from_dict(FIT)
    assert fit.battery.capacity_rel_std == 0.03
    assert fit.with_overrides({"battery": {"capacity_ah": 2.5}}).battery.capacity_rel_std == CAPACITY_REL_STD_LABEL
    assert fit.with_overrides({"battery": {"capacity_ah": 2.5, "capacity_rel_std": 0.05}}).battery.capacity_rel_std == 0.05
    assert fit.with_overrides({"battery": {"capacity_ah": 2.0}}).battery.capacity_rel_std == 0.03  # the same capacity
    assert fit.with_overrides({"battery": {"cells": 3}}).battery.capacity_rel_std == 0.03
    assert config_from_dict({"battery": {"capacity_rel_std": 0.05}}).battery.capacity_rel_std == 0.05
    assert fit.with_overrides({"battery": {"soh": 0.8}}).battery.capacity_rel_std == CAPACITY_REL_STD_LABEL  # C_T too
    assert capacity_layer({"capacity_ah": 3.0}, {"capacity_ah": 2.0, "soh": 1.0,
                                                 "capacity_rel_std": CAPACITY_REL_STD_LABEL}) == {}


def _replay(tmp_path, capsys, *extra) -> tuple[dict, str]:
    cfg = tmp_path / "fit.yaml"
    cfg.write_text(yaml.safe_dump(FIT))
    capsys.readouterr()
    assert main(["replay", FLIGHT, "--cells", "2", "--config", str(cfg), "--json", *extra]) == 0
    out, err = capsys.readouterr()
    s = json.loads(out)
    model = [p["capacity_rel_std"] for p in s["predictions"] if p["method"] == "model"]
    assert model and all(abs(x - s["parameters"]["battery"]["capacity_rel_std"]) < 1e-9 for x in model)
    return s, err


@pytest.mark.skipif(not os.path.exists(FLIGHT), reason="shared flight data not present")
def test_replay_capacity_ah_over_a_fit_config_is_a_label_again(tmp_path, capsys):
    s, _ = _replay(tmp_path, capsys)
    assert s["parameters"]["battery"]["capacity_rel_std"] == 0.03  # the fit's own capacity: its std
    s, err = _replay(tmp_path, capsys, "--capacity-ah", "2.25")
    assert s["parameters"]["battery"]["capacity_ah"] == 2.25
    assert s["parameters"]["battery"]["capacity_rel_std"] == CAPACITY_REL_STD_LABEL
    assert "capacity_rel_std 0.12" in err and "--capacity-rel-std" in err
    s, _ = _replay(tmp_path, capsys, "--capacity-ah", "2.25", "--capacity-rel-std", "0.05")
    assert s["parameters"]["battery"]["capacity_rel_std"] == 0.05


# --------------------------------------------------------------------------- the nodes, through the graph
def _parameter_clients(ros, probe, node_name: str):
    """GetParameters/SetParameters of ``node_name`` over DDS, as ``ros2 param get/set`` call them."""
    from rcl_interfaces.srv import GetParameters, SetParameters
    get = probe.create_client(GetParameters, f"/{node_name}/get_parameters")
    put = probe.create_client(SetParameters, f"/{node_name}/set_parameters")
    assert ros.spin_until(lambda: get.service_is_ready() and put.service_is_ready(), 30)

    def call(client, req):
        fut = client.call_async(req)
        assert ros.spin_until(fut.done, 30)
        return fut.result()

    def values(*names):
        return [v.double_value for v in call(get, GetParameters.Request(names=list(names))).values]

    def set_(**kv):
        from rclpy.parameter import Parameter
        req = SetParameters.Request(parameters=[Parameter(k.replace("__", "."), value=v).to_parameter_msg()
                                                for k, v in kv.items()])
        return call(put, req).results
    return values, set_


def test_ros2_param_set_of_the_capacity_alone_gives_the_label_default(ros):
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter

    from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode
    node = ros.add(BatteryEstimatorNode(context=ros.context, parameter_overrides=[
        Parameter("battery.capacity_ah", value=2.0), Parameter("battery.capacity_rel_std", value=0.03)]))
    values, set_ = _parameter_clients(ros, ros.node("capacity_std_probe"), "battery_estimator")
    assert values("battery.capacity_ah", "battery.capacity_rel_std") == [2.0, 0.03]
    assert all(r.successful for r in set_(battery__capacity_ah=2.5))
    assert values("battery.capacity_ah", "battery.capacity_rel_std") == [2.5, CAPACITY_REL_STD_LABEL]
    assert node.logic.cfg.battery.capacity_rel_std == CAPACITY_REL_STD_LABEL  # what the estimator uses
    assert all(r.successful for r in set_(battery__capacity_ah=2.0, battery__capacity_rel_std=0.03))
    assert values("battery.capacity_ah", "battery.capacity_rel_std") == [2.0, 0.03]
    assert node.logic.cfg.battery.capacity_rel_std == 0.03
    assert all(r.successful for r in set_(battery__soh=0.9))  # the usable capacity C_T = capacity_ah * soh
    assert values("battery.soh", "battery.capacity_rel_std") == [0.9, CAPACITY_REL_STD_LABEL]


def test_minus_p_capacity_after_a_fit_params_file_gives_the_label_default(ros, tmp_path):
    pytest.importorskip("rclpy")
    f = tmp_path / "fit.yaml"
    f.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"battery": FIT["battery"]}}}))
    env = dict(os.environ, ROS_DOMAIN_ID=str(ros.domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST",
               PYTHONPATH=os.pathsep.join(filter(None, [ROOT, os.environ.get("PYTHONPATH", "")])))
    runs = {"fit file alone": ([], [2.0, 0.03]),
            "-p capacity after it": (["-p", "battery.capacity_ah:=2.5"], [2.5, CAPACITY_REL_STD_LABEL]),
            "-p capacity and std after it": (["-p", "battery.capacity_ah:=2.5", "-p", "battery.capacity_rel_std:=0.05"],
                                             [2.5, 0.05]),
            "-p capacity before it": (["-p", "battery.capacity_ah:=2.5", "--params-file", str(f)], [2.0, 0.03])}
    probe = ros.node("capacity_std_probe")
    for k, (args, want) in enumerate(runs.values()):
        name = f"estimator_{k}"
        p = subprocess.Popen([sys.executable, "-m", "uav_prognosis.nodes.battery_estimator", "--ros-args",
                              "-r", f"__node:={name}", "--params-file", str(f), *args], env=env,
                             stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        try:
            values, _ = _parameter_clients(ros, probe, name)
            got = values("battery.capacity_ah", "battery.capacity_rel_std")
        finally:
            p.terminate()
            out, _ = p.communicate(timeout=30)
        assert got == want, (args, out[-2000:])


def test_an_executables_command_line_does_not_reach_a_node_made_later_in_the_process(ros, tmp_path):
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter

    from uav_prognosis.nodes.base import run_node
    from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode
    f = tmp_path / "fit.yaml"
    f.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"battery": FIT["battery"]}}}))
    # an in-process run (as the tests do) that stops at start-up: a bad -p value
    assert run_node(BatteryEstimatorNode, ["battery_estimator", "--ros-args", "--params-file", str(f),
                                           "-p", "battery.capacity_ah:=2.5", "-p", "battery.cells:=0"]) == 2
    node = ros.add(BatteryEstimatorNode(context=ros.context, start_parameter_services=False, parameter_overrides=[
        Parameter("battery.capacity_ah", value=2.0), Parameter("battery.capacity_rel_std", value=0.03)]))
    assert node.get_parameter("battery.capacity_rel_std").value == 0.03


@pytest.mark.skipif(not os.path.exists(FLIGHT), reason="shared flight data not present")
def test_replay_says_ekf_health_does_not_use_a_given_capacity_rel_std(tmp_path, capsys):
    cfg = tmp_path / "health.yaml"
    cfg.write_text(yaml.safe_dump({"estimator": {"kind": "ekf_health"}}))
    for extra in (["--config", str(cfg)], ["--health-out", str(tmp_path / "h.json")]):
        capsys.readouterr()
        assert main(["replay", FLIGHT, "--cells", "2", "--capacity-ah", "2.25", "--capacity-rel-std", "0.05",
                     "--json", *extra]) == 0
        err = capsys.readouterr().err
        assert "ekf_health learns it, from its own prior estimator.health_initial_capacity_std 0.1" in err, err
    assert main(["replay", FLIGHT, "--cells", "2", "--capacity-ah", "2.25", "--capacity-rel-std", "0.05", "--json"]) == 0
    assert "ekf_health learns it" not in capsys.readouterr().err  # the default ekf uses it
