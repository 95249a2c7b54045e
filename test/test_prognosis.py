"""WLS polynomial prognosis (eqs. 12-13, Algorithm 2), thresholds and events."""
import numpy as np
import pytest

from uav_prognosis.core.params import BatteryParams, PrognosisParams
from uav_prognosis.core.predictor_base import PredictContext
from uav_prognosis.core.prognosis import (
    EV_DECISION,
    EV_EOD,
    EV_R2,
    EV_SVT,
    PrognosisEngine,
    WlsPolynomial,
    WlsPrognoser,
    first_crossing,
    svt_soc,
)


@pytest.mark.parametrize("order", [1, 2, 3])
def test_wls_recovers_known_polynomial_exactly(order):
    rng = np.random.default_rng(order)
    coef = rng.normal(size=order + 1)  # in scaled time tau = t / 1000
    t = np.linspace(0, 1500, 3001)
    y = np.polyval(coef[::-1], t / 1000)
    w = WlsPolynomial(order)
    for tk, yk in zip(t, y):
        w.add(tk, yk, rng.uniform(0.5, 2.0))  # any positive weights: exact data stays exact
    alpha, r2 = w.fit()
    np.testing.assert_allclose(alpha, coef, rtol=1e-7, atol=1e-8)
    assert r2 == pytest.approx(1.0, abs=1e-9)


def test_wls_matches_numpy_weighted_fit_on_noisy_data():
    rng = np.random.default_rng(7)
    t = np.sort(rng.uniform(0, 1200, 2000))
    y = 1 - 6e-4 * t - 1e-7 * t ** 2 + rng.normal(0, 0.01, t.size)
    wts = rng.uniform(0.1, 1.0, t.size)
    w = WlsPolynomial(2)
    for a, b, c in zip(t, y, wts):
        w.add(a, b, c)
    alpha, r2 = w.fit()
    H = np.vander(t / 1000, 3, increasing=True)
    W = np.diag(wts)
    ref = np.linalg.solve(H.T @ W @ H, H.T @ W @ y)  # eq. 13 with R^-1 = W
    np.testing.assert_allclose(alpha, ref, rtol=1e-8)
    yhat = H @ ref
    ybar = np.sum(wts * y) / wts.sum()
    r2_ref = 1 - np.sum(wts * (y - yhat) ** 2) / np.sum(wts * (y - ybar) ** 2)
    assert r2 == pytest.approx(r2_ref, rel=1e-8)


def test_first_crossing():
    alpha = np.array([1.0, -1.0])  # eta = 1 - t/1000
    assert first_crossing(alpha, 0.2, 100.0, 7200) == pytest.approx(800.0)
    assert first_crossing(alpha, 0.2, 900.0, 7200) == 900.0  # already below: FE = now
    assert first_crossing(alpha, 0.2, 100.0, 500) is None  # beyond the horizon
    assert first_crossing(np.array([1.0, -1.0, 2.0]), 0.2, 0.0, 7200) is None  # parabola never gets there


def test_prognoser_linear_discharge_fe_and_rmt():
    p = PrognosisParams(polynomial_order=1, initial_delay_s=0.0)
    pr = WlsPrognoser(p, soc_svt=0.1)
    for t in np.arange(0, 300, 0.5):
        pr.add(t, 1 - t / 1000)
    pred = pr.predict(300.0, PredictContext(0.7, 0.0))
    assert pred.accepted and pred.fe_s == pytest.approx(900.0) and pred.rmt_s == pytest.approx(600.0)
    assert pred.r2 == pytest.approx(1.0)


def test_r2_gate_failure_is_reported_not_silent():
    p = PrognosisParams(polynomial_order=1, initial_delay_s=0.0, update_period_s=10.0)
    eng = PrognosisEngine(BatteryParams(), p)
    rng = np.random.default_rng(0)
    preds, events = [], []
    for t in np.arange(0.0, 11.0, 0.1):  # pure noise around a flat SoC: R^2 ~ 0
        a, b = eng.add(t, 0.9 + rng.normal(0, 0.01))
        preds += a
        events += b
    assert len(preds) == 1
    assert not preds[0].accepted and preds[0].reason == "r2_gate" and preds[0].fe_s is None
    assert [e.name for e in events] == [EV_R2]


def test_engine_schedule_events_and_actionable():
    bp = BatteryParams()
    p = PrognosisParams(initial_delay_s=30.0, update_period_s=60.0, decision_threshold_soc=0.6)
    eng = PrognosisEngine(bp, p, orders=(1, 2))
    s_svt = svt_soc(bp, p)
    for t in np.arange(0.0, 1400.0, 0.5):
        eng.add(t, max(0.0, 1 - t / 1300))
    times = sorted({pr.t_s for pr in eng.predictions})
    assert times[0] == 60.0 and np.allclose(np.diff(times), 60.0)
    assert {pr.order for pr in eng.predictions} == {1, 2}
    names = [e.name for e in eng.events]
    assert names == [EV_DECISION, EV_SVT, EV_EOD]
    t_dec = eng.events[0].t_s
    # debounced: each fires event_hold_s after its condition began to hold
    assert t_dec == pytest.approx(0.4 * 1300 + p.event_hold_s, abs=1)
    assert eng.events[1].t_s == pytest.approx((1 - s_svt) * 1300 + p.event_hold_s, abs=1)
    for pr in eng.predictions:
        assert pr.actionable == (pr.t_s >= t_dec)
        if pr.accepted:
            assert pr.fe_s >= pr.t_s  # never before the prediction time
            assert pr.fe_s == pytest.approx((1 - s_svt) * 1300, rel=1e-3) or pr.t_s > pr.fe_s - 1


def test_svt_soc_from_ocv():
    bp = BatteryParams()
    from uav_prognosis.core.battery import OCV
    s = svt_soc(bp, PrognosisParams(svt_v_per_cell=3.65))
    assert OCV(bp).voltage(s) == pytest.approx(3.65 * bp.cells, abs=2e-3)
