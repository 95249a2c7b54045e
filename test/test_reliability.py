"""Reliability property suite (issue 12, item 8): single glitches, bursts, stamp faults and unit
mistakes injected into real DJI flights and the simulator (uav_prognosis/faults.py).

Asserted, as ``replay`` runs the flight, with the fault anywhere from the second sample (the first
minute included) to the evaluation time (minute 8, or 2/3 of a shorter flight): a single glitch of
any kind (a value, a stamp) moves the FE of the default predictor by at most 1 % and fires no
event the clean flight does not fire (or fires later) -- the issue's target, on a subset of the
flights (bench/bench_glitch.py runs >= 1,000 over all of them) -- or, where one sample simply missing
moves the answer that much, gives exactly the answer without that sample; a burst of up to 1 s moves it by at
most 1 % or no more than when the faulty samples are left out (+0.2 %); a unit mistake is either
converted (the same answer) or refused with a message naming the likely mistake.
"""
import functools
import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from uav_prognosis import faults

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


@functools.lru_cache(maxsize=None)
def _flights():
    out = [faults.simulated_flight(rate_hz=10.0)]
    # three real flights with a minute-8 FE, two shorter ones (FE at 2/3 of the flight)
    real = {f.name: f for f in faults.dji_flights()}
    out += [real[n] for n in REAL if n in real]
    return out


REAL = ("dji_mini2", "phantom3_1", "phantom3_2", "phantom3_6", "dji_phantom4pro")
N_FLIGHTS = 1 + len(REAL)


@functools.lru_cache(maxsize=None)
def _clean(k: int):
    fl = _flights()[k]
    return fl, faults.answer(fl, fl.t, fl.v, fl.i)


def _index(fl, ref, u: float) -> int:
    """A sample index between the second sample and the evaluation time, from u in [0, 1)."""
    import numpy as np
    k0 = faults.first_index(fl)  # the second sample (faults.SETTLE_S = 0: the first minute included)
    k_max = int(np.searchsorted(fl.t - fl.t[0], ref.t_eval_s))
    return k0 + int(u * (k_max - k0 - 1))


def _check_single(fl, ref, got, what, k):
    """The issue's target for one glitch: FE within 1 %, no event early -- or, where one sample simply
    missing moves the answer that much (the first seconds of a 1 Hz record), exactly what the flight
    without that sample gives (FE within 0.05 %, no event earlier): the glitch was rejected as if absent."""
    assert got.refused is None, f"{what}: refused: {got.refused}"
    mv = faults.fe_move(ref, got)
    early = faults.early_events(ref, got)
    if mv <= 0.01 and not early:
        return
    gone = faults.answer(fl, *faults.drop_samples(fl.t, fl.v, fl.i, k), t_eval_s=ref.t_eval_s)
    assert faults.fe_move(gone, got) <= 0.0005, \
        (f"{what}: FE at {ref.t_eval_s:.0f} s moved {100 * mv:.3f} % ({ref.fe_s} -> {got.fe_s}); "
         f"without the sample {100 * faults.fe_move(ref, gone):.3f} % ({gone.fe_s})")
    early = faults.early_events(gone, got)
    assert not early, f"{what}: early events {early} (clean {ref.events}, without the sample {gone.events})"


def _check(fl, ref, got, what, k, n=1):
    """FE at minute 8 within 1 % of the clean flight's -- or, where the estimator is that sensitive
    to a sample simply missing (the 1 Hz Phantom 3 records: up to 2.4 % for one sample), within
    0.2 % of the flight with the faulty samples left out: the fault is rejected as if absent."""
    assert got.refused is None, f"{what}: refused: {got.refused}"
    mv = faults.fe_move(ref, got)
    early = faults.early_events(ref, got)
    if mv <= 0.01 and not early:
        return
    gone = faults.answer(fl, *faults.drop_samples(fl.t, fl.v, fl.i, k, n), t_eval_s=ref.t_eval_s)
    assert mv <= max(0.01, faults.fe_move(ref, gone) + 0.002), \
        (f"{what}: FE at {ref.t_eval_s:.0f} s moved {100 * mv:.3f} % ({ref.fe_s} -> {got.fe_s}); "
         f"without the sample {100 * faults.fe_move(ref, gone):.3f} %")
    early = [e for e in early if e in faults.early_events(gone, got)]  # earlier than without the sample too
    assert not early, f"{what}: early events {early} (clean {ref.events}, without the sample {gone.events})"


values = st.one_of(st.sampled_from(faults.VOLTAGE_GLITCHES + faults.CURRENT_GLITCHES),
                   st.floats(allow_nan=True, allow_infinity=True, width=32))
FLIGHT = st.integers(0, N_FLIGHTS - 1)
SETTINGS = settings(max_examples=12, deadline=None, suppress_health_check=list(HealthCheck), derandomize=True)


def test_the_flights_are_there_and_have_an_fe_to_compare():
    assert len(_flights()) == N_FLIGHTS, "the DJI flights of ../shared/data/flights are missing"
    for k in range(N_FLIGHTS):
        fl, ref = _clean(k)
        target = faults.eval_target_s(float(fl.t[-1] - fl.t[0]))
        assert ref.refused is None and ref.fe_s is not None and abs(ref.t_eval_s - target) < 31, fl.name
    assert sum(abs(_clean(k)[1].t_eval_s - faults.EVAL_T_S) < 31 for k in range(N_FLIGHTS)) == 4  # minute 8


@SETTINGS
@given(FLIGHT, st.floats(0, 0.999), st.sampled_from("vi"), values)
def test_one_glitch_in_voltage_or_current(kf, u, which, value):
    fl, ref = _clean(kf)
    k = _index(fl, ref, u)
    got = faults.answer(fl, *faults.glitch_value(fl.t, fl.v, fl.i, k, which, value), t_eval_s=ref.t_eval_s)
    _check_single(fl, ref, got, f"{fl.name}: {which}[{k}] = {value!r}", k)


@SETTINGS
@given(FLIGHT, st.floats(0, 0.999), st.sampled_from("vi"), st.sampled_from([0.0, 0.5, 0.8, 1.2, 2.0, 10.0, -1.0]))
def test_one_scaled_voltage_or_current(kf, u, which, factor):
    """A plausible wrong value (a 0 A dropout, half, a sign flip): the gate or the spike check."""
    fl, ref = _clean(kf)
    k = _index(fl, ref, u)
    got = faults.answer(fl, *faults.glitch_scaled(fl.t, fl.v, fl.i, k, which, factor), t_eval_s=ref.t_eval_s)
    _check_single(fl, ref, got, f"{fl.name}: {which}[{k}] x {factor!r}", k)


@SETTINGS
@given(FLIGHT, st.floats(0, 0.999), st.sampled_from(faults.STAMP_FAULTS))
def test_one_stamp_fault(kf, u, kind):
    fl, ref = _clean(kf)
    k = _index(fl, ref, u)
    got = faults.answer(fl, *faults.stamp_fault(fl.t, fl.v, fl.i, k, kind), t_eval_s=ref.t_eval_s)
    _check_single(fl, ref, got, f"{fl.name}: t[{k}] {kind}", k)


@SETTINGS
@given(FLIGHT, st.floats(0, 0.999), st.floats(0.0, 1.0), st.sampled_from("vi"),
       st.sampled_from(faults.VOLTAGE_GLITCHES[:8] + faults.CURRENT_GLITCHES[:6]))
def test_a_burst_of_up_to_one_second(kf, u, dur, which, value):
    fl, ref = _clean(kf)
    k = _index(fl, ref, u)
    import numpy as np
    dt = float(np.median(np.diff(fl.t)))
    n = max(1, int(dur / dt))
    got = faults.answer(fl, *faults.burst(fl.t, fl.v, fl.i, k, n, which, value), t_eval_s=ref.t_eval_s)
    _check(fl, ref, got, f"{fl.name}: {which}[{k}:{k + n}] = {value!r}", k, n)


#: the 1 Hz Phantom 3 records whose answer hinged on their first samples (bench_glitch before the adaptive
#: EKF's fixed block cells and step-aware SoC gain: 9.8 / 2.6 / 2.5 / 2.5 % for one of samples 1-2 missing)
FIRST_SAMPLES_1HZ = ("phantom3_0", "phantom3_4", "phantom3_5", "phantom3_6")
#: what one of the first two samples missing may move their early FE: the target, 1 % (measured <= 0.81 % on
#: these four, <= 0.81 % for any one of samples 1-10 of every real flight, since the load forecast leaves out its
#: lowest bin, a bin its lowest and highest sample, the ground idle no longer corrects the measured initial SoC
#: it was read off and the take-off's sag teaches rho while it is unknown; 2.6 % before, 9.8 % before the fixed
#: block cells).  (A plausible wrong current there, 0 A or halved, is not rejected and is not covered: README
#: "where we lose".)
FIRST_SAMPLES_TOL = 0.01


@functools.lru_cache(maxsize=None)
def _real_clean(name: str):
    fl = {f.name: f for f in faults.dji_flights()}[name]
    return fl, faults.answer(fl, fl.t, fl.v, fl.i)


@pytest.mark.parametrize("name", FIRST_SAMPLES_1HZ)
def test_a_glitch_in_the_first_samples_of_a_1hz_flight(name):
    """A glitch (a value, a stamp) in sample 1 or 2 of a short 1 Hz record: rejected, exactly the answer
    without that sample, which moves the FE by at most FIRST_SAMPLES_TOL (9.8 % before the adaptive EKF's
    fixed block cells and step-aware SoC gain), and no event fires early."""
    if name not in {f.name for f in faults.dji_flights()}:
        pytest.skip("real flights not present")
    fl, ref = _real_clean(name)
    for k in (1, 2):
        gone = faults.answer(fl, *faults.drop_samples(fl.t, fl.v, fl.i, k), t_eval_s=ref.t_eval_s)
        rejected = [("v", 0.001), ("v", 3.4e38), ("i", math.nan), ("stamp", "negative"), ("stamp", "duplicate")]
        for which, x in rejected:
            if which == "stamp":
                arrays = faults.stamp_fault(fl.t, fl.v, fl.i, k, x)
            else:
                arrays = faults.glitch_value(fl.t, fl.v, fl.i, k, which, x)
            got = faults.answer(fl, *arrays, t_eval_s=ref.t_eval_s)
            what = f"{name}: {which}[{k}] {x!r}"
            assert got.refused is None, what
            mv = faults.fe_move(ref, got)
            assert mv <= FIRST_SAMPLES_TOL, f"{what}: FE moved {100 * mv:.2f} % ({ref.fe_s} -> {got.fe_s})"
            assert not faults.early_events(ref, got), f"{what}: early events (clean {ref.events}: {got.events})"
            assert faults.fe_move(gone, got) <= 1e-9, what


@pytest.mark.parametrize("kind", faults.UNIT_MISTAKES)
def test_unit_mistakes_are_converted_or_refused(kind):
    for kf in range(N_FLIGHTS):
        fl, ref = _clean(kf)
        got = faults.answer(fl, *faults.unit_mistake(fl.t, fl.v, fl.i, kind), t_eval_s=ref.t_eval_s)
        if kind in ("ms", "us", "ns"):  # time: recognised and converted, the same answer
            assert got.refused is None and any(f"looks like {kind}" in w for w in got.warnings), fl.name
            assert got.fe_s == pytest.approx(ref.fe_s, rel=1e-6)
            assert [n for _, n in got.events] == [n for _, n in ref.events]
            assert [t for t, _ in got.events] == pytest.approx([t for t, _ in ref.events], abs=1e-3)
        else:  # mA / mV: refused with the likely mistake named
            assert got.refused and ("wrong units" in got.refused or "wrong --cells" in got.refused), fl.name


def test_fe_move_and_early_events_are_measured_right():
    a = faults.Answer(fe_s=1000.0, events=[(600.0, "decision_threshold_crossed")])
    assert faults.fe_move(a, faults.Answer(fe_s=1011.0)) == pytest.approx(0.011)
    assert faults.fe_move(a, faults.Answer(fe_s=None)) == math.inf
    assert faults.early_events(a, faults.Answer(events=[(100.0, "svt_reached")])) == [(100.0, "svt_reached")]
    assert faults.early_events(a, faults.Answer(events=[(590.0, "decision_threshold_crossed")]))
    assert not faults.early_events(a, faults.Answer(events=[(600.5, "decision_threshold_crossed")]))
