"""A quick synthetic flight log (battery model only, no propulsion), for tests and benchmarks.

The current steps between a few multirotor-like levels (take-off burst, cruise,
hover, cruise) with noise; the voltage comes from the core's Li-Po model
(eqs. 1-4) under that current.  The flight starts with ``rest_s`` at rest, so the
initial SoC can be read from the resting voltage as on a real pack.
"""
from __future__ import annotations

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
