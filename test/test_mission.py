"""Propulsion (eqs. 5-6) and the paper's mission."""
import math

import numpy as np
import pytest

from uav_prognosis.core.battery import LiPoBattery
from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import BatteryParams, Config, ParameterError, VehicleParams
from uav_prognosis.core.propulsion import G, Hexarotor


def test_hover_torque_balance_and_esc_averaging():
    vp = VehicleParams()
    h = Hexarotor(vp)
    b = LiPoBattery(BatteryParams())
    thrust = h.thrust_needed(0, 0, 0, 0, 0, 0)
    assert thrust == pytest.approx(vp.mass_kg * G)
    st = h.solve(b, thrust, 0.01)
    w = st.omega_rad_s
    assert vp.rotors * vp.k_thrust * w * w == pytest.approx(thrust)
    torque = vp.k_drag_torque * w * w + vp.motor_damping_nms * w + vp.motor_friction_nm
    assert st.motor_current_a == pytest.approx(torque / vp.motor_ke)
    assert st.motor_voltage_v == pytest.approx(vp.motor_r_ohm * st.motor_current_a + vp.motor_ke * w)  # eq. 5
    assert st.duty == pytest.approx(st.motor_voltage_v / st.battery_voltage_v)  # eq. 6
    # I_batt = n * i * D / eta + avionics, consistent with the pack voltage
    i_expected = vp.rotors * st.motor_current_a * st.duty / vp.esc_efficiency + vp.avionics_w / st.battery_voltage_v
    assert st.battery_current_a == pytest.approx(i_expected, rel=1e-9)


def test_current_rises_as_pack_sags():
    vp = VehicleParams()
    full, low = LiPoBattery(BatteryParams(), soc0=1.0), LiPoBattery(BatteryParams(), soc0=0.2)
    thrust = Hexarotor(vp).thrust_needed(0, 0, 0, 0, 0, 0)
    i_full = Hexarotor(vp).solve(full, thrust, 0.01).battery_current_a
    i_low = Hexarotor(vp).solve(low, thrust, 0.01).battery_current_a
    assert i_low > i_full * 1.1


@pytest.fixture(scope="module")
def nominal():
    return simulate_mission(Config(), seed=0)


def test_paper_mission_geometry_and_endurance(nominal):
    m = nominal
    cfg = Config()
    r = np.hypot(m.pos_m[:, 0], m.pos_m[:, 1])
    assert np.allclose(r, cfg.mission.radius_m)
    assert math.pi * cfg.mission.radius_m ** 2 == pytest.approx(785_400, rel=1e-4)
    assert m.pos_m[-1, 2] == pytest.approx(20.0)
    assert 20 * 60 < m.true_fe_s < 23 * 60  # "a little after 20 minutes"
    assert m.saturated_samples == 0
    # the speed changes make the current vary; the sagging pack makes it rise
    cruise = m.t_s > 60
    assert m.current_true_a[cruise].max() - m.current_true_a[cruise].min() > 4.0
    first, last = m.current_true_a[(m.t_s > 60) & (m.t_s < 420)], m.current_true_a[m.t_s > m.t_s[-1] - 360]
    assert last.mean() > first.mean() * 1.05
    assert m.speed_mps.max() == pytest.approx(max(cfg.mission.speed_profile_mps))


def test_noise_is_seeded(nominal):
    again = simulate_mission(Config(), seed=0)
    other = simulate_mission(Config(), seed=1)
    np.testing.assert_array_equal(nominal.voltage_v, again.voltage_v)
    assert not np.array_equal(nominal.voltage_v, other.voltage_v)
    np.testing.assert_array_equal(nominal.voltage_true_v, other.voltage_true_v)
    clean = simulate_mission(Config(), seed=0, noise=False)
    np.testing.assert_array_equal(clean.voltage_v, clean.voltage_true_v)
    assert np.std(nominal.voltage_v - nominal.voltage_true_v) == pytest.approx(0.05, rel=0.05)


def test_aged_truth_flies_shorter(nominal):
    aged = simulate_mission(Config(), Truth(soh=0.85, resistance_scale=1.3), seed=0)
    assert aged.true_fe_s < 0.88 * nominal.true_fe_s
    with pytest.raises(ParameterError, match="truth.soh"):
        Truth(soh=1.5)
