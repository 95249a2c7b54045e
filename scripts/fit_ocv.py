#!/usr/bin/env python3
"""Fit the OCV polynomial of eq. (3) to the real Enertech 0.1C discharge curve.

Usage:  python scripts/fit_ocv.py [--data ../shared/data/enertech/0.1C_discharge_U.txt]
                                  [--order 6] [--write]

The 0.1C constant-current curve of the Enertech LCO/graphite pouch cell
(Ai et al. (2020), via PyBaMM, BSD-3) is used as a pseudo open-circuit voltage:
SoC = 1 - t / t_end, with t_end the first sample at or below 3.0 V (the paper's
end of discharge per cell).  The model is, per cell,

    OCV(s) = sum_i lambda_i s^i + lambda_ln * s * ln(s)              (eq. 3)

The paper writes the log term with coefficient 1; a free coefficient lambda_ln
(1.0 reproduces the paper's form exactly) brings the fit error from ~21 mV to
~4 mV RMSE at order 6, so it is fitted.  ``--write`` rewrites
``uav_prognosis/core/ocv_default.json``, which holds the package defaults.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "enertech" / "0.1C_discharge_U.txt"
OUT = ROOT / "uav_prognosis" / "core" / "ocv_default.json"


def fit(path: pathlib.Path, order: int, v_eod: float = 3.0) -> dict:
    d = np.loadtxt(path)
    t, v = d[:, 0], d[:, 1]
    below = np.nonzero(v <= v_eod)[0]
    if below.size == 0:
        raise SystemExit(f"error: {path} never reaches {v_eod} V")
    iend = int(below[0])
    t, v = t[: iend + 1], v[: iend + 1]
    soc = 1.0 - (t - t[0]) / (t[-1] - t[0])
    s = np.clip(soc, 1e-9, 1.0)
    H = np.column_stack([np.vander(soc, order + 1, increasing=True), s * np.log(s)])
    coef, *_ = np.linalg.lstsq(H, v, rcond=None)
    res = H @ coef - v
    # monotonicity on a fine grid: the OCV must be invertible for the SVT mapping
    g = np.linspace(1e-4, 1.0, 20001)
    Hg = np.column_stack([np.vander(g, order + 1, increasing=True), g * np.log(g)])
    monotone = bool(np.all(np.diff(Hg @ coef) > 0))
    return {
        "source": "Enertech LCO/graphite pouch cell, 0.1C discharge, Ai et al. (2020), via PyBaMM (BSD-3)",
        "order": order,
        "lambdas": [float(c) for c in coef[:-1]],
        "lambda_ln": float(coef[-1]),
        "v_eod_per_cell": v_eod,
        "rmse_v": float(np.sqrt(np.mean(res**2))),
        "max_abs_error_v": float(np.max(np.abs(res))),
        "samples": int(len(v)),
        "discharge_capacity_ah": float(0.1 * 2.28 * (t[-1] - t[0]) / 3600.0),  # 0.1C of 2.28 Ah
        "monotone": monotone,
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", type=pathlib.Path, default=DEFAULT_DATA)
    ap.add_argument("--order", type=int, default=6)
    ap.add_argument("--write", action="store_true", help=f"write {OUT.relative_to(ROOT)}")
    a = ap.parse_args(argv)
    if not a.data.exists():
        print(f"error: data file not found: {a.data}", file=sys.stderr)
        return 2
    r = fit(a.data, a.order)
    print(f"order {r['order']}: RMSE {1e3 * r['rmse_v']:.2f} mV, max |error| "
          f"{1e3 * r['max_abs_error_v']:.2f} mV over {r['samples']} samples, monotone={r['monotone']}")
    print("lambdas:", ", ".join(f"{c:.6g}" for c in r["lambdas"]), f"; lambda_ln: {r['lambda_ln']:.6g}")
    if a.write:
        OUT.write_text(json.dumps(r, indent=2) + "\n")
        print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
