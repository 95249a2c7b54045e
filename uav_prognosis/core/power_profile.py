"""Mission power profiles: the planned electrical power at the pack terminals against time.

File format (CSV, ``#`` comments and a header line allowed)::

    t_s,power_w
    0,353.6
    1,360.2
    ...

``t_s`` is seconds since the first sample of the flight (the same clock as the predictions),
strictly increasing; ``power_w`` the electrical power at the pack terminals [W], >= 0.  Between
rows the power is interpolated linearly; past the last row the last value is held.
``uav-prognosis evaluate`` writes such files from a noiseless run of the planned mission
(:func:`write_power_profile`).
"""
from __future__ import annotations

import csv
import pathlib

import numpy as np

from .params import ParameterError


class PowerProfile:
    """Planned electrical power vs time; linear between rows, last value held after them."""

    def __init__(self, t_s, power_w, source: str = "profile"):
        t = np.asarray(t_s, dtype=float)
        p = np.asarray(power_w, dtype=float)
        if t.ndim != 1 or t.shape != p.shape or t.size < 1:
            raise ParameterError(f"{source}: expected columns t_s and power_w of equal length >= 1")
        if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
            raise ParameterError(f"{source}: t_s and power_w must be finite numbers")
        if np.any(np.diff(t) <= 0):
            raise ParameterError(f"{source}: t_s must be strictly increasing")
        if np.any(p < 0):
            raise ParameterError(f"{source}: power_w must be >= 0 W")
        self.t = t
        self.p = p
        self.source = source
        # cumulative energy at the rows (trapezoid is exact for linear interpolation)
        self.e = np.concatenate([[0.0], np.cumsum(0.5 * (p[1:] + p[:-1]) * np.diff(t))])

    @classmethod
    def from_csv(cls, path) -> "PowerProfile":
        path = pathlib.Path(path)
        try:
            text = path.read_text()
        except OSError as e:
            raise ParameterError(f"power profile {path}: {e.strerror or e}") from None
        rows = [r for r in csv.reader(line for line in text.splitlines()
                                      if line.strip() and not line.lstrip().startswith("#"))]
        if rows and rows[0] and not _is_number(rows[0][0]):
            header = [h.strip() for h in rows[0]]
            if header[:2] != ["t_s", "power_w"]:
                raise ParameterError(f"power profile {path}: header must be 't_s,power_w', got {','.join(header)!r}")
            rows = rows[1:]
        try:
            data = np.array([[float(r[0]), float(r[1])] for r in rows], dtype=float)
        except (ValueError, IndexError):
            raise ParameterError(f"power profile {path}: every row must be 't_s,power_w' numbers") from None
        if data.size == 0:
            raise ParameterError(f"power profile {path}: no rows")
        return cls(data[:, 0], data[:, 1], f"power profile {path}")

    def energy(self, t) -> np.ndarray:
        """Energy [J] drawn from the start of the profile to t (t past the end: last power held)."""
        t = np.asarray(t, dtype=float)
        e = np.interp(t, self.t, self.e)
        return e + np.maximum(t - self.t[-1], 0.0) * self.p[-1] - np.maximum(self.t[0] - t, 0.0) * self.p[0]

    def mean_power(self, t0: float, t1: float) -> float:
        return float((self.energy(t1) - self.energy(t0)) / (t1 - t0)) if t1 > t0 else float(np.interp(t0, self.t, self.p))


def _is_number(s: str) -> bool:
    try:
        float(s)
        return True
    except ValueError:
        return False


def write_power_profile(path, t_s, power_w, step_s: float = 1.0) -> None:
    """Write a profile file (means over ``step_s`` bins of a power series)."""
    t = np.asarray(t_s, dtype=float)
    p = np.asarray(power_w, dtype=float)
    k = np.floor((t - t[0]) / step_s).astype(int)
    n = int(k[-1]) + 1
    sums = np.bincount(k, weights=p, minlength=n)
    cnt = np.bincount(k, minlength=n)
    ok = cnt > 0
    tb = (np.arange(n) * step_s + t[0] + 0.5 * step_s)[ok]
    pb = sums[ok] / cnt[ok]
    lines = ["# planned electrical power at the pack terminals (uav_prognosis power profile)", "t_s,power_w"]
    lines += [f"{a:.3f},{b:.3f}" for a, b in zip(tb, pb)]
    pathlib.Path(path).write_text("\n".join(lines) + "\n")
