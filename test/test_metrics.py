"""Saxena et al. prognostics metrics (core/metrics.py) on series with answers worked out by hand."""
import math

import numpy as np
import pytest

from uav_prognosis.core import metrics as M

EOL = 1000.0


def series(errors_by_t):
    return [{"t_s": t, "fe_s": None if e is None else EOL + e} for t, e in errors_by_t]


def test_perfect_predictions():
    s = series([(t, 0.0) for t in (100, 200, 300, 400, 500, 600)])
    assert M.prognostic_horizon(s, EOL) == EOL - 100
    assert M.alpha_lambda(s, EOL)
    assert M.relative_accuracy(s, EOL) == 1.0
    assert M.cumulative_relative_accuracy(s, EOL) == 1.0
    assert M.convergence(s, EOL) == 0.0


def test_prognostic_horizon_needs_every_later_prediction_inside():
    # +-5 % of EOL = +-50 s; inside from t=300 on, except a miss at 200 and an outlier at 100
    s = series([(100, 30.0), (200, 80.0), (300, 40.0), (400, -20.0), (500, 10.0)])
    assert M.prognostic_horizon(s, EOL, alpha=0.05) == EOL - 300
    s2 = series([(100, 0.0), (200, None), (300, 0.0)])  # a miss breaks the run
    assert M.prognostic_horizon(s2, EOL) == EOL - 300
    assert M.prognostic_horizon(series([(900, 200.0)]), EOL) == 0.0


def test_alpha_lambda_and_relative_accuracy_at_half_life():
    # t_lambda = 500: the prediction made at 500 has RUL 500 + 100 vs true 500 -> 20 % off
    s = series([(400, 0.0), (500, 100.0), (600, 0.0)])
    assert M.relative_accuracy(s, EOL) == pytest.approx(0.8)
    assert M.alpha_lambda(s, EOL, alpha=0.2)  # exactly on the edge passes
    assert not M.alpha_lambda(s, EOL, alpha=0.19)
    # the last prediction at or before t_lambda counts
    assert M.relative_accuracy(series([(450, -50.0), (550, 0.0)]), EOL) == pytest.approx(1 - 50 / 550)
    assert not M.alpha_lambda(series([(450, None)]), EOL)
    assert math.isnan(M.relative_accuracy(series([(600, 0.0)]), EOL))


def test_cumulative_relative_accuracy_counts_misses_as_zero():
    s = series([(500, 100.0), (750, None)])  # RA 0.8 and a miss
    assert M.cumulative_relative_accuracy(s, EOL) == pytest.approx(0.4)
    # predictions at or after the EoL are not counted
    assert M.cumulative_relative_accuracy(s + series([(1000, 0.0)]), EOL) == pytest.approx(0.4)


def test_convergence_is_the_centroid_distance():
    # constant error 100 s from t=0 to EOL: centroid x = 500 from t_p = 0, y = 50
    s = series([(0, 100.0), (500, 100.0)])
    assert M.convergence(s, EOL) == pytest.approx(math.hypot(500.0, 50.0))
    # an error that shrinks converges sooner (smaller distance) than a constant one
    shrinking = series([(0, 100.0), (500, 10.0)])
    assert M.convergence(shrinking, EOL) < M.convergence(s, EOL)


def test_gauge_step_times_is_the_first_time_at_or_below_each_step():
    """gauge_step_times (a running minimum, one array of the log's length) against the definition: the first
    sample with both a time and a gauge whose rounded percent is at or below each 5 % step, from the first
    reading's step down; unknown gauges (NaN) and times never count."""
    from uav_prognosis.core.metrics import gauge_step_times

    def reference(t, g, step=5):
        ok = np.isfinite(g) & np.isfinite(t)
        t, g = t[ok], np.round(100.0 * g[ok], 6)
        out = {}
        for p in (range(int(np.floor(g[0] / step)) * step, -1, -step) if g.size else ()):
            hit = np.nonzero(g <= p)[0]
            if not hit.size:
                break
            out[p] = float(t[hit[0]])
        return out
    rng = np.random.default_rng(3)
    for _ in range(500):
        n = int(rng.integers(0, 200))
        t = np.sort(rng.uniform(0, 100, n))
        g = np.cumsum(-rng.uniform(0, 0.02, n)) + rng.uniform(0.3, 1.05) + rng.normal(0, 0.01, n) * rng.integers(0, 2)
        if rng.random() < 0.3:
            g[rng.random(n) < 0.2] = np.nan
        if rng.random() < 0.1:
            t[rng.random(n) < 0.1] = np.nan
        if rng.random() < 0.2:
            g = np.round(g, 2)
        assert gauge_step_times(t, g) == reference(t, g)
    assert gauge_step_times(np.arange(3.0), np.full(3, np.nan)) == {}
