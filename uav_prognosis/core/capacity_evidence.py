"""In-flight capacity evidence for the default EKF (``estimator.capacity_evidence``, opt-in, off by default).

The default EKF (:class:`~.ekf_adaptive.ResistanceEKF`) keeps the configured capacity and carries its
prior uncertainty as a considered parameter (``battery.capacity_rel_std`` below C_T,
``capacity_rel_std_above`` above it).  This module measures the capacity from the voltage where the
data constrain it, and only for the model predictor's capacity and bounds (never the filter's gain,
its SoC or its threshold events):

* the corrected blocks of the EKF are gathered in windows of :data:`WINDOW_S`; a window counts when
  the SoC is known (the filter's own gate), the pack is discharging, the current is steady within it
  (spread at most :data:`STEADY_REL` of its mean) and it starts :data:`START_S` after the first sample;
* two such windows j < k at comparable load (mean currents within :data:`LOAD_TOL`) with at least
  :data:`MIN_DSOC` of the configured capacity counted between them give the OCV change
  ``dOCV = V_k - V_j + rho_j (R_int + R_d) (f_k I_k - f_j I_j)`` (the resistance at the earlier
  window, the temperature factor f of each: at the same load the resistance's own error cancels), and
  with it the OCV-derived SoC at k, ``OCV^-1(OCV(SoC_j) + dOCV)``; kappa = C_T0 / C_T is the ratio of
  that SoC drop to the charge counted over C_T0;
* its standard deviation: the OCV curve's error over the span (``sqrt(2) battery.ocv_error_v`` per
  cell), a resistance change the temperature factor does not explain (:data:`R_REL` of the sag: SoC
  dependence, diffusion, ageing in flight) and rho's own uncertainty over the current difference, all
  over the OCV's mean slope and the SoC counted, plus the current sensor's gain (:data:`GAIN_REL`);
  the pair with the smallest one is the measurement (pairs overlap: they are not combined);
* it is fused with the split-normal prior (mode 1, std ``capacity_rel_std`` towards a smaller pack,
  ``capacity_rel_std_above`` towards a larger one) on the measurement's side, weighted by the two
  variances: where the data do not constrain the capacity (a short flight, a flat OCV, a sag that may
  be resistance) the prior stays.

The model state (:meth:`~.ekf_adaptive.ResistanceEKF.model_state`) then takes that kappa (the drain rate)
and its variance; the SoC and rho stay the filter's.

Measured (README, "Online battery health"): it does not help.  With honest standard deviations (z of the
measurement against the truth within about 3 on every PyBaMM scenario) a flight's first half constrains
the capacity to +-0.2-0.5 only, so the aged PyBaMM packs gain 0.6-1 point at the midpoint (17.5 -> 16.8 %,
18.1 -> 17.2 %), while the nominal/cold packs, whose SPMe diffusion overpotential grows through the flight
like a capacity loss, lose up to 0.8 point, and the Mini 2 (the only real flight long enough for a pair)
reads a larger pack where its gauge counts a 12 % smaller one.  Off by default.
It costs nothing per sample: one call per corrected block (``estimator.adapt_block_s``), a search over
the stored windows once per window.
"""
from __future__ import annotations

import math

from .battery import OCV

WINDOW_S = 30.0  #: window length [s] (whole cells of this on the time since the first sample)
START_S = 120.0  #: no window before this long after the first sample (the take-off's transients)
STEADY_REL = 0.10  #: a window's current spread (std of its block means) at most this of its mean
LOAD_TOL = 0.15  #: two windows' mean currents within this (relative) are at comparable load
MIN_DSOC = 0.10  #: at least this much of the configured capacity counted between the two windows
R_REL = 0.20  #: the resistance change between two windows not explained by the temperature, relative
GAIN_REL = 0.03  #: the current sensor's gain error (the charge counted)
MIN_BLOCKS = 3  #: blocks in a window
MAX_WINDOWS = 480  #: windows kept as the earlier end of a pair (4 h; later ones are measured against them)


class CapacityEvidence:
    """kappa from the OCV-derived SoC drop against the charge counted (see the module docstring)."""

    def __init__(self, battery):
        self.ocv = OCV(battery)
        self.capacity_as = 3600.0 * battery.capacity_total_ah
        self.r_tot0 = battery.r_int_ohm + battery.r_d_ohm
        self.ocv_err = math.sqrt(2.0) * battery.ocv_error_v * battery.cells
        self.i_min = 0.05 * battery.capacity_total_ah  # discharging: at least 0.05 C
        self.s_up = battery.capacity_rel_std  # kappa above 1: a smaller pack
        self.s_down = min(battery.capacity_rel_std_above, battery.capacity_rel_std)
        self.windows: list[tuple] = []  # (t, v, i, f, soc, rho, rho_var, q) of each usable window
        self.q = 0.0  # charge counted since the first block, over C_T0
        self._t_prev = None
        self._t_first = None
        self._cell = None
        self._n = 0
        self._sums = [0.0] * 6  # v, i, i^2, f, rho, rho_var over the window's blocks
        self._soc = 0.0
        self._known = True
        #: the last measurement (kappa, std) and the posterior used (None: none constrains the capacity)
        self.measured: tuple | None = None
        self.posterior: tuple | None = None

    def block(self, t_s: float, v: float, i: float, f: float, soc: float, rho: float, rho_var: float,
              soc_known: bool) -> None:
        """One corrected block of the EKF: its end time, mean voltage and current, temperature factor,
        and the filter's SoC, rho and rho's variance after the correction."""
        if self._t_prev is not None:
            self.q += i * (t_s - self._t_prev) / self.capacity_as
        else:
            self._t_first = t_s
        self._t_prev = t_s
        cell = math.floor(t_s / WINDOW_S)
        if cell != self._cell:
            if self._n:
                self._close()
            self._cell, self._n, self._sums, self._known = cell, 0, [0.0] * 6, True
        s = self._sums
        s[0] += v
        s[1] += i
        s[2] += i * i
        s[3] += f
        s[4] += rho
        s[5] += rho_var
        self._n += 1
        self._soc = soc
        self._known = self._known and soc_known

    def _close(self) -> None:
        n = self._n
        if n < MIN_BLOCKS or not self._known or self._t_prev - self._t_first < START_S:
            return
        v, i, i2, f, rho, rho_var = (x / n for x in self._sums)
        if i < self.i_min or math.sqrt(max(i2 - i * i, 0.0)) > STEADY_REL * i:
            return
        w = (self._t_prev, v, i, f, self._soc, rho, rho_var, self.q)
        best = None
        for old in self.windows:
            m = self._measure(old, w)
            if m is not None and (best is None or m[1] < best[1]):
                best = m
        if len(self.windows) < MAX_WINDOWS:
            self.windows.append(w)
        if best is None:
            return
        self.measured = best
        k, s = best
        # the mode on the measurement's side of the split prior (its weight p^2 / (p^2 + s^2): a measurement
        # that does not constrain the capacity barely moves it); the variance the model state carries is that
        # towards a smaller pack (the model predictor scales the other side by the prior's ratio)
        p = self.s_up if k >= 1.0 else self.s_down
        g = p * p / (p * p + s * s)
        up = self.s_up * self.s_up
        self.posterior = (1.0 + g * (k - 1.0), up * s * s / (up + s * s))

    def _measure(self, a: tuple, b: tuple):
        """(kappa, std) from windows a (earlier) and b, or None where they do not constrain it."""
        _, va, ia, fa, sa, rho, rho_var, qa = a
        _, vb, ib, fb, _, _, _, qb = b
        dq = qb - qa
        if dq < MIN_DSOC or abs(ib / ia - 1.0) > LOAD_TOL:
            return None
        docv = vb - va + rho * self.r_tot0 * (fb * ib - fa * ia)
        oa = self.ocv.voltage(sa)
        sb = self.ocv.soc_from_voltage(oa + docv)
        ds = sa - sb
        slope = (oa - self.ocv.voltage(sb)) / ds if ds > 1e-3 else self.ocv.slope(sa)
        sv2 = (self.ocv_err ** 2 + (R_REL * rho * self.r_tot0 * 0.5 * (fa * ia + fb * ib)) ** 2
               + rho_var * (self.r_tot0 * (fb * ib - fa * ia)) ** 2)
        std = math.hypot(math.sqrt(sv2) / slope / dq, GAIN_REL)
        return ds / dq, std
