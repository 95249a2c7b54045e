"""CSV battery logs: plain ``time_s,voltage_v,current_a``, DJI exports, lab cyclers, any mapped CSV.

- ``csv``: the columns ``time_s, voltage_v, current_a`` (current positive while
  discharging, as autopilot logs report it); optional ``percent`` (a gauge) and
  ``temp_c``; other columns are ignored.
- ``airdata``: DJI flight records exported by Airdata as CSV: ``time(millisecond)``,
  ``voltage(v)``, ``current(A)`` (discharge positive), optional ``voltageCell1..6``
  (the number of non-zero cell columns gives the cell count), ``battery_percent``
  (the gauge), ``battery_temperature(f)`` and ``datetime(utc)``.
  Column names follow Airdata's "Downloadable Flight Data CSV" help page.
- ``dji``: DJI battery records decoded from the aircraft's ``.txt`` flight record
  (Phantom 3, node-djiparsetxt): ``t_s``, ``voltage_v``, ``current_a`` **negative
  while discharging**, ``percent`` (gauge), ``temp_c``, ``cell1_v..``, ``full_mah``
  (the battery's learned full capacity, taken as the capacity).
- ``txtlog``: TXTlogToCSVtool export (a common DJI converter): ``OSD.flyTime [s]``,
  ``CENTER_BATTERY.currentPV [V]``, ``CENTER_BATTERY.current [A]`` (discharge positive),
  ``CENTER_BATTERY.relativeCapacity`` (gauge), ``temperature [C]``, ``voltageCellN [V]``,
  ``fullCapacity [mAh]``.
- ``lab``: battery-cycler exports (Arbin style, e.g. the Nissan Leaf HPPC data):
  ``Time(s)``, ``Voltage(V)``, ``Current(A)`` with discharge **negative**.

The file is read in one pass, in blocks of 1 MiB of text (``numpy.loadtxt`` on the
needed columns) into an array sized from its line count, so memory stays bounded; a block it cannot parse (a truncated last
line, text in a number column) is re-read row by row with the ``csv`` module, and the
rows that do not parse are dropped and counted.

Any other CSV reads with a column mapping (``--columns``, :func:`parse_columns`):
``time=t_s,voltage=voltage_v,current=-current_a,gauge=percent,temperature=temp_c``;
a mapping also overrides single columns of a detected dialect.
"""
from __future__ import annotations

import csv
import io
import math
import pathlib
import warnings

import numpy as np

from .base import BatteryLog, LogError, finalize

PLAIN = {"t": ("time_s",), "v": ("voltage_v",), "i": ("current_a",)}
AIRDATA = {"t": ("time(millisecond)",), "v": ("voltage(v)",), "i": ("current(A)", "current(a)")}
LAB = {"t": ("Time(s)", "Test_Time(s)"), "v": ("Voltage(V)",), "i": ("Current(A)",)}
#: DJI flight records decoded per battery record (e.g. the Phantom 3 ``.txt`` records
#: decoded with node-djiparsetxt): current negative while discharging, ``percent`` the gauge
DJI = {"t": ("t_s",), "v": ("voltage_v",), "i": ("current_a",)}
DJI_SIGNATURE = {"t_s", "voltage_v", "current_a", "percent"}
#: TXTlogToCSVtool export of a DJI ``.txt`` flight record (``CENTER_BATTERY.*`` columns)
TXTLOG = {"t": ("OSD.flyTime [s]", "OSD.flyTime", "offsetTime", "OFFSET_TIME"),
          "v": ("CENTER_BATTERY.currentPV [V]", "CENTER_BATTERY.currentPV"),
          "i": ("CENTER_BATTERY.current [A]", "CENTER_BATTERY.current")}
NASA_COLUMNS = ("cycle", "voltage", "current", "discharge_time")

#: optional columns per dialect: gauge (percent), temperature (degC or degF), cells, capacity
OPTIONAL = {
    "csv": {"gauge": ("percent", "battery_percent"), "temperature": ("temp_c", "temperature_c")},
    "dji": {"gauge": ("percent",), "temperature": ("temp_c",), "cells": "cell{k}_v",
            "capacity_mah": ("full_mah",)},
    "txtlog": {"gauge": ("CENTER_BATTERY.relativeCapacity",),
               "temperature": ("CENTER_BATTERY.temperature [C]", "CENTER_BATTERY.temperature"),
               "cells": "CENTER_BATTERY.voltageCell{k} [V]",
               "capacity_mah": ("CENTER_BATTERY.fullCapacity [mAh]", "CENTER_BATTERY.fullCapacity")},
    "airdata": {"gauge": ("battery_percent",), "temperature_f": ("battery_temperature(f)",),
                "temperature": ("battery_temperature(c)",), "cells": "voltageCell{k}"},
    "lab": {},
}
#: dialect -> (column spec, sign of the file's current, time scale to seconds)
DIALECTS = {"csv": (PLAIN, 1.0, 1.0), "airdata": (AIRDATA, 1.0, 1e-3), "lab": (LAB, -1.0, 1.0),
            "dji": (DJI, -1.0, 1.0), "txtlog": (TXTLOG, 1.0, 1.0)}

#: formats of DJI aircraft records (their packs are LiHV)
DJI_FORMATS = ("dji", "txtlog", "airdata")

#: keys of ``--columns``: what each column means
COLUMN_KEYS = {"time": "time [s]", "voltage": "pack voltage [V]",
               "current": "current [A], discharge positive (prefix - to flip a discharge-negative column)",
               "gauge": "the log's own battery gauge [%]", "temperature": "battery temperature [degC]",
               "temperature_f": "battery temperature [degF]"}


def parse_columns(spec: str) -> dict[str, tuple[str, float]]:
    """``--columns time=t_s,voltage=voltage_v,current=-current_a,gauge=percent``.

    Each entry is ``KEY=[-]COLUMN[*FACTOR]``: KEY one of :data:`COLUMN_KEYS`, COLUMN a header
    name (case-insensitive), a leading ``-`` flips the sign, ``*FACTOR`` scales the value into
    the key's unit (``time=time_ms*0.001``, ``gauge=soc*100``).  Returns {key: (column, factor)}.
    """
    out: dict[str, tuple[str, float]] = {}
    for part in (p.strip() for p in str(spec).split(",")):
        if not part:
            continue
        key, eq, col = part.partition("=")
        key, col = key.strip().lower(), col.strip()
        if not eq or not col:
            raise LogError(f"--columns {part!r}: write KEY=[-]COLUMN[*FACTOR], e.g. current=-current_a")
        if key not in COLUMN_KEYS:
            raise LogError(f"--columns {part!r}: unknown key {key!r}; allowed {', '.join(COLUMN_KEYS)}")
        factor = 1.0
        if col.startswith("-"):
            factor, col = -1.0, col[1:].strip()
        head, star, tail = col.rpartition("*")
        if star:
            try:
                factor *= float(tail)
                col = head.strip()
            except ValueError:
                pass  # a '*' inside the column name
        if not col:
            raise LogError(f"--columns {part!r}: no column name")
        if key in out:
            raise LogError(f"--columns: {key} given twice")
        out[key] = (col, factor)
    return out


#: a header line longer than this is not a CSV header (and would overflow the csv module's field limit)
MAX_HEADER_BYTES = 64 * 1024
#: characters of text parsed per block (about 40,000 rows of a plain CSV): memory stays bounded
#: however long the file is
CHUNK_BYTES = 1 << 20


def read_header(path: pathlib.Path) -> list[str]:
    try:
        with open(path, newline="", encoding="utf-8-sig", errors="replace") as f:
            line = f.readline(MAX_HEADER_BYTES + 1)
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    if len(line) > MAX_HEADER_BYTES and not line.endswith("\n"):
        raise LogError(f"{path}: the first line is longer than {MAX_HEADER_BYTES // 1024} KiB; "
                       f"not a CSV header")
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


def _count_lines(path) -> int:
    """Newlines in the file (+1 for a last line without one): an upper bound of its rows.  Read
    into one reused 1 MiB buffer (no large transient allocations that would leave the heap big)."""
    buf = bytearray(1 << 20)
    n, last = 0, 10
    with open(path, "rb", buffering=0) as f:
        while True:
            m = f.readinto(buf)
            if not m:
                break
            n += buf.count(b"\n", 0, m)
            last = buf[m - 1]
    return n + (last != 10)


def load_columns(path: pathlib.Path, cols: list[int], ncols: int) -> tuple[np.ndarray, int]:
    """The given columns as an (n, len(cols)) float array, and the number of malformed rows dropped.

    The result is sized once from the file's line count; the file is parsed in blocks of
    about :data:`CHUNK_BYTES` of text (``numpy.loadtxt``, fast); a block it cannot parse (a
    truncated line, text in a number column) is re-read row by row with the ``csv`` module
    and its bad rows are dropped and counted.  Peak memory is the result plus one block.
    """
    n, bad = 0, 0
    try:
        out = np.empty((max(_count_lines(path) - 1, 0), len(cols)), order="F")
        with open(path, newline="", encoding="utf-8-sig", errors="replace") as f:
            f.readline(MAX_HEADER_BYTES + 1)  # the header (checked by read_header)
            while True:
                text = f.read(CHUNK_BYTES)
                if not text:
                    break
                if not text.endswith("\n"):
                    text += f.readline()  # to the end of the block's last line
                block, b = _parse_block(text, cols, ncols)
                del text
                bad += b
                m = block.shape[0]
                if n + m > out.shape[0]:  # the file grew while read (rare): grow
                    grown = np.empty((max(2 * out.shape[0], n + m), len(cols)), order="F")
                    grown[:n] = out[:n]
                    out = grown
                out[n:n + m] = block
                n += m
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    return out[:n], bad  # each column of the F-ordered result stays contiguous


def _parse_block(text: str, cols: list[int], ncols: int) -> tuple[np.ndarray, int]:
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UserWarning)  # "input contained no data": blank lines
            return np.loadtxt(io.StringIO(text), delimiter=",", usecols=cols, ndmin=2, dtype=float), 0
    except ValueError:
        pass  # malformed rows somewhere in this block: row by row
    rows, bad = [], 0
    csv.field_size_limit(max(csv.field_size_limit(), 1 << 24))
    for rec in csv.reader(io.StringIO(text, newline="")):
        if not rec or (len(rec) == 1 and not rec[0].strip()):
            continue
        if len(rec) < ncols and max(cols) >= len(rec):
            bad += 1
            continue
        try:
            rows.append([_to_float(rec[c]) for c in cols])
        except (ValueError, IndexError):
            bad += 1
    return np.array(rows, dtype=float).reshape(-1, len(cols)), bad


def read_csv_log(path, fmt: str, columns: dict | str | None = None) -> BatteryLog:
    """A CSV log of dialect ``fmt`` (:data:`DIALECTS`); ``columns`` (see :func:`parse_columns`)
    names or overrides columns, so any CSV with time, voltage and current can be read."""
    path = pathlib.Path(path)
    if isinstance(columns, str):
        columns = parse_columns(columns)
    columns = dict(columns or {})
    spec, sign, t_scale = DIALECTS[fmt]
    header = read_header(path)
    opt = OPTIONAL.get(fmt, {})
    # (key, column index, factor to the key's unit); the dialect's own first, --columns override
    want: dict[str, tuple[int | None, float]] = {}
    for key, names, factor in (("time", spec["t"], t_scale), ("voltage", spec["v"], 1.0),
                               ("current", spec["i"], 1.0)):
        if key not in columns:
            want[key] = (_find(header, names), factor)
    missing = [spec[c][0] for k, c in (("time", "t"), ("voltage", "v"), ("current", "i"))
               if k in want and want[k][0] is None]
    for key, (col, factor) in columns.items():
        j = _find(header, (col,))
        if j is None:
            raise LogError(f"{path}: --columns {key}={col}: no such column (found: {', '.join(header[:12])}"
                           f"{', ...' if len(header) > 12 else ''})")
        want[key] = (j, factor)
    if missing:
        raise LogError(f"{path}: {fmt} CSV is missing the column(s) {', '.join(missing)} "
                       f"(found: {', '.join(header[:12])}{', ...' if len(header) > 12 else ''}); "
                       f"name them with --columns time=...,voltage=...,current=...")
    for key in ("gauge", "temperature", "temperature_f"):
        if key in opt and not ({"gauge"} if key == "gauge" else {"temperature", "temperature_f"}) & set(want):
            j = _find(header, opt[key])
            if j is not None:
                want[key] = (j, 1.0)
    cell_cols = []
    if "cells" in opt:
        cell_cols = [j for j in (_find(header, (opt["cells"].format(k=k),)) for k in range(1, 13)) if j is not None]
    cap_col = _find(header, opt["capacity_mah"]) if "capacity_mah" in opt else None
    keys = list(want)
    cols = [want[k][0] for k in keys] + cell_cols + ([cap_col] if cap_col is not None else [])
    data, bad = load_columns(path, cols, len(header))
    if data.shape[0] == 0:
        raise LogError(f"{path}: no data rows in the {fmt} CSV")
    col = {}
    for n, k in enumerate(keys):  # scaled in place: columns of a big log are not copied
        if want[k][1] != 1.0:
            data[:, n] *= want[k][1]
        col[k] = data[:, n]
    warnings = []
    if bad:
        warnings.append(f"skipped {bad} malformed row(s) (wrong number of fields or not a number)")
    temp = col.get("temperature")
    if temp is None and "temperature_f" in col:
        temp = (col["temperature_f"] - 32.0) * (5.0 / 9.0)
    gauge_src = None
    if "gauge" in col:
        gauge_src = header[want["gauge"][0]]
    ncell = len(cell_cols)
    cv = data[:, len(keys):len(keys) + ncell] if ncell else None
    meta = {}
    if cap_col is not None:
        c = data[:, -1]
        c = c[np.isfinite(c) & (c > 0)]
        if c.size:
            meta["capacity_ah"] = float(np.median(c)) / 1000.0
            meta["info"] = {"capacity_source": f"{header[cap_col]} (the battery's learned full capacity)"}
    # the dialect's sign convention applies unless --columns names the current (with its own sign)
    log = finalize(col["time"], col["voltage"], col["current"], fmt=fmt, source=str(path),
                   sign=1.0 if "current" in columns else sign,
                   warnings=warnings, cell_voltage=cv,
                   gauge=np.divide(col["gauge"], 100.0, out=col["gauge"]) if "gauge" in col else None,
                   gauge_source=gauge_src,
                   temperature_c=temp, owned=True, **meta)
    if fmt in DJI_FORMATS and log.chemistry is None:
        # DJI's intelligent flight batteries (Phantom 3 and later, Mavic, Mini) are high-voltage
        # Li-Po, 4.35-4.4 V per cell when full: the lipo OCV would read them 0.1-0.15 too full
        log.chemistry = "lihv"
        log.info["chemistry_source"] = "DJI flight record: DJI intelligent flight batteries are LiHV"
    if columns:
        log.info["columns"] = {k: (("-" if f < 0 else "") + c + (f"*{abs(f):g}" if abs(f) != 1 else ""))
                               for k, (c, f) in columns.items()}
    if cv is not None:
        used = np.nanmax(np.where(np.isfinite(log.cell_voltage_v), log.cell_voltage_v, 0.0), axis=0) > 0.5
        n = int(np.count_nonzero(used))
        log.cell_voltage_v = log.cell_voltage_v[:, used] if n else None
        if n:
            log.cells = n
    return log


def read_plain_csv(path, columns=None) -> BatteryLog:
    return read_csv_log(path, "csv", columns)


def read_lab_csv(path, columns=None) -> BatteryLog:
    """Cycler export with discharge-negative current (flipped to discharge positive)."""
    return read_csv_log(path, "lab", columns)


def read_dji_records(path, columns=None) -> BatteryLog:
    """DJI battery records (Phantom 3 style): ``t_s, voltage_v, current_a`` (discharge negative),
    ``percent`` (the battery's gauge), ``temp_c``, ``cellN_v``, ``full_mah`` (learned capacity);
    ``utc`` puts the stamps on UNIX time, ``discharges`` is the battery's cycle count."""
    path = pathlib.Path(path)
    log = read_csv_log(path, "dji", columns)
    header = read_header(path)
    j = _find(header, ("utc",))
    k = _find(header, ("t_s",))
    if j is not None and k is not None:
        t0 = _first_datetime(path, j)
        if t0 is not None:
            log.t0_s = t0 + (log.t0_s - _first_value(path, k))
            log.t0_is_epoch = True
    j = _find(header, ("discharges",))
    if j is not None:
        n = _first_value(path, j, None)
        if n is not None and n >= 0:
            log.info["cycle_count"] = int(n)
    return log


def read_txtlog(path, columns=None) -> BatteryLog:
    """TXTlogToCSVtool export: ``OSD.flyTime [s]``, ``CENTER_BATTERY.currentPV [V]``,
    ``CENTER_BATTERY.current [A]`` (discharge positive), ``relativeCapacity`` (gauge),
    ``temperature [C]``, ``voltageCellN [V]``, ``fullCapacity [mAh]``."""
    return read_csv_log(path, "txtlog", columns)


def read_airdata(path, columns=None) -> BatteryLog:
    path = pathlib.Path(path)
    log = read_csv_log(path, "airdata", columns)
    header = read_header(path)
    j = _find(header, ("datetime(utc)",))
    if j is not None:
        t0 = _first_datetime(path, j)
        if t0 is not None:
            # time(millisecond) counts from the start of the record; put the stamps on UNIX time
            t_first = _first_value(path, _find(header, AIRDATA["t"]))
            log.t0_s = t0 + (log.t0_s - t_first * 1e-3)
            log.t0_is_epoch = True
    return log


def _first_value(path, col, default=0.0):
    with open(path, newline="", encoding="utf-8-sig", errors="replace") as f:
        r = csv.reader(f)
        next(r, None)
        rec = next(r, None)
    try:
        return float(rec[col])
    except (TypeError, ValueError, IndexError):
        return default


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
    try:  # ISO 8601, e.g. 2018-01-12T20:43:26.899000+00:00
        d = dt.datetime.fromisoformat(s)
    except ValueError:
        return None
    return (d if d.tzinfo else d.replace(tzinfo=dt.timezone.utc)).timestamp()


def sniff_csv(path: pathlib.Path) -> str | None:
    """Which CSV dialect the header names, or None."""
    header = read_header(path)
    low = {h.lower() for h in header}
    if "center_battery.currentpv [v]" in low or "center_battery.currentpv" in low:
        return "txtlog"
    if DJI_SIGNATURE <= low:
        return "dji"
    if {"time_s", "voltage_v", "current_a"} <= low:
        return "csv"
    if "time(millisecond)" in low and "voltage(v)" in low:
        return "airdata"
    if all(c in low for c in NASA_COLUMNS):
        return "nasa"
    if {"voltage(v)", "current(a)"} <= low and ({"time(s)", "test_time(s)"} & low):
        return "lab"
    return None


def sniff(path, head: bytes | None) -> str | None:
    """Format detector of every CSV dialect (``logs.register_format``): the header names it."""
    if head is None:
        return None
    kind = sniff_csv(pathlib.Path(path))
    if kind == "nasa":
        raise LogError(f"{path}: this is the NASA PCoE multi-cycle CSV; use `uav-prognosis aging`")
    return kind


READERS = {"csv": read_plain_csv, "airdata": read_airdata, "lab": read_lab_csv, "dji": read_dji_records,
           "txtlog": read_txtlog}

__all__ = ["read_plain_csv", "read_airdata", "read_lab_csv", "read_dji_records", "read_txtlog", "read_csv_log",
           "parse_columns", "sniff_csv", "READERS", "COLUMN_KEYS"]
