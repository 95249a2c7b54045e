"""ArduPilot DataFlash logs, binary ``.bin`` and text ``.log``, read with pymavlink.

Battery rows: ``BAT`` (ArduPilot >= 3.3; ``Volt`` V, ``Curr`` A, instance in
``Inst``/``Instance``, or ``BAT2`` for a second monitor in some versions) and the
older ``CURR`` (``Volt`` in cV and ``Curr`` in cA when logged as integers).
Current is discharge positive.  ``BATT_CAPACITY`` (mAh; ``BATTn_CAPACITY`` for
other instances) gives the capacity.

Time: rows with ``TimeUS``/``TimeMS`` use it.  Old ``CURR`` rows (ArduCopter 3.0
and earlier) carry **no timestamp**; their time is derived from the log's timed
messages: the ``GPS`` rows' ``Time`` (ms of the GPS week) or ``TimeMS``, linearly
interpolated by position in the log (byte offset), and extrapolated at the median
``CURR`` period before the first and after the last timed message.  A warning
says so, with how many rows were extrapolated.

pymavlink's own clock needs a GPS week, which such old logs do not have, so the
readers here run with a null clock and take time from the fields themselves.
"""
from __future__ import annotations

import pathlib

import numpy as np

from .base import BatteryLog, LogError, finalize

DF_BINARY_MAGIC = b"\xa3\x95"
_INT_CHARS = set("bBhHiIqQ")
WANTED = ["BAT", "BAT2", "CURR", "GPS", "GPS2", "PARM"]


class _NullClock:
    timestamp = 0.0

    def message_arrived(self, m):
        pass

    def rewind_event(self):
        pass

    def set_message_timestamp(self, m):
        m._timestamp = 0.0


def _readers():
    from pymavlink import DFReader

    class Text(DFReader.DFReader_text):
        def init_clock(self):
            self.clock = _NullClock()
            self._rewind(keep_messages=True)

    class Binary(DFReader.DFReader_binary):
        def init_clock(self):
            self.clock = _NullClock()
            self._rewind(keep_messages=True)

    return Text, Binary


def is_text_dataflash(head: bytes) -> bool:
    return b"FMT, " in head or b"FMT," in head[:4096] and b"PARM" in head


def _field_char(m, name: str) -> str | None:
    fmt = getattr(m, "fmt", None)
    if fmt is None or name not in fmt.columns:
        return None
    return fmt.format[fmt.columns.index(name)]


def _scale(m, name: str, centi: float) -> float:
    """Integer-logged Volt/Curr are centi-units (old CURR); floats and 'c' fields are already SI."""
    v = float(getattr(m, name))
    return v * centi if _field_char(m, name) in _INT_CHARS else v


def sniff(path, head: bytes | None) -> str | None:
    """Format detector (``logs.register_format``): binary magic or text ``FMT`` rows."""
    if head is not None and (head.startswith(DF_BINARY_MAGIC) or is_text_dataflash(head)):
        return "dataflash"
    return None


def read_dataflash(path, instance: int | None = None) -> BatteryLog:
    path = pathlib.Path(path)
    try:
        head = path.read_bytes()[:8192]
    except OSError as e:
        raise LogError(f"{path}: {e.strerror or e}") from None
    Text, Binary = _readers()
    try:
        r = Binary(str(path)) if head.startswith(DF_BINARY_MAGIC) else Text(str(path))
    except Exception as e:  # pymavlink raises many kinds on damaged files
        raise LogError(f"{path}: not a readable DataFlash log ({type(e).__name__}: {str(e)[:120]})") from None

    rows = {}  # (kind, inst) -> list of (pos, time or nan, V, I, CurrTot)
    timed: list[tuple[int, float]] = []  # (pos, t_s) from messages carrying time
    params = {}
    bad_rows = 0
    count = 0
    while True:
        try:
            # only the types needed: pymavlink's per-type index skips the rest (IMU, EKF, ...)
            m = r.recv_match(type=WANTED)
        except Exception:  # a damaged record: pymavlink cannot resync reliably
            bad_rows += 1
            break
        if m is None:
            break
        count += 1
        # position in the file (bytes): the clock of untimed rows is interpolated along it
        pos = getattr(r, "offset", count)
        typ = m.get_type()
        if typ == "PARM":
            params[str(getattr(m, "Name", ""))] = getattr(m, "Value", None)
            continue
        if typ in ("GPS", "GPS2") and not hasattr(m, "TimeUS"):
            tm = getattr(m, "TimeMS", None)
            if tm is None:
                tm = getattr(m, "Time", None)
            if tm and getattr(m, "Status", 3) >= 3 and tm > 0:
                timed.append((pos, float(tm) * 1e-3))
            continue
        if typ not in ("BAT", "BAT2", "CURR"):
            continue
        try:
            if typ == "CURR":
                volt, curr = _scale(m, "Volt", 0.01), _scale(m, "Curr", 0.01)
                inst = 0
            else:
                volt, curr = _scale(m, "Volt", 0.01), _scale(m, "Curr", 0.01)
                inst = int(getattr(m, "Inst", getattr(m, "Instance", 1 if typ == "BAT2" else 0)))
        except (AttributeError, TypeError, ValueError):
            bad_rows += 1
            continue
        tus = getattr(m, "TimeUS", None)
        tms = getattr(m, "TimeMS", None)
        t = float(tus) * 1e-6 if tus is not None else (float(tms) * 1e-3 if tms is not None else np.nan)
        kind = "BAT" if typ.startswith("BAT") else "CURR"
        tot = getattr(m, "CurrTot", None)
        tot = float(tot) if isinstance(tot, (int, float)) else np.nan
        # BAT.RemPct: the autopilot's remaining-capacity gauge [%]; BAT.Temp [degC] (0 = no sensor)
        rem = getattr(m, "RemPct", None)
        rem = float(rem) if isinstance(rem, (int, float)) else np.nan
        tmp = getattr(m, "Temp", None)
        tmp = float(tmp) if isinstance(tmp, (int, float)) and tmp != 0 else np.nan
        rows.setdefault((kind, inst), []).append((pos, t, volt, curr, tot, rem, tmp))
    if not rows:
        raise LogError(f"{path}: the DataFlash log has no BAT or CURR messages")
    kinds = {k for k, _ in rows}
    kind = "BAT" if "BAT" in kinds else "CURR"
    insts = sorted(j for k, j in rows if k == kind)
    warnings = []
    if bad_rows:
        warnings.append(f"{bad_rows} damaged record(s): the log is read up to the damage")
    if instance is None:
        inst = insts[0]
        if len(insts) > 1:
            warnings.append(f"{len(insts)} battery instances ({', '.join(map(str, insts))}); using {inst} "
                            f"(choose with --instance)")
    elif instance in insts:
        inst = instance
    else:
        raise LogError(f"{path}: no {kind} instance {instance} (the log has {insts})")
    a = np.array(rows[(kind, inst)], dtype=float)
    p, t, v, i, tot, rem, tmp = (a[:, k] for k in range(7))
    time_source = "TimeUS/TimeMS of the battery rows"
    if np.all(np.isnan(t)):
        t, note = derive_time(p, timed, path, i, tot)
        warnings.append(note)
        time_source = "derived from GPS Time"
    pre = "BATT_" if inst == 0 else f"BATT{inst + 1}_"
    cap = params.get(pre + "CAPACITY")
    info = {"message": kind, "instance": inst, "instances": insts, "time_source": time_source}
    # identity: BATTn_SERIAL_NUM (-1 = unset), the board's user-set BRD_SERIAL_NUM (0 = unset)
    serial, board = params.get(pre + "SERIAL_NUM"), params.get("BRD_SERIAL_NUM")
    if serial is not None and serial > 0:
        info["pack_id"] = f"ardupilot:{int(serial)}"
    if board is not None and board > 0:
        info["aircraft_id"] = f"ardupilot:{int(board)}"
    return finalize(t, v, i, fmt="dataflash", source=str(path), warnings=warnings,
                    gauge=rem / 100.0, gauge_source="BAT.RemPct", temperature_c=tmp,
                    capacity_ah=float(cap) / 1000.0 if cap and cap > 0 else None, info=info)


def derive_time(pos: np.ndarray, timed: list[tuple[int, float]], path, current_a=None,
                charge_mah=None) -> tuple[np.ndarray, str]:
    """Times of untimed rows at message positions ``pos`` from timed (position, t) anchors.

    Outside the timed span, the step between two rows is the charge drawn between
    them over their mean current (``CurrTot`` is integrated on board at the loop
    rate, so this recovers irregular logging) where the current is above 1 A, and
    the median period of the rows inside the span otherwise.
    """
    if len(timed) < 2:
        raise LogError(f"{path}: the CURR rows carry no timestamp and the log has fewer than 2 timed "
                       f"GPS messages to derive one from")
    tp = np.array(timed, dtype=float)
    # keep anchors whose time increases (GPS week rollover or glitches would fold time back)
    good = np.concatenate(([True], np.diff(tp[:, 1]) > 0))
    tp = tp[good]
    ap, at = tp[:, 0], tp[:, 1]
    t = np.interp(pos, ap, at)
    inside = (pos >= ap[0]) & (pos <= ap[-1])
    if np.count_nonzero(inside) >= 2:
        period = float(np.median(np.diff(t[inside])))
    else:
        period = float((at[-1] - at[0]) / max(len(at) - 1, 1))
    before = np.nonzero(pos < ap[0])[0]
    after = np.nonzero(pos > ap[-1])[0]
    step = np.full(len(pos), period)  # step[k]: time from row k-1 to row k
    n_cc = 0
    if current_a is not None and charge_mah is not None and len(pos) > 1:
        i_mean = 0.5 * (current_a[1:] + current_a[:-1])
        dq = np.diff(charge_mah)
        with np.errstate(invalid="ignore", divide="ignore"):
            dt_cc = dq * 3.6 / i_mean
        ok = (i_mean > 1.0) & np.isfinite(dt_cc) & (dt_cc > 0.1 * period) & (dt_cc < 10.0 * period)
        step[1:] = np.where(ok, dt_cc, period)
    before = np.nonzero(pos < ap[0])[0]
    after = np.nonzero(pos > ap[-1])[0]
    if before.size:
        for k in before[::-1]:
            t[k] = t[k + 1] - step[k + 1]
            n_cc += bool(step[k + 1] != period)
    if after.size:
        for k in after:
            t[k] = t[k - 1] + step[k]
            n_cc += bool(step[k] != period)
    note = (f"CURR rows carry no timestamp: time derived from GPS Time by position in the log "
            f"({len(pos)} rows; {before.size + after.size} outside the GPS-timed span extrapolated, "
            f"{n_cc} of them from CurrTot/Curr, the rest at the median CURR period {period:.2f} s)")
    return t, note
