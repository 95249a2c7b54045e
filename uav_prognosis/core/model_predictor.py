"""Model-based flight-endurance prediction: the battery model run forward under a load forecast.

The paper extrapolates the SoC with a polynomial (eqs. 12-13).  This predictor
instead propagates the battery model of eqs. 1-4 from the estimated state until the
SoC of the SVT, under a forecast of the electrical power the vehicle will draw:

    dSoC/dt = -kappa I(t) / (3600 C_T0)                                    (eq. 1)
    P(t)    = I (OCV(SoC) - V_d - R_int I)                                  (eq. 2)

so the current rises by itself as the pack sags, as it does in flight.  Power, not
current, is what a multirotor's flight plan fixes: the ESCs draw whatever current
gives the motors their power (eq. 6).  The RC pair is taken quasi-steady
(V_d = R_d I, plus the decay of the estimated V_d's departure from it), the
resistances and the capacity are those the ``ekf_health`` estimator found
(configured ones for the other estimators).

Load forecasts:

* :class:`AverageForecast` -- the recent average power (``LoadTracker``), held.
* :class:`ProfileForecast` -- the mission's planned power profile from a file, by
  default rescaled by the ratio of the measured to the planned power over the
  recent window (a heavier payload or a headwind scales the whole plan).

Power profile file (CSV, ``#`` comments and a header line allowed)::

    t_s,power_w
    0,353.6
    1,360.2
    ...

``t_s`` is seconds since the first sample of the flight (the same clock as the
predictions), strictly increasing; ``power_w`` the electrical power at the pack
terminals [W], >= 0.  Between rows the power is interpolated linearly; past the last
row the last value is held.  ``uav-prognosis evaluate`` writes such files from a
noiseless run of the planned mission (``write_power_profile``).

Speed: the ODE is solved on a coarse grid (``grid_steps`` cells over the expected
time to the SVT) by Picard iteration -- three sweeps of "SoC path -> OCV -> current
-> cumulative charge", each one vectorised over the grid and over all sigma points
at once -- so a prediction with its bounds costs a few hundred microseconds
(``bench/bench_eval.py`` measures it).

Capacity: the health filter's capacity is averaged with the configured one by their
posterior probabilities (:func:`average_with_nominal`, prior probability ``p_nominal`` = 0.8
that the pack is as configured; the SoC under that hypothesis from the health filter's
companion that takes the pack as configured): early in a flight a 2 % capacity "change" is noise and the
configuration is kept; a clearly aged pack is taken as measured.

Bounds: sigma points at +-1 standard deviation along the Cholesky axes of the
covariance of (SoC, rho, kappa) from the estimator and along the load scale
(relative standard deviation from the forecast); the FE deviations of each axis,
taken separately below and above the central FE and combined in quadrature, scale
to the 5 % and 95 % quantiles (``z`` = 1.645) -- asymmetric where the model is.
"""
from __future__ import annotations

import csv
import math
import pathlib
from collections import deque
from dataclasses import dataclass

import numpy as np

from .battery import OCV
from .health import health_of
from .params import BatteryParams, ParameterError, PrognosisParams
from .prognosis import Prediction

Z90 = 1.6448536269514722  # standard normal 95 % quantile: 5-95 % bounds are +-Z90 sigma


# -- load ------------------------------------------------------------------------------------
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
        self._t_last = math.nan
        self.last_power_w = math.nan
        self.last_current_a = math.nan

    def add(self, t_s: float, v: float, i: float) -> None:
        p = v * i
        if not math.isfinite(p):
            return
        k = int(t_s // self.bin_s)
        if k != self._k:
            if self._n:
                self.bins.append(((self._k + 1) * self.bin_s, self._sum / self._n))
            self._k = k
            self._sum = 0.0
            self._n = 0
        self._sum += p
        self._n += 1
        self._t_last = t_s
        self.last_power_w = p
        self.last_current_a = i

    def values(self) -> np.ndarray:
        """Bin means in the window, the open bin included (by its partial mean)."""
        vals = [b[1] for b in self.bins]
        if self._n:
            vals.append(self._sum / self._n)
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
            e += self._sum / self._n * (t_to - t_open)
        t_from = (self.bins[0][0] - self.bin_s) if self.bins else t_open
        span = t_to - t_from
        return (t_from, t_to, e / span) if span > 0 else None

    def stats(self, horizon_s: float, corr_s: float | None = None) -> tuple[float, float]:
        """(mean power [W], relative std of the mean power over the next ``horizon_s``).

        The future mean is uncertain because the load varies (bin-to-bin spread sigma_b,
        treated as correlated over ``corr_s``: var = sigma_b^2 min(1, corr_s / T)) and
        because the window's own mean is a finite sample of it (sigma_b^2 corr_s / W).
        """
        v = self.values()
        if v.size == 0:
            return math.nan, math.nan
        mu = float(v.mean())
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


class PowerProfile:
    """Planned electrical power vs time; linear between rows, last value held after them."""

    def __init__(self, t_s, power_w, source: str = "profile"):
        t = np.asarray(t_s, dtype=float)
        p = np.asarray(power_w, dtype=float)
        if t.ndim != 1 or t.shape != p.shape or t.size < 1:
            raise ParameterError(f"{source}: expected columns t_s and power_w of equal length >= 1")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ParameterError(f"{source}: t_s and power_w must be finite numbers")
        if np.any(np.diff(t) <= 0):
            raise ParameterError(f"{source}: t_s must be strictly increasing")
        if np.any(p < 0):
            raise ParameterError(f"{source}: power_w must be >= 0 W")
        self.t = t
        self.p = p
        self.source = source
        # cumulative energy at the rows (trapezoid is exact for linear interpolation)
        self.e = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])

    @classmethod
    def from_csv(cls, path) -> "PowerProfile":
        path = pathlib.Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise ParameterError(f"power profile {path}: {e.strerror or e}") from None
        rows = [r for r in csv.reader(line for line in text.splitlines()
                                      if line.strip() and not line.lstrip().startswith("#"))]
        if rows and rows[0] and not _is_number(rows[0][0]):
            header = [h.strip() for h in rows[0]]
            if header[:2] != ["t_s", "power_w"]:
                raise ParameterError(f"power profile {path}: header must be 't_s,power_w', got {','.join(header)!r}")
            rows = rows[1:]
        try:
            data = np.array([[float(r[0]), float(r[1])] for r in rows], dtype=float)
        except (ValueError, IndexError):
            raise ParameterError(f"power profile {path}: every row must be 't_s,power_w' numbers") from None
        if data.size == 0:
            raise ParameterError(f"power profile {path}: no rows")
        return cls(data[:, 0], data[:, 1], f"power profile {path}")

    def energy(self, t) -> np.ndarray:
        """Energy [J] drawn from the start of the profile to t (t past the end: last power held)."""
        t = np.asarray(t, dtype=float)
        e = np.interp(t, self.t, self.e)
        return e + np.maximum(t - self.t[-1], 0.0) * self.p[-1] - np.maximum(self.t[0] - t, 0.0) * self.p[0]

    def mean_power(self, t0: float, t1: float) -> float:
        return float((self.energy(t1) - self.energy(t0)) / (t1 - t0)) if t1 > t0 else float(np.interp(t0, self.t, self.p))


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_power_profile(path, t_s, power_w, step_s: float = 1.0) -> None:
    """Write a profile file (means over ``step_s`` bins of a power series)."""
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(power_w, dtype=float)
    k = np.floor((t - t[0]) / step_s).astype(int)
    n = int(k[-1]) + 1
    sums = np.bincount(k, weights=p, minlength=n)
    cnt = np.bincount(k, minlength=n)
    ok = cnt > 0
    tb = (np.arange(n) * step_s + t[0] + 0.5 * step_s)[ok]
    pb = sums[ok] / cnt[ok]
    lines = ["# planned electrical power at the pack terminals (uav_prognosis power profile)", "t_s,power_w"]
    lines += [f"{a:.3f},{b:.3f}" for a, b in zip(tb, pb)]
    pathlib.Path(path).write_text("\n".join(lines) + "\n")


class ProfileForecast:
    """The planned power profile, optionally rescaled by measured / planned power of the recent window."""

    name = "profile"

    def __init__(self, profile: PowerProfile, rescale: bool = True, rel_std: float = 0.01):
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
@dataclass
class ModelState:
    """What the predictor starts from (the estimator's posterior)."""
    soc: float
    v_d: float
    rho: float  # resistance scale
    kappa: float  # C_T0 / C_T
    cov: np.ndarray  # 3x3 covariance of (soc, rho, kappa)
    #: SoC and its variance if the pack is as configured (the health filter's companion), or None
    soc_nominal: float | None = None
    soc_nominal_var: float | None = None


def state_from_estimator(estimator, soc_now: float, soc_var: float) -> ModelState:
    """The model state of any estimator: health states if it has them, configured values otherwise."""
    h = health_of(estimator) if estimator is not None else None
    if h is not None:
        return ModelState(soc_now, h.v_d, h.rho, h.kappa, np.array(h.cov, dtype=float),
                          getattr(h, "soc_nominal", None), getattr(h, "soc_nominal_var", None))
    v_d = float(getattr(estimator, "v_d", 0.0)) if estimator is not None else 0.0
    cov = np.diag([max(soc_var, 0.0), 0.0, 0.0])
    return ModelState(soc_now, v_d, 1.0, 1.0, cov)


def average_with_nominal(st: ModelState, prior_std: float | None, p_nominal: float) -> tuple[ModelState, float]:
    """Bayesian model averaging of the capacity: 'the pack is as configured' (kappa = 1) or not.

    The health filter's Gaussian prior on kappa (std ``prior_std`` about 1) is one hypothesis,
    H1; H0 is kappa = 1 exactly, with prior probability ``p_nominal``.  The Savage-Dickey ratio
    gives the Bayes factor from the filter's posterior alone, BF01 = N(1; kappa, var) / N(1; 1,
    prior_std^2); the state used is the mixture's mean and covariance.  H0's SoC is that of the
    health filter's companion run with kappa = rho = 1 (``soc_nominal``) when the estimator has
    one, else the posterior's SoC conditioned on kappa = 1 (its regression on kappa).  Early in
    a flight, while the data cannot tell a 2 % capacity error from noise, the configured capacity
    is kept; a clearly aged pack (kappa many sigmas from 1) gets
    w = 0 at once.  Returns (state, w = P(H0 | data)).
    """
    var = float(st.cov[2, 2])
    if not (prior_std and prior_std > 0 and var > 0 and 0.0 < p_nominal):
        return st, 0.0
    k = st.kappa
    d = k - 1.0
    bf = prior_std / math.sqrt(var) * math.exp(-0.5 * d * d / var)
    w = 1.0 if p_nominal >= 1.0 else bf * p_nominal / (bf * p_nominal + (1.0 - p_nominal))
    cov = st.cov.copy()
    if st.soc_nominal is not None and st.soc_nominal_var is not None:
        # H0's own state: the companion filter that takes the pack as configured (kappa and rho
        # fixed, so model mismatch cannot pull the SoC through them); the mixture's moments
        m0 = np.array([st.soc_nominal, st.rho, 1.0])
        c0 = np.zeros((3, 3))
        c0[0, 0] = st.soc_nominal_var
        c0[1, 1] = cov[1, 1]
        m1 = np.array([st.soc, st.rho, st.kappa])
        dm = m0 - m1
        cov = w * c0 + (1.0 - w) * cov + w * (1.0 - w) * np.outer(dm, dm)
        soc = w * m0[0] + (1.0 - w) * m1[0]
    else:
        soc = st.soc - w * cov[0, 2] / var * d  # E[SoC | kappa = 1] = SoC + P_sk / P_kk (1 - kappa)
        cov[2, :] *= 1.0 - w
        cov[:, 2] *= 1.0 - w
        cov[2, 2] = (1.0 - w) * var + w * (1.0 - w) * d * d
    return ModelState(min(max(soc, 0.0), 1.0), st.v_d, st.rho, 1.0 + (1.0 - w) * d, cov), w


class ObservedState:
    """A model state from what a ``battery_estimate`` message carries (SoC, capacity, V, I).

    For a consumer that sees the estimate but not the estimator (the ``prognosis`` node):
    kappa from the capacity the estimator reports (ekf_health estimates it in flight),
    rho from the sag it sees, (OCV(SoC) - V) / I against the configured R_int + R_d,
    averaged over ``sag_tau_s``; the standard deviations are assumed (the message has no
    covariance): ``soc_std`` and ``capacity_std_rel``, rho's 10 %.
    """

    def __init__(self, battery: BatteryParams, soc_std: float = 0.02, capacity_std_rel: float = 0.03,
                 sag_tau_s: float = 60.0):
        self.battery = battery
        self.ocv = OCV(battery)
        self.r0 = battery.r_int_ohm + battery.r_d_ohm
        self.soc_std, self.cap_rel = float(soc_std), float(capacity_std_rel)
        self.sag_tau_s = float(sag_tau_s)
        self.soc = 1.0
        self.p00 = self.soc_std ** 2
        self.kappa = 1.0
        self.rho = 1.0
        self.v_d = 0.0
        self._t = None

    def update(self, t_s: float, soc: float, capacity_ah: float | None, v: float, i: float) -> None:
        self.soc = soc
        if capacity_ah is not None and math.isfinite(capacity_ah) and capacity_ah > 0:
            self.kappa = self.battery.capacity_total_ah / capacity_ah
        if math.isfinite(v) and math.isfinite(i) and i > 1e-3 * self.battery.capacity_total_ah and self.r0 > 0:
            r = (self.ocv.voltage(soc) - v) / i / self.r0
            if 0.2 <= r <= 5.0:
                dt = 0.0 if self._t is None else max(t_s - self._t, 0.0)
                a = 1.0 if self._t is None else min(dt / self.sag_tau_s, 1.0)
                self.rho += a * (r - self.rho)
                self._t = t_s
        self.v_d = self.rho * self.battery.r_d_ohm * (i if math.isfinite(i) else 0.0)

    def health_state(self):
        from .health import HealthState
        cap = self.battery.capacity_total_ah / self.kappa
        k_std = self.cap_rel * self.kappa
        cov = ((self.soc_std ** 2, 0.0, 0.0), (0.0, 0.01 * self.rho ** 2, 0.0), (0.0, 0.0, k_std ** 2))
        return HealthState(self.soc, self.v_d, self.rho, self.kappa, cov, cap, self.cap_rel * cap,
                           self.rho * self.battery.r_int_ohm, 0.1 * self.rho * self.battery.r_int_ohm,
                           self.rho * self.battery.r_d_ohm, cap / self.battery.capacity_ah)


class ModelPredictor:
    """Prognosis by the battery model under a load forecast (``method = "model"``)."""

    method = "model"
    order = 0

    def __init__(self, battery: BatteryParams, p: PrognosisParams, soc_svt: float, forecast=None,
                 z: float = Z90, grid_steps: int = 160, sweeps: int = 3, model_rel_std: float = 0.005,
                 label: str | None = None, p_nominal: float = 0.8):
        self.battery = battery
        self.p = p
        self.soc_svt = soc_svt
        self.forecast = forecast if forecast is not None else AverageForecast()
        self.z = z
        self.grid_steps = int(grid_steps)
        self.sweeps = int(sweeps)
        self.model_rel_std = model_rel_std
        self.label = label or f"model_{self.forecast.name}"
        self.p_nominal = float(p_nominal)  # prior probability that the pack is as configured
        ocv = OCV(battery)
        self._grid_soc = ocv._grid_soc
        self._grid_v = ocv._grid_v
        self.ocv = ocv
        self.capacity_as = 3600.0 * battery.capacity_total_ah
        self.r_int0 = battery.r_int_ohm
        self.r_d0 = battery.r_d_ohm
        self.tau0 = battery.r_d_ohm * battery.c_d_f

    def add(self, t_s: float, soc: float, soc_var: float = 0.0) -> None:
        """Nothing to keep: the model starts from the estimator's state at prediction time."""

    def add_many(self, t_s, soc, soc_var) -> None:
        """As :meth:`add`, for the engine's batched path."""

    # -- core integration (vectorised over sigma points) --------------------------------------
    def _integrate(self, t_a: float, s0, kappa, rho, pscale, v_d0: float, load, horizon_s: float):
        """FE [s] per sigma point (NaN where the SVT is not reached within horizon_s), and the grid."""
        n = self.grid_steps
        edges = t_a + np.linspace(0.0, horizon_s, n + 1)
        cp = self.forecast.cell_power(edges, load)
        if cp is None:
            return None, None
        pc, rel = cp
        h = horizon_s / n
        P = pscale[:, None] * pc[None, :]  # (J, n)
        R = (rho * (self.r_int0 + self.r_d0))[:, None]
        # the estimated V_d's departure from its quasi-steady value decays with tau
        i_now = float(pc[0]) / max(self.ocv.voltage(float(s0[0])) - v_d0, 1.0)
        tau = rho * self.tau0
        mid = (np.arange(n) + 0.5) * h
        dv = (v_d0 - rho * self.r_d0 * i_now)[:, None] * np.exp(-mid[None, :] / tau[:, None])
        k = (kappa / self.capacity_as)[:, None]
        s0c = s0[:, None]
        # first guess: current at the present voltage
        e0 = np.interp(s0, self._grid_soc, self._grid_v) - v_d0
        i = P / np.maximum(e0, 1.0)[:, None]
        for _ in range(self.sweeps):
            q = np.cumsum(i, axis=1) * h
            s_end = s0c - k * q
            s_mid = s_end + 0.5 * k * i * h
            e = np.interp(s_mid, self._grid_soc, self._grid_v) - dv
            disc = np.maximum(e * e - 4.0 * R * P, 0.0)
            i = 2.0 * P / (e + np.sqrt(disc))  # = (e - sqrt(disc)) / 2R, without the 0/0 at R = 0
        s_end = s0c - k * (np.cumsum(i, axis=1) * h)
        below = s_end <= self.soc_svt
        hit = below.any(axis=1)
        first = np.argmax(below, axis=1)
        fe = np.full(len(s0), np.nan)
        for j in np.nonzero(hit)[0]:
            c = first[j]
            sa = s0[j] if c == 0 else s_end[j, c - 1]
            sb = s_end[j, c]
            frac = (sa - self.soc_svt) / (sa - sb) if sa > sb else 1.0
            fe[j] = t_a + (c + frac) * h
        fe[s0 <= self.soc_svt] = t_a
        return fe, rel

    def predict(self, t_a: float, soc_now: float, estimator=None, load=None, soc_var: float | None = None,
                **_context) -> Prediction:
        var = soc_var if soc_var is not None else float(getattr(estimator, "p00", 0.0) or 0.0)
        st = state_from_estimator(estimator, soc_now, var)
        st, w_nominal = average_with_nominal(st, getattr(estimator, "kappa_prior_std", None), self.p_nominal)
        soc_now = st.soc
        pred = Prediction(t_a, self.method, self.order, None, None, None, False, soc_now)
        pred.extra["forecast"] = self.forecast.name
        pred.extra["predictor"] = self.label
        if soc_now <= self.soc_svt:
            pred.fe_s, pred.rmt_s, pred.accepted = t_a, 0.0, True
            pred.extra.update(fe_lo_s=t_a, fe_hi_s=t_a, rmt_lo_s=0.0, rmt_hi_s=0.0)
            return pred
        # expected time to the SVT, for the grid: charge to go over the forecast current
        p_mean = self.forecast.mean_power(t_a, 600.0, load)
        if not (math.isfinite(p_mean) and p_mean > 0):
            pred.reason = "no_load"
            return pred
        v_now = self.ocv.voltage(soc_now) - st.v_d
        t_guess = (soc_now - self.soc_svt) * self.capacity_as / st.kappa * v_now / p_mean
        horizon = min(max(1.3 * t_guess, 60.0), self.p.horizon_s)
        # sigma points: centre, then +-1 sd along the Cholesky axes of (soc, rho, kappa), then load
        cov = st.cov.copy()
        cov[np.diag_indices(3)] = np.maximum(np.diag(cov), 0.0)
        try:
            L = np.linalg.cholesky(cov + np.eye(3) * 1e-15)
        except np.linalg.LinAlgError:
            L = np.diag(np.sqrt(np.diag(cov)))
        x0 = np.array([soc_now, st.rho, st.kappa])
        pts = [x0] + [x0 + sgn * L[:, j] for j in range(3) for sgn in (1.0, -1.0)]
        X = np.array(pts)
        X[:, 0] = np.clip(X[:, 0], 0.0, 1.0)
        X[:, 1] = np.maximum(X[:, 1], 0.05)
        X[:, 2] = np.maximum(X[:, 2], 0.05)
        for _attempt in range(3):
            # the load axis needs the forecast's relative spread, known only with the grid
            fe, rel = self._integrate(t_a, X[:, 0], X[:, 2], X[:, 1], np.ones(len(X)), st.v_d, load, horizon)
            if fe is None:
                pred.reason = "no_load"
                return pred
            if math.isfinite(fe[0]) and np.all(np.isfinite(fe[:7])):
                break
            if horizon >= self.p.horizon_s:
                break
            horizon = min(2.0 * horizon, self.p.horizon_s)
        if not math.isfinite(fe[0]):
            pred.reason = "no_crossing"
            return pred
        # load axis: FE scales with 1 / (mean power) to first order, model error likewise
        rmt = fe[0] - t_a
        rel_tot = math.sqrt(rel * rel + self.model_rel_std ** 2)
        fe_ls = (t_a + rmt / (1.0 + rel_tot), t_a + rmt / (1.0 - min(rel_tot, 0.9)))
        lo2 = hi2 = 0.0
        for j in range(3):
            a, b = fe[1 + 2 * j], fe[2 + 2 * j]
            a = a if math.isfinite(a) else t_a + self.p.horizon_s
            b = b if math.isfinite(b) else t_a + self.p.horizon_s
            lo2 += max(fe[0] - min(a, b), 0.0) ** 2
            hi2 += max(max(a, b) - fe[0], 0.0) ** 2
        pred.extra["_sigma_parts"] = {"state": (math.sqrt(lo2), math.sqrt(hi2)),
                                      "load": (fe[0] - fe_ls[0], fe_ls[1] - fe[0])}
        lo2 += (fe[0] - fe_ls[0]) ** 2
        hi2 += (fe_ls[1] - fe[0]) ** 2
        fe_lo = max(t_a, fe[0] - self.z * math.sqrt(lo2))
        fe_hi = fe[0] + self.z * math.sqrt(hi2)
        pred.fe_s = float(fe[0])
        pred.rmt_s = float(rmt)
        pred.accepted = True
        pred.extra.update(fe_lo_s=float(fe_lo), fe_hi_s=float(fe_hi), rmt_lo_s=float(fe_lo - t_a),
                          rmt_hi_s=float(fe_hi - t_a), load_w=float(p_mean), load_rel_std=float(rel),
                          soh_est=float(self.battery.soh / st.kappa), r_scale_est=float(st.rho),
                          p_as_configured=float(w_nominal))
        return pred


def make_predictors(cfg, orders=None, model: bool = True, power_profile: PowerProfile | None = None) -> list:
    """WLS per order (default: the configured one), plus the model-based predictor under the recent
    average power (label "model") and, given a plan, under that power profile ("model_profile")."""
    from .prognosis import WlsPrognoser, svt_soc
    s_svt = svt_soc(cfg.battery, cfg.prognosis)
    out = [WlsPrognoser(cfg.prognosis, s_svt, o) for o in (orders or (cfg.prognosis.polynomial_order,))]
    if model:
        out.append(ModelPredictor(cfg.battery, cfg.prognosis, s_svt, AverageForecast(), label="model"))
    if power_profile is not None:
        out.append(ModelPredictor(cfg.battery, cfg.prognosis, s_svt, ProfileForecast(power_profile),
                                  label="model_profile"))
    return out
