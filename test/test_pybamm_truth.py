"""--truth pybamm: a PyBaMM pack flown on the mission (uav_prognosis/truth/pybamm_truth.py)."""
import dataclasses
import time

import numpy as np
import pytest

pytest.importorskip("pybamm")

from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.truth import TruthSpec, estimator_config, fly  # noqa: E402
from uav_prognosis.truth import pybamm_truth as T  # noqa: E402


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("UAV_PROGNOSIS_CACHE", str(tmp_path))
    return tmp_path


def test_short_flight_is_physical_and_cached(cache):
    cfg = Config()
    # a pack taking off at 35 % SoC reaches the SVT within minutes: a short solve
    spec = TruthSpec("pybamm", pack=T.PybammPack("Ai2020", initial_soc=0.35))
    c0 = time.process_time()
    m = fly(cfg, spec, seed=1)
    assert time.process_time() - c0 < 30.0
    assert m.extra["pybamm"]["cache_hit"] is False
    assert m.extra["pybamm"]["parallel"] == 5  # 11 Ah / 2.28 Ah cells
    assert m.true_fe_s is not None and 60.0 < m.true_fe_s < m.t_s[-1]
    assert m.t_s[-1] == pytest.approx(m.true_fe_s + cfg.mission.extra_time_s, abs=0.02)
    # the truth: the open-circuit voltage falls monotonically, the terminal voltage falls over the flight,
    # the pack warms, the SoC falls from where it started, the SVT is the bulk OCV's level
    ocv = m.extra["ocv_cell_v"]
    assert np.all(np.diff(ocv) <= 1e-6)
    k_fe = int(np.searchsorted(m.t_s, m.true_fe_s))
    assert ocv[k_fe] <= cfg.prognosis.svt_v_per_cell < ocv[k_fe - 1]
    v_min = m.voltage_true_v.reshape(-1)[: len(m) // 6000 * 6000].reshape(-1, 6000).mean(axis=1)
    assert v_min[-1] < v_min[0] - 0.1
    assert m.soc_true[0] == pytest.approx(0.35) and m.soc_true[-1] < m.soc_true[0] - 0.1
    assert m.extra["temperature_c"][-1] > m.extra["temperature_c"][0] + 0.5
    # power mode: V * I is the propulsion model's demand (the current rises as the pack sags); the
    # pack is driven by a 10 Hz interpolant of it, so compare 1 s means
    from uav_prognosis.core.mission import power_demand
    d = power_demand(cfg, float(m.t_s[-1]))
    n1 = len(m) // 100 * 100
    p = (m.voltage_true_v * m.current_true_a)[:n1].reshape(-1, 100).mean(axis=1)
    q = d.power_w[:n1].reshape(-1, 100).mean(axis=1)
    assert np.max(np.abs(p - q)) < 0.01 * float(np.mean(q))
    i1 = m.current_true_a[:n1].reshape(-1, 100).mean(axis=1)
    assert np.mean(i1[-30:] / q[-30:]) > 1.03 * np.mean(i1[:30] / q[:30])
    # measured = truth + the core's sensor noise
    assert np.std(m.voltage_v - m.voltage_true_v) == pytest.approx(cfg.noise.voltage_std_v, rel=0.05)
    # a second flight is read from the cache, identical
    m2 = fly(cfg, spec, seed=1)
    assert m2.extra["pybamm"]["cache_hit"] is True
    for a, b in ((m.voltage_v, m2.voltage_v), (m.current_true_a, m2.current_true_a), (m.soc_true, m2.soc_true)):
        assert np.array_equal(a, b)
    assert m2.true_fe_s == m.true_fe_s
    # the estimator is configured from a characterisation of the new pack: close to the truth's capacity
    ec = estimator_config(cfg, spec)
    cap_truth = m.extra["pybamm"]["cell_capacity_ah"] * 5
    assert ec.battery.capacity_ah == pytest.approx(cap_truth, rel=0.1)
    assert ec.battery.cells == cfg.battery.cells
    # ... and its resistance's Arrhenius coefficient from two chamber pulse tests (10 and 40 degC)
    pack = spec.pack
    i_cell = T.mean_cell_current(cfg, pack)
    r_lo = T.pulse_resistance_ohm(dataclasses.replace(pack.nominal, ambient_c=10.0), 0.0, i_cell)
    r_hi = T.pulse_resistance_ohm(dataclasses.replace(pack.nominal, ambient_c=40.0), 0.0, i_cell)
    assert r_lo > r_hi > 0  # a cold cell is the more resistive one
    k = T.resistance_temperature_coeff_k(pack, i_cell)
    assert k == pytest.approx(np.log(r_lo / r_hi) / (1 / 283.15 - 1 / 313.15), rel=1e-9)
    assert ec.battery.r_temp_coeff_k == k
    # the offline run feeds the pack's temperature to the estimator (as replay feeds a log's)
    from uav_prognosis.core.experiment import run_experiment
    est = run_experiment(ec, mission=m, estimators=("ekf",)).runs["ekf"].estimator
    assert est.temperature_c == pytest.approx(m.extra["temperature_c"][-1], abs=0.06)


def test_aged_variant_through_degradation_parameters(cache):
    cfg = Config()
    new = T.PybammPack("Ai2020")
    aged = T.PybammPack("Ai2020", capacity_scale=0.85, resistance_scale=1.3)
    q_new, q_aged = T.cell_capacity_ah(new, 3.0), T.cell_capacity_ah(aged, 3.0)
    assert q_aged / q_new == pytest.approx(0.85, abs=0.01)
    i = 2.0 * T.cell_capacity_nominal_ah("Ai2020")
    c = T.contact_resistance_ohm(aged, i)
    assert c["contact_ohm"] > 0 and c["r_variant_ohm"] / c["r_new_ohm"] == pytest.approx(1.3, abs=0.01)
    assert T.parallel_count(cfg, aged) == 5


def test_bad_pack_is_refused():
    from uav_prognosis.core.params import ParameterError
    with pytest.raises(ParameterError, match="parameter set"):
        T.PybammPack("NoSuchCell")
    with pytest.raises(ParameterError, match="capacity scale"):
        T.PybammPack(capacity_scale=1.2)



def test_a_set_whose_flight_does_not_solve_is_refused_not_flown_as_a_collapse():
    """Chen2020 characterises but PyBaMM's power mode gives up about a minute into the flight: refused with
    the reason (it used to come back as a 70 s flight of a nearly full pack, true FE none, exit 0)."""
    from uav_prognosis.core.params import ParameterError
    with pytest.raises(ParameterError, match="Chen2020.*power-mode.*fly Ai2020 or Marquis2019"):
        fly(Config(), TruthSpec("pybamm", pack=T.PybammPack("Chen2020")), seed=0)
