"""The normalized result of every log reader, and the checks all of them share.

Every reader returns a :class:`BatteryLog`: float arrays ``t_s`` (seconds since the
first kept sample, strictly increasing), ``voltage_v`` (pack voltage) and
``current_a`` (**discharge positive**, the core's convention, whatever the file
uses), plus what the log says about the pack (cells, capacity, chemistry) and the
warnings raised while reading it.  Where the log has them, ``gauge_soc`` (the
log's own battery gauge as a fraction 0..1: Airdata ``battery_percent``, DJI
``percent`` / ``relativeCapacity``, PX4 ``remaining``, ArduPilot ``RemPct``,
BatteryState ``percentage``; NaN where unknown) is carried as a *reference* drawn
beside the estimate, never fed to it, and ``temperature_c`` (battery temperature
[°C], NaN where unknown) is what the estimator's temperature-dependent resistance uses.  Rows that cannot be used (non-finite values,
time not increasing, a sensor reporting "unknown") are dropped and *counted*;
a log with nothing usable left raises :class:`LogError` with one clear sentence.
"""
from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from ..core.robust import clean_times


class LogError(ValueError):
    """The input cannot be read as a battery log; the message says why (one line)."""


#: human-readable reasons for the drop counters
DROP_REASONS = {
    "bad_time": "non-finite time",
    "time_backwards": "time going backwards or repeated",
    "bad_stamp": "a lone time far ahead of its neighbours",
    "bad_voltage": "non-finite or non-positive voltage",
    "bad_current": "non-finite or unknown current",
    "disconnected": "battery reported not connected",
}


@dataclass
class BatteryLog:
    t_s: np.ndarray
    voltage_v: np.ndarray
    current_a: np.ndarray  # discharge positive
    format: str
    source: str
    t0_s: float = 0.0  # the log's own clock at the first kept sample (stamps = t0_s + t_s)
    t0_is_epoch: bool = False  # True when t0_s is UNIX time (bag stamps, GPS-derived time)
    cells: int | None = None
    capacity_ah: float | None = None  # C_0 the log states (design capacity)
    soh: float | None = None  # full-charge / design capacity, if the log states both
    chemistry: str | None = None  # "lipo", "lihv", "liion" if the log says
    cell_voltage_v: np.ndarray | None = None  # (n, cells), if the log has per-cell voltages
    gauge_soc: np.ndarray | None = None  # the log's own battery gauge, fraction 0..1 (NaN unknown)
    gauge_source: str | None = None  # the field it came from
    temperature_c: np.ndarray | None = None  # battery temperature [degC] (NaN unknown)
    #: the autopilot's own remaining flight time estimate [s] (PX4 time_remaining_s; NaN unknown)
    remaining_time_s: np.ndarray | None = None
    warnings: list[str] = field(default_factory=list)
    dropped: Counter = field(default_factory=Counter)
    info: dict = field(default_factory=dict)  # format-specific details (topic, instance, ...)

    def __len__(self) -> int:
        return len(self.t_s)

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1]) if len(self.t_s) else 0.0

    @property
    def stamps_s(self) -> np.ndarray:
        """Sample times on the log's own clock (what a bag's header stamps hold)."""
        return self.t0_s + self.t_s

    def metadata(self) -> dict:
        return {"format": self.format, "source": self.source, "samples": len(self),
                "duration_s": self.duration_s, "t0_s": self.t0_s, "cells": self.cells,
                "capacity_ah": self.capacity_ah, "soh": self.soh, "chemistry": self.chemistry,
                "dropped": dict(self.dropped), "warnings": list(self.warnings),
                "gauge": self.gauge_source, "temperature": self.temperature_c is not None, **self.info}


def finalize(t, v, i, *, fmt: str, source: str, sign: float = 1.0, valid=None,
             drop_reason: str = "bad_current", warnings=None, cell_voltage=None, gauge=None,
             gauge_source: str | None = None, temperature_c=None, owned: bool = False,
             remaining_time_s=None, **meta) -> BatteryLog:
    """Clean raw arrays into a :class:`BatteryLog`.

    ``sign`` converts the file's current to discharge positive (-1 for files that
    report discharge negative).  ``valid`` (optional bool array) marks rows the
    format itself flags as unusable, counted under ``drop_reason``.  Rows are kept in
    file order; a row whose time is not after the last kept one is dropped (time
    going backwards), never reordered: sorting would silently splice two recordings.
    ``gauge`` (fraction 0..1) and ``temperature_c`` are optional per-row arrays; values
    outside [0, 1] (resp. [-60, 150] degC) are unknown markers and become NaN; an
    array with no known value at all is left out.
    ``owned``: the arrays are the reader's own scratch and may be modified in place (saves
    a copy of each on logs of millions of rows).
    """
    # contiguous float64 copies only where needed (a reader's fresh column is used as is)
    t_in = t
    t = np.ascontiguousarray(t, dtype=float).ravel()
    v = np.ascontiguousarray(v, dtype=float).ravel()
    i = np.ascontiguousarray(i, dtype=float).ravel()
    if sign != 1.0:
        i = i * sign
    if not (len(t) == len(v) == len(i)):
        raise LogError(f"{source}: time, voltage and current have different lengths "
                       f"({len(t)}, {len(v)}, {len(i)})")
    n_in = len(t)
    if n_in == 0:
        raise LogError(f"{source}: no battery samples in the {fmt} log")
    dropped: Counter = Counter()
    keep = np.ones(n_in, dtype=bool)

    def drop(mask, reason):
        m = mask & keep
        c = int(np.count_nonzero(m))
        if c:
            dropped[reason] += c
            keep[m] = False

    if valid is not None:
        drop(~np.asarray(valid, dtype=bool), drop_reason)
    drop(~np.isfinite(t), "bad_time")
    drop(~np.isfinite(v) | (v <= 0.0), "bad_voltage")
    if not np.any(np.isfinite(i) & keep):
        if not np.any(keep):
            why = ", ".join(f"{c} {DROP_REASONS.get(k, k)}" for k, c in dropped.items())
            raise LogError(f"{source}: no usable battery samples ({why})")
        raise LogError(f"{source}: the current has no finite values in {n_in} rows; "
                       f"the estimator needs the battery current")
    drop(~np.isfinite(i), "bad_current")
    # a lone stamp far ahead: dropped; a forward jump the next rows follow (a clock-source switch):
    # the time base re-anchored, the gap not integrated (core/robust.py; None: no forward jump)
    fixed = clean_times(t, keep)
    if fixed is not None:
        t, keep, tdrop, tnotes = fixed
        dropped.update(tdrop)
        warnings = list(warnings or []) + tnotes
    # time going backwards: keep only rows after the running maximum of the kept times before
    # them (one scratch array, no concatenation: this runs on logs of tens of millions of rows)
    repeats = 0  # of the rows dropped as not after the last kept one, those equal to it
    if not (keep.all() and np.all(t[1:] > t[:-1])):  # (every row kept and increasing: nothing to do)
        run_max = np.where(keep, t, -np.inf)
        np.maximum.accumulate(run_max, out=run_max)
        back = np.zeros(n_in, dtype=bool)
        np.less_equal(t[1:], run_max[:-1], out=back[1:])
        back &= keep
        if np.count_nonzero(back) > 0.5 * n_in:  # (the error below: which it is)
            repeats = int(np.count_nonzero(back[1:] & (t[1:] == run_max[:-1])))
        del run_max
        drop(back, "time_backwards")
        del back
    n_keep = int(np.count_nonzero(keep))
    if n_keep == 0:
        why = ", ".join(f"{c} {DROP_REASONS.get(k, k)}" for k, c in dropped.items())
        raise LogError(f"{source}: no usable battery samples ({why})")
    if dropped.get("time_backwards", 0) > 0.5 * n_in:
        raise LogError(_time_order_error(source, t, dropped["time_backwards"], repeats, n_in))
    if n_keep < 2:
        raise LogError(f"{source}: only {n_keep} usable battery sample; need at least 2")
    warns = list(warnings or [])
    if dropped:
        why = ", ".join(f"{c} {DROP_REASONS.get(k, k)}" for k, c in sorted(dropped.items()))
        warns.append(f"dropped {sum(dropped.values())} of {n_in} rows: {why}")
    own_t = owned or (t is not t_in and t.base is None)  # not the caller's: shift in place
    if n_keep < n_in:
        t, v, i = t[keep], v[keep], i[keep]
        own_t = True
    frac_neg = float(np.mean(i < -0.05 * max(1.0, float(np.max(np.abs(i))))))
    if frac_neg > 0.5:
        warns.append(f"the current is negative (charging) in {100 * frac_neg:.0f}% of the samples; "
                     f"the {fmt} format is read as discharge {'positive' if sign > 0 else 'negative'}: "
                     f"check the sign convention of this file")
    cv = None
    if cell_voltage is not None:
        cv = np.asarray(cell_voltage, dtype=float)
        if n_keep < n_in:
            cv = cv[keep]
    g = _optional(gauge, keep, 0.0, 1.0, owned)
    tc = _optional(temperature_c, keep, -60.0, 150.0, owned)
    rt = _optional(remaining_time_s, keep, 1e-3, 1e6, owned)
    t0 = float(t[0])
    t = np.subtract(t, t0, out=t) if own_t else t - t0
    return BatteryLog(t, v, i, fmt, source, t0_s=t0, warnings=warns, dropped=dropped,
                      cell_voltage_v=cv, gauge_soc=g, gauge_source=gauge_source if g is not None else None,
                      temperature_c=tc, remaining_time_s=rt, **meta)


def _time_order_error(source: str, t, n_back: int, n_repeat: int, n_in: int) -> str:
    """Why most rows' time is not after the last one: repeated by floating-point precision (times too
    large for their steps: ns epoch stamps as float, an epoch offset), repeated (a held time column), or
    going backwards (several recordings in one file)."""
    if n_repeat <= 0.5 * n_back:
        return f"{source}: time goes backwards in {n_back} of {n_in} rows; is this several recordings in one file?"
    fin = t[np.isfinite(t)]
    big = float(np.max(np.abs(fin)))
    ulp = float(np.spacing(big))
    steps = np.diff(fin)
    steps = steps[steps > 0]
    if (steps.size and float(steps.min()) <= 4.0 * ulp) or (not steps.size and ulp >= 1.0):
        return (f"{source}: time repeats in {n_repeat} of {n_in} rows because of floating-point precision, not "
                f"the clock: at {big:.6g} a float64 resolves only {ulp:.6g} of the time column's unit, coarser "
                f"than the steps between samples. A wrong time unit or offset (epoch nanoseconds as float?): "
                f"write the times relative to the first sample")
    return (f"{source}: time repeats in {n_repeat} of {n_in} rows (a time column held between updates, or "
            f"rounded to {float(steps.min()) if steps.size else 0.0:.6g}?): not a time base to estimate on")


def _optional(x, keep, lo: float, hi: float, owned: bool = False) -> np.ndarray | None:
    """A per-row optional signal on the kept rows, out-of-range values as NaN; None if all unknown.

    ``owned`` (the reader's own array): marked in place where every row is kept, so a column of a
    big log costs no copy (10M rows: 80 MB each, and the column stays in the reader's block anyway)."""
    if x is None:
        return None
    a0 = np.asarray(x, dtype=float)
    a = a0.ravel()
    if len(a) != len(keep):
        raise LogError(f"an optional column has {len(a)} rows, the log {len(keep)}")
    if not keep.all():
        a = a[keep]  # (a copy)
    elif not (owned and a0 is x):  # (ravel: a view of the reader's own array, written in place)
        a = a.copy()
    with np.errstate(invalid="ignore"):
        bad = a < lo
        bad |= a > hi
    bad |= ~np.isfinite(a)
    a[bad] = np.nan
    return a if np.isfinite(a).any() else None
