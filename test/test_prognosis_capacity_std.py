"""``battery.capacity_rel_std`` has one owner in the graph: battery_estimator (issue 10).

The prognosis node's FE bounds take the capacity's std from the estimator's ``battery_model_state``, so
``ros2 param set /prognosis battery.capacity_rel_std X`` was accepted and changed nothing (and, with the
split-normal prior, the upper bound's ratio came from the prognosis node's own value while the std came from
the estimator's).  Now the prognosis node refuses it at run time with the reason and the command that acts,
and the model predictor's ratio is computed from the std the model state carries.
"""
from __future__ import annotations

import pytest

from uav_prognosis.core.ekf_adaptive import ResistanceEKF
from uav_prognosis.core.load import LoadTracker
from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import Config
from uav_prognosis.core.predictor_base import PredictContext, build_predictors


def test_the_model_bounds_follow_the_model_states_capacity_std_not_the_predictors_battery():
    cfg = Config()
    m = simulate_mission(cfg, Truth(soh=0.85, resistance_scale=1.3), seed=1)
    est, load = ResistanceEKF(cfg.battery, cfg.estimator, 1.0), LoadTracker()
    for t, v, i in zip(m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist()):
        if t > 480.0:
            break
        est.update(t, v, i)
        load.add(t, v, i)
    ctx = PredictContext(est.soc, est.model_state().cov[0, 0], est.model_state(), load, None)
    preds = []
    for rel_std in (cfg.battery.capacity_rel_std, 0.3, 0.03):  # the prognosis node's own, any value
        own = Config(battery=cfg.battery.replace(capacity_rel_std=rel_std))
        (p,) = build_predictors(own, ["model"])
        preds.append(p.predict(480.0, ctx))
    assert preds[0].accepted and preds[0].extra["fe_hi_s"] > preds[0].fe_s
    for p in preds[1:]:
        assert (p.fe_s, p.extra["fe_lo_s"], p.extra["fe_hi_s"]) == (
            preds[0].fe_s, preds[0].extra["fe_lo_s"], preds[0].extra["fe_hi_s"])


rclpy = pytest.importorskip("rclpy")


def _set(ros, probe, node: str, name: str, value: float):
    from rcl_interfaces.srv import GetParameters, SetParameters
    from rclpy.parameter import Parameter
    put = probe.create_client(SetParameters, f"{node}/set_parameters")
    get = probe.create_client(GetParameters, f"{node}/get_parameters")
    assert ros.spin_until(lambda: put.service_is_ready() and get.service_is_ready(), 30)
    fut = put.call_async(SetParameters.Request(parameters=[Parameter(name, value=value).to_parameter_msg()]))
    assert ros.spin_until(fut.done, 30)
    (res,) = fut.result().results
    fut = get.call_async(GetParameters.Request(names=[name]))
    assert ros.spin_until(fut.done, 30)
    return res, fut.result().values[0].double_value


@pytest.mark.parametrize("ns", ["", "uav1"])
def test_ros2_param_set_on_prognosis_is_refused_with_where_it_acts(ros, ns):
    from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode
    from uav_prognosis.nodes.prognosis import PrognosisNode
    prog = ros.add(PrognosisNode(context=ros.context, namespace=ns))
    est = ros.add(BatteryEstimatorNode(context=ros.context, namespace=ns))
    probe = ros.node("capacity_std_probe")
    base = f"/{ns}" if ns else ""
    res, value = _set(ros, probe, f"{base}/prognosis", "battery.capacity_rel_std", 0.3)
    assert not res.successful, "accepted, and it would change nothing in the graph"
    assert f"ros2 param set {base}/battery_estimator battery.capacity_rel_std" in res.reason, res.reason
    assert value == 0.12 and prog.logic.cfg.battery.capacity_rel_std == 0.12
    res, value = _set(ros, probe, f"{base}/battery_estimator", "battery.capacity_rel_std", 0.3)
    assert res.successful and value == 0.3
    assert est.logic.estimator.model_state().cov[2, 2] == pytest.approx(0.3 ** 2)  # the value that acts
    # the rest of prognosis's battery.* still changes at run time
    res, value = _set(ros, probe, f"{base}/prognosis", "battery.capacity_ah", 12.0)
    assert res.successful and value == 12.0
