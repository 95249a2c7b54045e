"""The EKF with the pack resistance learned in flight (core/ekf_adaptive.py) and the temperature factor."""
import math

import numpy as np
import pytest

from uav_prognosis.core.battery import resistance_factor
from uav_prognosis.core.ekf_adaptive import ResistanceEKF
from uav_prognosis.core.estimators import BatteryEKF, make_estimator
from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import BatteryParams, Config, EstimatorParams, MissionParams
from uav_prognosis.core.pipeline import run_offline

CFG = Config()


def _run(est, m):
    soc = np.array([e.soc if (e := est.update(t, v, i)) is not None else np.nan  # (None: a current spike held)
                    for t, v, i in zip(m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist())])
    assert np.isfinite(soc).mean() > 0.999
    return float(np.sqrt(np.nanmean((soc - m.soc_true) ** 2)))


@pytest.fixture(scope="module")
def missions():
    return {k: simulate_mission(CFG, Truth(resistance_scale=k), seed=3) for k in (1.0, 2.0)}


def test_default_ekf_adapts_and_keeps_the_simulated_accuracy(missions):
    e = make_estimator(CFG.battery, CFG.estimator, "ekf")
    assert isinstance(e, ResistanceEKF)
    assert not isinstance(make_estimator(CFG.battery, CFG.estimator.replace(adapt_resistance=False)), ResistanceEKF)
    assert _run(e, missions[1.0]) < 0.005  # the pack is the model: rho stays at 1 (plain EKF: 0.0003)
    assert e.rho == pytest.approx(1.0, abs=0.03)


def test_learns_a_doubled_resistance_where_the_plain_ekf_reads_sag_as_charge(missions):
    m = missions[2.0]
    plain = BatteryEKF(CFG.battery, CFG.estimator)
    adapt = ResistanceEKF(CFG.battery, CFG.estimator)
    e_plain, e_adapt = _run(plain, m), _run(adapt, m)
    assert adapt.rho == pytest.approx(2.0, rel=0.1)
    assert e_adapt < 0.03 and e_plain > 0.3  # measured: 0.013 vs 0.396 (seed 3; 0.019 before the fixed block cells)
    h = adapt.health_state()  # what the model predictor propagates
    assert h.rho == pytest.approx(adapt.rho) and h.kappa == 1.0 and h.r_int_ohm == pytest.approx(2 * 0.032, rel=0.1)


def test_resistance_factor_is_arrhenius():
    b = BatteryParams()
    assert resistance_factor(b, 25.0) == pytest.approx(1.0)
    assert resistance_factor(b, math.nan) == 1.0
    k = b.r_temp_coeff_k
    assert resistance_factor(b, 45.0) == pytest.approx(math.exp(k * (1 / 318.15 - 1 / 298.15)))
    assert resistance_factor(b, 0.0) > 1.5 > 1.0 > resistance_factor(b, 45.0) > 0.5
    assert resistance_factor(b, 500.0) == resistance_factor(b, 80.0)  # a bad reading is bounded
    assert resistance_factor(b.replace(r_temp_coeff_k=0.0), -10.0) == 1.0


def test_temperature_scales_the_model_resistance_in_the_pipeline():
    """A cold pack sags more: with the temperature the model expects the sag, without it the
    (non-adaptive) EKF reads the sag as charge gone."""
    cfg = Config(estimator=EstimatorParams(adapt_resistance=False))
    f = resistance_factor(cfg.battery, 0.0)
    m = simulate_mission(cfg, Truth(resistance_scale=f), seed=4)
    cold = np.full(len(m.t_s), 0.0)
    with_t = run_offline(cfg, m.t_s, m.voltage_v, m.current_a, temperature_c=cold, orders=(1,))
    without = run_offline(cfg, m.t_s, m.voltage_v, m.current_a, orders=(1,))
    e_with = np.sqrt(np.mean((with_t.soc - m.soc_true) ** 2))
    e_without = np.sqrt(np.mean((without.soc - m.soc_true) ** 2))
    assert e_with < 0.005 and e_without > 5 * e_with
    est = BatteryEKF(cfg.battery, cfg.estimator)
    est.set_temperature(0.0)
    assert est.r_int == pytest.approx(f * cfg.battery.r_int_ohm) and est.temp_factor == pytest.approx(f)
    with pytest.raises(ValueError, match="one value per sample"):
        run_offline(cfg, m.t_s, m.voltage_v, m.current_a, temperature_c=cold[:10])


def test_node_reads_battery_state_temperature():
    """ros_conversions reads BatteryState.temperature (or the cells' mean), the estimator node hands
    it to the estimator (its resistance factor follows the message)."""
    pytest.importorskip("rclpy")
    from sensor_msgs.msg import BatteryState

    from uav_prognosis import ros_conversions as conv
    from uav_prognosis.nodes.base import ThrottledWarnings
    from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings

    m = BatteryState(voltage=16.0, current=-10.0, present=True, temperature=float("nan"))
    assert math.isnan(conv.battery_state_to_sample(m).temperature_c)
    m.cell_temperature = [30.0, 32.0, float("nan")]
    assert conv.battery_state_to_sample(m).temperature_c == pytest.approx(31.0)
    m.temperature = 12.5
    assert conv.battery_state_to_sample(m).temperature_c == 12.5
    m.temperature, m.cell_temperature = 0.0, []  # drivers' "not measured"
    assert math.isnan(conv.battery_state_to_sample(m).temperature_c)

    quiet = ThrottledWarnings(lambda s: None)
    t0 = 1_700_000_000 * conv.NS_PER_S
    runs = {}
    for temp in (0.5, 25.0):
        logic = EstimatorLogic(CFG, EstimatorSettings(), quiet)
        for k in range(50):
            msg = conv.sim_battery_state(t0 + k * 100_000_000, 16.0 - 0.01 * k, 20.0 + (k % 7), 4, "b", 11.0)
            msg.temperature = temp
            logic.on_battery_state(msg, lambda: t0)
        runs[temp] = logic.estimator
    assert runs[0.5].temp_factor == pytest.approx(resistance_factor(CFG.battery, 0.5))
    assert runs[25.0].temp_factor == pytest.approx(1.0)


@pytest.mark.parametrize("kind", ["ekf", "ekf_health"])
def test_stamp_rounding_never_moves_a_sample_into_another_block(kind):
    """The block-mean estimators (adaptive-resistance EKF, ekf_health) on a 10 Hz stream: stamps moved
    by 1e-7 s at most (far below half a sample period; the nodes' integer-ns stamps move them by 1e-13 s)
    give the same SoC, not another block partition (that moved the SoC by 1e-3 and the FE by 2 %)."""
    cfg = Config().with_overrides({"estimator": {"kind": kind}, "mission": {"sample_rate_hz": 10.0,
                                                                          "max_time_s": 600.0}})
    m = simulate_mission(cfg, Truth(), seed=0)
    t_ns = np.array([round(t * 1e9) for t in m.t_s.tolist()])
    jitter = np.random.default_rng(1).uniform(-1e-7, 1e-7, len(m.t_s))
    socs = {}
    for name, t in (("float", m.t_s), ("ns", (t_ns - t_ns[0]) / 1e9), ("jitter", m.t_s + jitter)):
        est = make_estimator(cfg.battery, cfg.estimator)
        socs[name] = np.array([est.update(a, v, i).soc for a, v, i in zip(t.tolist(), m.voltage_v.tolist(),
                                                                          m.current_a.tolist())])
    for name in ("ns", "jitter"):
        assert np.max(np.abs(socs[name] - socs["float"])) < 1e-6, name


@pytest.mark.parametrize("rate_hz", [1.0, 10.0])
def test_a_takeoff_sag_while_rho_is_unknown_teaches_rho_not_the_soc(rate_hz):
    """A pack with twice the configured resistance and its initial SoC known (std 0.05, as replay's resting
    voltage): while rho is still unknown the SoC learns as if the voltage were uncertain by rho's std x
    (R_int + R_d) I (estimator.adapt_unknown_r_sigmas), so the take-off's sag goes into rho, not the SoC.
    Measured (seed 3, 300 s): worst SoC error in the first minute 0.005 (1 Hz) / 0.006 (10 Hz) with it,
    0.026 / 0.015 without (0: off)."""
    cfg = Config(mission=MissionParams(sample_rate_hz=rate_hz, max_time_s=300.0))
    m = simulate_mission(cfg, Truth(resistance_scale=2.0), seed=3)
    first = m.t_s < 60.0
    worst = {}
    for k in (0.0, 1.0):
        est = ResistanceEKF(cfg.battery, cfg.estimator.replace(initial_soc_std=0.05, adapt_unknown_r_sigmas=k),
                            initial_soc=float(m.soc_true[0]))
        soc = np.array([e.soc if (e := est.update(t, v, i)) is not None else np.nan
                        for t, v, i in zip(m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist())])
        worst[k] = float(np.nanmax(np.abs(soc - m.soc_true)[first]))
        assert est.rho == pytest.approx(2.0, rel=0.05)
    assert worst[1.0] < 0.01 < worst[0.0], worst
    # an initial SoC nobody measured (the default std 0.3) is found from the voltage first: the term is off
    assert ResistanceEKF(cfg.battery, cfg.estimator)._unknown_r_k == 0.0


def test_the_ground_idle_a_measured_soc_was_read_off_does_not_correct_it_again():
    """An initial SoC read off the first voltage (std 0.05, as replay's) is not corrected again by the first
    sample and the idle readings before the first load (they share that reading's error): one idle reading
    more or less leaves the SoC at take-off as it is (each idle reading was its own correction before: 0.004
    of SoC per reading one 0.04 V quantisation step off, the FE at 1 Hz a minute later 1.5 %). An initial SoC
    nobody measured (std 0.3) is found from the same readings."""
    cfg = Config()
    b = cfg.battery
    soc0 = 0.5
    from uav_prognosis.core.battery import OCV
    v_idle = OCV(b).voltage(soc0) - b.r_int_ohm * 0.7 + 0.04  # one quantisation step above the SoC's reading
    idle = [(float(k), v_idle, 0.7) for k in range(4)]
    takeoff = [(4.0 + k, OCV(b).voltage(soc0) - (b.r_int_ohm + b.r_d_ohm) * 20.0, 20.0) for k in range(3)]

    def run(std, rows):
        est = ResistanceEKF(b, cfg.estimator.replace(initial_soc_std=std), initial_soc=soc0)
        for t, v, i in rows:
            e = est.update(t, v, i)
        return est, e
    measured, e = run(0.05, idle + takeoff[:1])
    assert e.soc == pytest.approx(soc0 - 0.7 * 4.0 / (3600.0 * b.capacity_total_ah), abs=1e-9)  # charge only
    assert measured.p00 >= 0.05 ** 2  # not reduced (only the process noise added)
    a, _ = run(0.05, idle + takeoff)
    c, _ = run(0.05, idle[:2] + idle[3:] + takeoff)
    assert abs(a.soc - c.soc) < 5e-4, (a.soc, c.soc)  # measured 2e-4 (1.3e-3 before: the idle moved it 0.013)
    assert not a._idle and a.rho != 1.0  # the load ended the idle; rho learnt from the take-off
    unmeasured, e = run(0.3, idle + takeoff[:1])
    assert e.soc > soc0 + 0.005  # the readings teach an SoC nobody measured
