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
        self.cells_reported: int | None = None
        self.design_capacity_ah: float | None = None
        #: volts per cell the window's median is outside of: no problem while none of its values is
        #: (the median lies between them), so the common sample needs no median
        self._lo, self._hi = battery.v_eod_per_cell - settings.sag_v_per_cell, \
            battery.v_full_per_cell + settings.over_v_per_cell
        self._n_out = 0  # values in the window outside [lo, hi] per cell
        self._ok_rest = True  # the reported cells and design capacity match (or are not reported)

    @property
    def ok(self) -> bool:
        return not self.problems

    @property
    def v_per_cell(self) -> float | None:
        """The window's median per configured cell (None before a voltage, or with the check disabled)."""
        if not self._v or not self.settings.enabled:
            return None
        return self._median() / self.battery.cells

    def _median(self) -> float:
        vs = sorted(self._v)
        return vs[len(vs) // 2] if len(vs) % 2 else 0.5 * (vs[len(vs) // 2 - 1] + vs[len(vs) // 2])

    def update(self, voltage_v: float, cells_reported: int | None = None,
               design_capacity_ah: float | None = None) -> list[str]:
        """Fold in one sample's facts; returns the current list of problems ([] = plausible)."""
        if 0.0 < voltage_v < math.inf:
            q, c, lo, hi = self._v, self.battery.cells, self._lo, self._hi
            if len(q) == q.maxlen and not lo <= q[0] / c <= hi:  # (the value that leaves the window)
                self._n_out -= 1
            q.append(voltage_v)
            if not lo <= voltage_v / c <= hi:
                self._n_out += 1
        if cells_reported is not None or design_capacity_ah is not None:
            self._facts(cells_reported, design_capacity_ah)
        if self._n_out == 0 and self._ok_rest or not self.settings.enabled:
            self.problems = []  # (no value outside the limits: neither is the median)
            return self.problems
        return self._problems()

    def _facts(self, cells_reported: int | None, design_capacity_ah: float | None) -> None:
        b, s = self.battery, self.settings
        if cells_reported is not None:
            self.cells_reported = int(cells_reported)
        if design_capacity_ah is not None and math.isfinite(design_capacity_ah) and design_capacity_ah > 0.0:
            self.design_capacity_ah = float(design_capacity_ah)
        self._ok_rest = (self.cells_reported is None or self.cells_reported == b.cells) and (
            self.design_capacity_ah is None or not abs(self.design_capacity_ah / b.capacity_ah - 1.0)
            > s.capacity_tolerance)

    def _problems(self) -> list[str]:
        b, s = self.battery, self.settings
        problems = []
        if self._v:
            med = self._median()
            v_per_cell = med / b.cells
            lo, hi = self._lo, self._hi
            if not lo <= v_per_cell <= hi:
                n_lo, n_hi = math.ceil(med / b.v_full_per_cell), max(1, math.floor(med / b.v_eod_per_cell))
                fits = f"{n_lo} cells" if n_lo >= n_hi else f"{n_lo}-{n_hi} cells"
                problems.append(f"{med:.2f} V is {v_per_cell:.2f} V per cell for the configured "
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
