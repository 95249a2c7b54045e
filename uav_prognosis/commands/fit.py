"""``uav-prognosis fit INPUT``: identify R_int, R_d, C_d, the OCV lambdas and the capacity from a pulse test.

INPUT is a pulse-discharge or HPPC test in any log format (e.g. the cycler CSV of
``../shared/data/nissan_leaf/``): it must start full or contain the full charge,
and end at the end-of-discharge voltage.  The fit (see
:mod:`uav_prognosis.core.fitting`) is per cell; ``--cells`` says how many cells in
series the measured voltage spans (default 1), ``--pack-cells`` how many the
written pack has (default: ``--cells``).

``--out FILE.yaml`` writes the parameters in the configuration format (section
``battery``) that ``replay --config`` accepts; ``--ros-params FILE.yaml`` the same
values as a ROS 2 parameters file for every node (``/**: ros__parameters: battery:``),
for ``--ros-args --params-file FILE.yaml``.  The header comments give the source
and the fit error.
"""
from __future__ import annotations

import sys

import numpy as np

from .. import argtypes
from ..atomic import replace_file
from ..core.fitting import fit_ecm
from ..core.params import ParameterError
from ..logs import read_log
from ..report import dumps
from .replay import add_input_args


def register(sub) -> None:
    p = sub.add_parser("fit", help="fit the battery model to a pulse/HPPC test and write a parameter YAML",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    add_input_args(p)
    p.add_argument("--cells", type=argtypes.field("battery.cells"), default=None, metavar="N",
                   help="cells in series in the measured voltage (default: from the log, else 1)")
    p.add_argument("--pack-cells", type=argtypes.field("battery.cells"), default=None, metavar="M",
                   help="cells of the written pack (default N)")
    p.add_argument("--order", type=argtypes.number("--order", 1, 10, integer=True), default=6,
                   help="OCV polynomial order (default 6, as the defaults)")
    p.add_argument("--capacity-ah", type=argtypes.field("battery.capacity_ah"), metavar="X",
                   help="capacity [Ah] if the test does not go from full to empty (default: charge drawn)")
    p.add_argument("--out", metavar="FILE", help="write the parameter YAML (config format) here")
    p.add_argument("--ros-params", metavar="FILE", help="write the same as a ROS 2 parameters file for the nodes")
    p.add_argument("--figure", metavar="PNG", help="plot measured vs fitted voltage")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def to_yaml(bp, res, source: str, ros: bool = False) -> str:
    import yaml
    head = [f"# Battery model fitted by `uav-prognosis fit` to {source}",
            f"# {res.samples} samples; voltage RMSE {1e3 * res.rmse_v:.2f} mV per cell over the whole test, "
            f"max |error| {1e3 * res.max_abs_error_v:.1f} mV",
            f"# RC time constant tau = R_d C_d = {res.tau_s:.1f} s; OCV order {res.order}"
            f"{'' if res.monotone else ' (NOT monotone)'}; per-cell values x {bp.cells} cells in series",
            "# Use: uav-prognosis replay LOG --config THIS_FILE" if not ros else
            "# Use: ros2 run uav_prognosis battery_estimator --ros-args --params-file THIS_FILE (any node)"]
    body = {"battery": {k: (list(v) if isinstance(v, tuple) else v) for k, v in bp.to_dict().items()}}
    if ros:
        body = {"/**": {"ros__parameters": body}}
    return "\n".join(head) + "\n" + yaml.safe_dump(body, sort_keys=False, default_flow_style=None)


def run(a) -> int:
    log = read_log(a.input, a.format, a.topic, a.instance, getattr(a, "columns", None))
    cells = a.cells or log.cells or 1
    pack = a.pack_cells or cells
    for n, name in ((cells, "--cells"), (pack, "--pack-cells")):
        if not 1 <= n <= 24:
            raise ParameterError(f"{name} = {n} is out of range: allowed [1, 24]")
    for w in log.warnings:
        print(f"warning: {w}", file=sys.stderr)
    # per-cell voltage in place (no second whole-log column); the model series only for --figure
    v_cell = log.voltage_v if cells == 1 else np.divide(log.voltage_v, cells, out=np.asarray(log.voltage_v, float))
    res = fit_ecm(log.t_s, v_cell, log.current_a, order=a.order, capacity_ah=a.capacity_ah,
                  keep_series=bool(a.figure))
    for w in res.warnings:
        print(f"warning: {w}", file=sys.stderr)
    try:
        bp = res.battery_params(pack)
    except ParameterError as e:  # the fitted model is not one the package can use
        hint = "; try a lower --order" if "ocv_lambdas" in str(e) else ""
        raise ParameterError(f"the fitted model is not usable: {e}{hint}") from None
    summary = {"source": str(a.input), "samples": res.samples, "cells_measured": cells, "pack_cells": pack,
               "per_cell": {"capacity_ah": res.capacity_ah, "r_int_ohm": res.r_int_ohm, "r_d_ohm": res.r_d_ohm,
                            "c_d_f": res.c_d_f, "tau_s": res.tau_s, "ocv_lambdas": list(res.lambdas),
                            "ocv_lambda_ln": res.lambda_ln, "v_full_per_cell": res.v_full_per_cell,
                            "v_eod_per_cell": res.v_eod_per_cell},
               "rmse_v": res.rmse_v, "max_abs_error_v": res.max_abs_error_v,
               "rmse_from_full_v": res.rmse_from_full_v, "monotone": res.monotone,
               "battery": bp.to_dict(), "warnings": res.warnings}
    if a.out:
        replace_file(a.out, to_yaml(bp, res, a.input))
    if a.ros_params:
        replace_file(a.ros_params, to_yaml(bp, res, a.input, ros=True))
    if a.figure:
        _figure(a.figure, log.t_s, v_cell, res)
    if a.json:
        sys.stdout.write(dumps(summary) + "\n")
    else:
        print(f"fitted {res.samples} samples of {a.input} (per cell):")
        print(f"  capacity      {res.capacity_ah:10.4f} Ah  (charge drawn from the most-charged point to the end)")
        print(f"  R_int         {1e3 * res.r_int_ohm:10.4f} mOhm")
        print(f"  R_d           {1e3 * res.r_d_ohm:10.4f} mOhm")
        print(f"  C_d           {res.c_d_f:10.1f} F     (tau = {res.tau_s:.1f} s)")
        print(f"  OCV lambdas   {', '.join(f'{c:.5g}' for c in res.lambdas)}; lambda_ln {res.lambda_ln:.5g}")
        print(f"  OCV(1) {res.v_full_per_cell:.3f} V, OCV(0) {res.v_eod_per_cell:.3f} V, monotone {res.monotone}")
        print(f"  voltage RMSE  {1e3 * res.rmse_v:10.2f} mV over the whole test (max |error| "
              f"{1e3 * res.max_abs_error_v:.1f} mV); {1e3 * res.rmse_from_full_v:.2f} mV from the "
              f"most-charged point on")
        for f in (a.out, a.ros_params):
            if f:
                print(f"wrote {f} ({pack} cells in series)")
    return 0


def _figure(path, t_s, v_cell, res) -> None:
    from .. import figures as F
    fig, (a1, a2) = F.plt.subplots(2, 1, figsize=(8, 6), sharex=True, height_ratios=(3, 1))
    th = t_s / 3600
    a1.plot(th, v_cell, lw=0.6, label="measured")
    a1.plot(th, res.v_model, lw=0.6, label="fitted model")
    a1.set_ylabel("cell voltage [V]")
    a1.legend()
    a1.grid(alpha=0.3)
    a2.plot(th, 1e3 * (res.v_model - v_cell), lw=0.5)
    a2.set_ylabel("error [mV]")
    a2.set_xlabel("time [h]")
    a2.grid(alpha=0.3)
    a1.set_title(f"fit: RMSE {1e3 * res.rmse_v:.1f} mV")
    F._save(fig, path)
