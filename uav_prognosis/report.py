"""Writing a run's report: summary.json, timeseries.csv and figures, all or nothing.

Everything is written into a staging folder beside ``--out`` and moved into place
only when complete, so a failed run never leaves a half-written report.
"""
from __future__ import annotations

import contextlib
import json
import math
import os
import pathlib
import shutil
import tempfile

import numpy as np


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


def write_timeseries(path: pathlib.Path, columns: dict[str, np.ndarray]) -> None:
    names = list(columns)
    data = np.column_stack([np.asarray(columns[k], dtype=float) for k in names])
    np.savetxt(path, data, delimiter=",", header=",".join(names), comments="", fmt="%.6g")


@contextlib.contextmanager
def staged_output(out: str | os.PathLike | None):
    """Yield a staging folder; on success its files replace those in ``out``."""
    if out is None:
        with tempfile.TemporaryDirectory(prefix="uav-prognosis-") as d:
            yield pathlib.Path(d)
        return
    out = pathlib.Path(out)
    if out.exists() and not out.is_dir():
        raise OSError(f"--out {out}: exists and is not a directory")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = pathlib.Path(tempfile.mkdtemp(prefix=f".{out.name}.staging-", dir=out.parent))
    try:
        yield stage
        out.mkdir(exist_ok=True)
        for f in stage.iterdir():
            os.replace(f, out / f.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
