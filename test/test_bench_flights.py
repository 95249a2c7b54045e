"""Real flights with the default options (bench/bench_flights.py): the figures README's "Real flights"
table reports, pinned so a regression fails.  Skips without ../shared/data/flights."""
import importlib.util
import pathlib

import numpy as np
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_flights", ROOT / "bench" / "bench_flights.py")
B = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(B)

#: measured with `python bench/bench_flights.py` (ekf, the default predictor "model"):
#: flight -> (worst |SoC - gauge| at the gauge's 5 % steps, threshold-event error [s] (None: no
#: threshold step after the first minute, or never fired), RUL error [%] at 25/50/75 % of the time
#: to the threshold)
#: with the adaptive EKF's fixed block cells and step-aware SoC gain (issue 12: one sample at the start of a
#: 1 Hz record re-grouped every block and moved the FE by up to 10 %); before it: mini2 0.120 / (28, 33, 67),
#: phantom3_0 0.098, phantom3_1 0.028 / +14 s / (-3, 2, 5), phantom3_2 0.046 / +65 s / (18, 23, 51),
#: phantom3_3 0.018 / +15 s / (-, 27, 30), phantom3_5 0.023 / +10 s / (-5, -16, -22),
#: phantom3_6 0.047 / -41 s / (-, -50, -92), phantom3_7 0.021 / +35 s / (22, 22, 44),
#: phantom4pro 0.021 / +9 s / (-, -22, -12)
#: ... and with the load forecast's lowest bin left out and the SoC's gain bounded while rho is unknown (issue 12,
#: one sample at a 1 Hz take-off moved the FE by 2.6 %); before: mini2 0.131 / (28, 35, 73), phantom3_1 0.021 / +0 s /
#: (-1, -5, -5), phantom3_2 0.018 / +20 s / (15, 14, 24) (worse now), phantom3_3 0.015 / +18 s / (-, 23, 32),
#: phantom3_5 0.028 / -3 s / (-11, -19, -31), phantom3_6 0.013 / +2 s / (-, 5, -5) (worse at 75 % now),
#: phantom3_7 0.017 / +31 s / (23, 20, 37) (worse now)
#: ... and with each bin's lowest and highest sample left out and the ground idle no longer correcting the measured
#: initial SoC (issue 12: bench_glitch worst <= 1 %); before: mini2 0.134, phantom3_0 0.094, phantom3_2 0.022 / +25 s /
#: (12, 14, 28), phantom3_3 0.014 / +19 s / (-, 15, 29) (worse now), phantom3_4 0.030, phantom3_5 0.026 / -2 s /
#: (-15, -20, -30), phantom3_6 0.007 / +8 s / (-, 5, 9), phantom3_7 0.021 / +38 s / (20, 22, 42) (worse now)
PINNED = {
    "mini2": (0.134, None, (23, 33, 72)),
    "phantom3_0": (0.098, None, None),
    "phantom3_1": (0.017, 4, (-3, -4, -2)),
    "phantom3_2": (0.010, -12, (10, 6, 10)),
    "phantom3_3": (0.018, 24, (None, 20, 37)),
    "phantom3_4": (0.034, None, None),
    "phantom3_5": (0.029, 7, (-16, -21, -31)),
    "phantom3_6": (0.008, 6, (None, 5, 4)),
    "phantom3_7": (0.024, 41, (21, 22, 46)),
    # the innovation gate (issue 12) counts the current's step variance (core/robust.py::current_step_var):
    # the 10 rows at 41 s whose voltage shows a load step before the current does are folded in again
    # (skipped, this flight read 0.034 / -8 s / -30/-29 %)
    # ... and with the block-edge fix (core/estimator_base.BLOCK_EDGE_S) its 0.1 s stamps no longer decide the
    # block partition by their float rounding: 0.039 / -36 s / -50/-70 %, as this very flight gave on main
    # with integer-ns or us stamps (a bag, the live node); the 0.009 was the CSV's float seconds' partition
    # (11 block phases give 0.018-0.041: the 1 s at 41 s where V and I disagree decides it)
    # ... and read_log now shifts this export's current onto its voltage's rows (core/skew.py: the current is
    # one 1 s battery record behind): 0.021 / +9 s / -22/-12 %, the same within 0.1 % at every block phase
    # ... and with the fixed block cells and step-aware SoC gain: 0.014 / +28 s / +18/+52 % (worse at 75 %)
    # ... and with the lowest load bin left out and the SoC's gain bounded while rho is unknown: 0.011 / -2 s / -9/-6 %
    # ... and with the bins' extreme samples left out, the idle not correcting the measured initial SoC and the
    # next reading's current in the take-off's term: 0.016 / -11 s / -12/-21 % (worse, the RUL target missed)
    "phantom4pro": (0.016, -11, (None, -12, -21)),
}
SOC_TOL = 0.01  # SoC points of 1
RUL_TOL = 10.0  # percentage points
EVENT_TOL = 20.0  # s


@pytest.fixture(scope="module")
def results():
    if not B.FLIGHTS.is_dir():
        pytest.skip(f"real flights not present ({B.FLIGHTS}; ../shared is absent)")
    return {r["flight"]: r for r in B.score_all(estimators=("ekf",))}


def test_every_flight_is_read_and_scored(results):
    assert set(results) == set(PINNED)
    assert results["mini2"]["threshold_pct"] == 20 and results["phantom3_1"]["threshold_pct"] == 45
    assert results["phantom3_2"]["threshold_pct"] == results["phantom3_5"]["threshold_pct"] == 30
    assert {r["format"] for r in results.values()} == {"csv", "dji", "txtlog"}
    assert B.default_predictor() == "model"


@pytest.mark.parametrize("flight", sorted(PINNED))
def test_default_options_do_not_regress(results, flight):
    soc, ev, rul = PINNED[flight]
    e = results[flight]["estimators"]["ekf"]
    assert e["soc_worst"] <= soc + SOC_TOL, e["soc_worst"]
    if ev is not None:
        assert e["event_error_s"] is not None and abs(e["event_error_s"] - ev) <= EVENT_TOL, e["event_error_s"]
    if rul is not None:
        got = e["rul"]["model"]
        for want, x in zip(rul, got):
            if want is not None:
                assert x is not None and abs(x) <= abs(want) + RUL_TOL, (got, rul)


def test_targets_met_where_they_were(results):
    t = B.targets(list(results.values()))
    soc_ok = {f for f, v in t.items() if v["soc_within_0.05"]}
    assert soc_ok >= set(PINNED) - {"mini2", "phantom3_0"}
    # phantom3_6 -50/-92 -> +5/-5 with the fixed block cells and step-aware SoC gain; phantom4pro +18/+52 -> -9/-6
    # with the SoC's gain bounded while rho is unknown, -12/-21 with the idle rule and the next reading's current
    assert {f for f, v in t.items() if v["rul_within_10pct_50_75"]} >= {"phantom3_1", "phantom3_6"}
    early = {f for f, v in t.items() if v["event_not_early_30s"] is False}
    assert not early, early  # (phantom3_6 fired 38 s early before the fixed block cells)


def test_default_bounds_hold_the_gauge_threshold(results):
    """The default predictor's 5-95 % bounds know the capacity may be wrong (battery.capacity_rel_std):
    measured 0.94 mean over the 8 scored flights (0.67-1.00; 0.73 with capacity_rel_std 0), median width
    0.85-1.53 of the remaining time; since the adaptive EKF's fixed block cells and step-aware SoC gain 0.92
    mean (0.44 mini2, whose SoC error grew 0.120 -> 0.131, to 1.00), width 0.84-2.12; with the split-normal
    prior (battery.capacity_rel_std_above 0.04: the upper side narrower) the same coverage, width 0.64-1.99,
    median 1.01 (1.26 symmetric); since the lowest load bin is left out and the SoC's gain bounded while rho is
    unknown 0.94 (0.56 mini2 to 1.00), width 0.69-2.06, median 0.97; since the bins' extreme samples are left out
    and the idle no longer corrects the measured initial SoC 0.95 (0.61 mini2 to 1.00), width 0.71-2.30, median
    1.05."""
    cov = {f: r["estimators"]["ekf"]["coverage_90"] for f, r in results.items()
           if r["estimators"]["ekf"].get("coverage_90") is not None}
    assert len(cov) == 8
    assert sum(cov.values()) / len(cov) >= 0.85 and min(cov.values()) >= 0.4, cov
    wid = [r["estimators"]["ekf"]["bound_width_rel"] for f, r in results.items() if f in cov]
    # (phantom3_6 1.99 -> 2.30 since its ground idle no longer corrects the measured initial SoC a second time:
    # the SoC's std at take-off stays the initial one's, and at 1 Hz the flight barely narrows it)
    assert max(wid) < 2.4 and np.median(wid) < 1.15, wid
