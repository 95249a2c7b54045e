"""The scalar fast EKF against filterpy's ExtendedKalmanFilter, and its behaviour on simulated flights."""
import math

import numpy as np
import pytest
from filterpy.kalman import ExtendedKalmanFilter

from uav_prognosis.core.battery import OCV
from uav_prognosis.core.estimators import BatteryEKF, CoulombCounter
from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import Config, EstimatorParams, MissionParams


def filterpy_reference(bp, ep, t, v, i):
    """Independent implementation of eq. 14 / Algorithm 1 with filterpy's EKF (matrices, not scalars)."""
    ocv = OCV(bp)
    q_soc, q_vd, r = ep.effective_covariances()
    f = ExtendedKalmanFilter(dim_x=2, dim_z=1, dim_u=1)
    f.x = np.array([[ep.initial_soc], [0.0]])
    f.P = np.diag([ep.initial_soc_std ** 2, ep.initial_vd_std_v ** 2])
    f.R = np.array([[r]])
    cap = 3600.0 * bp.capacity_total_ah
    tau = bp.r_d_ohm * bp.c_d_f
    out = []
    for k in range(len(t)):
        if k:
            dt = t[k] - t[k - 1]
            a = math.exp(-dt / tau)
            f.F = np.array([[1.0, 0.0], [0.0, a]])
            f.B = np.array([[-dt / cap], [(1 - a) * bp.r_d_ohm]])
            f.Q = np.diag([q_soc * dt / ep.q_ref_dt_s, q_vd * dt / ep.q_ref_dt_s])
            f.predict(u=np.array([[i[k - 1]]]))
        ik = i[k]
        f.update(np.array([[v[k]]]),
                 HJacobian=lambda x: np.array([[ocv.slope(x[0, 0]), -1.0]]),
                 Hx=lambda x, ik=ik: np.array([[ocv.voltage(x[0, 0]) - x[1, 0] - bp.r_int_ohm * ik]]))
        out.append((f.x[0, 0], f.x[1, 0], f.P[0, 0], f.P[1, 1]))
    return np.array(out)


@pytest.mark.parametrize("profile", ["default", "paper"])
def test_matches_filterpy_step_by_step(profile):
    cfg = Config(mission=MissionParams(sample_rate_hz=20.0, max_time_s=120.0))
    m = simulate_mission(cfg, Truth(initial_soc=0.9), seed=3)
    # irregular sampling: drop a pseudo-random third of the samples
    keep = np.random.default_rng(0).random(len(m)) > 0.33
    t, v, i = m.t_s[keep], m.voltage_v[keep], m.current_a[keep]
    ep = EstimatorParams(profile=profile, initial_soc=0.95)
    ref = filterpy_reference(cfg.battery, ep, t, v, i)
    ekf = BatteryEKF(cfg.battery, ep)
    got = []
    for tk, vk, ik in zip(t, v, i):
        e = ekf.update(tk, vk, ik)
        got.append((e.soc, ekf.v_d, ekf.p00, ekf.p11))
    got = np.array(got)
    assert ref[:, 0].min() > 0 and ref[:, 0].max() < 1  # no clamping in this window
    np.testing.assert_allclose(got[:, 0], ref[:, 0], rtol=0, atol=1e-10)
    np.testing.assert_allclose(got[:, 1], ref[:, 1], rtol=0, atol=1e-10)
    np.testing.assert_allclose(got[:, 2:], ref[:, 2:], rtol=1e-7, atol=1e-16)


@pytest.fixture(scope="module")
def wrong_start():
    cfg = Config()
    m = simulate_mission(cfg, Truth(initial_soc=0.7), seed=5)
    ekf, cc = BatteryEKF(cfg.battery, cfg.estimator), CoulombCounter(cfg.battery, cfg.estimator)
    se = np.array([ekf.update(t, v, i).soc for t, v, i in zip(m.t_s, m.voltage_v, m.current_a)])
    sc = np.array([cc.update(t, v, i).soc for t, v, i in zip(m.t_s, m.voltage_v, m.current_a)])
    return m, se, sc


def test_converges_from_wrong_initial_soc(wrong_start):
    m, se, sc = wrong_start
    after = m.t_s >= 120.0
    assert np.abs(se - m.soc_true)[after].max() < 0.03
    assert Config().estimator.initial_soc - m.soc_true[0] > 0.29  # it really started wrong
    assert np.abs(sc - m.soc_true)[after].min() > 0.25  # Coulomb counting keeps its offset


def test_nominal_rmse_with_noise():
    cfg = Config()
    m = simulate_mission(cfg, seed=11)
    ekf = BatteryEKF(cfg.battery, cfg.estimator)
    se = np.array([e.soc if (e := ekf.update(t, v, i)) is not None else np.nan  # (None: a current spike held)
                   for t, v, i in zip(m.t_s, m.voltage_v, m.current_a)])
    assert np.isfinite(se).mean() > 0.999
    assert np.sqrt(np.nanmean((se - m.soc_true) ** 2)) <= 0.01


def test_bad_samples_are_skipped_and_counted():
    cfg = Config()
    ekf = BatteryEKF(cfg.battery, cfg.estimator)
    ekf.update(0.0, 16.0, 20.0)
    state = (ekf.soc, ekf.v_d, ekf.p00)
    for t, v, i in [(0.1, float("nan"), 20.0), (0.2, 16.0, float("inf")), (0.3, 0.0, 20.0), (0.4, -5.0, 20.0),
                    (0.0, 16.0, 20.0), (float("nan"), 16.0, 20.0), (0.5, float("-inf"), 1.0)]:
        assert ekf.update(t, v, i) is None
    assert (ekf.soc, ekf.v_d, ekf.p00) == state
    assert sum(ekf.skipped.values()) == 7
    assert ekf.skipped["bad_voltage"] == 4 and ekf.skipped["non_increasing_time"] == 1
    e = ekf.update(1.0, 16.0, 20.0)
    assert e is not None and math.isfinite(e.soc)


def test_low_rate_irregular_input_works():
    cfg = Config(mission=MissionParams(sample_rate_hz=1.0))
    m = simulate_mission(cfg, seed=2)
    keep = np.random.default_rng(1).random(len(m)) > 0.3  # ~0.7 Hz with gaps of several seconds
    ekf = BatteryEKF(cfg.battery, cfg.estimator)
    se = np.array([ekf.update(t, v, i).soc for t, v, i in zip(m.t_s[keep], m.voltage_v[keep], m.current_a[keep])])
    assert np.sqrt(np.mean((se - m.soc_true[keep]) ** 2)) < 0.02
