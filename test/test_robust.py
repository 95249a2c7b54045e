"""One bad sample must never change the answer: plausibility, innovation gate, SPD covariance,
debounced events, the time base of logs (core/robust.py, core/estimators.py, core/prognosis.py)."""
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from uav_prognosis.core.estimators import make_estimator
from uav_prognosis.core.mission import simulate_mission
from uav_prognosis.core.params import Config, MissionParams, PrognosisParams
from uav_prognosis.core.prognosis import EV_EOD, EV_SVT, ThresholdMonitor
from uav_prognosis.core.robust import Debouncer, Plausibility, StampGate, check_time_units, clean_times
from uav_prognosis.logs.base import finalize

KINDS = ("ekf", "coulomb", "ekf_health")


@pytest.fixture(scope="module")
def flight():
    cfg = Config(mission=MissionParams(sample_rate_hz=20.0, max_time_s=400.0))
    return cfg, simulate_mission(cfg, seed=4)


def _run(cfg, kind, t, v, i):
    est = make_estimator(cfg.battery, cfg.estimator, kind)
    soc = np.array([(e.soc if (e := est.update(a, b, c)) is not None else np.nan) for a, b, c in zip(t, v, i)])
    return est, soc


def test_plausibility_limits_come_from_the_pack():
    cfg = Config()
    pl = Plausibility.of(cfg.battery, cfg.estimator)
    b, e = cfg.battery, cfg.estimator
    assert pl.v_min == pytest.approx(b.cells * e.min_v_per_cell)
    assert pl.v_max == pytest.approx(b.cells * (b.v_full_per_cell + e.max_v_above_full_per_cell))
    assert pl.i_max == pytest.approx(e.max_c_rate * b.capacity_ah)
    twelve = Plausibility.of(b.replace(cells=12), e)
    assert twelve.why_not(16.0, 20.0) == "implausible_voltage"  # a 4S voltage read as 12S


@pytest.mark.parametrize("kind", KINDS)
@pytest.mark.parametrize("glitch", [(3.4e38, None), (1e6, None), (65.535, None), (1000.0, None), (0.01, None),
                                    (0.001, None), (None, 1e6), (None, -1e6), (None, 3000.0), (None, 250.0),
                                    (None, -150.0), (30.0, None)])
def test_one_glitch_is_skipped_counted_and_leaves_no_trace(flight, kind, glitch):
    cfg, m = flight
    t, v, i = m.t_s, m.voltage_v.copy(), m.current_a.copy()
    k = int(np.searchsorted(t, 200.0))
    _, ref = _run(cfg, kind, t, v, i)
    gv, gi = glitch
    if gv is not None:
        v[k] = gv
    if gi is not None:
        i[k] = gi
    est, got = _run(cfg, kind, t, v, i)
    assert math.isnan(got[k])  # skipped
    assert sum(est.skipped.values()) == 1
    assert set(est.skipped) <= {"implausible_voltage", "implausible_current", "sentinel_voltage", "sentinel_current",
                                "innovation_gate"}
    assert est.widened == 0
    assert abs(getattr(est, "v_d", 0.0)) < 5.0  # never the 1e305 of issue 12
    # no trace: exactly the flight with that sample left out ...
    _, gone = _run(cfg, kind, np.delete(t, k), np.delete(m.voltage_v, k), np.delete(m.current_a, k))
    assert np.nanmax(np.abs(np.delete(got, k) - gone)) < 1e-9
    # ... which is the clean flight within 1e-3 (ekf_health: its capacity gate opens on a threshold, and one
    # sample less at 200 s moves the opening by one block and the SoC by 0.003; main before the fixed
    # block cells did the same for a sample at 230 s)
    assert np.nanmax(np.abs(got - ref)) < (5e-3 if kind == "ekf_health" else 1e-3)


def test_sentinel_values_inside_the_limits_are_skipped():
    """65.535 A is 6C of the 11 Ah pack (inside the C-rate limit) but UINT16_MAX mA; 655.35 A is
    UINT16_MAX cA; 65.535 V fits a 16S pack.  As text (float64) and as a ROS float32."""
    cfg = Config()
    pl = Plausibility.of(cfg.battery, cfg.estimator)
    assert pl.why_not(15.0, 65.535) == "sentinel_current"
    assert pl.why_not(15.0, float(np.float32(65.535))) == "sentinel_current"
    assert pl.why_not(15.0, -32.768) == "sentinel_current"
    assert pl.why_not(15.0, 65.53) is None and pl.why_not(15.0, 65.54) is None
    big = Plausibility.of(cfg.battery.replace(cells=16, capacity_ah=22.0), cfg.estimator)
    assert big.why_not(float(np.float32(65.535)), 20.0) == "sentinel_voltage"
    assert big.why_not(16 * 3.7, 655.35) == "sentinel_current"  # 30C of 22 Ah
    assert big.why_not(65.5, 20.0) is None
    est = make_estimator(cfg.battery, cfg.estimator, "ekf")
    est.update(0.0, 16.0, 10.0)
    assert est.update(0.1, 16.0, 65.535) is None and est.skipped["sentinel_current"] == 1


def test_a_load_step_seen_in_the_voltage_before_the_current_is_not_an_outlier(monkeypatch):
    """The Phantom 4 Pro's log updates voltage and current in different rows: at 41 s the voltage shows
    the throttle cut (+0.87 V) one reading before the current does.  The gate's innovation variance
    includes the current's own step variance (core/robust.py::current_step_var): no sample is skipped.
    Without that term the gate skipped these ten rows (and the flight's SoC error grew 0.009 -> 0.034)."""
    import pathlib

    from uav_prognosis.core import robust
    from uav_prognosis.core.pipeline import run_offline
    from uav_prognosis.log_replay import prepare
    from uav_prognosis.logs import read_log
    p4 = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data" / "flights" / "dji_phantom4pro" / "flight.csv"
    if not p4.exists():
        pytest.skip(f"{p4} absent")
    # as the export has it (read_log would shift the current onto the voltage's rows, core/skew.py; a
    # live stream is not shifted, so the gate must take such a step as it comes)
    log = read_log(str(p4), align=False)
    import argparse
    a = argparse.Namespace(config=None, capacity_ah=None, cells=None, chemistry=None, initial_soc=None,
                           svt_v_per_cell=None, threshold_soc=0.85)
    cfg, soc0, _n, _s = prepare(log, a)
    def skipped():
        run = run_offline(cfg, log.t_s, log.voltage_v, log.current_a, initial_soc=soc0, orders=(2,),
                          temperature_c=log.temperature_c)
        return run.skipped.get("innovation_gate", 0)
    assert skipped() == 0
    monkeypatch.setattr(robust, "CURRENT_STEP_WEIGHT", 0.0)  # the gate of before: the filter's S alone
    assert skipped() == 10


@pytest.mark.parametrize("kind", KINDS)
def test_sustained_change_widens_the_filter_and_says_so(flight, kind):
    """A sustained sag (-0.5 V/cell from 200 s on, e.g. another pack): the model, not the sample, is wrong."""
    cfg, m = flight
    t, v, i = m.t_s, m.voltage_v.copy(), m.current_a.copy()
    after = t >= 200.0
    v[after] -= 0.5 * cfg.battery.cells
    est, soc = _run(cfg, kind, t, v, i)
    assert est.widened >= 1
    assert any(key == "filter_widened" for _, key, _ in est.notices)
    first = next(tt for tt, key, _ in est.notices if key == "filter_widened")
    assert 200.0 + cfg.estimator.gate_reset_s <= first < 200.0 + cfg.estimator.gate_reset_s + 1.0
    if kind != "coulomb":  # the filters follow the voltage down; Coulomb counting has no voltage state
        assert np.nanmax(soc[t >= 260.0]) < np.nanmin(soc[(t > 190.0) & (t < 200.0)]) - 0.1


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(1e-4, 1e4), st.floats(0.0, 30.0), st.floats(-600.0, 600.0)),
                min_size=5, max_size=80),
       st.sampled_from(["default", "paper"]), st.floats(0.0, 1.0))
def test_ekf_covariance_stays_symmetric_positive_definite(steps, profile, soc0):
    """Push the EKF to its limits: intervals of 0.1 ms to 3 h, voltages from 0 to beyond full,
    currents up to the plausibility limit, any initial SoC (the SoC clamps at 0 and 1)."""
    cfg = Config()
    cfg = Config(estimator=cfg.estimator.replace(profile=profile, initial_soc=soc0, gate_reset_s=0.0))
    est = make_estimator(cfg.battery, cfg.estimator, "ekf")
    t = 0.0
    for dt, v, i in steps:
        t += dt
        est.update(t, v, i)
        p00, p01, p11 = est.p00, est.p01, est.p11
        assert all(math.isfinite(x) for x in (p00, p01, p11, est.soc, est.v_d))
        assert p00 > 0.0 and p11 > 0.0 and p00 * p11 - p01 * p01 > 0.0
        assert 0.0 <= est.soc <= 1.0


def test_debouncer_needs_time_and_samples_and_ignores_single_glitches():
    d = Debouncer(2.0, 3)
    assert not any(d.update(t, t == 5.0) for t in np.arange(0.0, 20.0, 0.1))  # one glitch: nothing
    d = Debouncer(2.0, 3)
    fired = [t for t in np.arange(0.0, 20.0, 0.1) if d.update(t, t >= 5.0 and abs(t - 6.0) > 0.05)]
    assert len(fired) == 1 and fired[0] == pytest.approx(7.0)  # a glitch inside the run does not clear it
    d = Debouncer(0.0, 1)
    assert d.update(0.0, True)  # hold 0, 1 sample: undebounced


def test_one_zero_soc_raises_no_alarm():
    mon = ThresholdMonitor(PrognosisParams(), 0.1, 0.02)
    events = [e for k in range(2000) for e in mon.check(k * 0.1, 0.0 if k == 1000 else 0.7)]
    assert events == []
    events = [e for k in range(2000) for e in mon.check(2000 * 0.1 + k * 0.1, 0.0)]
    assert [e.name for e in events][-2:] == [EV_SVT, EV_EOD]


def test_stamp_gate_single_outliers_and_clock_switch():
    ns = 1_000_000_000
    g = StampGate(back_s=1.0, forward_s=60.0, confirm=3)
    stamps = [k * ns // 10 for k in range(1, 50)]
    stamps[20] = 1 * ns // 100  # "sec = 1"-like stamp far back, once: skipped
    stamps[30] = stamps[30] + 3600 * ns  # one stamp an hour ahead: re-anchored, then the old base taken back
    out = [g.admit(s) for s in stamps]
    assert out[20].t_s is None and out[30].reason == "time_jump_forward" and out[31].reason == "bad_stamp"
    ts = [o.t_s for o in out if o.t_s is not None]
    assert len(ts) == 48 and np.all(np.diff(ts) > 0) and max(np.diff(ts)) < 0.25
    assert ts[-1] == pytest.approx(4.9 - 0.1)  # the time base is the stamps' (since the first) again
    assert g.counts["bad_stamp"] == 2
    # ArduPilot AP_DDS: us since boot, then GPS time ~1.7e9 s later: re-anchored at once, no sample lost
    g = StampGate()
    boot = [k * ns // 10 for k in range(1, 30)]
    gps = [int(1.7e9 * ns) + k * ns // 10 for k in range(30)]
    out = [g.admit(s) for s in boot + gps]
    assert [o.reason for o in out if o.reason] == ["time_jump_forward", "clock_switch"]
    ts = [o.t_s for o in out]
    assert np.allclose(np.diff(ts), 0.1) and g.missing == 0
    # a bag played again: the stamps go back and stay: restart after 3 confirmations
    out = [g.admit(s) for s in boot[:6]]
    assert [o.reason for o in out] == ["time_jump_pending"] * 3 + ["restart", "", ""]
    assert out[3].t_s == pytest.approx(0.3) and out[5].t_s == pytest.approx(0.5)
    assert g.admit(None).reason == "unset_stamp" and g.admit(-5).reason == "impossible_stamp"
    # messages missing upstream: estimated from the stamps
    g = StampGate()
    for k in list(range(10)) + list(range(20, 30)):
        g.admit(k * ns // 100)
    assert g.missing == 10  # stamps 10..19 never came


def test_log_times_stamp_faults_and_units():
    t = np.arange(0.0, 100.0, 0.1)
    v, i = np.full_like(t, 16.0), np.full_like(t, 10.0)
    spike = t.copy()
    spike[300] += 1e6
    log = finalize(spike, v, i, fmt="csv", source="x")
    assert len(log) == 999 and log.dropped["bad_stamp"] == 1 and log.duration_s == pytest.approx(99.9)
    switch = np.where(np.arange(len(t)) >= 500, t + 1.7e9, t)
    log = finalize(switch, v, i, fmt="csv", source="x")
    assert len(log) == 1000 and log.duration_s == pytest.approx(99.9, abs=1e-3)
    assert any("clock source switched" in w for w in log.warnings)
    assert np.all(np.diff(clean_times(switch, np.ones(len(t), bool))[0]) > 0)
    for f, unit in ((1e3, "ms"), (1e6, "us"), (1e9, "ns")):
        factor, warn, err = check_time_units(t * f)
        assert factor == pytest.approx(1 / f) and unit in warn and err is None
    assert check_time_units(t) == (1.0, None, None)
    assert check_time_units(np.arange(10) * 1e-7)[2] is not None  # 10 MHz: refused


# --------------------------------------------------------------------------- replay: units and pack
@pytest.fixture(scope="module")
def csv_flight(tmp_path_factory):
    from uav_prognosis.logs.synthetic import synthetic_flight
    log = synthetic_flight(600, 10, soc0=0.95, seed=3)
    return tmp_path_factory.mktemp("robust"), log


def _write(path, t, v, i):
    with open(path, "w") as f:
        f.write("time_s,voltage_v,current_a\n")
        for a, b, c in zip(t, v, i):
            f.write(f"{float(a)!r},{float(b)!r},{float(c)!r}\n")
    return str(path)


def _fe(summary):
    return [math.nan if p["fe_s"] is None else p["fe_s"] for p in summary["predictions"]]


def _replay(capsys, path, *extra):
    import json

    from uav_prognosis.cli import main
    rc = main(["replay", path, "--format", "csv", "--capacity-ah", "11", "--initial-soc", "0.95", "--json", *extra])
    out, err = capsys.readouterr()
    return rc, (json.loads(out) if rc == 0 else None), err


def test_a_short_epoch_log_is_read_in_the_unit_its_first_stamp_is_unix_time_in(tmp_path, capsys):
    """30 s at 100 Hz in epoch ns also reads as us at 0.1 Hz for 8 h (both plausible): it was taken as us, each
    interval 1000 times too long and the charge counted with it; epoch us as ms, epoch ms as s, the same."""
    k = np.arange(3000)
    for f, unit in ((1e3, "ms"), (1e6, "us"), (1e9, "ns")):
        t = (1.7e9 + k * 0.01) * f
        factor, warn, err = check_time_units(t - t[0], t0=float(t[0]))
        assert factor == pytest.approx(1 / f) and f"looks like {unit}" in warn and err is None, (unit, warn)
        if f > 1e3:  # relative us/ns at 100 Hz, not ms/us at 0.1 Hz (relative ms at 100 Hz still reads as s)
            assert check_time_units(t - t[0], t0=0.0)[0] == pytest.approx(1 / f), unit
    assert check_time_units(1.7e9 + k * 0.01, t0=0.0) == (1.0, None, None)  # seconds stay seconds
    assert check_time_units(k * 1.0, t0=1.7e9) == (1.0, None, None)  # (1 Hz: plausible in ms as well)
    from uav_prognosis.logs.synthetic import synthetic_flight
    log = synthetic_flight(50, 100, soc0=0.95, seed=3)
    rc, ref, _ = _replay(capsys, _write(tmp_path / "s.csv", log.t_s, log.voltage_v, log.current_a), "--cells", "4")
    rc2, got, err = _replay(capsys, _write(tmp_path / "ns.csv", 1.7e18 + np.round(log.t_s * 1e9), log.voltage_v,
                                           log.current_a), "--cells", "4")
    assert rc == rc2 == 0 and "looks like ns" in err, err
    assert got["duration_s"] == pytest.approx(ref["duration_s"], rel=1e-6)
    assert got["final_soc"] == pytest.approx(ref["final_soc"], abs=1e-6)


def test_replay_wrong_cells_and_current_units_are_refused_with_a_hint(csv_flight, capsys):
    d, log = csv_flight
    p = _write(d / "ok.csv", log.t_s, log.voltage_v, log.current_a)
    rc, _, err = _replay(capsys, p, "--cells", "12")
    assert rc == 2 and "wrong --cells?" in err and "4S" in err and err.count("error:") == 1
    p = _write(d / "amps.csv", log.t_s, log.voltage_v, log.current_a * 0 + 1e6)
    rc, _, err = _replay(capsys, p, "--cells", "4")
    assert rc == 2 and "wrong units" in err


def test_replay_converts_time_units_with_a_warning(csv_flight, capsys):
    d, log = csv_flight
    rc, ref, _ = _replay(capsys, _write(d / "s.csv", log.t_s, log.voltage_v, log.current_a), "--cells", "4")
    assert rc == 0
    for f, unit in ((1e3, "ms"), (1e9, "ns")):
        rc, got, err = _replay(capsys, _write(d / f"{unit}.csv", log.t_s * f, log.voltage_v, log.current_a),
                               "--cells", "4")
        assert rc == 0 and f"looks like {unit}" in err
        assert _fe(got) == pytest.approx(_fe(ref), rel=1e-6, nan_ok=True)


def test_replay_one_sentinel_sample_changes_nothing_and_is_reported(csv_flight, capsys):
    d, log = csv_flight
    rc, ref, _ = _replay(capsys, _write(d / "s.csv", log.t_s, log.voltage_v, log.current_a), "--cells", "4")
    for k, (gv, gi) in enumerate([(3.4e38, None), (None, -1e6), (0.01, None), (None, 300.0)]):
        v, i = log.voltage_v.copy(), log.current_a.copy()
        j = 2000 + 37 * k
        if gv is not None:
            v[j] = gv
        if gi is not None:
            i[j] = gi
        rc, got, err = _replay(capsys, _write(d / f"g{k}.csv", log.t_s, v, i), "--cells", "4")
        assert rc == 0 and "warning:" in err
        assert sum(got["skipped"].values()) == 1
        assert [e["name"] for e in got["events"]] == [e["name"] for e in ref["events"]]
        assert _fe(got) == pytest.approx(_fe(ref), rel=0.01, nan_ok=True)  # the target: <= 1 %
