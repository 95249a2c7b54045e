"""One validation for every entry point (issue 12, item 4).

The same bad value gets the same message from ``--config`` (config_from_dict / the CLI), a
CLI flag, a node's start-up parameters and a SetParameters call -- including the cross-field
checks (SVT between end of discharge and full charge, monotone OCV, sample rate); unknown
names are an error in a ``--config`` and in a ``--params-file``.
"""
from __future__ import annotations

import pytest
import yaml

from uav_prognosis.cli import main
from uav_prognosis.core.params import ParameterError, config_from_dict

FLAT_OCV = {"ocv_lambdas": [3.7, 0.0], "ocv_lambda_ln": 0.0}
FALLING_OCV = {"ocv_lambdas": [4.2, -1.0], "ocv_lambda_ln": 0.0}

#: (config overrides, text every entry point's message must contain)
CASES = [
    ({"battery": {"capacity_ah": 0.0}}, "battery.capacity_ah = 0.0 Ah is out of range: allowed (0, 1000]"),
    ({"estimator": {"initial_soc": 1.5}}, "estimator.initial_soc = 1.5 is out of range: allowed [0, 1]"),
    ({"prognosis": {"svt_v_per_cell": 4.5}}, "prognosis.svt_v_per_cell = 4.5 V is out of range: allowed (3, 4.2)"),
    ({"battery": {"v_eod_per_cell": 3.7}}, "prognosis.svt_v_per_cell = 3.65 V is out of range: allowed (3.7, 4.2)"),
    ({"battery": FLAT_OCV}, "battery.ocv_lambdas: the OCV is not strictly increasing"),
    ({"battery": FALLING_OCV}, "battery.ocv_lambdas: the OCV is not strictly increasing"),
]


def message(overrides) -> str:
    with pytest.raises(ParameterError) as e:
        config_from_dict(overrides)
    return str(e.value)


def flat(overrides) -> list[tuple[str, object]]:
    return [(f"{sec}.{k}", v) for sec, d in overrides.items() for k, v in d.items()]


@pytest.mark.parametrize("overrides, needle", CASES)
def test_config_file_and_cli_refuse_with_the_same_message(tmp_path, capsys, overrides, needle):
    msg = message(overrides)
    assert needle in msg
    f = tmp_path / "c.yaml"
    f.write_text(yaml.safe_dump(overrides))
    for cmd in (["simulate", "--config", str(f), "--json", "--no-figures"],
                ["record-sim", "--config", str(f), str(tmp_path / "bag")]):
        assert main(cmd) == 2
        err = capsys.readouterr().err
        assert err == f"error: {msg}\n", cmd
    assert not (tmp_path / "bag").exists()


def test_cli_flags_give_the_parameter_message(tmp_path, capsys):
    # a flag that sets a parameter is checked by the same validator, with the parameter's message
    assert main(["replay", str(tmp_path / "none.csv"), "--capacity-ah", "0"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: argument --capacity-ah: {message({'battery': {'capacity_ah': 0.0}})}")
    assert err.count("\n") == 1
    assert main(["demo", "--sample-rate-hz", "0.0001", "--out", str(tmp_path / "d")]) == 2
    err = capsys.readouterr().err
    assert err == f"error: {message({'mission': {'sample_rate_hz': 0.0001}})}\n"
    assert "mission.sample_rate_hz" in err and not (tmp_path / "d").exists()


def test_svt_of_4_5_v_in_config_exits_2(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text("prognosis:\n  svt_v_per_cell: 4.5\n")
    assert main(["simulate", "--config", str(f), "--json", "--out", str(tmp_path / "o")]) == 2
    assert "prognosis.svt_v_per_cell" in capsys.readouterr().err and not (tmp_path / "o").exists()


def test_sample_rate_too_low_is_refused_not_a_traceback(capsys):
    msg = message({"mission": {"sample_rate_hz": 0.0001}})
    assert "mission.sample_rate_hz = 0.0001 Hz is too low" in msg
    config_from_dict({"mission": {"sample_rate_hz": 1.0 / 60.0}})  # one sample per 60 s segment: allowed


def test_unknown_config_key_is_an_error(tmp_path, capsys):
    f = tmp_path / "c.yaml"
    f.write_text("battery:\n  capacty_ah: 5\n")
    assert main(["simulate", "--config", str(f)]) == 2
    assert capsys.readouterr().err.startswith("error: battery.capacty_ah: unknown key")


# --------------------------------------------------------------------------- the nodes
rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402

from uav_prognosis.nodes.base import run_node  # noqa: E402
from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisNode  # noqa: E402
from uav_prognosis.nodes.sim_propulsion import SimPropulsionNode  # noqa: E402


@pytest.mark.parametrize("overrides, needle", CASES)
def test_nodes_refuse_at_start_up_and_at_run_time_with_the_same_message(ros, overrides, needle):
    msg = message(overrides)
    params = [Parameter(n, value=v) for n, v in flat(overrides)]
    # the node that has these parameters (both have battery.*)
    cls = BatteryEstimatorNode if "estimator" in overrides else PrognosisNode
    with pytest.raises(ParameterError) as e:
        cls(context=ros.context, parameter_overrides=params, start_parameter_services=False)
    assert str(e.value) == msg
    node = ros.add(cls(context=ros.context, start_parameter_services=False))
    before = {p.name: node.get_parameter(p.name).value for p in params}
    r = node.set_parameters_atomically(params)
    assert not r.successful and r.reason == msg
    assert {p.name: node.get_parameter(p.name).value for p in params} == before
    assert node.logic.cfg == config_from_dict({})  # nothing applied


def test_sim_node_refuses_a_sample_rate_too_low(ros):
    with pytest.raises(ParameterError) as e:
        SimPropulsionNode(context=ros.context, start_parameter_services=False,
                          parameter_overrides=[Parameter("mission.sample_rate_hz", value=0.0001)])
    assert str(e.value) == message({"mission": {"sample_rate_hz": 0.0001}})


def test_node_only_parameters_use_the_same_validator(ros):
    node = ros.add(BatteryEstimatorNode(context=ros.context, start_parameter_services=False))
    r = node.set_parameters([Parameter("pack_swap_v_per_cell", value=float("nan"))])[0]
    assert not r.successful and r.reason == "pack_swap_v_per_cell = nan V is out of range: allowed [0.05, 5.0]"
    with pytest.raises(ParameterError, match=r"pack_swap_samples: expected an integer"):
        BatteryEstimatorNode(context=ros.context, parameter_overrides=[Parameter("pack_swap_samples", value="x")])


def test_an_integer_for_a_double_is_accepted_as_in_a_config_file(ros):
    node = ros.add(BatteryEstimatorNode(context=ros.context, start_parameter_services=False,
                                        parameter_overrides=[Parameter("battery.capacity_ah", value=10)]))
    assert node.logic.cfg.battery.capacity_ah == 10.0
    assert node.get_parameter("battery.capacity_ah").type_ == Parameter.Type.DOUBLE
    assert node.set_parameters([Parameter("battery.capacity_ah", value=12)])[0].successful
    assert node.logic.cfg.battery.capacity_ah == 12.0


def _params_file(tmp_path, body: dict) -> str:
    f = tmp_path / "p.yaml"
    f.write_text(yaml.safe_dump(body))
    return str(f)


@pytest.mark.parametrize("body, needle", [
    ({"battery_estimator": {"ros__parameters": {"battery": {"capacty_ah": 5.0}}}},
     "battery.capacty_ah: unknown parameter of battery_estimator"),
    ({"/**": {"ros__parameters": {"prognosis": {"svt_v_per_cel": 3.6}}}},
     "prognosis.svt_v_per_cel: unknown parameter of battery_estimator"),
    ({"battery_estimator": {"ros__parameters": {"battery": {"ocv_lambdas": [3.7, 0.0], "ocv_lambda_ln": 0.0}}}},
     "battery.ocv_lambdas: the OCV is not strictly increasing"),
    ({"battery_estimator": {"ros__parameters": {"estimator": {"kind": "ukf"}}}}, "estimator.kind = 'ukf'"),
])
def test_params_file_errors_exit_2_with_one_line(tmp_path, capsys, node_test_domain, monkeypatch, body, needle):
    monkeypatch.setenv("ROS_DOMAIN_ID", str(node_test_domain))
    rc = run_node(BatteryEstimatorNode, ["battery_estimator", "--ros-args", "--params-file",
                                         _params_file(tmp_path, body)])
    err = capsys.readouterr().err
    lines = [x for x in err.splitlines() if "error:" in x]
    assert rc == 2 and len(lines) == 1 and needle in lines[0], err


def test_malformed_or_missing_params_file_exits_2(tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("battery_estimator: [\n")
    flat_file = tmp_path / "flat.yaml"
    flat_file.write_text("a: 1\n")
    for f, needle in ((bad, "not valid YAML"), (tmp_path / "missing.yaml", "No such file"),
                      (flat_file, "expected a mapping")):
        rc = run_node(BatteryEstimatorNode, ["battery_estimator", "--ros-args", "--params-file", str(f)])
        err = capsys.readouterr().err
        assert rc == 2 and err.count("\n") == 1 and needle in err and "Traceback" not in err, err


@pytest.mark.parametrize("args, needle", [
    (["--queue-depth", "-1"], "argument --queue-depth: -1 is out of range: allowed [1, 100000]"),
    (["--topics", "bad topic!"], "'bad topic!' is not a ROS 2 topic name"),
    (["--rate", "nan"], "argument --rate: nan is out of range"),
])
def test_bag_player_refuses_bad_arguments_with_one_line(tmp_path, capsys, args, needle):
    from uav_prognosis.nodes import bag_player
    with pytest.raises(SystemExit) as e:
        bag_player.main(["bag_player", str(tmp_path), *args])
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.count("\n") == 1 and err.startswith("error: ") and needle in err, err
