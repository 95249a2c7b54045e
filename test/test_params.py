"""Parameter validation refuses nonsense with a message naming the parameter and range."""
import pytest

from uav_prognosis.core.params import (
    BatteryParams,
    Config,
    EstimatorParams,
    MissionParams,
    ParameterError,
    PrognosisParams,
    config_from_dict,
    load_config,
)


@pytest.mark.parametrize("kw, name", [
    ({"capacity_ah": 0.0}, "battery.capacity_ah"),
    ({"capacity_ah": -3.0}, "battery.capacity_ah"),
    ({"soh": 0.0}, "battery.soh"),
    ({"soh": 1.2}, "battery.soh"),
    ({"r_int_ohm": -0.01}, "battery.r_int_ohm"),
    ({"r_d_ohm": -1.0}, "battery.r_d_ohm"),
    ({"c_d_f": 0.0}, "battery.c_d_f"),
    ({"cells": 0}, "battery.cells"),
    ({"cells": 2.5}, "battery.cells"),
    ({"capacity_ah": float("nan")}, "battery.capacity_ah"),
    ({"capacity_ah": "ten"}, "battery.capacity_ah"),
    ({"ocv_lambdas": [1.0]}, "battery.ocv_lambdas"),
    ({"v_eod_per_cell": 4.3, "v_full_per_cell": 4.2}, "battery.v_eod_per_cell"),
])
def test_battery_nonsense_refused(kw, name):
    with pytest.raises(ParameterError, match=name.replace(".", r"\.")):
        BatteryParams(**kw)


def test_message_gives_allowed_range():
    with pytest.raises(ParameterError) as e:
        BatteryParams(soh=1.5)
    assert "(0, 1]" in str(e.value)


def test_other_sections_validate():
    with pytest.raises(ParameterError, match="estimator.kind"):
        EstimatorParams(kind="ukf")
    with pytest.raises(ParameterError, match="prognosis.polynomial_order"):
        PrognosisParams(polynomial_order=0)
    with pytest.raises(ParameterError, match="prognosis.update_period_s"):
        PrognosisParams(update_period_s=0.0)
    with pytest.raises(ParameterError, match="mission.speed_profile_mps"):
        MissionParams(speed_profile_mps=[])


def test_config_unknown_key_and_section(tmp_path):
    with pytest.raises(ParameterError, match="battery.capacity: unknown key"):
        config_from_dict({"battery": {"capacity": 5}})
    with pytest.raises(ParameterError, match="batery: unknown section"):
        config_from_dict({"batery": {}})
    f = tmp_path / "c.yaml"
    f.write_text("battery:\n  capacity_ah: 5.0\nprognosis:\n  polynomial_order: 1\n")
    c = load_config(f)
    assert c.battery.capacity_ah == 5.0 and c.prognosis.polynomial_order == 1
    assert c.battery.cells == Config().battery.cells  # untouched keys keep defaults
    f.write_text("battery: [1, 2\n")
    with pytest.raises(ParameterError, match="not valid YAML"):
        load_config(f)
    with pytest.raises(ParameterError, match="config file"):
        load_config(tmp_path / "missing.yaml")


def test_shipped_example_config_loads():
    import pathlib
    root = pathlib.Path(__file__).resolve().parents[1]
    c = load_config(root / "config" / "uav_prognosis.yaml")
    assert c.to_dict() == Config().to_dict(), "the documented example must state the defaults"


HEALTH_FIELDS = {  # EstimatorParams field -> HealthEKF attribute that must follow it
    "health_q_vd": "_qv_slow", "health_q_r_scale": "_qr_slow", "health_q_capacity": "_qk",
    "health_initial_capacity_std": "p33", "health_rest_c": "_i_rest",
}


@pytest.mark.parametrize("name, attr", sorted(HEALTH_FIELDS.items()))
def test_health_tuning_is_a_real_validated_field(name, attr):
    """Each health-filter value is a validated EstimatorParams field the filter actually reads,
    and it is documented in config/uav_prognosis.yaml and the battery_estimator descriptors."""
    import dataclasses
    import pathlib

    from uav_prognosis.core.health import HealthEKF
    from uav_prognosis.nodes.specs import NODES
    assert name in {f.name for f in dataclasses.fields(EstimatorParams)}
    with pytest.raises(ParameterError, match=f"estimator.{name}"):
        EstimatorParams(**{name: -1.0})
    with pytest.raises(ParameterError, match=f"estimator.{name}"):
        EstimatorParams(**{name: float("nan")})
    base = EstimatorParams(kind="ekf_health")
    changed = base.replace(**{name: getattr(base, name) * 0.5})
    from operator import attrgetter
    a = attrgetter(attr)(HealthEKF(BatteryParams(), base))
    b = attrgetter(attr)(HealthEKF(BatteryParams(), changed))
    assert a != b, f"HealthEKF ignores estimator.{name}"
    root = pathlib.Path(__file__).resolve().parents[1]
    assert f"\n  {name}: " in (root / "config" / "uav_prognosis.yaml").read_text()
    assert f"estimator.{name}" in {s.name for s in NODES["battery_estimator"].specs()}
    assert f"\n      {name}: " in (root / "config" / "battery_estimator.yaml").read_text()


def test_generated_parameter_files_are_in_sync():
    """config/*.yaml are generated from the metadata (uav_prognosis.param_files); no rclpy needed."""
    from uav_prognosis import param_files
    assert param_files.stale() == [], f"run {param_files.REGENERATE}"
    assert param_files.main(["--check"]) == 0
