"""OCV presets per cell chemistry: the parameters of eq. 3 and the voltage window, per cell.

``lipo``  The package default: the order-6 polynomial + lambda_ln * s ln s fitted by
          ``scripts/fit_ocv.py`` to the real 0.1C curve of an Enertech LCO/graphite
          pouch cell (Ai et al. (2020), via PyBaMM, BSD-3); 4.20 V full, 3.0 V EoD.
``lihv``  High-voltage Li-Po (4.35 V full).  **Not fitted to a LiHV measurement**: no
          such curve is in the shared data.  It is the ``lipo`` curve stretched at the
          top, OCV_lihv(s) = OCV_lipo(s) + 0.15 V * s (adds 0.15 to lambda_1), which keeps
          the empty end at 3.0 V and lifts the full end by the 0.15 V that separates the
          LiHV and Li-Po charge voltages.  Treat it as an approximation; fit the real
          pack with ``uav-prognosis fit`` when a pulse test is available.
``liion`` Cylindrical Li-ion (18650, 4.20 V full, 2.7 V cut-off under load): the OCV
          identified by ``uav-prognosis fit`` (:mod:`uav_prognosis.core.fitting`) on the
          first discharge of the NASA PCoE cell B0005 (2 A to 2.7 V, then a rest),
          written by ``scripts/fit_liion_ocv.py`` into ``ocv_liion.json``
          ("NASA PCoE Battery Data Set, B. Saha and K. Goebel (2007)").
"""
from __future__ import annotations

import json
import pathlib

from .params import BatteryParams, ParameterError

_HERE = pathlib.Path(__file__).parent
CHEMISTRIES = ("lipo", "lihv", "liion")
LIHV_STRETCH_V = 0.15


def _load(name: str) -> dict:
    return json.loads((_HERE / name).read_text())


def preset(name: str) -> dict:
    """BatteryParams fields (per cell) of a chemistry preset."""
    if name == "lipo":
        d = _load("ocv_default.json")
        return {"ocv_lambdas": tuple(d["lambdas"]), "ocv_lambda_ln": d["lambda_ln"],
                "v_full_per_cell": 4.20, "v_eod_per_cell": 3.0, "ocv_error_v": 0.01}
    if name == "lihv":
        d = _load("ocv_default.json")
        lam = list(d["lambdas"])
        lam[1] += LIHV_STRETCH_V
        return {"ocv_lambdas": tuple(lam), "ocv_lambda_ln": d["lambda_ln"],
                "v_full_per_cell": 4.35, "v_eod_per_cell": 3.0, "ocv_error_v": 0.04}
    if name == "liion":
        p = _HERE / "ocv_liion.json"
        if not p.exists():
            raise ParameterError("chemistry 'liion': its preset ocv_liion.json is missing "
                                 "(run scripts/fit_liion_ocv.py)")
        d = json.loads(p.read_text())
        return {"ocv_lambdas": tuple(d["lambdas"]), "ocv_lambda_ln": d["lambda_ln"],
                "v_full_per_cell": d["v_full_per_cell"], "v_eod_per_cell": d["v_eod_per_cell"],
                "ocv_error_v": 0.01}
    raise ParameterError(f"chemistry = {name!r} is not allowed: one of {', '.join(map(repr, CHEMISTRIES))}")


def apply(battery: BatteryParams, name: str) -> BatteryParams:
    return battery.replace(**preset(name))
