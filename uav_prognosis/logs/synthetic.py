"""A quick synthetic flight log (battery model only, no propulsion), for tests and benchmarks.

The current steps between a few multirotor-like levels (take-off burst, cruise,
hover, cruise) with noise; the voltage comes from the core's Li-Po model
(eqs. 1-4) under that current.  The flight starts with ``rest_s`` at rest, so the
initial SoC can be read from the resting voltage as on a real pack.
"""
from __future__ import annotations

import math

import numpy as np

from ..core.battery import LiPoBattery
from ..core.params import BatteryParams
from .base import BatteryLog, finalize


def synthetic_flight(duration_s: float = 600.0, rate_hz: float = 10.0, battery: BatteryParams | None = None,
                     soc0: float = 1.0, rest_s: float = 3.0, seed: int = 0, noise_v: float = 0.02,
                     noise_a: float = 0.2, t0_s: float = 0.0) -> BatteryLog:
    bp = battery or BatteryParams()
    rng = np.random.default_rng(seed)
    n = int(round(duration_s * rate_hz)) + 1
    t = np.arange(n) / rate_hz
    c = bp.capacity_ah
    levels = np.array([2.2, 1.6, 1.9, 1.4, 2.0]) * c  # ~C-rates of a multirotor
    seg = ((t - rest_s) // 60.0).astype(int) % len(levels)
    i_true = np.where(t < rest_s, 0.0, levels[seg])
    bat = LiPoBattery(bp, soc0=soc0)
    v_true = np.empty(n)
    dt = 1.0 / rate_hz
    for k in range(n):
        v_true[k] = bat.terminal_voltage(i_true[k])
        bat.step(i_true[k], dt)
    v = v_true + noise_v * rng.standard_normal(n)
    i = i_true + noise_a * rng.standard_normal(n) * (i_true > 0)
    log = finalize(t + t0_s, v, i, fmt="csv", source="synthetic", cells=bp.cells, capacity_ah=bp.capacity_ah)
    return log


def write_plain_csv(path, log: BatteryLog) -> None:
    """``time_s,voltage_v,current_a`` (discharge positive), the plain CSV format."""
    np.savetxt(path, np.column_stack([log.stamps_s, log.voltage_v, log.current_a]), delimiter=",",
               header="time_s,voltage_v,current_a", comments="", fmt=["%.3f", "%.4f", "%.4f"])


def write_long_flight_csv(path, rows: int, rate_hz: float = 200.0, capacity_ah: float = 100.0,
                          cells: int = 4, seed: int = 0, block_rows: int = 1 << 20) -> None:
    """A long plain CSV (``time_s,voltage_v,current_a``) for memory and speed benchmarks, vectorised.

    ``rows`` samples at ``rate_hz`` of a ``cells``S ``capacity_ah`` pack (the reference pack's OCV
    and resistances) drawing 4-8 A steps every 60 s (about 0.06 C: a 10-million-row log at 200 Hz
    ends near 20 % SoC), 3 s at rest first, with noise (0.02 V, 0.3 A).  The RC pair is integrated
    exactly (zero-order hold, as :class:`~uav_prognosis.core.battery.LiPoBattery`); written in
    blocks so memory stays bounded however many rows.
    """
    from scipy.signal import lfilter

    from ..core.battery import OCV
    bp = BatteryParams().replace(capacity_ah=capacity_ah, cells=cells)
    k = cells / BatteryParams().cells
    bp = bp.replace(r_int_ohm=bp.r_int_ohm * k, r_d_ohm=bp.r_d_ohm * k, c_d_f=bp.c_d_f / k)
    ocv = OCV(bp)
    rng = np.random.default_rng(seed)
    dt = 1.0 / rate_hz
    a = math.exp(-dt / (bp.r_d_ohm * bp.c_d_f))
    cap_as = 3600.0 * bp.capacity_total_ah
    levels = np.array([6.0, 4.0, 8.0, 5.0, 7.0]) * (capacity_ah / 100.0)
    soc, vd = 1.0, 0.0
    with open(path, "w") as f:
        f.write("time_s,voltage_v,current_a\n")
        for k0 in range(0, rows, block_rows):
            n = min(block_rows, rows - k0)
            t = (k0 + np.arange(n)) * dt
            i_true = np.where(t < 3.0, 0.0, levels[((t - 3.0) // 60.0).astype(int) % len(levels)])
            # state before each sample: SoC counted down, V_d through the exact RC recursion
            s = soc - np.concatenate(([0.0], np.cumsum(i_true[:-1]))) * dt / cap_as
            z = lfilter([0.0, (1.0 - a) * bp.r_d_ohm], [1.0, -a], i_true, zi=[vd])[0]
            v = ocv.voltage_array(s) - z - bp.r_int_ohm * i_true + 0.02 * rng.standard_normal(n)
            i = i_true + 0.3 * rng.standard_normal(n) * (i_true > 0)
            soc = float(s[-1] - i_true[-1] * dt / cap_as)
            vd = float(a * z[-1] + (1.0 - a) * bp.r_d_ohm * i_true[-1])
            np.savetxt(f, np.column_stack([t, v, i]), delimiter=",", fmt=["%.3f", "%.4f", "%.4f"])
