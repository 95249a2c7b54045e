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

import pathlib

from .base import BatteryLog, LogError, finalize

FORMATS = ("rosbag2", "ulog", "dataflash", "airdata", "dji", "txtlog", "csv", "lab")
CSV_FORMATS = ("airdata", "dji", "txtlog", "csv", "lab")


def detect_format(path) -> str:
    from .csvlog import sniff_csv
    from .dataflash import DF_BINARY_MAGIC, is_text_dataflash
    from .rosbag import is_bag
    from .ulog import ULOG_MAGIC
    p = pathlib.Path(path)
    if not p.exists():
        raise LogError(f"{p}: no such file or directory")
    if is_bag(p):
        return "rosbag2"
    if p.is_dir():
        raise LogError(f"{p}: a directory but not a rosbag2 (no metadata.yaml, .db3 or .mcap inside)")
    try:
        with open(p, "rb") as f:
            head = f.read(8192)
    except OSError as e:
        raise LogError(f"{p}: {e.strerror or e}") from None
    if not head:
        raise LogError(f"{p}: the file is empty")
    if head.startswith(ULOG_MAGIC[:4]):
        return "ulog"
    if head.startswith(DF_BINARY_MAGIC):
        return "dataflash"
    if is_text_dataflash(head):
        return "dataflash"
    kind = sniff_csv(p)
    if kind == "nasa":
        raise LogError(f"{p}: this is the NASA PCoE multi-cycle CSV; use `uav-prognosis aging`")
    if kind:
        return kind
    raise LogError(f"{p}: unknown log format (not a rosbag2, ULog, DataFlash log, or a CSV with "
                   f"time_s,voltage_v,current_a / Airdata / DJI / TXTlogToCSVtool / cycler columns); name it with "
                   f"--format, or map the columns with --columns time=...,voltage=...,current=...")


def read_log(path, fmt: str | None = None, topic: str | None = None, instance: int | None = None,
             columns=None, battery: str | None = None) -> BatteryLog:
    """Read any supported log; raises :class:`LogError` (a ValueError) with one clear line.

    ``path`` may also be ``-`` (standard input), a pipe or a FIFO: such a stream is read
    once into a temporary file (:mod:`.source`), so detection loses nothing.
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
        return log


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
    if fmt == "rosbag2":
        from .rosbag import read_bag
        return read_bag(p, topic, battery)
    if fmt == "ulog":
        from .ulog import read_ulog
        return read_ulog(p, instance)
    if fmt == "dataflash":
        from .dataflash import read_dataflash
        return read_dataflash(p, instance)
    from . import csvlog
    if p.is_dir():
        raise LogError(f"{p}: a directory, not a {fmt} file")
    return csvlog.READERS[fmt](p, columns)


__all__ = ["BatteryLog", "LogError", "FORMATS", "CSV_FORMATS", "detect_format", "read_log", "finalize"]
