"""Property: the default EKF's rows path (``core/ekf_rows.py``) equals ``ResistanceEKF.update`` bit for bit on any
input and any estimator/battery parameters that change the per-sample path (test_ekf_rows.py: fixed flights at the
defaults).  Hypothesis draws a slice of the simulated flight (1, 10, 100, 200 Hz) or of a real DJI flight, an epoch
or negative time offset, the current's sign convention, a temperature column, up to a dozen faults (faults.py's
value glitches, scaled samples, stamp faults, bursts, held values, time jumps forward and back, deleted stretches,
a pack swap, temperature steps and NaN stretches, duplicated stamps, sign flips) and parameters
(spike_hold, unrested_start, adapt_step_sigmas 0, transient_noise, capacity_evidence, adapt_block_s, max_dt_s,
gate_chi2, gate_reset_s, the plausibility limits, r_int 0, short R_d C_d, r_temp_coeff_k 0, capacity_rel_std 0,
soh, a 2- and 3-coefficient OCV).  Checked: every row's estimate at float64, the final ``state()``, skips and
notices; for the replay itself (run_offline fast_rows True against False) the predictions and events as well."""
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, target
from hypothesis import strategies as st

from uav_prognosis import faults
from uav_prognosis.core import ekf_rows
from uav_prognosis.core.estimator_base import make_estimator
from uav_prognosis.core.pipeline import run_offline
from uav_prognosis.core.predictor_base import build_predictors
from uav_prognosis.core.robust import SpikeHold

pytestmark = pytest.mark.filterwarnings("ignore::RuntimeWarning")

_FLIGHTS: dict = {}


def _flight(src):
    """(cfg, initial SoC or None, t, v, i, temperature or None) of a base flight (cached)."""
    if src not in _FLIGHTS:
        if isinstance(src, float):
            fl = faults.simulated_flight(rate_hz=src, until_s=min(900.0, 3000.0 / src))
            _FLIGHTS[src] = (fl.cfg, None, fl.t, fl.v, fl.i, None)
        else:
            import argparse

            from uav_prognosis.log_replay import prepare
            from uav_prognosis.logs import read_log
            path = faults.FLIGHTS_DIR / "dji_phantom3" / f"{src}.csv"
            if not path.exists():
                pytest.skip(f"{path} missing (../shared/data/flights)")
            log = read_log(str(path))
            a = argparse.Namespace(config=None, capacity_ah=None, cells=None, chemistry=None, initial_soc=None,
                                   svt_v_per_cell=None, threshold_soc=None)
            cfg, soc0, _, _ = prepare(log, a)
            _FLIGHTS[src] = (cfg, soc0, log.t_s, log.voltage_v, log.current_a, log.temperature_c)
    return _FLIGHTS[src]


KINDS = ("v", "i", "v_scaled", "i_scaled", "stamp", "burst", "hold", "forward", "back", "gap", "swap", "temp",
         "temp_nan", "duplicate", "sign")
FAULT = st.tuples(st.floats(0.0, 1.0), st.sampled_from(KINDS), st.integers(0, 10 ** 6))
ESTIMATOR = st.fixed_dictionaries({}, optional={
    "spike_hold": st.booleans(), "unrested_start": st.booleans(), "adapt_step_sigmas": st.sampled_from([0.0, 1.0]),
    "transient_noise": st.just(1.0), "capacity_evidence": st.booleans(),
    "adapt_block_s": st.sampled_from([0.25, 0.37, 3.0, 0.1]), "max_dt_s": st.sampled_from([0.5, 0.05]),
    "gate_chi2": st.sampled_from([1.0, 4.0, 1e12]), "gate_reset_s": st.sampled_from([0.1, 0.0]),
    "initial_soc_std": st.sampled_from([0.05, 0.001]), "r_scale_q": st.sampled_from([0.0, 1e-2]),
    "adapt_soc_std_gate": st.sampled_from([0.5, 0.01]), "light_load_c": st.sampled_from([5.0, 0.0]),
    "unrested_rest_s": st.just(0.5), "max_c_rate": st.just(2.0), "min_v_per_cell": st.just(3.9),
    "max_v_above_full_per_cell": st.just(0.0)})
BATTERY = st.fixed_dictionaries({}, optional={
    "r_int_ohm": st.sampled_from([0.0, 0.1]), "r_d_ohm": st.sampled_from([1e-4, 0.2]),
    "c_d_f": st.sampled_from([1.0, 1e5]), "r_temp_coeff_k": st.just(0.0),
    "capacity_rel_std": st.sampled_from([0.0, 0.5]), "soh": st.just(0.7),
    "ocv_lambdas": st.sampled_from([(3.4, 0.8, 0.2), (3.3, 0.9)])})


def _with_faults(t, v, i, temp, fault_list, offset, negate):
    t, v, i = t + offset, v.copy(), -i if negate else i.copy()
    temp = None if temp is None else temp.copy()
    for frac, kind, n in fault_list:
        m = len(t)
        k = min(m - 1, int(frac * m))
        if kind == "v":
            v[k] = faults.VOLTAGE_GLITCHES[n % len(faults.VOLTAGE_GLITCHES)]
        elif kind == "i":
            i[k] = faults.CURRENT_GLITCHES[n % len(faults.CURRENT_GLITCHES)]
        elif kind == "v_scaled":
            v[k] *= (0.5, 0.8, 1.2, 2.0, 10.0, -1.0, 0.99, 1.01)[n % 8]
        elif kind == "i_scaled":
            i[k] *= (0.5, 0.8, 1.2, 2.0, 10.0, -1.0, 0.0, 3.0)[n % 8]
        elif kind == "stamp":
            t, v, i = faults.stamp_fault(t, v, i, k, faults.STAMP_FAULTS[n % len(faults.STAMP_FAULTS)])
        elif kind == "burst":
            if n % 2:
                v[k:k + 1 + n % 30] = faults.VOLTAGE_GLITCHES[n % len(faults.VOLTAGE_GLITCHES)]
            else:
                i[k:k + 1 + n % 30] = faults.CURRENT_GLITCHES[n % len(faults.CURRENT_GLITCHES)]
        elif kind == "hold":  # a logger's held fields
            v[k:k + 1 + n % 50], i[k:k + 1 + n % 50] = v[k], i[k]
        elif kind == "forward":  # a clock switch, a gap, a sub-microsecond step
            t[k:] += (0.3, 6.0, 100.0, 3.156e7, 1e-7)[n % 5]
        elif kind == "back":
            t[k:] -= (0.3, 6.0, 100.0, 1e-7)[n % 4]
        elif kind == "gap" and m > 2 + n % 200:
            keep = np.ones(m, bool)
            keep[k:k + 1 + n % 200] = False
            t, v, i = t[keep], v[keep], i[keep]
            temp = None if temp is None else temp[keep]
        elif kind == "swap":
            v[k:] += (0.8, -0.8, 2.0, -0.2)[n % 4]
        elif kind == "temp":
            temp = np.full(m, np.nan) if temp is None else temp
            temp[k:] = (25.0, -10.0, 45.0, 18.5, math.inf)[n % 5]
        elif kind == "temp_nan" and temp is not None:
            temp[k:k + 1 + n % 20] = np.nan
        elif kind == "duplicate":
            t[k:k + 1 + n % 5] = t[k]
        elif kind == "sign":
            i[k:k + 1 + n % 5] *= -1.0
    return t, v, i, temp


def _input(data, real_ok=True):
    src = data.draw(st.sampled_from([1.0, 10.0, 100.0, 200.0] + (["phantom3_1", "phantom3_5"] if real_ok else [])))
    cfg, soc0, t, v, i, temp = _flight(src)
    n = len(t)
    a = data.draw(st.integers(0, n - 2))
    b = min(n, a + data.draw(st.integers(2, 2000)))
    t, v, i = t[a:b], v[a:b], i[a:b]
    temp = None if temp is None else temp[a:b]
    if temp is None and data.draw(st.booleans()):
        temp = np.full(len(t), 25.0)
    t, v, i, temp = _with_faults(t, v, i, temp, data.draw(st.lists(FAULT, max_size=12)),
                                 data.draw(st.sampled_from([0.0, 1.7e9, -50.0])), data.draw(st.booleans()))
    battery = data.draw(BATTERY)
    if "ocv_lambdas" in battery:  # (a polynomial OCV: its log term off, so it rises)
        battery["ocv_lambda_ln"] = 0.0
    cfg = cfg.with_overrides({"estimator": data.draw(ESTIMATOR), "battery": battery})
    soc0 = data.draw(st.sampled_from([soc0, 1.0, 0.5, 0.0]))
    return cfg, soc0, t, v, i, temp


def _plain(x):
    """A state value in a comparable form (NaN equal to NaN, objects by their contents)."""
    if isinstance(x, float):
        return "nan" if x != x else x.hex()
    if isinstance(x, SpikeHold):
        return ("spike", _plain(x.pending), _plain(x.v_last))
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "__dict__") and not isinstance(x, type):  # (capacity evidence: its windows and sums)
        return type(x).__name__, _plain({k: v for k, v in vars(x).items() if k != "ocv"})
    return x


def _settings(n):
    return settings(max_examples=n, deadline=None, derandomize=True, database=None,
                    suppress_health_check=list(HealthCheck))


@_settings(150)
@given(st.data())
def test_rows_path_equals_update_on_any_input_and_parameters(data):
    cfg, soc0, t, v, i, temp = _input(data)
    ref = make_estimator(cfg.battery, cfg.estimator, None, soc0)
    est = make_estimator(cfg.battery, cfg.estimator, None, soc0)
    assert ekf_rows.applies(est)
    fin = np.flatnonzero(np.isfinite(t))
    t0 = float(t[fin[0]]) if len(fin) else 0.0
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
    # (run_offline's plain block: every value passes the value checks, run_rows skips them per row)
    plain = tc is None and ekf_rows.plain_block(est, t - t0, v, i)
    k, hit, _ = ekf_rows.run_rows(est, tl, vl, il, tc, t0, 0, n, math.inf, -math.inf, ks, ss, vs, ms,
                                  (math.nan,) * 3, plain)
    del est.update
    assert (k, hit) == (n, False)
    target(float(n - slow[0]), label="rows the rows path took")  # (drawn towards inputs it mostly takes)
    got = [(ss[j], vs[j], ms[j]) if ks[j] else None for j in range(n)]
    bad = [j for j in range(n) if _plain(got[j]) != _plain(want[j])]
    assert not bad, f"{len(bad)} rows differ, first {bad[0]}: {got[bad[0]]} != {want[bad[0]]}"
    assert _plain(est.state()) == _plain(ref.state())
    assert (est.skipped, est.notices, est.gaps, est.widened) == (ref.skipped, ref.notices, ref.gaps, ref.widened)


@_settings(40)
@given(st.data())
def test_replay_with_rows_path_equals_reference_on_any_input(data):
    cfg, soc0, t, v, i, temp = _input(data, real_ok=False)
    cfg = cfg.with_overrides({"prognosis": {"decision_threshold_soc": data.draw(st.sampled_from([0.95, 0.8, 0.3])),
                                            "update_period_s": data.draw(st.sampled_from([0.1, 1.0, 7.0]))}})
    a, b = (run_offline(cfg, t, v, i, initial_soc=soc0, temperature_c=temp, fast_rows=fast,
                        predictors=build_predictors(cfg, ["wls1", "model"])) for fast in (True, False))
    for f in ("kept", "soc", "soc_var", "v_est", "t_s"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    assert [p.to_dict() for p in a.predictions] == [p.to_dict() for p in b.predictions]
    assert [e.to_dict() for e in a.events] == [e.to_dict() for e in b.events]
    assert (a.skipped, a.gaps, a.notices, a.widened, a.final_soc) == (b.skipped, b.gaps, b.notices, b.widened,
                                                                      b.final_soc)
    assert _plain(a.estimator.state()) == _plain(b.estimator.state())
