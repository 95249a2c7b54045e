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
    whole table as one matrix), each row formatted by one ``%`` of the row format: the text of
    ``numpy.savetxt`` with these formats, at about four times its speed."""
    names = list(columns)
    cols = [c if isinstance(c, BlockColumn) else np.asarray(c) for c in (columns[k] for k in names)]
    n = len(cols[0]) if cols else 0
    if any(len(c) != n for c in cols):
        raise ValueError(f"timeseries columns of different lengths: {[len(c) for c in cols]}")
    row = ",".join("%.17g" if (k == "t_s" or k.endswith("_s")) else "%.10g" for k in names) + "\n"
    with open(path, "w") as f:
        f.write(",".join(names) + "\n")
        for k0 in range(0, n, _TIMESERIES_BLOCK):
            sl = slice(k0, k0 + _TIMESERIES_BLOCK)
            f.write("".join(map(row.__mod__, zip(*[c[sl].astype(float).tolist() for c in cols]))))


_TIMESERIES_BLOCK = 1 << 14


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
