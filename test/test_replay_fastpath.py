"""The batched ``run_offline`` (the replay fast path) gives exactly what stepping the pipeline gives."""
import numpy as np
import pytest

from uav_prognosis.core.params import Config
from uav_prognosis.core.pipeline import run_offline
from uav_prognosis.logs.synthetic import synthetic_flight


def _data(seed=0, damage=True):
    log = synthetic_flight(700, 5, soc0=0.97, seed=seed)
    t, v, i = log.t_s.copy(), log.voltage_v.copy(), log.current_a.copy()
    if damage:
        rng = np.random.default_rng(seed)
        v[rng.choice(len(v), 30, replace=False)] = np.nan  # skipped and counted
        i[rng.choice(len(i), 10, replace=False)] = np.inf
        t[400:405] = t[395]  # time not increasing
        t[1500:] += 40.0  # a gap
        t[0] = np.nan  # first sample without a time: t0 comes from the next
    return t, v, i


def _same(a, b):
    for name in ("t_s", "soc", "soc_var", "v_est"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name), err_msg=name)
    assert [p.to_dict() for p in a.predictions] == [p.to_dict() for p in b.predictions]
    assert [e.to_dict() for e in a.events] == [e.to_dict() for e in b.events]
    assert a.skipped == b.skipped and a.gaps == b.gaps


@pytest.mark.parametrize("kind,orders,over", [
    ("ekf", None, {}),
    ("coulomb", (1, 2), {}),
    ("ekf", (1, 2, 3), {"prognosis": {"weighting": "variance", "initial_delay_s": 45.0, "update_period_s": 30.0}}),
    ("ekf", (2,), {"prognosis": {"decision_threshold_soc": 0.9, "r2_min": 0.999}}),
])
def test_batched_equals_stepping(kind, orders, over):
    cfg = Config().with_overrides({"prognosis": {"decision_threshold_soc": 0.8}}).with_overrides(over)
    t, v, i = _data()
    fast = run_offline(cfg, t, v, i, kind, orders, initial_soc=0.9)
    ref = run_offline(cfg, t, v, i, kind, orders, initial_soc=0.9, batched=False)
    assert len(ref.predictions) > 5 and ref.events and sum(ref.skipped.values()) > 0
    _same(fast, ref)


def test_batched_equals_stepping_clean_long_input():
    t, v, i = _data(seed=4, damage=False)
    cfg = Config()
    _same(run_offline(cfg, t, v, i), run_offline(cfg, t, v, i, batched=False))


def test_all_samples_unusable():
    cfg = Config()
    n = 50
    r = run_offline(cfg, np.arange(n, dtype=float), np.full(n, np.nan), np.ones(n))
    assert np.all(np.isnan(r.soc)) and r.skipped["bad_voltage"] == n and not r.predictions
