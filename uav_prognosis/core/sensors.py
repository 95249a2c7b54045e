"""Real sensors between the pack and the estimator: what flight logs and telemetry really carry.

Applied to the measured (noisy) signals of any truth model, in this order:

1. current-sensor calibration: ``i = gain * i + offset`` (a shunt/Hall sensor off by a few %
   and a few hundred mA, as on most power modules);
2. rows at ``row_rate_hz`` (every k-th sample of the simulation's rate; 1 Hz telemetry);
3. battery fields refreshed at a random rate in ``hold_rate_hz`` = (lo, hi) while the rows
   arrive faster: between refreshes a row repeats the last value (DJI logs: 10 Hz rows, the
   battery record updated at 0.7-1 Hz);
4. voltage quantised to ``voltage_quantum_v`` (e.g. 10 mV), current to ``current_quantum_a``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class SensorFaults:
    current_offset_a: float = 0.0
    current_gain: float = 1.0
    row_rate_hz: float | None = None
    hold_rate_hz: tuple | None = None
    voltage_quantum_v: float = 0.0
    current_quantum_a: float = 0.0

    def __post_init__(self):
        from .params import ParameterError
        if not (0.5 <= self.current_gain <= 1.5):
            raise ParameterError(f"current_gain = {self.current_gain!r}: allowed [0.5, 1.5]")
        if self.row_rate_hz is not None and not self.row_rate_hz > 0:
            raise ParameterError(f"row_rate_hz = {self.row_rate_hz!r}: must be > 0")
        if self.hold_rate_hz is not None:
            lo, hi = self.hold_rate_hz
            if not 0 < lo <= hi:
                raise ParameterError(f"hold_rate_hz = {self.hold_rate_hz!r}: need 0 < lo <= hi")
        if self.voltage_quantum_v < 0 or self.current_quantum_a < 0:
            raise ParameterError("voltage_quantum_v and current_quantum_a must be >= 0")

    @property
    def is_ideal(self) -> bool:
        return self == SensorFaults()

    def to_dict(self) -> dict:
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in self.__dict__.items()}


def apply_sensor_faults(t, v, i, faults: SensorFaults, seed: int = 0):
    """(t, v, i) as the estimator receives them; the inputs are the measured signals at the
    simulation's sample rate (uniform stamps).  Seeded: the same seed gives the same rows."""
    t = np.asarray(t, dtype=float)
    v = np.asarray(v, dtype=float)
    i = np.asarray(i, dtype=float) * faults.current_gain + faults.current_offset_a
    rng = np.random.default_rng(30_000 + seed)
    if faults.hold_rate_hz is not None:
        lo, hi = faults.hold_rate_hz
        # refresh instants: intervals 1/U(lo, hi); a row carries the sample of the last refresh
        n_up = int((t[-1] - t[0]) * hi) + 2
        u = t[0] + np.concatenate(([0.0], np.cumsum(1.0 / rng.uniform(lo, hi, n_up))))
        u = u[u <= t[-1]]
        src = np.searchsorted(t, u, side="left")  # the sample taken at each refresh
        j = np.searchsorted(u, t, side="right") - 1
        v, i = v[src[j]], i[src[j]]
    if faults.row_rate_hz is not None and len(t) > 1:
        step = max(1, int(round(1.0 / (faults.row_rate_hz * (t[1] - t[0])))))
        idx = np.arange(0, len(t), step)
        t, v, i = t[idx], v[idx], i[idx]
    if faults.voltage_quantum_v > 0:
        v = np.round(v / faults.voltage_quantum_v) * faults.voltage_quantum_v
    if faults.current_quantum_a > 0:
        i = np.round(i / faults.current_quantum_a) * faults.current_quantum_a
    return t, v, i
