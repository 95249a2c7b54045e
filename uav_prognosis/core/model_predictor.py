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
that the pack is as configured; the SoC under that hypothesis is the health filter's posterior
conditioned on kappa = 1, ``soc_nominal``): early in a flight a 2 % capacity "change" is noise and the
configuration is kept; a clearly aged pack is taken as measured.

Bounds: sigma points at +-1 standard deviation along the Cholesky axes of the
covariance of (kappa, SoC, rho) from the estimator -- kappa first, so the first axis is the
capacity's: a smaller capacity with the lower SoC and the rho that go with it -- and along the load
scale (relative standard deviation from the forecast).  The estimators that do not learn the capacity
(ekf, coulomb) give kappa the prior variance ``battery.capacity_rel_std``^2 and its covariance with the
SoC and rho from their own sensitivity to a capacity error (``ks0``, ``ks2``: the charge counted over
C_T0, less what each voltage update took back), so the bounds know the capacity may be wrong while the
central FE is the filter's (``capacity_rel_std`` and ``fe_capacity_std_s`` in the prediction); that prior
is a split normal, its std above C_T ``battery.capacity_rel_std_above`` (packs fade: the larger capacity's
sigma point, the upper FE bound, is the narrower one; ``capacity_rel_std_above`` in the prediction); the FE
deviations of each axis,
taken separately below and above the central FE and combined in quadrature, scale
to the 5 % and 95 % quantiles (``z`` = 1.645) -- asymmetric where the model is; the model's own
error (``prognosis.model_rel_std``, 4 % of the remaining time: a real pack is not the model) adds in
quadrature to the load's.
"""
from __future__ import annotations

import math

import numpy as np

from .battery import OCV
from .estimator_base import ModelState, configured_model_state
from .load import AverageForecast, ProfileForecast
from .params import BatteryParams, PrognosisParams
from .predictor_base import Z90, PredictContext, Predictor
from .prognosis import Prediction


def average_with_nominal(st: ModelState, prior_std: float | None, p_nominal: float) -> tuple[ModelState, float]:
    """Bayesian model averaging of the capacity: 'the pack is as configured' (kappa = 1) or not.

    The health filter's Gaussian prior on kappa (std ``prior_std`` about 1) is one hypothesis,
    H1; H0 is kappa = 1 exactly, with prior probability ``p_nominal``.  The Savage-Dickey ratio
    gives the Bayes factor from the filter's posterior alone, BF01 = N(1; kappa, var) / N(1; 1,
    prior_std^2); the state used is the mixture's mean and covariance.  H0's SoC is the one the
    estimator gives for kappa = 1 (``soc_nominal``: ekf_health's posterior conditioned on it) when it
    gives one, else the posterior's SoC conditioned on kappa = 1 (its regression on kappa).  Early in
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
        # H0's own state: the estimator's SoC for the pack as configured; the mixture's moments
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
    return ModelState(min(max(soc, 0.0), 1.0), st.v_d, st.rho, 1.0 + (1.0 - w) * d, cov,
                      kappa_prior_std=st.kappa_prior_std, capacity_ah=st.capacity_ah), w


def capacity_above_ratio(battery: BatteryParams, below: float | None = None) -> float:
    """The considered capacity prior's std above C_T over that below (``battery.capacity_rel_std_above``,
    at most the one below): packs fade, few hold more than their label.  ``below``: the std the estimator's
    model state carries (its own ``battery.capacity_rel_std``: in the graph the battery_estimator's, which
    the prognosis node's does not override); None: ``battery``'s."""
    below = battery.capacity_rel_std if below is None else below
    return min(battery.capacity_rel_std_above, below) / below if below > 0.0 else 1.0


class ObservedState:
    """A model state from what a ``battery_estimate`` message carries (SoC, capacity, V, I).

    For a consumer that sees the estimate but not the estimator (the ``prognosis`` node):
    kappa from the capacity the estimator reports (ekf_health estimates it in flight),
    rho from the sag it sees, (OCV(SoC) - V) / I against the configured R_int + R_d,
    averaged over ``sag_tau_s``; the standard deviations are assumed (the message has no
    covariance): ``soc_std`` and ``capacity_std_rel``, rho's 10 %.  ``kappa_prior_std`` is the
    capacity prior of an estimator that learns the capacity (None: it does not).

    The prognosis node uses it only when the estimator's model state
    (``battery_estimate/model_state``) does not arrive with the estimate.
    """

    def __init__(self, battery: BatteryParams, soc_std: float = 0.02, capacity_std_rel: float = 0.03,
                 sag_tau_s: float = 60.0, kappa_prior_std: float | None = None):
        self.kappa_prior_std = kappa_prior_std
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

    def model_state(self) -> ModelState:
        k_std = self.cap_rel * self.kappa
        cov = np.diag([self.soc_std ** 2, 0.01 * self.rho ** 2, k_std ** 2])
        return ModelState(self.soc, self.v_d, self.rho, self.kappa, cov, kappa_prior_std=self.kappa_prior_std,
                          capacity_ah=self.battery.capacity_total_ah / self.kappa)


class ModelPredictor(Predictor):
    """Prognosis by the battery model under a load forecast (``method = "model"``)."""

    method = "model"
    order = 0
    needs_samples = False  # it starts from the estimator's state at prediction time

    def __init__(self, battery: BatteryParams, p: PrognosisParams, soc_svt: float, forecast=None,
                 z: float = Z90, grid_steps: int = 160, sweeps: int = 3, model_rel_std: float = 0.04,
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

    def predict(self, t_a: float, ctx: PredictContext) -> Prediction:
        load = ctx.load
        st = ctx.model_state if ctx.model_state is not None else configured_model_state(ctx.soc, ctx.soc_var)
        st, w_nominal = average_with_nominal(st, st.kappa_prior_std, self.p_nominal)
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
        # sigma points: centre, then +-1 sd along the Cholesky axes of (kappa, soc, rho) -- kappa first, so
        # the first axis is the capacity's with everything that goes with it (the SoC's and rho's
        # regression on it), the others the state given the capacity -- then load
        perm = [2, 0, 1]
        cov = st.cov[np.ix_(perm, perm)]
        cov[np.diag_indices(3)] = np.maximum(np.diag(cov), 0.0)
        try:
            Lp = np.linalg.cholesky(cov + np.eye(3) * 1e-15)
        except np.linalg.LinAlgError:
            Lp = np.diag(np.sqrt(np.diag(cov)))
        L = np.empty((3, 3))
        L[perm, :] = Lp  # the axes back in (soc, rho, kappa) coordinates; column 0 = the capacity's
        x0 = np.array([soc_now, st.rho, st.kappa])
        pts = [x0] + [x0 + sgn * L[:, j] for j in range(3) for sgn in (1.0, -1.0)]
        k_std = math.sqrt(max(st.cov[2, 2], 0.0))
        above = 1.0 if st.capacity_estimated else capacity_above_ratio(self.battery, k_std)
        if not st.capacity_estimated:
            # the considered prior is a split normal (battery.capacity_rel_std_above): the larger capacity's
            # sigma point (kappa down, the later FE) along the same axis, scaled to the upper side's std
            pts[2] = x0 - above * L[:, 0]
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
        parts = []
        for j in range(3):
            a, b = fe[1 + 2 * j], fe[2 + 2 * j]
            a = a if math.isfinite(a) else t_a + self.p.horizon_s
            b = b if math.isfinite(b) else t_a + self.p.horizon_s
            parts.append((max(fe[0] - min(a, b), 0.0), max(max(a, b) - fe[0], 0.0)))
        cap_lo, cap_hi = parts[0]
        lo2 = cap_lo ** 2 + parts[1][0] ** 2 + parts[2][0] ** 2
        hi2 = cap_hi ** 2 + parts[1][1] ** 2 + parts[2][1] ** 2
        pred.extra["_sigma_parts"] = {"capacity": (cap_lo, cap_hi),
                                      "state": (math.hypot(parts[1][0], parts[2][0]), math.hypot(parts[1][1], parts[2][1])),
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
                          p_as_configured=float(w_nominal), capacity_rel_std=float(k_std),
                          capacity_rel_std_above=float(k_std * above),
                          fe_capacity_std_s=float(0.5 * (cap_lo + cap_hi)))
        return pred


def make_model(cfg, soc_svt: float, label: str, **_options) -> ModelPredictor:
    """Registry factory: ``model``, the battery model under the recent average power."""
    return ModelPredictor(cfg.battery, cfg.prognosis, soc_svt, AverageForecast(), label=label,
                          model_rel_std=cfg.prognosis.model_rel_std)


def make_model_profile(cfg, soc_svt: float, label: str, power_profile=None, **_options) -> ModelPredictor:
    """Registry factory: ``model_profile``, the battery model under a mission power profile."""
    if power_profile is None:
        raise ValueError(f"predictor {label!r} needs a power profile (power_profile=PowerProfile)")
    return ModelPredictor(cfg.battery, cfg.prognosis, soc_svt, ProfileForecast(power_profile), label=label,
                          model_rel_std=cfg.prognosis.model_rel_std)
