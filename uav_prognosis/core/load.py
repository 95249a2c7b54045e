"""Load tracking and load forecasts for the prognosis.

:class:`LoadTracker` keeps the recent electrical power (bin means over a window); the
pipeline feeds it every sample and the bounds of every predictor read its spread.

Forecasts of the power to come, for the model-based predictor (core/model_predictor.py):

* :class:`AverageForecast` -- the recent average power, held;
* :class:`ProfileForecast` -- a mission power profile (core/power_profile.py), by default
  rescaled by the ratio of the measured to the planned power over the recent window.
"""
from __future__ import annotations

import math
from collections import deque

import numpy as np

from .params import ParameterError

#: from this many bins on (the open one included) the mean power leaves out the lowest (LoadTracker.stats)
TRIM_MIN_BINS = 4
#: from this many samples on a bin's power leaves out its lowest and its highest sample (LoadTracker._open_mean)
BIN_TRIM_MIN = 5


class LoadTracker:
    """Electrical power drawn, as means over ``bin_s`` bins, the last ``window_s`` kept.

    ``add`` is O(1) per sample (the pipeline calls it at up to 100 Hz); the window
    statistics are computed only when a prediction asks for them.
    """

    def __init__(self, window_s: float = 300.0, bin_s: float = 10.0, corr_s: float = 60.0):
        if not (bin_s > 0 and window_s >= bin_s):
            raise ParameterError(f"load window_s = {window_s!r}, bin_s = {bin_s!r}: need window_s >= bin_s > 0")
        if not corr_s > 0:
            raise ParameterError(f"load corr_s = {corr_s!r}: must be > 0")
        self.window_s = float(window_s)
        self.bin_s = float(bin_s)
        self.corr_s = float(corr_s)
        self.bins: deque = deque(maxlen=max(1, int(round(window_s / bin_s))))  # (t_end, mean power)
        self._k = None
        self._sum = 0.0
        self._n = 0
        self._lo = self._hi = 0.0  # the open bin's lowest and highest sample
        self._t_last = math.nan
        self.last_power_w = math.nan
        self.last_current_a = math.nan

    def add(self, t_s: float, v: float, i: float) -> None:
        p = v * i
        if not math.isfinite(p):
            return
        k = int(t_s // self.bin_s)
        if k != self._k:
            self._open_bin(k)
        if self._n:
            if p < self._lo:
                self._lo = p
            elif p > self._hi:
                self._hi = p
        else:
            self._lo = self._hi = p
        self._sum += p
        self._n += 1
        self._t_last = t_s
        self.last_power_w = p
        self.last_current_a = i

    def _open_bin(self, k: int) -> None:
        """Close the open bin (its mean into the window) and open bin ``k``."""
        if self._n:
            self.bins.append(((self._k + 1) * self.bin_s, self._open_mean()))
        self._k = k
        self._sum = 0.0
        self._n = 0

    def _open_mean(self) -> float:
        """The open bin's power: the mean of its samples, without the lowest and the highest from
        BIN_TRIM_MIN samples on (one sample -- a glitch, a current read wrong -- is a tenth of a 10 s
        bin at 1 Hz: a halved current moved the minute-1 mean power by 1 %)."""
        n = self._n
        return (self._sum - self._lo - self._hi) / (n - 2) if n >= BIN_TRIM_MIN else self._sum / n

    def add_many(self, t_s, v, i) -> None:
        """:meth:`add` for each sample in order (arrays; times increasing), bit for bit: the same
        products, bin boundaries (floor division) and left-to-right sums (``np.add.accumulate``)."""
        t_s, v, i = (np.asarray(a, dtype=float) for a in (t_s, v, i))
        p = v * i
        ok = np.isfinite(p)
        if not ok.all():
            t_s, i, p = t_s[ok], i[ok], p[ok]
        if not len(p):
            return
        kb = np.floor_divide(t_s, self.bin_s)
        cut = np.flatnonzero(kb[1:] != kb[:-1]) + 1
        starts = [0, *cut.tolist()]
        ends = [*cut.tolist(), len(p)]
        for a, b in zip(starts, ends):
            k = int(kb[a])
            if k != self._k:
                self._open_bin(k)
            seg = p[a:b]
            lo, hi = float(seg.min()), float(seg.max())
            if self._n:
                self._lo, self._hi = min(self._lo, lo), max(self._hi, hi)
            else:
                self._lo, self._hi = lo, hi
            self._sum = float(np.add.accumulate(np.concatenate(([self._sum], seg)))[-1])
            self._n += b - a
        self._t_last = float(t_s[-1])
        self.last_power_w = float(p[-1])
        self.last_current_a = float(i[-1])

    def values(self) -> np.ndarray:
        """Bin means in the window, the open bin included (by its partial mean)."""
        vals = [b[1] for b in self.bins]
        if self._n:
            vals.append(self._open_mean())
        return np.asarray(vals, dtype=float)

    def window_mean(self) -> tuple[float, float, float] | None:
        """(t_from, t_to, mean power) over the window, time-weighted: full bins count bin_s, the
        open bin from its start to the last sample.  None before the first sample."""
        if self._k is None:
            return None
        t_open = self._k * self.bin_s
        t_to = self._t_last if self._n else t_open
        e = sum(b[1] for b in self.bins) * self.bin_s
        if self._n:
            e += self._open_mean() * (t_to - t_open)
        t_from = (self.bins[0][0] - self.bin_s) if self.bins else t_open
        span = t_to - t_from
        return (t_from, t_to, e / span) if span > 0 else None

    def stats(self, horizon_s: float, corr_s: float | None = None) -> tuple[float, float]:
        """(mean power [W], relative std of the mean power over the next ``horizon_s``).

        The mean leaves out the lowest bin once there are ``TRIM_MIN_BINS`` (the open one
        included): the take-off's bin, whose ground idle and ramp make it the lowest early in a
        flight, is a mean over its samples, so at 1 Hz one of its samples more or less moved the
        mean power a minute later by up to 1.4 % (phantom3_0); without it no single low bin can
        lower the forecast.  One-sided on purpose: a power too low is the unsafe error (an FE
        too long); a high bin stays in (the FE errs short).

        The future mean is uncertain because the load varies (bin-to-bin spread sigma_b,
        treated as correlated over ``corr_s``: var = sigma_b^2 min(1, corr_s / T)) and
        because the window's own mean is a finite sample of it (sigma_b^2 corr_s / W).
        """
        v = self.values()
        if v.size == 0:
            return math.nan, math.nan
        mu = float(v.mean())
        if v.size >= TRIM_MIN_BINS and mu > 0:
            mu = float((v.sum() - v.min()) / (v.size - 1))
        if v.size < 2 or mu <= 0:
            return mu, 0.1  # too little history: a wide, fixed 10 %
        sb2 = float(v.var(ddof=1))
        w = v.size * self.bin_s
        c = self.corr_s if corr_s is None else corr_s
        var = sb2 * (min(1.0, c / max(horizon_s, 1e-9)) + min(1.0, c / w))
        return mu, math.sqrt(var) / mu


class AverageForecast:
    """The recent average power, held over the whole horizon."""

    name = "average"

    def __init__(self, tracker: LoadTracker | None = None):
        self.tracker = tracker

    def cell_power(self, t_edges: np.ndarray, load: LoadTracker | None) -> tuple[np.ndarray, float] | None:
        tr = load if load is not None else self.tracker
        if tr is None:
            return None
        mu, rel = tr.stats(float(t_edges[-1] - t_edges[0]))
        if not (math.isfinite(mu) and mu > 0):
            return None
        return np.full(len(t_edges) - 1, mu), rel

    def mean_power(self, t_a: float, horizon_s: float, load: LoadTracker | None) -> float:
        tr = load if load is not None else self.tracker
        return tr.stats(horizon_s)[0] if tr is not None else math.nan


class ProfileForecast:
    """The planned power profile, optionally rescaled by measured / planned power of the recent window."""

    name = "profile"

    def __init__(self, profile, rescale: bool = True, rel_std: float = 0.01):
        self.profile = profile
        self.rescale = rescale
        self.rel_std = float(rel_std)  # how far the plan itself is trusted (1 sigma, relative)

    def _scale(self, t_a: float, load: LoadTracker | None, horizon_s: float = 600.0) -> tuple[float, float]:
        """(measured / planned power over the recent window, relative std of that ratio over the
        horizon).  The spread is the bin-to-bin spread of measured / planned (what the plan does
        not know: wind, payload changes), correlated over ``corr_s`` as in LoadTracker.stats."""
        if not self.rescale or load is None:
            return 1.0, 0.0
        wm = load.window_mean()
        if len(load.bins) < 2 or wm is None:
            return 1.0, 0.0
        t0, t1, measured = wm  # the same span of the plan as was measured
        planned = self.profile.mean_power(t0, t1)
        if not planned > 0:
            return 1.0, 0.0
        ends = np.array([b[0] for b in load.bins])
        plan_bins = np.diff(self.profile.energy(np.concatenate([[ends[0] - load.bin_s], ends]))) / load.bin_s
        ok = plan_bins > 0
        rel = 0.0
        if ok.sum() >= 2:
            r = np.array([b[1] for b in load.bins])[ok] / plan_bins[ok]
            c, w = load.corr_s, len(load.bins) * load.bin_s
            rel = float(r.std(ddof=1) / r.mean()) * math.sqrt(min(1.0, c / max(horizon_s, 1e-9)) + min(1.0, c / w))
        return measured / planned, rel

    def cell_power(self, t_edges: np.ndarray, load: LoadTracker | None) -> tuple[np.ndarray, float] | None:
        e = self.profile.energy(t_edges)
        p = np.diff(e) / np.diff(t_edges)
        scale, rel = self._scale(float(t_edges[0]), load, float(t_edges[-1] - t_edges[0]))
        return p * scale, math.sqrt(self.rel_std ** 2 + rel ** 2)

    def mean_power(self, t_a: float, horizon_s: float, load: LoadTracker | None) -> float:
        return self.profile.mean_power(t_a, t_a + horizon_s) * self._scale(t_a, load)[0]


# -- the predictor ---------------------------------------------------------------------------
