"""CSV battery logs: plain ``time_s,voltage_v,current_a``, Airdata (DJI) exports, lab cyclers.

- ``csv``: the columns ``time_s, voltage_v, current_a`` (current positive while
  discharging, as autopilot logs report it); other columns are ignored.
- ``airdata``: DJI flight records exported by Airdata as CSV: ``time(millisecond)``,
  ``voltage(v)``, ``current(A)`` (discharge positive), optional ``voltageCell1..6``
  (the number of non-zero cell columns gives the cell count) and ``datetime(utc)``.
  Column names follow Airdata's "Downloadable Flight Data CSV" help page.
- ``lab``: battery-cycler exports (Arbin style, e.g. the Nissan Leaf HPPC data):
  ``Time(s)``, ``Voltage(V)``, ``Current(A)`` with discharge **negative**.

The fast path is ``numpy.loadtxt`` on the needed columns; a file it cannot parse
(a truncated last line, text in a number column) is re-read row by row with the
``csv`` module, and the rows that do not parse are dropped and counted.
"""
from __future__ import annotations

import csv
import math
import pathlib
import warnings

import numpy as np

from .base import BatteryLog, LogError, finalize

PLAIN = {"t": ("time_s",), "v": ("voltage_v",), "i": ("current_a",)}
AIRDATA = {"t": ("time(millisecond)",), "v": ("voltage(v)",), "i": ("current(A)", "current(a)")}
LAB = {"t": ("Time(s)", "Test_Time(s)"), "v": ("Voltage(V)",), "i": ("Current(A)",)}
NASA_COLUMNS = ("cycle", "voltage", "current", "discharge_time")


def read_header(path: pathlib.Path) -> list[str]:
    try:
        with open(path, newline="", encoding="utf-8-sig", errors="replace") as f:
            line = f.readline()
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    return [c.strip() for c in next(csv.reader([line]), [])]


def _find(header: list[str], names: tuple[str, ...]) -> int | None:
    low = [h.lower() for h in header]
    for n in names:
        if n.lower() in low:
            return low.index(n.lower())
    return None


def columns_for(header: list[str], spec: dict, fmt: str, path) -> dict[str, int]:
    idx = {k: _find(header, names) for k, names in spec.items()}
    missing = [spec[k][0] for k, j in idx.items() if j is None]
    if missing:
        raise LogError(f"{path}: {fmt} CSV is missing the column(s) {', '.join(missing)} "
                       f"(found: {', '.join(header[:12])}{', ...' if len(header) > 12 else ''})")
    return idx


def _to_float(s: str) -> float:
    s = s.strip()
    if not s:
        return math.nan
    return float(s)


def load_columns(path: pathlib.Path, cols: list[int], ncols: int) -> tuple[np.ndarray, int]:
    """The given columns as an (n, len(cols)) float array, and the number of malformed rows dropped."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": reported below
            # the header (and a BOM) is on the skipped first line; numpy's own decoding is 3x
            # faster than an explicit encoding
            data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=cols, ndmin=2, dtype=float)
        return data, 0
    except ValueError:
        pass  # malformed rows somewhere: slow path below
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    rows, bad = [], 0
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as f:
        r = csv.reader(f)
        next(r, None)
        for rec in r:
            if not rec or (len(rec) == 1 and not rec[0].strip()):
                continue
            if len(rec) < ncols and max(cols) >= len(rec):
                bad += 1
                continue
            try:
                rows.append([_to_float(rec[c]) for c in cols])
            except ValueError:
                bad += 1
    return (np.array(rows, dtype=float).reshape(-1, len(cols)), bad)


def _read(path, spec, fmt, sign, t_scale, extra_cols=None) -> tuple[BatteryLog, np.ndarray, list[str]]:
    path = pathlib.Path(path)
    header = read_header(path)
    idx = columns_for(header, spec, fmt, path)
    cols = [idx["t"], idx["v"], idx["i"]] + list(extra_cols or [])
    data, bad = load_columns(path, cols, len(header))
    if data.shape[0] == 0:
        raise LogError(f"{path}: no data rows in the {fmt} CSV")
    warnings = []
    if bad:
        warnings.append(f"skipped {bad} malformed row(s) (wrong number of fields or not a number)")
    log = finalize(data[:, 0] * t_scale, data[:, 1], data[:, 2], fmt=fmt, source=str(path), sign=sign,
                   warnings=warnings, cell_voltage=data[:, 3:] if extra_cols else None)
    return log, data, header


def read_plain_csv(path) -> BatteryLog:
    log, _, _ = _read(path, PLAIN, "csv", 1.0, 1.0)
    return log


def read_lab_csv(path) -> BatteryLog:
    """Cycler export with discharge-negative current (flipped to discharge positive)."""
    log, _, _ = _read(path, LAB, "lab", -1.0, 1.0)
    return log


def read_airdata(path) -> BatteryLog:
    path = pathlib.Path(path)
    header = read_header(path)
    cell_cols = [j for j in (_find(header, (f"voltageCell{k}",)) for k in range(1, 13)) if j is not None]
    log, data, _ = _read(path, AIRDATA, "airdata", 1.0, 1e-3, cell_cols)
    if cell_cols and log.cell_voltage_v is not None:
        cv = log.cell_voltage_v
        used = np.nanmax(np.where(np.isfinite(cv), cv, 0.0), axis=0) > 0.5
        n = int(np.count_nonzero(used))
        if n:
            log.cells = n
            log.cell_voltage_v = cv[:, used]
        else:
            log.cell_voltage_v = None
    j = _find(header, ("datetime(utc)",))
    if j is not None:
        t0 = _first_datetime(path, j)
        if t0 is not None:
            # time(millisecond) counts from the start of the record; put the stamps on UNIX time
            log.t0_s = t0 + (log.t0_s - float(data[0, 0]) * 1e-3)
            log.t0_is_epoch = True
    return log


def _first_datetime(path, col) -> float | None:
    import datetime as dt
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as f:
        r = csv.reader(f)
        next(r, None)
        rec = next(r, None)
    if not rec or col >= len(rec):
        return None
    s = rec[col].strip()
    for fmt in ("%Y-%m-%d %H:%M:%S", "%Y-%m-%d %H:%M:%S.%f", "%Y/%m/%d %H:%M:%S"):
        try:
            return dt.datetime.strptime(s, fmt).replace(tzinfo=dt.timezone.utc).timestamp()
        except ValueError:
            continue
    return None


def sniff_csv(path: pathlib.Path) -> str | None:
    """Which CSV dialect the header names, or None."""
    header = read_header(path)
    low = {h.lower() for h in header}
    if {"time_s", "voltage_v", "current_a"} <= low:
        return "csv"
    if "time(millisecond)" in low and "voltage(v)" in low:
        return "airdata"
    if all(c in low for c in NASA_COLUMNS):
        return "nasa"
    if {"voltage(v)", "current(a)"} <= low and ({"time(s)", "test_time(s)"} & low):
        return "lab"
    return None


__all__ = ["read_plain_csv", "read_airdata", "read_lab_csv", "sniff_csv"]
