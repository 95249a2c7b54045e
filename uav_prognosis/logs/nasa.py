"""The NASA PCoE battery aging data set as joined in ``../shared/data/nasa_pcoe/`` (one CSV, all cycles).

Columns: ``cycle``, ``capacity_Ah_nasa`` (NASA's measured capacity of that cycle),
``voltage`` [V], ``current`` [A, discharge **negative**], ``temperature`` [deg C],
``current_load``, ``voltage_load``, ``discharge_time`` [s since the cycle's first
row].  Each cycle becomes a :class:`~uav_prognosis.logs.base.BatteryLog` with the
current flipped to discharge positive.
Data: "NASA PCoE Battery Data Set, B. Saha and K. Goebel (2007)".
"""
from __future__ import annotations

import pathlib
from dataclasses import dataclass

import numpy as np

from .base import BatteryLog, LogError, finalize
from .csvlog import columns_for, load_columns, read_header

NASA_SPEC = {"cycle": ("cycle",), "cap": ("capacity_Ah_nasa",), "v": ("voltage",), "i": ("current",),
             "t": ("discharge_time",), "temp": ("temperature",)}


@dataclass
class NasaCycle:
    cycle: int
    capacity_ah: float  # NASA's measured capacity of this cycle
    log: BatteryLog
    temperature_c: np.ndarray


def read_nasa_cycles(path) -> dict[int, NasaCycle]:
    path = pathlib.Path(path)
    header = read_header(path)
    idx = columns_for(header, NASA_SPEC, "NASA PCoE", path)
    keys = ["cycle", "cap", "t", "v", "i", "temp"]
    data, bad = load_columns(path, [idx[k] for k in keys], len(header))
    if data.shape[0] == 0:
        raise LogError(f"{path}: no data rows")
    out = {}
    cyc = data[:, 0]
    for c in np.unique(cyc[np.isfinite(cyc)]).astype(int):
        d = data[cyc == c]
        log = finalize(d[:, 2], d[:, 3], d[:, 4], fmt="nasa", source=f"{path} cycle {c}", sign=-1.0,
                       warnings=[f"{bad} malformed rows in the file"] if bad else None, cells=1,
                       capacity_ah=float(d[0, 1]))
        out[int(c)] = NasaCycle(int(c), float(d[0, 1]), log, d[:, 5])
    return out
