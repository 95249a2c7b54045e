"""A start that is not at rest (issue 9 item 5): the simulated pack is loaded, rests briefly
unlogged, then the log starts at ground idle before the flight (bench/bench_unrested.py).

Read through the OCV, the first voltage of such a log misses the polarisation still decaying
(0.36 V on the 4S reference pack after 300 s at 25 A and 10 s of rest: 0.27 of SoC on the flat
part of the curve).  ``estimator.unrested_start``: the light-load samples from the first are fitted
with the RC pair's own relaxation; a significant polarisation sets the SoC from the relaxed voltage
at the first load; a rested pack or an idle shorter than ``estimator.unrested_rest_s`` changes
nothing.
"""
from __future__ import annotations

import importlib.util
import pathlib

import numpy as np
import pytest

from uav_prognosis.core.pipeline import run_offline
from uav_prognosis.log_replay import prepare

ROOT = pathlib.Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("bench_unrested", ROOT / "bench" / "bench_unrested.py")
B = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(B)
_log, _replay, _err_at_load = B.unrested_log, B.replay, B.worst_after
RATE_HZ = B.RATE_HZ


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("rest_s,idle_s", [(10.0, 20.0), (10.0, 30.0), (30.0, 30.0)])
def test_a_recovering_voltage_at_idle_is_read_as_polarisation_not_charge(rest_s, idle_s, seed):
    log, soc, k = _log(rest_s=rest_s, idle_s=idle_s, seed=seed)
    _, soc0, off = _replay(log, unrested_start=False)
    assert soc0 < soc[0] - 0.1  # the first voltage through the OCV: far too low
    _, _, on = _replay(log)  # the defaults
    assert _err_at_load(off, soc, k) > 0.1
    assert _err_at_load(on, soc, k) < 0.05
    assert any(key == "unrested_start" for _t, key, _s in on.notices)


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("rest_s,idle_s", [(3600.0, 12.0), (3600.0, 60.0), (120.0, 30.0)])
def test_a_rested_pack_is_left_alone(rest_s, idle_s, seed):
    """No polarisation to speak of: bit for bit the filter without the unrested start."""
    log, _soc, _k = _log(rest_s=rest_s, idle_s=idle_s, seed=seed)
    _, _, off = _replay(log, unrested_start=False)
    _, _, on = _replay(log)
    assert np.array_equal(on.soc, off.soc) and np.array_equal(on.soc_var, off.soc_var)
    assert not any(key == "unrested_start" for _t, key, _s in on.notices)


@pytest.mark.parametrize("kind", ["v+0.3", "v-0.3", "v*0.9", "v*1.03", "i*-1", "i=5"])
def test_one_bad_sample_never_makes_a_rested_pack_unrested(kind):
    """A single glitch anywhere in a rested pack's idle: the same answer as without the unrested start."""
    log, _soc, k = _log(rest_s=3600.0, idle_s=40.0)
    cfg, soc0, _notes, _src = prepare(log, B.replay_args())
    off_cfg = cfg.with_overrides({"estimator": {"unrested_start": False}})
    for pos in np.linspace(1, k - 2, 8).astype(int):
        v, i = log.voltage_v.copy(), log.current_a.copy()
        if kind[0] == "v":
            v[pos] = v[pos] + float(kind[2:]) if kind[1] in "+-" else v[pos] * float(kind[2:])
        else:
            i[pos] = -i[pos] if kind == "i*-1" else 5.0
        on = run_offline(cfg, log.t_s, v, i, initial_soc=soc0)
        off = run_offline(off_cfg, log.t_s, v, i, initial_soc=soc0)
        assert np.array_equal(on.soc, off.soc), pos
        assert not any(key == "unrested_start" for _t, key, _s in on.notices)


def test_an_idle_shorter_than_unrested_rest_s_changes_nothing():
    """The DJI logs start 2-3 s before take-off: bit for bit the filter without the unrested start."""
    log, _soc, _k = _log(rest_s=10.0, idle_s=5.0)
    _, _, off = _replay(log, unrested_start=False)
    _, _, on = _replay(log)
    assert np.array_equal(on.soc, off.soc) and np.array_equal(on.soc_var, off.soc_var)
    assert not any(key == "unrested_start" for _t, key, _s in on.notices)


def test_held_readings_are_not_new_information():
    """A log whose rows repeat the battery fields (10 Hz rows, 1 Hz readings) counts each reading once:
    the same answer as the log of the readings alone."""
    log, _soc, k = _log(rest_s=10.0, idle_s=30.0)
    from uav_prognosis.core.estimator_base import make_estimator
    cfg, soc0, _notes, _src = prepare(log, B.replay_args())
    held = make_estimator(cfg.battery, cfg.estimator, initial_soc=soc0)
    for j in range(k):  # each reading held for 10 rows
        r = j - j % 10
        held.update(float(log.t_s[j]), float(log.voltage_v[r]), float(log.current_a[r]))
    assert held._rx[4] == k // 10  # distinct readings counted


@pytest.mark.parametrize("kind", ["ekf", "ekf_health"])
def test_the_node_starts_the_same_way(kind):
    """battery_estimator's logic on the same samples (float32 as BatteryState carries them) gives the
    offline estimates: one code path, online and offline."""
    pytest.importorskip("rclpy")
    from uav_prognosis import ros_conversions as conv
    from uav_prognosis.nodes.base import ThrottledWarnings
    from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings

    log, _soc, k_load = _log(rest_s=10.0, idle_s=40.0, flight_s=30.0)
    n = len(log.t_s)
    v = log.voltage_v.astype(np.float32).astype(float)
    i = log.current_a.astype(np.float32).astype(float)
    t = np.arange(n) / RATE_HZ
    cfg, soc0, _notes, _src = prepare(log, B.replay_args())
    cfg = cfg.with_overrides({"estimator": {"kind": kind, "initial_soc": soc0}})  # the node's initial SoC
    off = run_offline(cfg, t, v, i)
    est = EstimatorLogic(cfg, EstimatorSettings(), ThrottledWarnings(lambda s: None))
    t0 = 1_700_000_000 * conv.NS_PER_S
    node = []
    for k in range(n):
        msg = conv.sim_battery_state(t0 + k * 100_000_000, v[k], i[k], cfg.battery.cells, "pack", cfg.battery.capacity_ah)
        out = est.on_battery_state(msg, lambda: 0)
        node.append(np.nan if out is None else out.soc)
    node = np.array(node, dtype=np.float32)
    assert np.array_equal(node[k_load:], off.soc[k_load:])
    assert abs(float(off.soc[k_load + 10]) - soc0) > 0.1  # the unrested start did act here


def test_replay_says_so(tmp_path, capsys):
    """`uav-prognosis replay` of such a log warns that it read the start as unrested (and the summary
    keeps the warning)."""
    import json

    from uav_prognosis.cli import main
    log, soc, k = _log(rest_s=10.0, idle_s=30.0)
    path = tmp_path / "unrested.csv"
    np.savetxt(path, np.column_stack([log.t_s, log.voltage_v, log.current_a]), delimiter=",",
               header="time_s,voltage_v,current_a", comments="", fmt="%.5f")
    assert main(["replay", str(path), "--capacity-ah", "11", "--cells", "4", "--json"]) == 0
    out = capsys.readouterr()
    s = json.loads(out.out)
    assert any("polarisation decaying" in w for w in s["warnings"])
    assert "polarisation decaying" in out.err
    assert abs(s["final_soc"] - soc[-1]) < 0.05


@pytest.mark.parametrize("kind", ["ekf", "ekf_health"])
def test_switching_it_off_at_run_time_takes_effect(kind):
    """`ros2 param set /battery_estimator estimator.unrested_start false` during the idle: the node
    rebuilds its estimator with the new configuration and restores the state (EstimatorLogic.reconfigure);
    the stretch collected so far must not carry the unrested start on (it did: the SoC was read off
    the relaxed voltage at the first load all the same).  The answer is the filter's without it."""
    from uav_prognosis.core.estimator_base import make_estimator
    log, _soc, k = _log(rest_s=10.0, idle_s=30.0, flight_s=30.0)
    cfg, soc0, _notes, _src = prepare(log, B.replay_args())
    cfg = cfg.with_overrides({"estimator": {"kind": kind}})
    off = cfg.with_overrides({"estimator": {"unrested_start": False}})

    def run(switch_at):
        est = make_estimator(cfg.battery, cfg.estimator, initial_soc=soc0)
        out = []
        for j in range(len(log.t_s)):
            if j == switch_at:
                new = make_estimator(off.battery, off.estimator, initial_soc=soc0)
                new.restore(est.state_with_common())
                est = new
            est.update(float(log.t_s[j]), float(log.voltage_v[j]), float(log.current_a[j]))
            out.append(est.soc)
        return np.array(out), est

    ref, ref_est = run(0)
    for switch_at in (k // 2, k - 1):
        soc, est = run(switch_at)
        assert not any(key == "unrested_start" for _t, key, _s in est.notices)
        assert np.array_equal(soc, ref)
    on, on_est = run(len(log.t_s))  # never switched: it does act on this log
    assert any(key == "unrested_start" for _t, key, _s in on_est.notices)
    assert abs(on[k + 10] - ref[k + 10]) > 0.1


@pytest.mark.parametrize("rate_hz", [10.0, 1.0])
@pytest.mark.parametrize("spike_a", [5.0, 30.0, -5.0])
def test_a_one_sample_current_spike_in_the_idle_is_not_the_first_load(rate_hz, spike_a):
    """A current reading that jumps for one sample while the voltage does not follow (the spike hold's
    suspect) early in an unrested pack's idle: it ended the light-load stretch before unrested_rest_s,
    so the unrested start never acted (0.24 of SoC off at the first load, as without it).  Now the next
    sample decides, as for the spike hold: back at idle, the stretch goes on."""
    log, soc, k = _log(rest_s=10.0, idle_s=30.0, flight_s=30.0, rate_hz=rate_hz)
    cfg, soc0, _notes, _src = prepare(log, B.replay_args())
    i = log.current_a.copy()
    i[int(5.0 * rate_hz)] = spike_a
    on = run_offline(cfg, log.t_s, log.voltage_v, i, initial_soc=soc0)
    assert any(key == "unrested_start" for _t, key, _s in on.notices)
    assert any(key == "current_spike" for _t, key, _s in on.notices)
    assert _err_at_load(on, soc, k) < 0.05


def test_a_light_load_stretch_is_read_within_five_time_constants():
    """A log that never leaves light load (a big pack flown gently: 0.1 C for 20 min) stops fitting
    after UNRESTED_WINDOW_TAU time constants: the unrested pack's polarisation is read then (as at a
    first load), a rested pack's answer is the filter's without the unrested start, bit for bit, and
    the rest of the flight runs without the fit."""
    from uav_prognosis.core.estimator_base import make_estimator
    from uav_prognosis.core.estimators import BatteryEKF
    log, soc, k = _log(rest_s=10.0, idle_s=1200.0, flight_s=1.0)
    cfg, soc0, _notes, _src = prepare(log, B.replay_args())
    est = make_estimator(cfg.battery, cfg.estimator, initial_soc=soc0)
    window = BatteryEKF.UNRESTED_WINDOW_TAU * cfg.battery.r_d_ohm * cfg.battery.c_d_f
    ended = None
    for t, v, i in zip(log.t_s[:k], log.voltage_v[:k], log.current_a[:k]):
        est.update(float(t), float(v), float(i))
        if ended is None and getattr(est, "_rx", None) is None:
            ended = float(t) - float(log.t_s[0])
    assert ended is not None and window < ended <= window + 2.0 / RATE_HZ, (ended, window)
    assert any(key == "unrested_start" for _t, key, _s in est.notices)
    assert abs(est.soc - soc[k - 1]) < 0.05
    rested, _soc, kr = _log(rest_s=3600.0, idle_s=1200.0, flight_s=1.0)
    _, _, off = _replay(rested, unrested_start=False)
    _, _, on = _replay(rested)
    assert np.array_equal(on.soc, off.soc) and np.array_equal(on.soc_var, off.soc_var)
