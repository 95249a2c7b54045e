"""The default EKF's rows path (``core/ekf_rows.py``, what ``replay`` runs) equals ``estimator.update`` sample by
sample, bit for bit: real DJI flights (with their temperature), the simulator, a long 200 Hz log and a log full of
glitches; every estimate at float64, the final ``state()``, and the whole replay (predictions, events, counters)."""
import argparse
import math

import numpy as np
import pytest

from uav_prognosis import faults
from uav_prognosis.core import ekf_rows
from uav_prognosis.core.estimator_base import make_estimator
from uav_prognosis.core.params import Config
from uav_prognosis.core.pipeline import run_offline
from uav_prognosis.core.predictor_base import build_predictors
from uav_prognosis.core.robust import SpikeHold

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")


def _real(name):
    from uav_prognosis.log_replay import prepare
    from uav_prognosis.logs import read_log
    d = faults.FLIGHTS_DIR
    path = {"dji_mini2": d / "dji_mini2" / "flight.csv", "dji_phantom4pro": d / "dji_phantom4pro" / "flight.csv"}.get(
        name, d / "dji_phantom3" / f"{name}.csv")
    if not path.exists():
        pytest.skip(f"{path} missing (../shared/data/flights)")
    log = read_log(str(path))
    a = argparse.Namespace(config=None, capacity_ah=2.25 if name == "dji_mini2" else None,
                           cells=2 if name == "dji_mini2" else None, chemistry="lihv" if name == "dji_mini2" else None,
                           initial_soc=None, svt_v_per_cell=None, threshold_soc=None)
    cfg, soc0, _, _ = prepare(log, a)
    return cfg, soc0, log.t_s, log.voltage_v, log.current_a, log.temperature_c


def _simulated(rate_hz=100.0, glitches=False):
    fl = faults.simulated_flight(rate_hz=rate_hz)
    t, v, i = fl.t.copy(), fl.v.copy(), fl.i.copy()
    temp = None
    if glitches:  # every kind of sample the rows path hands to update(): skips, gate failures, spikes, gaps
        rng = np.random.default_rng(3)
        n = len(t)
        v[rng.choice(n, 40, replace=False)] = np.nan
        i[rng.choice(n, 20, replace=False)] = 65.535  # a sentinel (UINT16_MAX mA)
        v[rng.choice(n, 20, replace=False)] *= 0.8  # fails the innovation gate
        i[rng.choice(n, 20, replace=False)] = 0.0  # one-sample current dropouts (the spike hold)
        i[rng.choice(n, 10, replace=False)] = 1e6  # implausible
        a, b, c = n // 20, n // 8, n // 3
        t[a:a + 4] = t[a - 1]  # time not increasing
        t[b:] += 12.0  # a gap over max_dt_s
        v[c:c + n // 50] -= 1.5  # a sustained sag: the gate widens the filter
        temp = np.full(n, np.nan)
        temp[n // 5:] = 25.0
        temp[n // 2:] = 18.5
    return fl.cfg, fl.initial_soc, t, v, i, temp


def _long_200hz(tmp_path, rows=120_000):
    from uav_prognosis.logs import read_log
    from uav_prognosis.logs.synthetic import write_long_flight_csv
    p = tmp_path / "long.csv"
    write_long_flight_csv(p, rows)
    log = read_log(str(p))
    cfg = Config().with_overrides({"battery": {"capacity_ah": 100.0, "cells": 4}})
    return cfg, 1.0, log.t_s, log.voltage_v, log.current_a, None


def _plain(x):
    """A state value in a comparable form (NaN equal to NaN, the spike hold by its contents)."""
    if isinstance(x, float):
        return "nan" if x != x else x.hex()
    if isinstance(x, SpikeHold):
        return ("spike", _plain(x.pending), _plain(x.v_last))
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


DATA = ["phantom3_1", "phantom3_5", "dji_mini2", "dji_phantom4pro", "sim100", "sim10_glitches", "sim100_glitches",
        "long200"]


def _data(name, tmp_path):
    if name == "long200":
        return _long_200hz(tmp_path)
    if name.startswith("sim"):
        rate = float(name[3:].split("_")[0])
        return _simulated(rate, name.endswith("glitches"))
    return _real(name)


@pytest.mark.parametrize("name", DATA)
def test_rows_path_equals_update_sample_by_sample(name, tmp_path):
    cfg, soc0, t, v, i, temp = _data(name, tmp_path)
    if name in ("sim100", "long200", "dji_mini2"):
        _rows_equal_update(name, cfg, soc0, t, v, i, None, plain=True)  # (no temperature: the plain rows path)
    _rows_equal_update(name, cfg, soc0, t, v, i, temp)


def _rows_equal_update(name, cfg, soc0, t, v, i, temp, plain=False):
    ref = make_estimator(cfg.battery, cfg.estimator, None, soc0)
    est = make_estimator(cfg.battery, cfg.estimator, None, soc0)
    assert ekf_rows.applies(est)
    t0 = float(t[np.flatnonzero(np.isfinite(t))[0]])
    tl, vl, il = t.tolist(), v.tolist(), i.tolist()
    tc = None if temp is None else temp.tolist()
    want = []
    for k in range(len(tl)):
        if tc is not None and tc[k] == tc[k]:
            ref.set_temperature(tc[k])
        e = ref.update(tl[k] - t0, vl[k], il[k])
        want.append(None if e is None else (e.soc, e.soc_var, e.v_est_v))
    n = len(tl)
    ks, ss, vs, ms = [False] * n, [math.nan] * n, [math.nan] * n, [math.nan] * n
    slow = [0]
    upd = est.update

    def counted(*a):
        slow[0] += 1
        return upd(*a)

    est.update = counted
    if plain:  # every value passes the estimator's value checks: run_rows skips them per row
        assert ekf_rows.plain_block(est, t - t0, v, i)
    k, hit, _ = ekf_rows.run_rows(est, tl, vl, il, tc, t0, 0, n, math.inf, -math.inf, ks, ss, vs, ms,
                                  (math.nan,) * 3, plain)
    del est.update
    assert (k, hit) == (n, False)
    assert ks == [w is not None for w in want]
    got = [(ss[j], vs[j], ms[j]) if ks[j] else None for j in range(n)]
    bad = [j for j in range(n) if got[j] != want[j]]
    assert not bad, f"{len(bad)} rows differ, first {bad[0]}: {got[bad[0]]} != {want[bad[0]]}"
    assert _plain(est.state()) == _plain(ref.state())
    assert est.skipped == ref.skipped and est.notices == ref.notices
    if name.endswith("glitches"):  # every fallback happened
        for key in ("bad_voltage", "sentinel_current", "implausible_current", "non_increasing_time",
                    "innovation_gate", "current_spike"):
            assert ref.skipped[key] > 0, key
        assert ref.widened and ref.gaps
    # the rows path, not update(), took most samples (a 1 Hz log closes a block at every sample)
    if name not in ("phantom3_1", "phantom3_5"):
        assert slow[0] < 0.5 * n, (slow[0], n)


@pytest.mark.parametrize("name", ["phantom3_1", "dji_mini2", "sim100_glitches", "long200"])
def test_replay_with_rows_path_equals_reference(name, tmp_path):
    cfg, soc0, t, v, i, temp = _data(name, tmp_path)
    cfg = cfg.with_overrides({"prognosis": {"decision_threshold_soc": 0.8}})
    runs = [run_offline(cfg, t, v, i, initial_soc=soc0, temperature_c=temp, fast_rows=fast,
                        predictors=build_predictors(cfg, ["wls1", "wls2", "model"])) for fast in (True, False)]
    a, b = runs
    for f in ("kept", "soc", "soc_var", "v_est", "t_s"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert len(b.predictions) > 3
    assert [p.to_dict() for p in a.predictions] == [p.to_dict() for p in b.predictions]
    assert [e.to_dict() for e in a.events] == [e.to_dict() for e in b.events]
    assert (a.skipped, a.gaps, a.notices, a.widened, a.final_soc) == (b.skipped, b.gaps, b.notices, b.widened,
                                                                      b.final_soc)
    assert _plain(a.estimator.state()) == _plain(b.estimator.state())
