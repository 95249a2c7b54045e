"""``run_offline`` (the replay path) gives exactly what stepping the pipeline per sample gives, and the
lazily folded WLS sums equal adding every sample at once, bit for bit."""
import numpy as np
import pytest

from uav_prognosis.core.params import Config
from uav_prognosis.core.pipeline import OnlinePipeline, run_offline
from uav_prognosis.core.prognosis import T_SCALE, WlsPolynomial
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
        # a = run_offline, which stores the estimates as float32 (the time as float64): the
        # stepped values rounded the same way must match bit for bit
        x = getattr(a, name)
        np.testing.assert_array_equal(x, getattr(b, name).astype(x.dtype), err_msg=name)
    assert a.t_s.dtype == np.float64
    assert [p.to_dict() for p in a.predictions] == [p.to_dict() for p in b.predictions]
    assert [e.to_dict() for e in a.events] == [e.to_dict() for e in b.events]
    assert a.skipped == b.skipped and a.gaps == b.gaps


@pytest.mark.parametrize("kind,orders,over", [
    ("ekf", None, {}),
    ("coulomb", (1, 2), {}),
    ("ekf", (1, 2, 3), {"prognosis": {"weighting": "variance", "initial_delay_s": 45.0, "update_period_s": 30.0}}),
    ("ekf", (2,), {"prognosis": {"decision_threshold_soc": 0.9, "r2_min": 0.999}}),
])
def test_run_offline_equals_stepping(kind, orders, over):
    cfg = Config().with_overrides({"prognosis": {"decision_threshold_soc": 0.8}}).with_overrides(over)
    t, v, i = _data()
    fast = run_offline(cfg, t, v, i, kind, orders, initial_soc=0.9)
    ref = _stepped(cfg, t, v, i, kind, orders, initial_soc=0.9)
    assert len(ref.predictions) > 5 and ref.events and sum(ref.skipped.values()) > 0
    _same(fast, ref)


def test_run_offline_equals_stepping_clean_long_input():
    t, v, i = _data(seed=4, damage=False)
    cfg = Config()
    _same(run_offline(cfg, t, v, i), _stepped(cfg, t, v, i))


class _Ref:
    pass


def _stepped(cfg, t, v, i, kind=None, orders=None, initial_soc=None):
    """OnlinePipeline.step per sample, as a node would run it."""
    pipe = OnlinePipeline(cfg, kind, orders, initial_soc)
    n = len(t)
    r = _Ref()
    r.t_s, r.soc, r.soc_var, r.v_est = (np.full(n, np.nan) for _ in range(4))
    preds, events, last = [], [], None
    for k in range(n):
        out = pipe.step(float(t[k]), float(v[k]), float(i[k]))
        if out is not None:
            last = out.estimate
            r.t_s[k] = out.t_rel_s
            preds += out.predictions
            events += out.events
        if last is not None:
            r.soc[k], r.soc_var[k], r.v_est[k] = last.soc, last.soc_var, last.v_est_v
    r.predictions, r.events, r.skipped, r.gaps = preds, events, dict(pipe.skipped), pipe.estimator.gaps
    return r


def test_lazy_wls_sums_equal_adding_one_by_one():
    """Folding the buffered samples at arbitrary points gives the running sums of eq. 13 added
    sample by sample (w tau^k by repeated multiplication, summed left to right), bit for bit."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.uniform(0.005, 0.02, 5000))
    y = 1.0 - 4e-4 * t + 1e-3 * rng.normal(size=t.size)
    w = rng.uniform(0.5, 2.0, t.size)
    m = 3
    s, b, syy = [0.0] * (2 * m + 1), [0.0] * (m + 1), 0.0
    for tk, yk, wk in zip(t.tolist(), y.tolist(), w.tolist()):
        p, tau = wk, tk / T_SCALE
        for k in range(2 * m + 1):
            s[k] += p
            if k <= m:
                b[k] += p * yk
            p *= tau
        syy += wk * yk * yk
    poly = WlsPolynomial(m)
    folds = set(rng.choice(t.size, 7, replace=False).tolist())
    for k, (tk, yk, wk) in enumerate(zip(t.tolist(), y.tolist(), w.tolist())):
        poly.add(tk, yk, wk)
        if k in folds:
            poly.fit()  # folds the buffer
    assert poly.s == s and poly.b == b and poly.syy == syy and poly.n == t.size


def test_all_samples_unusable():
    cfg = Config()
    n = 50
    r = run_offline(cfg, np.arange(n, dtype=float), np.full(n, np.nan), np.ones(n))
    assert np.all(np.isnan(r.soc)) and r.skipped["bad_voltage"] == n and not r.predictions
