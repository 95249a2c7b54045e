"""Property: no BatteryState sequence makes the estimator + prognosis raise or publish nonsense.

10,000 random sequences (NaN/inf fields, zero and negative voltages, both current signs,
present = false, unset, shuffled, duplicated and backwards stamps, gaps) go through the
exact path of the two node callbacks -- ``EstimatorLogic.messages`` (conversion + core
estimator) feeding ``PrognosisLogic.messages`` (conversion + core prognosis) -- and every
message the nodes would publish is checked: nothing NaN or infinite, SoC in [0, 1], an FE
never before the time it was predicted, valid JSON.  (No DDS here: the transport is
covered by test_nodes.py; this is about what goes into it.)
"""
from __future__ import annotations

import json
import math

import pytest

pytest.importorskip("rclpy")
from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st
from sensor_msgs.msg import BatteryState  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.nodes.base import ThrottledWarnings  # noqa: E402
from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisLogic, PrognosisSettings  # noqa: E402

EXAMPLES = 10_000
T0_NS = 1_700_000_000 * conv.NS_PER_S
# predictions every 5 s from the start, so short sequences exercise the fit, the R^2 gate and FE
CFG = Config().with_overrides({"prognosis": {"initial_delay_s": 0.0, "update_period_s": 5.0}})

SPECIAL = [math.nan, math.inf, -math.inf, 0.0, -0.0, -12.0, 1e-9, 1e9]
S = conv.NS_PER_S


def _voltage(r):
    u = r.random()
    return r.uniform(10.0, 17.5) if u < 0.6 else r.uniform(-20.0, 60.0) if u < 0.8 else r.choice(SPECIAL)


def _current(r):
    return r.uniform(-80.0, 80.0) if r.random() < 0.8 else r.choice(SPECIAL)  # both signs


def _step(r):
    u = r.random()
    if u < 0.6:
        return r.randint(1, 2 * S)  # 0.5-100 Hz and irregular
    if u < 0.7:
        return r.randint(2 * S, 600 * S)  # a gap
    if u < 0.8:
        return 0  # duplicate stamp
    if u < 0.9:
        return -r.randint(1, S // 2)  # out of order
    return -r.randint(2 * S, 3600 * S)  # a jump back (a bag restarted)


@st.composite
def sequences(draw):
    """Hypothesis draws the shape (length, seed, shuffled); a seeded RNG fills in the values.

    Drawing each float through hypothesis costs ~1 ms per sequence, ten times the
    system under test; this way 10,000 sequences take seconds and a failure still
    reproduces from the drawn seed.
    """
    import random
    n = draw(st.integers(1, 16))
    r = random.Random(draw(st.integers(0, 2**32 - 1)))
    t = T0_NS + r.randint(0, 10**6) * S
    msgs = []
    for _ in range(n):
        t = max(t + _step(r), S)
        m = BatteryState()
        if r.random() > 0.05:  # 1 in 20: stamp not set
            m.header.stamp = conv.ns_to_stamp(t)
        m.voltage, m.current, m.present = _voltage(r), _current(r), r.random() > 0.1
        m.cell_voltage = [r.choice([m.voltage / 4, math.nan, math.inf])] * 4
        m.temperature = r.choice([25.0, math.nan, -math.inf])
        msgs.append(m)
    if draw(st.booleans()):
        r.shuffle(msgs)
    return msgs


def _finite(x) -> bool:
    return isinstance(x, float) and math.isfinite(x)


def check_estimate(m: BatteryState, now: int, stamps_in: set) -> None:
    assert 0.0 <= m.percentage <= 1.0
    for x in (m.percentage, m.charge, m.capacity, m.design_capacity, m.voltage, m.current):
        assert _finite(x)
    assert m.voltage > 0 and m.capacity > 0
    assert conv.stamp_to_ns(m.header.stamp) in stamps_in | {now}
    for x in (*m.cell_voltage, *m.cell_temperature, m.temperature):  # passed through: finite or "unmeasured"
        assert math.isfinite(x) or math.isnan(x)


def check_prognosis(topic: str, m) -> None:
    if topic in ("flight_endurance", "remaining_mission_time"):
        assert _finite(m.data) and m.data >= 0.0
    elif topic == "~/prediction":
        p = json.loads(m.data)  # prediction_json refuses NaN (allow_nan=False)
        if p["fe_s"] is not None:
            assert p["accepted"] and p["fe_s"] >= p["t_s"] and p["rmt_s"] == pytest.approx(p["fe_s"] - p["t_s"])
            assert p["t_s"] >= 0.0
        assert p["soc"] is None or 0.0 <= p["soc"] <= 1.0
    elif topic == "~/flight_endurance_bounds":
        lo, fe, hi = m.data
        assert all(_finite(x) for x in (lo, fe, hi)) and 0.0 <= lo <= fe <= hi
    elif topic == "prognosis_event":
        assert json.loads(m.data)["name"]
    elif topic == "/diagnostics":
        for kv in m.status[0].values:
            if kv.value not in ("", "True", "False"):
                assert math.isfinite(float(kv.value)), kv
    else:
        raise AssertionError(f"unexpected topic {topic}")


def silent() -> ThrottledWarnings:
    return ThrottledWarnings(lambda s: None)


@settings(max_examples=EXAMPLES, deadline=None, database=None,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
@given(msgs=sequences(), kind=st.sampled_from(["ekf", "coulomb", "ekf_health"]))
def test_random_battery_state_sequences(msgs, kind):
    cfg = CFG.with_overrides({"estimator": {"kind": kind}})
    est = EstimatorLogic(cfg, EstimatorSettings(), silent())
    pro = PrognosisLogic(cfg, PrognosisSettings(), silent())
    now = T0_NS + 10**15  # the node clock for unset stamps
    stamps_in = {conv.stamp_to_ns(m.header.stamp) for m in msgs}
    for m in msgs:
        for topic, out in est.messages(m, lambda: now):
            if topic == "battery_estimate":
                check_estimate(out, now, stamps_in)
                for ptopic, pout in pro.messages(out, lambda: now):
                    check_prognosis(ptopic, pout)
            elif topic == "battery_model_state":  # the estimator's model state: never NaN, paired by stamp
                assert len(out.data) == len(conv.MODEL_STATE_FIELDS) and all(math.isfinite(x) for x in out.data)
                for ptopic, pout in pro.on_model_state(out, lambda: now):
                    check_prognosis(ptopic, pout)
            elif topic == "~/health":  # ekf_health: capacity and resistance found in flight
                h = json.loads(out.data)
                assert all(_finite(float(v)) for v in h.values()) and h["capacity_ah"] > 0 and h["r_int_ohm"] >= 0
            else:
                assert _finite(out.data)
        assert 0.0 <= est.soc <= 1.0
    assert est.received == len(msgs) and est.published <= len(msgs)
