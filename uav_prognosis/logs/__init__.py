"""Flight and lab battery logs in, one normalized :class:`BatteryLog` out (pure Python, no rclpy).

``read_log(path, fmt=None, topic=None, instance=None)`` detects the format (or takes
``fmt``) and returns time [s since the first sample], pack voltage [V] and
discharge-positive current [A] plus what the log says about the pack.

Formats (``FORMATS``):

============  ==================================================  ===================
format        what                                                current sign in file
============  ==================================================  ===================
rosbag2       bag directory (sqlite3 or mcap) of BatteryState     negative discharging
ulog          PX4 ULog ``battery_status`` (pyulog)                positive discharging
dataflash     ArduPilot ``.bin`` / text ``.log``, BAT or CURR      positive discharging
airdata       DJI record exported by Airdata (CSV)                positive discharging
dji           DJI battery records ``t_s,voltage_v,current_a,...``  negative discharging
txtlog        TXTlogToCSVtool export (``CENTER_BATTERY.*``)        positive discharging
csv           ``time_s,voltage_v,current_a``                      positive discharging
lab           cycler CSV ``Time(s),Voltage(V),Current(A)``        negative discharging
============  ==================================================  ===================

``columns`` (``--columns``, see :func:`uav_prognosis.logs.csvlog.parse_columns`) maps the
columns of any CSV: ``time=t_s,voltage=voltage_v,current=-current_a,gauge=percent``.
"""
from __future__ import annotations

import importlib
import pathlib
from dataclasses import dataclass

import numpy as np

from .base import BatteryLog, LogError, finalize


@dataclass(frozen=True)
class LogFormat:
    """One log format: its reader (``"module:function"`` in this package, imported when used),
    the reading options it takes (of ``topic``, ``instance``, ``battery``, ``columns``, passed
    as keywords), and an optional detector ``sniff(path, head) -> name | None`` (``head``: the
    first 8 KiB, or None for a directory)."""
    name: str
    reader: str
    options: tuple[str, ...] = ()
    sniff: str | None = None
    csv: bool = False  # a CSV dialect (``--columns`` applies)

    def read(self, path, **options) -> BatteryLog:
        return _resolve(self.reader)(path, **options)


_FORMATS: dict[str, LogFormat] = {}


def register_format(name: str, reader: str, options=(), sniff: str | None = None, csv: bool = False) -> None:
    """Add a log format: one line below (a new format = a reader module + this line)."""
    _FORMATS[name] = LogFormat(name, reader, tuple(options), sniff, csv)


# The formats, in the order their detectors are tried.
register_format("rosbag2", ".rosbag:read_bag", ("topic", "battery"), sniff=".rosbag:sniff")
register_format("ulog", ".ulog:read_ulog", ("instance",), sniff=".ulog:sniff")
register_format("dataflash", ".dataflash:read_dataflash", ("instance",), sniff=".dataflash:sniff")
for _name, _fn in (("airdata", "read_airdata"), ("dji", "read_dji_records"), ("txtlog", "read_txtlog"),
                   ("csv", "read_plain_csv"), ("lab", "read_lab_csv")):
    register_format(_name, f".csvlog:{_fn}", ("columns",), csv=True)
_CSV_SNIFF = ".csvlog:sniff"  # one detector for every CSV dialect (it names the dialect)

FORMATS = tuple(_FORMATS)
CSV_FORMATS = tuple(n for n, f in _FORMATS.items() if f.csv)


def _resolve(ref: str):
    """``"module:function"`` (relative to this package, or absolute) to the function."""
    mod, fn = ref.split(":")
    return getattr(importlib.import_module(mod, __name__), fn)


def detect_format(path) -> str:
    p = pathlib.Path(path)
    if not p.exists():
        raise LogError(f"{p}: no such file or directory")
    head = None
    if not p.is_dir():
        try:
            with open(p, "rb") as f:
                head = f.read(8192)
        except OSError as e:
            raise LogError(f"{p}: {e.strerror or e}") from None
        if not head:
            raise LogError(f"{p}: the file is empty")
    sniffers = [f.sniff for f in _FORMATS.values() if f.sniff] + [_CSV_SNIFF]
    for ref in sniffers:
        kind = _resolve(ref)(p, head)
        if kind:
            return kind
    if p.is_dir():
        raise LogError(f"{p}: a directory but not a rosbag2 (no metadata.yaml, .db3 or .mcap inside)")
    raise LogError(f"{p}: unknown log format (not a rosbag2, ULog, DataFlash log, or a CSV with "
                   f"time_s,voltage_v,current_a / Airdata / DJI / TXTlogToCSVtool / cycler columns); name it with "
                   f"--format, or map the columns with --columns time=...,voltage=...,current=...")


def read_log(path, fmt: str | None = None, topic: str | None = None, instance: int | None = None,
             columns=None, battery: str | None = None, align: bool = True) -> BatteryLog:
    """Read any supported log; raises :class:`LogError` (a ValueError) with one clear line.

    ``path`` may also be ``-`` (standard input), a pipe or a FIFO: such a stream is read
    once into a temporary file (:mod:`.source`), so detection loses nothing.
    ``align``: a current recorded a clear lag behind (or ahead of) the voltage is shifted onto
    the voltage's rows (:mod:`uav_prognosis.core.skew`), with a warning and
    ``info["current_lag_s"]``; ``convert`` reads with ``align=False`` (it copies the data).
    """
    from .source import display_name, local_path
    if fmt is not None and fmt not in FORMATS:
        raise LogError(f"--format {fmt!r}: allowed {', '.join(FORMATS)}")
    name = display_name(path)
    with local_path(path) as p:
        try:
            log = _read_local(p, fmt, topic, instance, columns, battery)
        except LogError as e:
            if str(p) != name:  # a stream's temporary copy: name what the user gave
                raise LogError(str(e).replace(str(p), name)) from None
            raise
        if str(p) != name:
            log.source = name
        if align:
            align_current(log)
        return log


def align_current(log: BatteryLog) -> int:
    """Shift the log's current onto its voltage's rows where it clearly lags (core/skew.py); the lag in rows."""
    from ..core.skew import align, estimate_lag
    lag, c, c0 = estimate_lag(log.t_s, log.voltage_v, log.current_a)
    if lag:
        dt = float(np.median(np.diff(log.t_s[:1000])))
        log.current_a = align(log.current_a, lag)
        log.info["current_lag_s"] = lag * dt
        log.warnings.append(f"the current is {abs(lag)} row(s) ({abs(lag) * dt:.2g} s) "
                            f"{'behind' if lag > 0 else 'ahead of'} the voltage (their changes correlate "
                            f"{c:+.2f} there, {c0:+.2f} at the same row): shifted onto the voltage's rows")
    return lag


def _read_local(p: pathlib.Path, fmt, topic, instance, columns, battery=None) -> BatteryLog:
    if fmt is None and columns:
        # a column mapping reads any CSV: the detected dialect if there is one, else plain
        try:
            fmt = detect_format(p)
        except LogError as e:
            if not p.is_file() or "unknown log format" not in str(e):
                raise
            fmt = "csv"
    if fmt is None:
        fmt = detect_format(p)
    if topic is not None and fmt != "rosbag2":
        raise LogError(f"--topic applies to rosbag2 input, not {fmt}")
    if instance is not None and fmt not in ("ulog", "dataflash"):
        raise LogError(f"--instance applies to ulog and dataflash input, not {fmt}")
    if columns and fmt not in CSV_FORMATS:
        raise LogError(f"--columns applies to CSV input ({', '.join(CSV_FORMATS)}), not {fmt}")
    if battery is not None and fmt in ("ulog", "dataflash"):
        if instance is not None:
            raise LogError("give --battery or --instance, not both")
        try:
            instance = int(battery)
        except ValueError:
            raise LogError(f"--battery {battery!r}: {fmt} battery instances are numbers") from None
    elif battery is not None and fmt != "rosbag2":
        raise LogError(f"--battery applies to rosbag2, ulog and dataflash input, not {fmt}")
    spec = _FORMATS[fmt]
    if p.is_dir() and fmt != "rosbag2":
        raise LogError(f"{p}: a directory, not a {fmt} file")
    given = {"topic": topic, "instance": instance, "battery": battery, "columns": columns}
    return spec.read(p, **{k: given[k] for k in spec.options})


__all__ = ["BatteryLog", "LogError", "LogFormat", "FORMATS", "CSV_FORMATS", "register_format", "detect_format",
           "read_log", "finalize"]
