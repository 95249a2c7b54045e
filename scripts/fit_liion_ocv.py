#!/usr/bin/env python3
"""Fit the ``liion`` OCV preset (eq. 3) to the first discharge of the NASA PCoE cell B0005.

Usage:  python scripts/fit_liion_ocv.py [--data ../shared/data/nasa_pcoe/B0005_discharge_all_cycles.csv]
                                        [--order 6] [--write]

Cycle 1 of B0005 ("NASA PCoE Battery Data Set, B. Saha and K. Goebel (2007)") is a
2 A (about 1C) constant-current discharge of a 2 Ah 18650 Li-ion cell from 4.2 V to
the 2.7 V cut-off.  At 1C the terminal voltage is not an OCV, so a pseudo-OCV is
formed as V + R0 I, with R0 the voltage step when the load comes on divided by the
current (the resting row before the load vs the first loaded row).  SoC = 1 at the
start and 0 where the loaded voltage reaches 2.7 V, counted in charge drawn.  The
polynomial of eq. (3) with a free lambda_ln is least-squares fitted to it, as
``scripts/fit_ocv.py`` does for the Enertech curve.  What the single RC pair of the
model would add (diffusion) is lumped into the curve: this is a curve for 1C-like
loads, and is documented as such.  ``--write`` writes
``uav_prognosis/core/ocv_liion.json``, read by ``core/chemistry.py``.

(The full-model fit of ``uav-prognosis fit`` is not used here: a constant-current
discharge has only two current steps, too few to separate R_d and C_d, and the fit
says so.)
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DEFAULT_DATA = ROOT.parent / "shared" / "data" / "nasa_pcoe" / "B0005_discharge_all_cycles.csv"
OUT = ROOT / "uav_prognosis" / "core" / "ocv_liion.json"
V_CUT = 2.7


def fit(path: pathlib.Path, order: int, cycle: int = 1) -> dict:
    from uav_prognosis.core.fitting import charge_drawn_ah, ocv_basis
    from uav_prognosis.logs.nasa import read_nasa_cycles
    c = read_nasa_cycles(path)[cycle]
    t, v, i = c.log.t_s, c.log.voltage_v, c.log.current_a
    loaded = i > 0.5 * np.max(i)
    k_on = int(np.argmax(loaded))
    if k_on == 0:
        raise SystemExit("error: cycle does not start at rest")
    r0 = float((v[k_on - 1] - v[k_on]) / i[k_on])
    q = charge_drawn_ah(t, i)
    below = np.nonzero(loaded & (v <= V_CUT + 0.02))[0]
    k_end = int(below[0]) if below.size else int(np.nonzero(loaded)[0][-1])
    q_end = float(q[k_end])
    sel = np.r_[k_on - 1, np.arange(k_on, k_end + 1)]
    sel = sel[(sel == k_on - 1) | loaded[sel]]
    soc = 1.0 - q[sel] / q_end
    ocv = v[sel] + r0 * i[sel]
    H = ocv_basis(soc, order)
    coef, *_ = np.linalg.lstsq(H, ocv, rcond=None)
    res = H @ coef - ocv
    g = np.linspace(1e-4, 1.0, 20001)
    monotone = bool(np.all(np.diff(ocv_basis(g, order) @ coef) > 0))
    v0 = float((ocv_basis(np.array([0.0]), order) @ coef)[0])
    return {
        "source": f"NASA PCoE Battery Data Set, B. Saha and K. Goebel (2007): cell B0005 cycle {cycle}, "
                  f"2 A to {V_CUT} V; pseudo-OCV = V + R0 I",
        "order": order, "lambdas": [float(x) for x in coef[:-1]], "lambda_ln": float(coef[-1]),
        "v_full_per_cell": 4.2, "v_eod_per_cell": round(v0 + 0.0005, 3), "r0_ohm": r0,
        "capacity_to_cutoff_ah": q_end, "rmse_v": float(np.sqrt(np.mean(res ** 2))),
        "max_abs_error_v": float(np.max(np.abs(res))), "samples": int(len(sel)), "monotone": monotone,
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
    print(f"order {r['order']}: RMSE {1e3 * r['rmse_v']:.2f} mV, max |error| {1e3 * r['max_abs_error_v']:.2f} mV "
          f"over {r['samples']} samples, monotone={r['monotone']}; R0 {1e3 * r['r0_ohm']:.1f} mOhm; "
          f"OCV(0) {r['v_eod_per_cell']} V; {r['capacity_to_cutoff_ah']:.4f} Ah to the cut-off")
    if a.write:
        OUT.write_text(json.dumps(r, indent=2) + "\n")
        print(f"wrote {OUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
