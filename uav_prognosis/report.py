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
    ``%.10g``), formatted by :func:`format_g` (whole arrays at once)."""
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
                fields += [format_g(x, 17 if fl else 10), _COMMA[:len(x)]]
            fields[-1] = _NEWLINE[:len(fields[0])]
            m = np.concatenate(fields, axis=1)
            f.write(m.tobytes().translate(None, b"\0"))  # (the fields' padding is byte 0)


_TIMESERIES_BLOCK = 1 << 14
_COMMA = np.full((_TIMESERIES_BLOCK, 1), ord(","), dtype=np.uint8)
_NEWLINE = np.full((_TIMESERIES_BLOCK, 1), ord("\n"), dtype=np.uint8)
#: 10**k as exact doubles
_POW10 = 10.0 ** np.arange(23)


def _format_py(x: np.ndarray, fmt: str, width: int) -> np.ndarray:
    """``fmt % v`` of every value as (n, width) bytes padded with byte 0."""
    return np.array([fmt % v for v in x.tolist()], dtype=f"S{width}").view(np.uint8).reshape(len(x), width)


def format_g(x: np.ndarray, p: int) -> np.ndarray:
    """``"%.<p>g" % v`` of every value of ``x`` (float64; p = 10 or 17) as (n, p + 7) bytes padded
    with byte 0 (the longest fixed-point text: sign, "0.000" and p digits).

    The values whose text is fixed-point (decimal exponent e in -4..p-1, C's rule for %g) are
    formatted with array arithmetic: the p significant digits are |x| * 10**(p-1-e) rounded to the
    nearest integer, the product taken exactly (Dekker's two-product: a double and its rounding
    error), trailing zeros dropped, the characters placed by the exponent's layout.  A rounding
    tie (within 1e-9 of one), a value that is non-finite, below 1e-4 or of exponent notation goes through
    Python's own ``%`` (the text is the same either way: ``test/test_outputs_atomic.py`` compares
    them on ~750,000 values, ties and edges included)."""
    n, width = len(x), p + 7
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        a = np.abs(x)
        ok = np.isfinite(a) & (a >= 1e-4) & (a < 10.0 ** p)
        a = np.where(ok, a, 1.0)
        e = np.floor(np.log10(a)).astype(np.int64)
        hi_p = a * _POW10[np.clip(p - 1 - e, 0, 22)]
        off = np.flatnonzero((hi_p < 10.0 ** (p - 1)) | (hi_p >= 10.0 ** p))  # log10 off by one near 10**k
        e[off] += np.where(hi_p[off] < 10.0 ** (p - 1), -1, 1)
        prod, err = _two_product(a, e, p)
        r = np.rint(prod)
        d = (prod - r) + err  # the exact product is r + d (up to 1e-16 of d)
        fd = np.abs(d) - np.floor(np.abs(d))
        ok &= np.abs(fd - 0.5) > 1e-9  # (an exact tie needs C's round-half-even of the exact value)
        mant = np.where(ok, r, 0.0).astype(np.int64) + np.rint(np.where(ok, d, 0.0)).astype(np.int64)
    up = mant >= 10 ** p  # rounded up to the next power of ten
    mant[up] = 10 ** (p - 1)
    e += up
    ok &= (e >= -4) & (e <= p - 1) & (mant >= 10 ** (p - 1)) & (mant < 10 ** p)
    mant = np.where(ok, mant, 10 ** (p - 1))
    # the p digits, most significant first: groups of five from the right, each from a table
    groups, q = [], mant
    for _ in range(-(-p // 5)):
        q, r5 = np.divmod(q, 100_000)
        groups.append(r5)
    chars = np.concatenate([np.take(_DIGITS5, g, axis=0) for g in groups[::-1]], axis=1)[:, 5 * len(groups) - p:]
    sig = p - _trailing_zeros(groups)
    chars *= np.take(_shown(p), np.clip(np.maximum(sig, e + 1), 0, p), axis=0)  # (the integer part's zeros stay)
    sign = np.where(np.signbit(x), ord("-"), 0).astype(np.uint8)
    point = np.where(sig > e + 1, ord("."), 0).astype(np.uint8)
    # rows grouped by exponent (each group's layout is fixed; zeros are one more), then put back in order
    zero = x == 0.0
    key = np.where(ok, e + 4, np.where(zero, p + 4, p + 5))
    present = np.flatnonzero(np.bincount(key, minlength=p + 6)[:p + 5]).tolist()
    if len(present) == 1 and not np.any(key == p + 5):
        perm, parts = None, [(present[0] - 4, slice(None))]
    else:
        parts = [(k - 4, np.flatnonzero(key == k)) for k in present]
        bad = np.flatnonzero(key == p + 5)
        perm = np.concatenate([g for _, g in parts] + [bad])
    blocks = []
    for ex, sel in parts:
        o = np.zeros((len(sign[sel]), width), dtype=np.uint8)
        o[:, 0] = sign[sel]
        if ex == p:  # zero: "0" or "-0"
            o[:, 1] = ord("0")
            blocks.append(o)
            continue
        ch = chars[sel] if isinstance(sel, slice) else np.take(chars, sel, axis=0)
        if ex >= 0:  # ddd.ddd
            o[:, 1:ex + 2] = ch[:, :ex + 1]
            o[:, ex + 2] = point[sel]
            o[:, ex + 3:p + 2] = ch[:, ex + 1:]
        else:  # 0.00ddd
            z = -ex - 1
            o[:, 1:3 + z] = _ZERO_POINT[:2 + z]
            o[:, 3 + z:3 + z + p] = ch
        blocks.append(o)
    if perm is None:
        return blocks[0]
    if len(bad):
        blocks.append(_format_py(x[bad], f"%.{p}g", width))  # (non-finite, tiny, exponent notation, ties)
    inv = np.empty(n, dtype=np.intp)
    inv[perm] = np.arange(n)
    return np.take(np.concatenate(blocks), inv, axis=0)


def _two_product(a: np.ndarray, e: np.ndarray, p: int) -> tuple[np.ndarray, np.ndarray]:
    """a * 10**(p-1-e) as a double and its exact rounding error (Dekker; 10**k exact for k <= 22)."""
    b = _POW10[np.clip(p - 1 - e, 0, 22)]
    prod = a * b
    ca, cb = _SPLIT * a, _SPLIT * b
    ah, bh = ca - (ca - a), cb - (cb - b)
    al, bl = a - ah, b - bh
    return prod, ((ah * bh - prod) + ah * bl + al * bh) + al * bl


def _trailing_zeros(groups) -> np.ndarray:
    """Trailing decimal zeros of the number whose five-digit groups are ``groups`` (least significant first)."""
    tz = np.zeros(len(groups[0]), dtype=np.int64)
    done = np.zeros(len(groups[0]), dtype=bool)
    for k, g in enumerate(groups):
        nz = (g != 0) & ~done
        tz[nz] = 5 * k + np.take(_TRAILING0, g[nz])
        done |= nz
    return tz


def _shown(p: int) -> np.ndarray:
    """Row s: 1 for the first s of p digits, 0 for the rest."""
    return (np.arange(p)[None, :] < np.arange(p + 1)[:, None]).astype(np.uint8)


_SPLIT = 134217729.0  # 2**27 + 1 (Veltkamp's split of a double into two 26-bit halves)
_ZERO_POINT = np.frombuffer(b"0.000", dtype=np.uint8)


def _digit_tables() -> tuple[np.ndarray, np.ndarray]:
    """The five ASCII digits of 0..99999 and their trailing zeros."""
    k = np.arange(100_000)
    d = (k[:, None] // 10 ** np.arange(4, -1, -1)[None, :]) % 10
    tz = np.zeros(len(k), dtype=np.int64)
    for j in range(1, 6):
        tz[k % 10 ** j == 0] = j
    return (d + ord("0")).astype(np.uint8), tz


_DIGITS5, _TRAILING0 = _digit_tables()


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


#: points per curve of the figures: ``figures.py`` draws every step-th sample, step = n // FIGURE_POINTS
FIGURE_POINTS = 4000
#: the per-sample arrays among :func:`uav_prognosis.figures.write_all`'s arguments
_FIGURE_ARRAYS = ("t_s", "current_a", "voltage_v", "voltage_est_v", "soc_for_fig8", "soc_est_primary", "pos_m")


def thin_figures(fig: dict) -> dict:
    """``write_all``'s arguments with every per-sample array replaced by a copy of the samples the
    figures draw (every step-th, step = n // FIGURE_POINTS, as ``figures._dec`` takes them; thinned
    again there it is step 1) and ``t_max_s`` the last time: the same figures, from a few thousand
    points, so a log of millions of rows need not be held while they are drawn."""
    def thin(a):
        if a is None:
            return None
        a = np.asarray(a)
        return a[::max(1, len(a) // FIGURE_POINTS)].copy()
    out = dict(fig)
    if "t_s" in fig and len(fig["t_s"]):
        out["t_max_s"] = float(np.nanmax(fig["t_s"]))
    for k in _FIGURE_ARRAYS:
        if k in fig:
            out[k] = thin(fig[k])
    out["soc_curves"] = {k: thin(v) for k, v in fig["soc_curves"].items()}
    return out


def write_report(out, report: RunReport, figures: bool = True) -> dict:
    """Write ``report`` into ``out`` all or nothing (:func:`uav_prognosis.atomic.staged_dir`):
    a reused ``out`` holds only this run's files.  Returns the summary.

    The report's per-sample data (``columns``, ``extras``, the figures' arrays) is released once
    ``timeseries.csv`` and the extras are written: the figures are drawn from their thinned copies
    (:func:`thin_figures`), so a caller that holds nothing else of a big log frees it before
    matplotlib is loaded."""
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
        f = None  # (the last extra's closure holds the log)
        fig = thin_figures(report.figures) if (figures and report.figures is not None) else None
        report.columns, report.extras, report.figures = {}, [], None  # (the log's arrays, if no one else holds them)
        trim()
        if fig is not None:
            from . import figures as F
            F.write_all(d, **fig)
    return report.summary
