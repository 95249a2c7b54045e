"""Real sensors (core/sensors.py): calibration errors, held battery fields, quantisation, telemetry rate."""
import numpy as np
import pytest

from uav_prognosis.core.params import ParameterError
from uav_prognosis.core.sensors import SensorFaults, apply_sensor_faults


def _signals(n=60_000, fs=100.0):
    t = np.arange(n) / fs
    rng = np.random.default_rng(0)
    v = 16.0 - 3.0 * t / t[-1] + rng.normal(0, 0.05, n)
    i = 25.0 + 5.0 * np.sin(t / 10.0) + rng.normal(0, 0.3, n)
    return t, v, i


def test_offset_and_gain_are_applied():
    t, v, i = _signals()
    for off, gain in ((0.3, 1.03), (-0.3, 0.97)):
        t2, v2, i2 = apply_sensor_faults(t, v, i, SensorFaults(current_offset_a=off, current_gain=gain))
        assert np.array_equal(t2, t) and np.array_equal(v2, v)
        np.testing.assert_allclose(i2, gain * i + off, rtol=0, atol=1e-12)


def test_held_fields_at_07_to_1_hz_with_10_hz_rows():
    t, v, i = _signals()
    f = SensorFaults(row_rate_hz=10.0, hold_rate_hz=(0.7, 1.0))
    t2, v2, i2 = apply_sensor_faults(t, v, i, f, seed=3)
    dt = np.diff(t2)
    assert np.allclose(dt, 0.1)  # rows at 10 Hz
    change = np.flatnonzero(np.diff(v2) != 0) + 1  # rows where the battery record was refreshed
    assert np.array_equal(change, np.flatnonzero(np.diff(i2) != 0) + 1)  # V and I refresh together
    gaps = np.diff(t2[change])
    # refresh intervals 1.0-1.43 s, seen on the 0.1 s row grid
    assert gaps.min() >= 0.9 - 1e-9 and gaps.max() <= 1.0 / 0.7 + 0.1 + 1e-9
    assert 0.7 <= 1.0 / gaps.mean() <= 1.0
    # a held value is a real sample of the signal taken at or before the row
    for k in change[:50]:
        src = np.flatnonzero(v == v2[k])
        assert len(src) and t[src[0]] <= t2[k] + 1e-9
    # seeded: same seed, same rows; another seed, other refresh instants
    assert np.array_equal(apply_sensor_faults(t, v, i, f, seed=3)[1], v2)
    assert not np.array_equal(apply_sensor_faults(t, v, i, f, seed=4)[1], v2)


def test_voltage_quantised_to_10_mv_and_1_hz_telemetry():
    t, v, i = _signals()
    t2, v2, i2 = apply_sensor_faults(t, v, i, SensorFaults(voltage_quantum_v=0.01, row_rate_hz=1.0))
    assert np.allclose(np.diff(t2), 1.0)
    assert len(t2) == len(t) // 100
    q = v2 / 0.01
    assert np.allclose(q, np.round(q), atol=1e-6)
    assert np.max(np.abs(v2 - v[::100])) <= 0.005 + 1e-9
    assert len(np.unique(np.round(q))) > 100


def test_bad_faults_are_refused():
    with pytest.raises(ParameterError):
        SensorFaults(current_gain=2.0)
    with pytest.raises(ParameterError):
        SensorFaults(hold_rate_hz=(1.0, 0.7))
