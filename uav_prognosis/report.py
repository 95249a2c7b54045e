"""Writing a run's report: summary.json, timeseries.csv and figures, all or nothing.

Everything is written into a staging folder beside ``--out`` and moved into place in one
step only when complete (:mod:`uav_prognosis.atomic`), so a failed or interrupted run never
leaves a half-written report, and a reused ``--out`` holds only the new run's files.
simulate, replay and stack build one :class:`RunReport` (summary with :data:`SUMMARY_KEYS`,
timeseries columns, figure arguments) and call :func:`write_report`.
"""
from __future__ import annotations

import json
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from .atomic import staged_dir as staged_output  # noqa: F401  (the one staging of every report)


def _clean(o):
    """JSON-safe: numpy scalars to Python, non-finite floats to null."""
    if isinstance(o, dict):
        return {str(k): _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, np.ndarray):
        return _clean(o.tolist())
    if isinstance(o, (np.floating, float)):
        f = float(o)
        return f if math.isfinite(f) else None
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.bool_):
        return bool(o)
    return o


def dumps(summary: dict) -> str:
    return json.dumps(_clean(summary), indent=2, allow_nan=False)


class BlockColumn:
    """A timeseries column computed block by block: ``fn(*(a[k0:k1] for a in arrays))`` (e.g. the
    SoC's standard deviation from its variance), so a long log needs no whole-log temporary."""

    def __init__(self, fn, *arrays):
        self.fn, self.arrays = fn, arrays

    def __len__(self) -> int:
        return len(self.arrays[0])

    def __getitem__(self, sl: slice) -> np.ndarray:
        return np.asarray(self.fn(*(a[sl] for a in self.arrays)))


def write_timeseries(path: pathlib.Path, columns: dict) -> None:
    """CSV with a header line.  Times (``t_s`` and every ``*_s`` column) with full double precision
    (17 significant digits: the stamps read back exactly, no two rows share a t_s after 10,000 s),
    the other columns with 10 significant digits (beyond every sensor's resolution).  Columns are
    arrays or :class:`BlockColumn`; written in blocks (a log of millions of rows never needs its
    whole table as one matrix): the text of ``numpy.savetxt`` with these formats (``%.17g``,
    ``%.10g``), the 10-digit columns formatted by :func:`format_g10` (whole arrays at once)."""
    names = list(columns)
    cols = [c if isinstance(c, BlockColumn) else np.asarray(c) for c in (columns[k] for k in names)]
    n = len(cols[0]) if cols else 0
    if any(len(c) != n for c in cols):
        raise ValueError(f"timeseries columns of different lengths: {[len(c) for c in cols]}")
    full = [k == "t_s" or k.endswith("_s") for k in names]
    with open(path, "w") as f:
        f.write(",".join(names) + "\n")
    with open(path, "ab") as f:
        for k0 in range(0, n, _TIMESERIES_BLOCK):
            sl = slice(k0, k0 + _TIMESERIES_BLOCK)
            fields = []
            for c, fl in zip(cols, full):
                x = c[sl].astype(float)
                fields += [_format_py(x, "%.17g", _G17_WIDTH) if fl else format_g10(x), _COMMA[:len(x)]]
            fields[-1] = _NEWLINE[:len(fields[0])]
            m = np.concatenate(fields, axis=1)
            f.write(m[m != 0].tobytes())  # (the fields' padding is byte 0)


_TIMESERIES_BLOCK = 1 << 14
_COMMA = np.full((_TIMESERIES_BLOCK, 1), ord(","), dtype=np.uint8)
_NEWLINE = np.full((_TIMESERIES_BLOCK, 1), ord("\n"), dtype=np.uint8)
_G17_WIDTH = 24  # bytes per field: the longest %.17g text ("-1.2345678901234567e-100")
_G10_WIDTH = 17  # and %.10g's
#: 10**k as exact doubles
_POW10 = 10.0 ** np.arange(23)


def _format_py(x: np.ndarray, fmt: str, width: int) -> np.ndarray:
    """``fmt % v`` of every value as (n, width) bytes padded with byte 0."""
    return np.array([fmt % v for v in x.tolist()], dtype=f"S{width}").view(np.uint8).reshape(len(x), width)


def format_g10(x: np.ndarray) -> np.ndarray:
    """``"%.10g" % v`` of every value of ``x`` (float64) as (n, _G10_WIDTH) bytes padded with byte 0.

    The values whose text is fixed-point (decimal exponent -4..9, C's rule for %g) are formatted with
    array arithmetic: the 10 significant digits are the nearest integer to |x| * 10**(9 - exponent)
    (one correctly rounded multiplication or division by an exact power of ten: within 1e-6 of the
    exact product), trailing zeros dropped, the characters placed by the exponent's layout.  A value
    within 1e-4 of a rounding tie, non-finite, zero, or of another exponent goes through Python's own
    ``%`` (the text is the same either way: ``test/test_outputs_atomic.py`` compares them on ~750,000
    values, ties and edges included)."""
    n = len(x)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a = np.abs(x)
        ok = np.isfinite(a) & (a >= 1e-4) & (a < 1e10)
        a = np.where(ok, a, 1.0)
        e = np.floor(np.log10(a)).astype(np.int64)
        y = _scaled(a, e)
        off = np.flatnonzero((y < 1e9) | (y >= 1e10))  # log10 is off by one next to a power of ten
        if len(off):
            e[off] += np.where(y[off] < 1e9, -1, 1)
            y[off] = _scaled(a[off], e[off])
        fr = y - np.floor(y)
        ok &= (np.abs(fr - 0.5) > 1e-4) & (y >= 1e9) & (y < 1e10)
    mant = np.rint(y).astype(np.int64)
    up = mant >= 10_000_000_000  # rounded up to the next power of ten
    mant[up] = 1_000_000_000
    e += up
    ok &= (e >= -4) & (e <= 9)
    hi, lo = np.divmod(mant, 100_000)
    hi = np.where(ok, hi, 10_000)
    # the 10 digits, most significant first, without the trailing zeros (the integer part's stay)
    chars = np.concatenate((np.take(_DIGITS5, hi, axis=0), np.take(_DIGITS5, lo, axis=0)), axis=1)
    sig = 10 - np.where(lo != 0, np.take(_TRAILING0, lo), 5 + np.take(_TRAILING0, hi))
    chars *= np.take(_SHOWN, np.clip(np.maximum(sig, e + 1), 0, 10), axis=0)
    sign = np.where(x < 0, ord("-"), 0).astype(np.uint8)
    point = np.where(sig > e + 1, ord("."), 0).astype(np.uint8)
    # rows grouped by exponent (each group's layout is fixed), then put back in order
    groups = [np.flatnonzero(ok & (e == ex)) for ex in range(-4, 10)]
    bad = np.flatnonzero(~ok)
    if len(bad) == 0 and any(len(g) == n for g in groups):
        perm = None
        parts = [(ex, slice(None)) for ex, g in zip(range(-4, 10), groups) if len(g)]
    else:
        perm = np.concatenate(groups + [bad])
        parts = [(ex, g) for ex, g in zip(range(-4, 10), groups) if len(g)]
    blocks = []
    for ex, sel in parts:
        ch = chars[sel] if isinstance(sel, slice) else np.take(chars, sel, axis=0)
        o = np.zeros((len(ch), _G10_WIDTH), dtype=np.uint8)
        o[:, 0] = sign[sel]
        if ex >= 0:  # ddd.ddd
            o[:, 1:ex + 2] = ch[:, :ex + 1]
            o[:, ex + 2] = point[sel]
            o[:, ex + 3:12] = ch[:, ex + 1:]
        else:  # 0.00ddd
            z = -ex - 1
            o[:, 1:3 + z] = _ZERO_POINT[:2 + z]
            o[:, 3 + z:13 + z] = ch
        blocks.append(o)
    if perm is None:
        return blocks[0]
    if len(bad):
        blocks.append(_format_py(x[bad], "%.10g", _G10_WIDTH))
    inv = np.empty(n, dtype=np.intp)
    inv[perm] = np.arange(n)
    return np.take(np.concatenate(blocks), inv, axis=0)


_ZERO_POINT = np.frombuffer(b"0.000", dtype=np.uint8)
_SHOWN = (np.arange(10)[None, :] < np.arange(11)[:, None]).astype(np.uint8)  # digits shown: 0..10


def _digit_tables() -> tuple[np.ndarray, np.ndarray]:
    """The five ASCII digits of 0..99999 (and a row for 10**5: never shown) and their trailing zeros."""
    k = np.arange(100_001)
    d = (k[:, None] // 10 ** np.arange(4, -1, -1)[None, :]) % 10
    tz = np.zeros(len(k), dtype=np.int64)
    for j in range(1, 6):
        tz[k % 10 ** j == 0] = j
    return (d + ord("0")).astype(np.uint8), tz


_DIGITS5, _TRAILING0 = _digit_tables()


def _scaled(a: np.ndarray, e: np.ndarray) -> np.ndarray:
    """a * 10**(9 - e), by one multiplication or division by an exact power of ten."""
    k = np.clip(9 - e, -22, 22)
    return np.where(k >= 0, a * _POW10[np.abs(k)], a / _POW10[np.abs(k)])


#: the keys every run summary (simulate, replay, stack) has, with the same meaning
SUMMARY_KEYS = ("estimator", "samples", "duration_s", "soc_svt", "predictions", "events", "parameters")


@dataclass
class RunReport:
    """What one run writes: ``summary.json``, ``timeseries.csv``, the figures, extra files.

    ``figures``: the arguments of :func:`uav_prognosis.figures.write_all` (without the folder),
    or None for none; ``extras``: callables ``f(folder)`` writing further files (an HTML page,
    a results bag) into the staging folder.
    """
    summary: dict
    columns: dict
    figures: dict | None = None
    extras: list = field(default_factory=list)


def write_report(out, report: RunReport, figures: bool = True) -> dict:
    """Write ``report`` into ``out`` all or nothing (:func:`uav_prognosis.atomic.staged_dir`):
    a reused ``out`` holds only this run's files.  Returns the summary."""
    missing = [k for k in SUMMARY_KEYS if k not in report.summary]
    if missing:
        raise ValueError(f"run summary without {missing}")
    from .memory import trim
    with staged_output(out) as d:
        (d / "summary.json").write_text(dumps(report.summary) + "\n")
        write_timeseries(d / "timeseries.csv", report.columns)
        trim()  # between the phases of a big log: its freed blocks do not add up (memory.py)
        for f in report.extras:
            f(d)
            trim()
        if figures and report.figures is not None:
            from . import figures as F
            F.write_all(d, **report.figures)
    return report.summary
