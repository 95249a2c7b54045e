"""Battery model (eqs. 1-4) and the OCV fit against the real Enertech curve."""
import math
import pathlib

import numpy as np
import pytest

from uav_prognosis.core.battery import OCV, LiPoBattery
from uav_prognosis.core.params import BatteryParams

ROOT = pathlib.Path(__file__).resolve().parents[1]
ENERTECH = ROOT.parent / "shared" / "data" / "enertech" / "0.1C_discharge_U.txt"


def test_ocv_matches_eq3_and_pack_scaling():
    p = BatteryParams()
    o = OCV(p)
    for s in (0.05, 0.3, 0.77, 1.0):
        cell = sum(lam * s ** i for i, lam in enumerate(p.ocv_lambdas)) + p.ocv_lambda_ln * s * math.log(s)
        assert o.voltage(s) == pytest.approx(p.cells * cell, rel=1e-12)
    assert o.voltage(0.0) == pytest.approx(p.cells * p.ocv_lambdas[0])  # s ln s -> 0
    assert o.monotone


def test_ocv_slope_is_derivative_and_guarded_at_zero():
    o = OCV(BatteryParams())
    for s in (0.01, 0.2, 0.5, 0.9):
        h = 1e-6
        assert o.slope(s) == pytest.approx((o.voltage(s + h) - o.voltage(s - h)) / (2 * h), rel=1e-5)
    assert math.isfinite(o.slope(0.0)) and math.isfinite(o.slope(-0.1))
    assert math.isfinite(o.voltage(-0.1)) and math.isfinite(o.voltage(1.1))


def test_inverse_ocv_roundtrip():
    o = OCV(BatteryParams())
    for s in (0.02, 0.11, 0.5, 0.95):
        assert o.soc_from_voltage(o.voltage(s)) == pytest.approx(s, abs=2e-3)


def test_end_of_discharge_is_12v_for_4s():
    o = OCV(BatteryParams())
    assert o.voltage(0.0) == pytest.approx(12.0, abs=0.2)  # paper: EoD 12 V for the 4S pack
    assert o.voltage(1.0) == pytest.approx(16.7, abs=0.1)


def test_coulomb_counting_of_truth_model():
    p = BatteryParams(capacity_ah=2.0, soh=0.5)  # C_T = 1 Ah (eq. 4)
    b = LiPoBattery(p)
    for _ in range(360):
        b.step(1.0, 1.0)  # 1 A for 360 s = 0.1 Ah
    assert b.soc == pytest.approx(0.9, abs=1e-12)
    # RC pair: V_d -> R_d I with time constant R_d C_d
    assert b.v_d == pytest.approx(p.r_d_ohm * (1 - math.exp(-360 / (p.r_d_ohm * p.c_d_f))), rel=1e-9)
    v = b.terminal_voltage(1.0)
    assert v == pytest.approx(b.ocv.voltage(0.9) - b.v_d - p.r_int_ohm * 1.0)


def test_current_for_power_closes_the_loop():
    b = LiPoBattery(BatteryParams())
    i = b.current_for_power(400.0)
    assert i * b.terminal_voltage(i) == pytest.approx(400.0, rel=1e-9)


@pytest.mark.skipif(not ENERTECH.exists(), reason="../shared/data/enertech not present")
def test_default_lambdas_come_from_the_fit_script():
    import importlib.util
    spec = importlib.util.spec_from_file_location("fit_ocv", ROOT / "scripts" / "fit_ocv.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.fit(ENERTECH, 6)
    p = BatteryParams()
    np.testing.assert_allclose(r["lambdas"], p.ocv_lambdas, rtol=1e-9)
    assert r["lambda_ln"] == pytest.approx(p.ocv_lambda_ln, rel=1e-9)
    assert r["rmse_v"] < 0.005 and r["monotone"]
    # and the model reproduces the measured curve per cell
    d = np.loadtxt(ENERTECH)
    t, v = d[:, 0], d[:, 1]
    k = np.argmax(v <= 3.0)
    soc = 1 - t[: k + 1] / t[k]
    err = OCV(p).voltage_array(soc) / p.cells - v[: k + 1]
    assert np.sqrt(np.mean(err ** 2)) < 0.005
