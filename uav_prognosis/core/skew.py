"""Voltage and current read at different instants: the lag between them, found from the log itself.

A battery monitor's voltage and current are not always sampled together.  In a DJI
TXTlogToCSVtool export the ``CENTER_BATTERY`` current is one battery record (about 1 s) behind
its voltage: at the Phantom 4 Pro's load step at 41 s the voltage rises to 16.20 V while the
current still reads 18.5 A, and drops to 7.5 A only a second later.  The estimator then sees a
pack that gives 18.5 A at almost no sag, teaches that to its resistance, and pays for it in
the SoC (0.039 worst against the gauge, the threshold event 36 s early).

The terminal voltage answers a current change at once (the ohmic drop), so the changes of
the two signals are most strongly anti-correlated at the lag between them.  :func:`estimate_lag`
finds it over the first rows of a regularly sampled log; :func:`align` shifts the current by
it.  Only a clear lag is taken: the anti-correlation at it must be at least ``MIN_CORR`` and
``RATIO`` times that at zero lag (the Phantom 3 records, whose fields update within the same
~1 s row or the next one, correlate about equally at 0 and 1 row and are left alone).
"""
from __future__ import annotations

import numpy as np

#: the largest lag looked for [s]
MAX_LAG_S = 2.0
#: rows used for the estimate (the first ones; the lag of a logger does not change in flight)
MAX_ROWS = 40_000
#: a lag is taken when corr(dV, dI) there is <= -MIN_CORR and <= RATIO x corr at zero lag
MIN_CORR = 0.2
RATIO = 1.5


def estimate_lag(t_s, v, i, max_lag_s: float = MAX_LAG_S, max_rows: int = MAX_ROWS):
    """(lag in rows, corr at the lag, corr at zero lag); lag > 0: the current comes ``lag`` rows after
    the voltage.  (0, nan, nan) when the log is too short, irregular or its current never changes."""
    t = np.asarray(t_s[:max_rows], dtype=float)
    if len(t) < 50:
        return 0, float("nan"), float("nan")
    dt = np.diff(t)
    med = float(np.median(dt))
    if not (med > 0.0) or float(np.percentile(np.abs(dt - med), 90)) > 0.1 * med:
        return 0, float("nan"), float("nan")  # rows not regular: a lag in rows is no lag in time
    dv = np.diff(np.asarray(v[:max_rows], dtype=float))
    di = np.diff(np.asarray(i[:max_rows], dtype=float))
    if not (np.any(dv) and np.any(di)):
        return 0, float("nan"), float("nan")
    n_lag = min(int(round(max_lag_s / med)), len(dv) // 4)

    def corr(lag: int) -> float:
        a, b = (dv[:len(dv) - lag], di[lag:]) if lag >= 0 else (dv[-lag:], di[:len(di) + lag])
        sa, sb = float(np.std(a)), float(np.std(b))
        if sa == 0.0 or sb == 0.0:
            return 0.0
        return float(np.mean((a - a.mean()) * (b - b.mean())) / (sa * sb))

    cs = {lag: corr(lag) for lag in range(-n_lag, n_lag + 1)}
    best = min(cs, key=cs.get)
    c0 = cs[0]
    if best != 0 and cs[best] <= -MIN_CORR and cs[best] <= RATIO * c0:
        return best, cs[best], c0
    return 0, cs[best], c0


def align(i, lag: int) -> np.ndarray:
    """The current shifted by ``lag`` rows (row k gets the current of row k + lag; ends held)."""
    i = np.asarray(i, dtype=float)
    if lag == 0 or len(i) == 0:
        return i
    out = np.empty_like(i)
    if lag > 0:
        out[:-lag] = i[lag:]
        out[-lag:] = i[-1]
    else:
        out[-lag:] = i[:lag]
        out[:-lag] = i[0]
    return out
