"""Bounds on the WLS predictions (core/uncertainty.py)."""
import numpy as np
import pytest

from uav_prognosis.core.load import LoadTracker
from uav_prognosis.core.params import PrognosisParams
from uav_prognosis.core.predictor_base import PredictContext
from uav_prognosis.core.prognosis import WlsPrognoser
from uav_prognosis.core.uncertainty import coverage, wls_sigma_parts

P = PrognosisParams(initial_delay_s=0.0)


def _fit(order, noise, t_end, seed=0):
    rng = np.random.default_rng(seed)
    w = WlsPrognoser(P, 0.1, order)
    for t in np.arange(0.0, t_end, 1.0):
        w.add(t, 1.0 - 6e-4 * t + noise * rng.normal())
    return w


def test_bounds_bracket_the_prediction_and_narrow_with_data():
    widths = []
    for t_end in (200.0, 800.0):
        w = _fit(1, 0.002, t_end)
        p = w.predict(t_end, PredictContext(1.0 - 6e-4 * t_end, 1e-6))
        assert p.accepted
        lo, hi = p.extra["fe_lo_s"], p.extra["fe_hi_s"]
        assert lo < p.fe_s < hi
        assert p.extra["rmt_lo_s"] == pytest.approx(lo - t_end)
        widths.append(hi - lo)
    assert widths[1] < widths[0]


def test_parts_respond_to_their_sources():
    w = _fit(1, 0.0, 500.0)
    p = w.predict(500.0, PredictContext(0.7, 0.0))
    a = p.extra["_alpha"]
    exact = wls_sigma_parts(w, a, p.fe_s, 500.0)
    assert exact["fit"] < 1e-3 and exact["state"] == 0.0  # an exact line: nothing from the fit
    s = wls_sigma_parts(w, a, p.fe_s, 500.0, soc_var=1e-4)
    slope = 6e-4
    assert s["state"] == pytest.approx(1e-2 / slope, rel=1e-6)  # sigma_SoC / |d eta/dt|
    noisy = _fit(1, 0.01, 500.0)
    pn = noisy.predict(500.0, PredictContext(0.7, 0.0))
    assert wls_sigma_parts(noisy, pn.extra["_alpha"], pn.fe_s, 500.0)["fit"] > 1.0
    tr = LoadTracker()
    rng = np.random.default_rng(1)
    for k in range(3000):
        tr.add(k * 0.1, 15.0, 25.0 + 5.0 * rng.normal() * (k // 300 % 2))
    assert wls_sigma_parts(w, a, p.fe_s, 500.0, load=tr)["load"] > 0.0


def test_coverage_counts_missing_bounds_as_misses():
    preds = [{"t_s": 60, "fe_s": 1000, "fe_lo_s": 900, "fe_hi_s": 1100},
             {"t_s": 120, "fe_s": 1300, "fe_lo_s": 1200, "fe_hi_s": 1400},
             {"t_s": 180, "fe_s": None, "fe_lo_s": None, "fe_hi_s": None},
             {"t_s": 240, "fe_s": 1000, "fe_lo_s": None, "fe_hi_s": None}]
    share, n = coverage(preds, 1050.0)
    assert n == 3 and share == pytest.approx(1 / 3)
    share, n = coverage(preds, 1050.0, t_from_s=100.0)
    assert n == 2 and share == 0.0


def test_capacity_term_only_while_the_capacity_is_learned():
    from uav_prognosis.core.estimators import make_estimator
    from uav_prognosis.core.params import Config

    cfg = Config()
    w = _fit(1, 0.002, 400.0)
    plain = make_estimator(cfg.battery, cfg.estimator, "ekf")
    health = make_estimator(cfg.battery, cfg.estimator, "ekf_health")
    p0 = w.predict(400.0, PredictContext(0.76, 1e-6, plain.model_state(), None, plain.ocv))
    p1 = w.predict(400.0, PredictContext(0.76, 1e-6, health.model_state(), None, health.ocv))
    assert "capacity" not in p0.extra["_sigma_parts"]
    rmt = p1.fe_s - 400.0
    assert p1.extra["_sigma_parts"]["capacity"] == pytest.approx(0.1 * rmt)  # prior sd 10 %, kappa 1
    assert p1.extra["fe_hi_s"] - p1.extra["fe_lo_s"] > p0.extra["fe_hi_s"] - p0.extra["fe_lo_s"]
