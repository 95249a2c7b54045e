"""A current recorded behind its voltage (core/skew.py, read_log's alignment)."""
import pathlib

import numpy as np
import pytest

from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import Config
from uav_prognosis.core.skew import align, estimate_lag
from uav_prognosis.logs import read_log

FLIGHTS = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "flights"


@pytest.fixture(scope="module")
def flight():
    """10 Hz rows of a pack whose load changes every 0.5-3 s (as a pilot flies), with sensor noise."""
    rng = np.random.default_rng(4)
    t = np.arange(0.0, 900.0, 0.1)
    edges = np.cumsum(rng.uniform(0.5, 3.0, 1000))
    level = rng.uniform(5.0, 25.0, 1000)
    i = level[np.searchsorted(edges, t)] + rng.normal(0.0, 0.05, len(t))
    v = 16.4 - 0.002 * t - 0.05 * i + rng.normal(0.0, 0.005, len(t))
    return t, v, i


def test_the_simulated_flight_has_no_lag():
    m = simulate_mission(Config(), Truth(), seed=2)
    assert estimate_lag(m.t_s, m.voltage_v, m.current_a)[0] == 0


@pytest.mark.parametrize("lag", [-7, -1, 3, 10])
def test_a_lagging_current_is_found_and_undone(flight, lag):
    t, v, i = flight
    late = align(i, -lag)  # the current as a logger `lag` rows late writes it
    got, c, c0 = estimate_lag(t, v, late)
    assert got == lag and c <= -0.2 and c < c0
    back = align(late, got)
    inner = slice(abs(lag), len(i) - abs(lag))
    assert np.array_equal(back[inner], i[inner])


def test_no_lag_and_no_clear_lag_are_left_alone(flight):
    t, v, i = flight
    assert estimate_lag(t, v, i)[0] == 0
    # half a row late (the two fields updated within a row of each other): no clear lag either way
    half = 0.5 * (i + align(i, -1))
    assert estimate_lag(t, v, half)[0] == 0
    # a constant current, an irregular clock: nothing to tell
    assert estimate_lag(t, v, np.full_like(i, 10.0))[0] == 0
    rng = np.random.default_rng(0)
    t_irr = np.cumsum(rng.uniform(0.02, 0.3, len(t)))
    assert estimate_lag(t_irr, v, align(i, 5))[0] == 0


@pytest.mark.skipif(not (FLIGHTS / "dji_phantom4pro" / "flight.csv").exists(), reason="real flights not here")
def test_phantom4pro_export_current_is_one_record_behind():
    p4 = read_log(FLIGHTS / "dji_phantom4pro" / "flight.csv")
    assert p4.info["current_lag_s"] == pytest.approx(1.0, abs=0.01)
    assert any("behind the voltage" in w for w in p4.warnings)
    raw = read_log(FLIGHTS / "dji_phantom4pro" / "flight.csv", align=False)
    assert "current_lag_s" not in raw.info
    assert np.array_equal(p4.current_a[:-10], raw.current_a[10:])
    # at the load step at 41 s the voltage rises at once; aligned, the current falls with it
    k = int(np.searchsorted(p4.t_s, 41.0))
    assert raw.current_a[k] > 15.0 > 10.0 > p4.current_a[k]
    # the Phantom 3 records and the Mini 2 export: no clear lag, read as they are
    for f in [FLIGHTS / "dji_mini2" / "flight.csv", *sorted((FLIGHTS / "dji_phantom3").glob("*.csv"))]:
        log = read_log(f, "csv" if "mini2" in str(f) else None)
        lag_ok = "current_lag_s" not in log.info or f.stem == "phantom3_4"
        assert lag_ok, (f, log.info.get("current_lag_s"))
