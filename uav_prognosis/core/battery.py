"""Li-Po battery equivalent-circuit model (paper eqs. 1-4).

State vector ``x = [V_SoC, V_d]``: V_SoC is the state of charge in [0, 1] (the
voltage across the 3600*C_T farad "capacity" capacitor of Chen and Rincon-Mora),
V_d [V] the voltage across the R_d || C_d pair.  Input: the discharge-positive
pack current I_batt [A].  Output: the terminal voltage

    V_batt = V_OCV(V_SoC) - V_d - R_int * I_batt                          (eq. 2)
    V_OCV(s) = N * (sum_i lambda_i s^i + lambda_ln * s ln s)             (eq. 3)

with N cells in series, and C_T = C_0 * SoH (eq. 4).
"""
from __future__ import annotations

import math

import numpy as np

from .params import BatteryParams

#: SoC below which the log term and its derivative are evaluated at this floor
#: (s ln s -> 0 but d/ds = ln s + 1 -> -inf).
SOC_LOG_FLOOR = 1e-4


def resistance_factor(p: BatteryParams, temp_c: float) -> float:
    """R(T) / R(T_ref) = exp(k (1/T - 1/T_ref)), Arrhenius with k = ``r_temp_coeff_k`` [K].

    1.0 for an unknown (non-finite) temperature; T is clamped to [-30, 80] degC, the range a
    Li-Po pack is flown in, so a bad reading cannot scale the resistance without bound.
    """
    if not math.isfinite(temp_c) or p.r_temp_coeff_k == 0.0:
        return 1.0
    t = min(max(temp_c, -30.0), 80.0)
    return math.exp(p.r_temp_coeff_k * (1.0 / (t + 273.15) - 1.0 / (p.r_ref_temp_c + 273.15)))


class OCV:
    """Pack open-circuit voltage as a function of SoC, its slope and its inverse."""

    def __init__(self, p: BatteryParams):
        self.cells = p.cells
        self.lambdas = tuple(p.ocv_lambdas)
        self.lambda_ln = p.ocv_lambda_ln
        # pack coefficients, highest power first, for Horner evaluation
        self._c = tuple(self.cells * c for c in reversed(self.lambdas))
        self._dc = tuple(self.cells * i * c for i, c in reversed(list(enumerate(self.lambdas)))
                         if i > 0)
        self._ln = self.cells * self.lambda_ln
        grid = np.linspace(0.0, 1.0, 4001)
        self._grid_soc = grid
        self._grid_v = self.voltage_array(grid)
        self.monotone = bool(np.all(np.diff(self._grid_v) > 0))

    def voltage(self, soc: float) -> float:
        """V_OCV(soc) for the pack [V]; soc is clamped to [0, 1]."""
        s = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
        c = self._c
        if len(c) == 7:  # the default order 6: the Horner loop below written out (the same operations)
            c0, c1, c2, c3, c4, c5, c6 = c
            acc = ((((((0.0 * s + c0) * s + c1) * s + c2) * s + c3) * s + c4) * s + c5) * s + c6
        else:
            acc = 0.0
            for x in c:
                acc = acc * s + x
        sl = s if s > SOC_LOG_FLOOR else SOC_LOG_FLOOR
        return acc + self._ln * s * math.log(sl)

    def slope(self, soc: float) -> float:
        """dV_OCV/dSoC for the pack [V per unit SoC]."""
        s = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
        c = self._dc
        if len(c) == 6:  # the default order 6 (as in voltage)
            c0, c1, c2, c3, c4, c5 = c
            acc = (((((0.0 * s + c0) * s + c1) * s + c2) * s + c3) * s + c4) * s + c5
        else:
            acc = 0.0
            for x in c:
                acc = acc * s + x
        sl = s if s > SOC_LOG_FLOOR else SOC_LOG_FLOOR
        return acc + self._ln * (math.log(sl) + 1.0)

    def voltage_slope(self, soc: float) -> tuple[float, float]:
        """(V_OCV, dV_OCV/dSoC) in one Horner pass (the filters need both at every update)."""
        s = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
        p = d = 0.0
        for c in self._c:
            d = d * s + p
            p = p * s + c
        sl = s if s > SOC_LOG_FLOOR else SOC_LOG_FLOOR
        lg = math.log(sl)
        return p + self._ln * s * lg, d + self._ln * (lg + 1.0)

    def voltage_array(self, soc) -> np.ndarray:
        s = np.clip(np.asarray(soc, dtype=float), 0.0, 1.0)
        v = np.polyval(self._c, s)
        return v + self._ln * s * np.log(np.maximum(s, SOC_LOG_FLOOR))

    def soc_from_voltage(self, v_pack: float) -> float:
        """Inverse OCV: the SoC whose OCV is v_pack (clamped to [0, 1])."""
        if not self.monotone:
            raise ValueError("OCV polynomial is not monotone on [0, 1]; it cannot be inverted")
        return float(np.interp(v_pack, self._grid_v, self._grid_soc))

    def soc_from_cell_voltage(self, v_cell: float) -> float:
        return self.soc_from_voltage(v_cell * self.cells)


class LiPoBattery:
    """Truth model of the pack, integrated exactly for the RC pair (zero-order-hold input)."""

    def __init__(self, p: BatteryParams, soc0: float = 1.0, r_scale: float = 1.0):
        self.p = p
        self.ocv = OCV(p)
        self.capacity_as = 3600.0 * p.capacity_total_ah
        self.r_int = p.r_int_ohm * r_scale
        self.r_d = p.r_d_ohm * r_scale
        self.tau = self.r_d * p.c_d_f
        self.soc = float(soc0)
        self.v_d = 0.0

    def terminal_voltage(self, i_draw_a: float) -> float:
        return self.ocv.voltage(self.soc) - self.v_d - self.r_int * i_draw_a

    def step(self, i_draw_a: float, dt_s: float) -> None:
        """Advance by dt with a constant discharge-positive current (eq. 2)."""
        self.soc -= i_draw_a * dt_s / self.capacity_as
        a = math.exp(-dt_s / self.tau)
        self.v_d = a * self.v_d + (1.0 - a) * self.r_d * i_draw_a

    def current_for_power(self, p_w: float) -> float:
        """Discharge current drawing electrical power p_w at the terminals.

        Solves P = I * (E - R_int I) with E = OCV - V_d, taking the physical root.
        Above the pack's maximum power the current at maximum power is returned.
        """
        e = self.ocv.voltage(self.soc) - self.v_d
        if self.r_int <= 0.0:
            return p_w / e
        disc = e * e - 4.0 * self.r_int * p_w
        if disc <= 0.0:
            return e / (2.0 * self.r_int)
        return (e - math.sqrt(disc)) / (2.0 * self.r_int)


def svt_soc(battery: BatteryParams, prognosis) -> float:
    """SoC at which the OCV equals the SVT (``prognosis.svt_v_per_cell``, volts per cell) -- the
    paper's Fig. 11 (here, beside the OCV, so the predictors need not import core/prognosis.py)."""
    return OCV(battery).soc_from_cell_voltage(prognosis.svt_v_per_cell)


def eod_soc(battery: BatteryParams) -> float:
    """SoC at which the OCV equals the end-of-discharge voltage per cell."""
    return OCV(battery).soc_from_cell_voltage(battery.v_eod_per_cell)
