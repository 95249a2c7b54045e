"""ekf_health (core/health.py): its algebra against numpy, and recognising an aged pack in flight."""
import math

import numpy as np
import pytest

from uav_prognosis.core.estimators import make_estimator
from uav_prognosis.core.health import HealthEKF, health_of
from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import Config, EstimatorParams, ParameterError

CFG = Config()


def _P(e):
    return np.array([[e.p00, e.p01, e.p02, e.p03], [e.p01, e.p11, e.p12, e.p13],
                     [e.p02, e.p12, e.p22, e.p23], [e.p03, e.p13, e.p23, e.p33]])


def _set_P(e, M):
    e.p00, e.p01, e.p02, e.p03 = M[0]
    e.p11, e.p12, e.p13 = M[1, 1:]
    e.p22, e.p23 = M[2, 2:]
    e.p33 = M[3, 3]


def _f(e, x, dt, i):
    """The process model of the module docstring, written independently on a state vector."""
    s, vd, rho, kap = x
    a = math.exp(-dt / e.tau)
    return np.array([s - kap * i * dt / e._c0_as, a * vd + (1 - a) * rho * e.temp_factor * e.r_d0 * i, rho, kap])


def _free(e, soc, v_d, rho, kappa):
    """A filter with the capacity gate open, at the given state."""
    e.soc, e.v_d, e.rho, e.kappa = soc, v_d, rho, kappa
    e.capacity_as = e._c0_as / kappa
    e.kappa_free = True
    return np.array([soc, v_d, rho, kappa])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_predict_matches_numpy_with_numerical_jacobian(seed):
    rng = np.random.default_rng(seed)
    e = HealthEKF(CFG.battery, CFG.estimator)
    e.set_temperature(10.0)
    x = _free(e, 0.7, 0.3, 1.2, 1.1)
    A = rng.normal(size=(4, 4)) * 0.02
    M = A @ A.T + np.eye(4) * 1e-4
    _set_P(e, M)
    dt, i = 0.5, 25.0
    F = np.empty((4, 4))
    for j in range(4):  # central differences: an independent Jacobian
        d = np.zeros(4)
        d[j] = 1e-6
        F[:, j] = (_f(e, x + d, dt, i) - _f(e, x - d, dt, i)) / 2e-6
    Q = np.diag([e._qs * dt, e._qv * dt, e._qr * dt, e._qk * dt])
    e.predict(dt, i)
    np.testing.assert_allclose([e.soc, e.v_d, e.rho, e.kappa], _f(e, x, dt, i), rtol=1e-12)
    np.testing.assert_allclose(_P(e), F @ M @ F.T + Q, rtol=1e-6, atol=1e-12)


def test_correct_matches_numpy_kalman_update():
    rng = np.random.default_rng(5)
    e = HealthEKF(CFG.battery, CFG.estimator)
    x = _free(e, 0.6, 0.2, 1.1, 0.95)
    A = rng.normal(size=(4, 4)) * 0.01
    M = A @ A.T + np.eye(4) * 1e-5
    _set_P(e, M)
    i = 27.0
    H = np.array([e.ocv.slope(e.soc), -1.0, -e.r_int0 * i, 0.0])
    h = e.ocv.voltage(e.soc) - e.v_d - e.rho * e.r_int0 * i
    v = h + 0.01  # small innovation: the plain (non-iterated) EKF update
    S = H @ M @ H + e.r
    K = M @ H / S
    e.correct(v, i)
    np.testing.assert_allclose([e.soc, e.v_d, e.rho, e.kappa], x + K * (v - h), rtol=1e-10)
    np.testing.assert_allclose(_P(e), M - np.outer(K, K) * S, rtol=1e-9, atol=1e-15)
    assert e.capacity_as == pytest.approx(e._c0_as / e.kappa)


def test_gate_closed_is_the_default_ekf():
    """Until the capacity gate opens ekf_health IS the default estimator (ResistanceEKF): the same
    estimates, sample for sample, bit for bit; the capacity is the configured one."""
    m = simulate_mission(CFG, Truth(soh=0.85, resistance_scale=1.3), seed=1)
    h = make_estimator(CFG.battery, CFG.estimator, "ekf_health", 0.95)
    d = make_estimator(CFG.battery, CFG.estimator, "ekf", 0.95)
    n = 0
    for t, v, i in zip(m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist()):
        a, b = h.update(t, v, i), d.update(t, v, i)
        if h.kappa_free:
            break
        if a is None or b is None:  # a current spike held (core/robust.py::SpikeHold): by both
            assert a is None and b is None
            continue
        assert (a.soc, a.v_d, a.v_est_v, a.r_int_ohm) == (b.soc, b.v_d, b.v_est_v, b.r_int_ohm)
        # the reported variance adds the capacity's uncertainty over the charge counted (not in the gain); the
        # default ekf's adds its own (battery.capacity_rel_std over its sensitivity ks0, test_capacity_bounds.py)
        g = h._q / h._c0_as
        own = b.soc_var - d.ks0 ** 2 * CFG.battery.capacity_rel_std ** 2
        assert a.soc_var == pytest.approx(own + g * g * h.p33, rel=1e-12)
        assert a.capacity_ah == CFG.battery.capacity_total_ah
        ma, mb = h.model_state(), d.model_state()
        assert (ma.soc, ma.rho, ma.kappa) == (mb.soc, mb.rho, mb.kappa) and ma.soc_nominal == ma.soc
        n += 1
    assert n > 10_000  # minutes of it (the gate opens once the discharge tells the capacity)
    assert h.kappa_free  # ... and it does open on the simulator's exact OCV


def _run(truth, seed=0, est=None, battery=None):
    m = simulate_mission(CFG, truth, seed=seed)
    e = make_estimator(battery or CFG.battery, est or CFG.estimator, "ekf_health")
    marks = {}
    for t, v, i, s in zip(m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist(), m.soc_true.tolist()):
        out = e.update(t, v, i)
        k = int(t)
        if k in (60, 120, 300, 600) and k not in marks:
            marks[k] = (health_of(e), out, s)
    return m, e, marks


#: the simulator's OCV is the model's own: an OCV error of 5 mV per cell (not the 10 mV of the lipo
#: preset or the 40 mV of the unfitted lihv one) lets the capacity gate open after a few minutes
SIM_BAT = CFG.battery.replace(ocv_error_v=0.005)


def test_aged_pack_is_recognised_within_minutes():
    m, e, marks = _run(Truth(soh=0.85, resistance_scale=1.3), battery=SIM_BAT)
    r_true = 1.3 * CFG.battery.r_int_ohm
    h2, est2, _ = marks[120]
    assert abs(h2.r_int_ohm - r_true) < 0.05 * r_true  # resistance within 2 minutes
    assert est2.r_int_ohm == pytest.approx(h2.r_int_ohm)
    for k in (300, 600):
        h, est, soc_true = marks[k]
        soh_sd = h.capacity_std_ah / CFG.battery.capacity_ah
        # learning: half way there after 5 minutes (the truth within 3 sigma), within 0.03 after 10
        assert (h.soh < 0.93 and abs(h.soh - 0.85) < 3 * soh_sd) if k == 300 else abs(h.soh - 0.85) < 0.03, (k, h.soh)
        assert est.capacity_ah == pytest.approx(h.capacity_ah)
        assert abs(est.soc - soc_true) < 0.02
        # the estimate's own uncertainty covers its error (2 sigma; after 5 minutes it is 2.7)
        assert k == 300 or abs(h.capacity_ah - 0.85 * CFG.battery.capacity_ah) < 2 * h.capacity_std_ah + 0.05


def test_new_pack_stays_new_and_wrong_initial_soc_converges():
    _m, _e, marks = _run(Truth(), seed=1)
    for k in (120, 600):
        h, _est, s_true = marks[k]
        assert abs(h.soh - 1.0) < 0.03 and abs(h.rho - 1.0) < 0.03
        assert abs(h.soc_nominal - s_true) < 0.01 and 0.0 < h.soc_nominal_var < 0.015 ** 2
        assert abs(h.soc - s_true) < 0.01
    _m, _e, marks = _run(Truth(initial_soc=0.7), seed=3)
    _h, est, soc_true = marks[120]
    assert abs(est.soc - soc_true) < 0.03


def test_bad_samples_are_skipped_and_counted():
    e = make_estimator(CFG.battery, CFG.estimator, "ekf_health")
    assert e.update(0.0, 16.0, 20.0) is not None
    assert e.update(0.01, float("nan"), 20.0) is None
    assert e.update(0.02, 16.0, float("inf")) is None
    assert e.update(0.0, 16.0, 20.0) is None  # time not increasing
    out = e.update(0.03, 16.0, 20.0)
    assert out is not None and math.isfinite(out.soc)
    assert sum(e.skipped.values()) == 3


def test_kind_is_a_documented_choice():
    assert EstimatorParams(kind="ekf_health").kind == "ekf_health"
    with pytest.raises(ParameterError, match="estimator.kind"):
        EstimatorParams(kind="ekf_healthy")
    with pytest.raises(ValueError, match="ekf_health"):
        make_estimator(CFG.battery, CFG.estimator, "nope")


# -- whole state (run-time rebuild) and the health state file ---------------------------------------
def _aged_flight(seed=0):
    return simulate_mission(CFG, Truth(soh=0.85, resistance_scale=1.3), seed=seed)


def test_state_restore_continues_exactly():
    """state() / restore(): a HealthEKF rebuilt mid-flight (mid-block, gates open) gives the same
    estimates, health and covariance as the one never rebuilt."""
    m = _aged_flight()
    t, v, i = m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist()
    a = HealthEKF(SIM_BAT, CFG.estimator)
    cut = 30_003  # 300 s at 100 Hz, not on a block boundary
    for k in range(cut):
        a.update(t[k], v[k], i[k])
    assert a.rho_free and a.kappa_free and a._bn > 0
    b = HealthEKF(SIM_BAT, CFG.estimator)
    b.restore(a.state())
    for k in range(cut, cut + 20_000):
        ea, eb = a.update(t[k], v[k], i[k]), b.update(t[k], v[k], i[k])
        assert (ea.soc, ea.soc_var, ea.capacity_ah, ea.r_int_ohm) == (eb.soc, eb.soc_var, eb.capacity_ah, eb.r_int_ohm)
    assert a.state()["values"] == b.state()["values"]
    assert abs(b.health_state().soh - 0.85) < 0.03


def test_runtime_reconfigure_of_the_node_logic_keeps_health():
    """battery_estimator's run-time parameter change (issue 8's bug: SoH 0.86 -> 1.00, resistance
    scale 1.30 -> 1.00): ekf_health on an aged pack, ignore_present changed mid-flight: the
    estimates after the change equal those without it, SoH and resistance are kept."""
    pytest.importorskip("rclpy")
    from uav_prognosis import ros_conversions as conv
    from uav_prognosis.nodes.base import ThrottledWarnings
    from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings

    cfg = CFG.with_overrides({"estimator": {"kind": "ekf_health"}, "battery": {"ocv_error_v": 0.005}})
    m = _aged_flight(seed=2)
    quiet = ThrottledWarnings(lambda s: None)
    ref = EstimatorLogic(cfg, EstimatorSettings(), quiet)
    live = EstimatorLogic(cfg, EstimatorSettings(), quiet)
    t0 = 1_700_000_000 * conv.NS_PER_S
    soh_before = None
    for n, k in enumerate(range(0, len(m), 10)):  # 10 Hz
        msg = conv.sim_battery_state(t0 + int(m.t_s[k] * 1e9), m.voltage_v[k], m.current_a[k], 4, "b", 11.0)
        if m.t_s[k] >= 600.0 and soh_before is None:
            soh_before = health_of(live.estimator)
            live.reconfigure(cfg, EstimatorSettings(ignore_present=True))
        a, b = ref.on_battery_state(msg, lambda: t0), live.on_battery_state(msg, lambda: t0)
        if a is None or b is None:  # a current spike held (core/robust.py::SpikeHold): by both
            assert a is None and b is None
            continue
        assert (a.soc, a.msg.capacity) == (b.soc, b.msg.capacity)
    h = health_of(live.estimator)
    assert soh_before.soh < 0.9 and abs(h.soh - 0.85) < 0.03 and abs(h.rho - 1.3) < 0.05
    assert live.settings.ignore_present


def test_health_state_file_round_trip_and_a_charged_pack(tmp_path):
    """save_state -> file -> load_state: capacity, resistance and their std carried as absolute
    values (a different configured capacity rescales kappa); the SoC is carried when the next
    flight's first voltage agrees with it, not when the pack was charged in between."""
    from uav_prognosis.core.health import read_state_file, write_state_file
    m = _aged_flight()
    a = HealthEKF(SIM_BAT, CFG.estimator)
    n_end = int(np.searchsorted(m.t_s, 700.0))
    for k in range(n_end):
        a.update(m.t_s[k], m.voltage_v[k], m.current_a[k])
    st = a.save_state(t_end_s=1.7e9 + 700.0, t_end_is_epoch=True, pack_id="p1")
    f = tmp_path / "pack.json"
    write_state_file(f, st)
    d = read_state_file(f)
    assert d == st and d["flights"] == 1 and d["capacity_learned"] and d["pack_id"] == "p1"
    assert abs(d["capacity_ah"] - 0.85 * 11.0) < 0.3 and abs(d["r_int_ohm"] / CFG.battery.r_int_ohm - 1.3) < 0.05
    # the next flight, configured with another capacity: the absolute capacity is what carries
    b = HealthEKF(SIM_BAT.replace(capacity_ah=10.0), CFG.estimator, initial_soc=0.9)
    b.load_state(d, t_start_s=1.7e9 + 710.0, t_start_is_epoch=True)
    assert b.health_state().capacity_ah == pytest.approx(d["capacity_ah"])
    assert b.health_state().capacity_std_ah == pytest.approx(d["capacity_std_ah"])
    assert b.health_state().r_int_ohm == pytest.approx(d["r_int_ohm"])
    k = n_end  # continues seconds later: the voltage agrees, the SoC is carried
    b.update(0.0, m.voltage_v[k], m.current_a[k])
    # (V_d is not carried: the first block reads the unrelaxed pack as a little emptier)
    assert b.carried_soc and abs(b.soc - d["soc"]) < 0.04
    c = HealthEKF(SIM_BAT, CFG.estimator, initial_soc=1.0)
    c.load_state(d)
    c.update(0.0, m.voltage_v[0], m.current_a[0])  # a full pack's voltage: it was charged
    assert c.carried_soc is False and c.soc > 0.9
    assert c.health_state().capacity_ah == pytest.approx(d["capacity_ah"])
    (tmp_path / "bad.json").write_text('{"version": 7}')
    with pytest.raises(ValueError, match="version 1"):
        read_state_file(tmp_path / "bad.json")



def test_cross_flight_capacity_from_two_rested_readings():
    """A pack whose in-flight capacity gate stays closed (OCV error 0.02 V/cell): the rested OCV at the
    next flight's start and the charge counted since the last rested reading give C = dQ / dSoC;
    the logbook's capacity moves towards the truth, its sigma from both OCV readings and the current
    gain covers the error, and the configured capacity does not decide the answer."""
    from uav_prognosis.core.health import REST_MIN_S
    m = _aged_flight()
    n_end = int(np.searchsorted(m.t_s, 900.0))  # SoC 1.0 -> 0.24
    truth = 0.85 * CFG.battery.capacity_ah
    loose = CFG.battery.replace(ocv_error_v=0.02)
    found = []
    for cap in (10.0, 11.0, 11.5):  # configured capacities, the truth 9.35 Ah (further off: SoC not carried)
        bat = loose.replace(capacity_ah=cap)
        a = HealthEKF(bat, CFG.estimator, initial_soc=1.0)
        a.update(-1.0, a.ocv.voltage(float(m.soc_true[0])), 0.0)  # on the ground, at rest, before take-off
        for k in range(n_end):
            a.update(m.t_s[k], m.voltage_v[k], m.current_a[k])
        assert not a.kappa_free and a._rest0 is not None  # the gate stayed closed; the start was rested
        d = a.save_state(t_end_s=1.7e9 + m.t_s[n_end - 1], t_end_is_epoch=True)
        assert d["since_rest_ah"] == pytest.approx(np.sum(m.current_a[:n_end - 1] * np.diff(m.t_s[:n_end])) / 3600.0,
                                                   rel=1e-3)
        b = HealthEKF(bat, CFG.estimator)
        b.load_state(d, t_start_s=1.7e9 + m.t_s[n_end - 1] + 2 * REST_MIN_S, t_start_is_epoch=True)
        v_rest = b.ocv.voltage(float(m.soc_true[n_end - 1]))  # the rested pack: its OCV
        b.update(0.0, v_rest, 0.0)
        xf = b.cross_flight
        assert xf is not None and abs(xf["capacity_ah"] - truth) < 2 * xf["capacity_std_ah"]
        assert xf["capacity_std_ah"] < 0.1 * truth  # a flight of 0.76 SoC tells more than the 10 % prior
        h = b.health_state()
        assert abs(h.capacity_ah - truth) < abs(cap - truth) or abs(cap - truth) < 0.05 * truth
        assert h.capacity_std_ah < d["capacity_std_ah"]
        found.append(xf["capacity_ah"])
    assert max(found) - min(found) < 0.02 * truth  # the measurement does not depend on the configuration
    # a short rest: no rested reading, no cross-flight estimate
    c = HealthEKF(loose, CFG.estimator)
    c.load_state(d, t_start_s=1.7e9 + m.t_s[n_end - 1] + 10.0, t_start_is_epoch=True)
    c.update(0.0, v_rest, 0.0)
    assert c.cross_flight is None and c.carried_soc
