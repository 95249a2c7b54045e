"""Does the measured pack look like the configured one?  (volts per cell, cell count, capacity)

An estimator configured for the default 4S 11 Ah pack estimates nonsense on a 6S or a
5 Ah pack without noticing.  :class:`PackCheck` compares what a stream says about the pack
with ``battery.*``:

- the median of the recent pack voltages corrected for the ohmic drop (V + R_int I) per
  configured cell must lie between ``v_eod_per_cell - sag_v_per_cell`` (end of discharge
  with the RC polarisation) and ``v_full_per_cell + over_v_per_cell``;
- a cell count the message reports must equal ``battery.cells``;
- a ``design_capacity`` the message reports must be within ``capacity_tolerance``
  (relative) of ``battery.capacity_ah``.

Pure Python (the nodes report the result on ``/diagnostics`` as ERROR).
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

from .params import BatteryParams


@dataclass(frozen=True)
class PackCheckSettings:
    enabled: bool = True
    capacity_tolerance: float = 0.25
    sag_v_per_cell: float = 0.2
    over_v_per_cell: float = 0.25
    window: int = 5  # median of the last samples: one glitch does not raise it


class PackCheck:
    def __init__(self, battery: BatteryParams, settings: PackCheckSettings = PackCheckSettings()):
        self.battery = battery
        self.settings = settings
        self._v: deque = deque(maxlen=max(1, settings.window))
        self.problems: list[str] = []
        self.v_per_cell: float | None = None
        self.cells_reported: int | None = None
        self.design_capacity_ah: float | None = None

    @property
    def ok(self) -> bool:
        return not self.problems

    def update(self, voltage_v: float, cells_reported: int | None = None,
               design_capacity_ah: float | None = None) -> list[str]:
        """Fold in one sample's facts; returns the current list of problems ([] = plausible)."""
        b, s = self.battery, self.settings
        if math.isfinite(voltage_v) and voltage_v > 0.0:
            self._v.append(voltage_v)
        if cells_reported is not None:
            self.cells_reported = int(cells_reported)
        if design_capacity_ah is not None and math.isfinite(design_capacity_ah) and design_capacity_ah > 0.0:
            self.design_capacity_ah = float(design_capacity_ah)
        problems = []
        if not s.enabled:
            self.problems = problems
            return problems
        if self._v:
            vs = sorted(self._v)
            med = vs[len(vs) // 2] if len(vs) % 2 else 0.5 * (vs[len(vs) // 2 - 1] + vs[len(vs) // 2])
            self.v_per_cell = med / b.cells
            lo, hi = b.v_eod_per_cell - s.sag_v_per_cell, b.v_full_per_cell + s.over_v_per_cell
            if not lo <= self.v_per_cell <= hi:
                n_lo, n_hi = math.ceil(med / b.v_full_per_cell), max(1, math.floor(med / b.v_eod_per_cell))
                fits = f"{n_lo} cells" if n_lo >= n_hi else f"{n_lo}-{n_hi} cells"
                problems.append(f"{med:.2f} V is {self.v_per_cell:.2f} V per cell for the configured "
                                f"{b.cells} cells (plausible {lo:.2f}-{hi:.2f} V): wrong battery.cells? "
                                f"({fits} would fit)")
        if self.cells_reported is not None and self.cells_reported != b.cells:
            problems.append(f"the message reports {self.cells_reported} cells, battery.cells is {b.cells}")
        if self.design_capacity_ah is not None:
            rel = self.design_capacity_ah / b.capacity_ah - 1.0
            if abs(rel) > s.capacity_tolerance:
                problems.append(f"design_capacity {self.design_capacity_ah:.3g} Ah differs from battery.capacity_ah "
                                f"{b.capacity_ah:.3g} Ah by {100 * rel:+.0f} %")
        self.problems = problems
        return problems
