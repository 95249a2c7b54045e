"""Aging (paper Sec. 2, eq. 4 and Fig. 6-7): SoH from capacity, and scoring time-to-cutoff predictions.

SoH(N) = C_a(N) / C_0 with C_0 the capacity of the new cell (eq. 4: C_T = C_0 SoH).
"""
from __future__ import annotations

import math

import numpy as np

from .battery import OCV
from .params import BatteryParams


def soh(capacity_ah, c0_ah: float):
    return np.asarray(capacity_ah, dtype=float) / c0_ah


def time_to_voltage(t_s, v, v_cut: float) -> float | None:
    """First time the voltage reaches ``v_cut`` (linear between samples), or None."""
    t = np.asarray(t_s, dtype=float)
    v = np.asarray(v, dtype=float)
    below = np.nonzero(v <= v_cut)[0]
    if below.size == 0:
        return None
    k = int(below[0])
    if k == 0:
        return float(t[0])
    f = (v[k - 1] - v_cut) / (v[k - 1] - v[k])
    return float(t[k - 1] + f * (t[k] - t[k - 1]))


def cutoff_soc(bp: BatteryParams, v_cut_per_cell: float, i_draw_a: float) -> float:
    """SoC at which the model's steady-state terminal voltage under ``i_draw_a`` reaches the cut-off.

    Solves OCV(s) - (R_int + R_d) I = N v_cut (V_d settled at R_d I under a constant
    load); 0 if the cut-off lies below the model's OCV(0) minus the drop.
    """
    ocv = OCV(bp)
    target = bp.cells * v_cut_per_cell + (bp.r_int_ohm + bp.r_d_ohm) * i_draw_a
    if target <= ocv.voltage(0.0):
        return 0.0
    return ocv.soc_from_voltage(target)


def errors_at_fractions(predictions: list[dict], t_true_s: float, fractions=(0.25, 0.5, 0.75)) -> list[dict]:
    """For each fraction f: the latest accepted prediction made at or before f * t_true, and its error."""
    out = []
    for f in fractions:
        t_at = f * t_true_s
        cands = [p for p in predictions if p["t_s"] <= t_at + 1e-9 and p.get("fe_s") is not None]
        if not cands:
            out.append({"fraction": f, "t_s": t_at, "made_at_s": None, "fe_s": None, "error_s": None,
                        "error_pct": None})
            continue
        p = max(cands, key=lambda q: q["t_s"])
        e = p["fe_s"] - t_true_s
        out.append({"fraction": f, "t_s": t_at, "made_at_s": p["t_s"], "fe_s": p["fe_s"], "error_s": e,
                    "error_pct": 100.0 * e / t_true_s if t_true_s else math.nan})
    return out
