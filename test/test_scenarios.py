"""Evaluation scenarios (uav_prognosis/truth/scenarios.py): real sensors applied, the high-resistance pack."""
import numpy as np
import pytest

from uav_prognosis.core.params import Config
from uav_prognosis.core.pipeline import OnlinePipeline
from uav_prognosis.core.prognosis import EV_EOD, EV_SVT
from uav_prognosis.truth.scenarios import ECM_SCENARIOS, PYBAMM_SCENARIOS, scenario_flight


@pytest.fixture(scope="module")
def cfg():
    # a shorter flight (half the capacity) keeps the module fast; the sensors do not depend on it
    return Config().with_overrides({"battery": {"capacity_ah": 4.0}})


@pytest.fixture(scope="module")
def clean(cfg):
    return scenario_flight("nominal", cfg, seed=2)


def test_offset_and_gain_reach_the_estimator(cfg, clean):
    m = clean.mission
    for name, off, gain in (("current_offset", 0.3, 1.0), ("current_offset_neg", -0.3, 1.0),
                            ("current_gain", 0.0, 1.03), ("current_gain_neg", 0.0, 0.97)):
        sf = scenario_flight(name, cfg, seed=2)
        assert np.array_equal(sf.t_s, m.t_s) and np.array_equal(sf.voltage_v, m.voltage_v)
        np.testing.assert_allclose(sf.current_a, gain * m.current_a + off, atol=1e-12)


def test_held_fields_quantised_and_1hz(cfg, clean):
    m = clean.mission
    held = scenario_flight("held_fields", cfg, seed=2)
    assert np.allclose(np.diff(held.t_s), 0.1)
    refresh = np.flatnonzero(np.diff(held.voltage_v) != 0)
    assert 0.7 <= len(refresh) / (held.t_s[-1] - held.t_s[0]) <= 1.0  # refreshed at 0.7-1 Hz
    assert np.mean(np.diff(held.voltage_v) == 0) > 0.85  # most 10 Hz rows repeat the last record
    q = scenario_flight("quantised", cfg, seed=2)
    assert np.allclose(q.voltage_v / 0.01, np.round(q.voltage_v / 0.01), atol=1e-6)
    assert np.max(np.abs(q.voltage_v - m.voltage_v)) <= 0.005 + 1e-9
    tel = scenario_flight("telemetry_1hz", cfg, seed=2)
    assert np.allclose(np.diff(tel.t_s), 1.0)
    assert np.allclose(tel.voltage_v / 0.01, np.round(tel.voltage_v / 0.01), atol=1e-6)
    real = scenario_flight("real_sensors", cfg, seed=2)
    assert np.allclose(np.diff(real.t_s), 0.1)
    assert np.allclose(real.voltage_v / 0.01, np.round(real.voltage_v / 0.01), atol=1e-6)
    k = np.searchsorted(m.t_s, real.t_s[-1])
    # the calibration errors are in: mean measured current 3 % + 0.3 A above the truth's
    assert np.mean(real.current_a) == pytest.approx(1.03 * np.mean(m.current_a[:k]) + 0.3, rel=0.01)


def test_scenario_names():
    assert set(PYBAMM_SCENARIOS) - set(ECM_SCENARIOS) == {"cold", "hot", "cold_soak"}
    with pytest.raises(ValueError, match="cold"):
        scenario_flight("cold", Config(), 0)  # pybamm only


def test_high_resistance_pack_sags_hard_while_half_full():
    sf = scenario_flight("high_resistance", Config(), seed=0)
    m = sf.mission
    c_rate = np.mean(m.current_true_a) / sf.cfg.battery.capacity_ah
    assert 4.5 <= c_rate <= 6.0
    half = np.abs(m.soc_true - 0.5) < 0.02
    assert np.max(m.voltage_true_v[half]) / sf.cfg.battery.cells < 3.15  # ~3.0 V/cell at half charge
    assert m.truth.resistance_scale == 3.0 and m.true_fe_s is not None


def _early_events(kind):
    sf = scenario_flight("high_resistance", Config(), seed=0)
    pipe = OnlinePipeline(sf.cfg, kind)
    for t, v, i in zip(sf.t_s.tolist(), sf.voltage_v.tolist(), sf.current_a.tolist()):
        pipe.step(t, v, i)
    m = sf.mission
    return [(e.name, float(m.soc_true[min(len(m) - 1, int(np.searchsorted(m.t_s, e.t_s)))]))
            for e in pipe.engine.events if e.name in (EV_SVT, EV_EOD)]


@pytest.mark.parametrize("kind", [
    "ekf",  # learns the resistance (estimator.adapt_resistance): no early event
    "ekf_health",  # the SoC may come back up in the no-rise warm-up after a first sample read under load
])
def test_high_resistance_no_threshold_event_while_charged(kind):
    early = [(n, s) for n, s in _early_events(kind) if s > 0.25]
    assert early == []
