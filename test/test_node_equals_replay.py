"""The two nodes' stages give replay's answers: WLS and model predictions, with their bounds, equal.

The node callbacks' exact code (``EstimatorLogic.messages`` -> serialized ``battery_estimate`` and
``battery_model_state`` -> ``PrognosisLogic.messages`` / ``on_model_state``) against
``run_offline`` on the same input: samples the messages carry exactly (float32 V and I, stamps on
a 100 ms grid) so "the same input" holds bit for bit.
"""
from __future__ import annotations

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.core.mission import Truth, simulate_mission  # noqa: E402
from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.core.pipeline import run_offline  # noqa: E402
from uav_prognosis.core.predictor_base import build_predictors  # noqa: E402
from uav_prognosis.nodes.base import ThrottledWarnings  # noqa: E402
from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisLogic, PrognosisSettings  # noqa: E402

T0_NS = 1_700_000_000 * conv.NS_PER_S


def _wire(msg, cls):
    return deserialize_message(serialize_message(msg), cls)


def _key(p):
    e = p.extra
    return (p.t_s, e["predictor"], p.accepted, p.fe_s, p.rmt_s, e.get("fe_lo_s"), e.get("fe_hi_s"), p.soc, p.r2,
            p.reason)


@pytest.mark.parametrize("kind,model_first", [("ekf", True), ("ekf_health", False), ("coulomb", True)])
def test_node_predictions_equal_replay(kind, model_first):
    cfg = Config().with_overrides({"estimator": {"kind": kind},
                                   "mission": {"sample_rate_hz": 10.0, "max_time_s": 900.0}})
    m = simulate_mission(cfg, Truth(soh=0.9, resistance_scale=1.2), seed=3)
    n = len(m.t_s)
    t = np.arange(n) / 10.0  # the stamps' grid, exactly
    v = m.voltage_v.astype(np.float32).astype(float)  # what BatteryState carries
    i = m.current_a.astype(np.float32).astype(float)
    labels = ["wls2", "wls1", "model"]  # the node: primary order, additional_orders (1), model.enabled
    off = run_offline(cfg, t, v, i, predictors=build_predictors(cfg, labels))

    warn = ThrottledWarnings(lambda s: None)
    est = EstimatorLogic(cfg, EstimatorSettings(), warn)
    settings = PrognosisSettings(model_enabled=True)
    pro = PrognosisLogic(cfg, settings, warn)
    for k in range(n):
        src = conv.sim_battery_state(T0_NS + k * 100_000_000, v[k], i[k], cfg.battery.cells, "pack",
                                     cfg.battery.capacity_ah)
        pubs = dict(est.messages(_wire(src, BatteryState), lambda: 0))
        a = _wire(pubs["battery_estimate"], BatteryState)
        b = _wire(pubs["battery_model_state"], Float64MultiArray)
        if model_first:
            pro.on_model_state(b, lambda: 0)
            pro.messages(a, lambda: 0)
        else:  # the other arrival order: the estimate waits for its model state
            pro.messages(a, lambda: 0)
            pro.on_model_state(b, lambda: 0)
    node = pro.engine.predictions
    assert len(off.predictions) >= 3 * 13 and len(node) == len(off.predictions)
    assert any(p.extra["predictor"] == "model" and p.accepted and p.extra.get("fe_lo_s") for p in node)
    assert [_key(p) for p in node] == [_key(p) for p in off.predictions]
    assert [(e.t_s, e.name) for e in pro.engine.events] == [(e.t_s, e.name) for e in off.events]


def test_without_the_model_state_the_node_falls_back_to_what_battery_estimate_carries():
    """A third-party estimator publishes battery_estimate only: the prognosis runs on it (and its
    bounds use the assumed SoC std), answering, if not exactly replay's."""
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 10.0, "max_time_s": 400.0}})
    m = simulate_mission(cfg, seed=1)
    warn = ThrottledWarnings(lambda s: None)
    est = EstimatorLogic(cfg, EstimatorSettings(), warn)
    pro = PrognosisLogic(cfg, PrognosisSettings(model_enabled=True), warn)
    for k in range(len(m.t_s)):
        src = conv.sim_battery_state(T0_NS + k * 100_000_000, m.voltage_v[k], m.current_a[k], 4, "pack", 11.0)
        pubs = dict(est.messages(src, lambda: 0))
        pro.messages(_wire(pubs["battery_estimate"], BatteryState), lambda: 0)
    assert not pro.model_state_seen
    accepted = [p for p in pro.engine.predictions if p.accepted]
    assert len(accepted) >= 6 and all(p.extra.get("fe_lo_s") is not None for p in accepted)
