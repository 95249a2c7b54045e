"""``uav-prognosis aging``: battery aging from the NASA PCoE data (paper Fig. 6 and 7) and time-to-cutoff prognosis.

Reads ``../shared/data/nasa_pcoe/B0005_discharge_all_cycles.csv`` (``--data``): 168
discharges of the 2 Ah 18650 cell B0005 at 2 A to 2.7 V ("NASA PCoE Battery Data
Set, B. Saha and K. Goebel (2007)").

- Fig. 6: the voltage curves of a selection of cycles (the end of discharge comes
  earlier as the cell ages).
- Fig. 7: capacity per cycle and SoH(N) = C_a(N) / C_0 (eq. 4), C_0 = the capacity
  of cycle 1 (the cell when new), with the 2 Ah rating for reference.
- For each of ``--cycles`` (default 1, 50, 100, 168) the estimator and the WLS
  prognosis run over the discharge (the same pipeline as ``replay``) and predict the
  time to the 2.7 V cut-off, once with the cycle's SoH given (C_T = C_0 SoH(N)) and
  once with the nominal SoH = 1.  The error of the latest prediction made at 25, 50
  and 75 % of the true discharge time is reported.

Model: one cell, the ``liion`` OCV preset (a pseudo-OCV of cycle 1, see
``core/chemistry.py``), R_int = R0 of cycle 1 (load-on step), a negligible RC pair
(the preset lumps diffusion into the curve), C_0 = capacity of cycle 1.  The
cut-off is mapped to SoC through the OCV at the cycle's load current
(:func:`uav_prognosis.core.aging.cutoff_soc`).  Resistance growth with age is not
modelled (only capacity fade through SoH): that is part of what the errors show.
"""
from __future__ import annotations

import json
import pathlib
import sys

import numpy as np

from .. import argtypes
from ..cli import UserError
from ..core import aging
from ..core.battery import OCV
from ..core.chemistry import _HERE as CORE_DIR
from ..core.chemistry import preset
from ..core.params import BatteryParams, Config
from ..core.pipeline import run_offline
from ..report import dumps, staged_output

DEFAULT_DATA = pathlib.Path(__file__).resolve().parents[2].parent / "shared" / "data" / "nasa_pcoe" / \
    "B0005_discharge_all_cycles.csv"
V_CUT = 2.7
RATED_AH = 2.0
FRACTIONS = (0.25, 0.5, 0.75)


def register(sub) -> None:
    p = sub.add_parser("aging", help="NASA PCoE aging: paper Fig. 6-7 and time-to-cutoff prediction per cycle",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    p.add_argument("--data", default=str(DEFAULT_DATA), help="the NASA B0005 CSV (default: ../shared/data/...)")
    p.add_argument("--cycles", default="1,50,100,168", help="cycles to replay (default 1,50,100,168)")
    p.add_argument("--v-cut", type=argtypes.number("--v-cut", 0, 5, lo_open=True, unit="V"), default=V_CUT,
                   help="cut-off voltage [V] (default 2.7)")
    p.add_argument("--out", metavar="DIR", help="write summary.json and fig06/fig07 PNGs here")
    p.add_argument("--no-figures", action="store_true")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=run)


def cell_model(c0_ah: float, soh: float = 1.0) -> BatteryParams:
    pre = preset("liion")
    r0 = json.loads((CORE_DIR / "ocv_liion.json").read_text())["r0_ohm"]
    return BatteryParams(cells=1, capacity_ah=c0_ah, soh=soh, r_int_ohm=r0, r_d_ohm=1e-4, c_d_f=3e5, **pre)


def replay_cycle(cyc, c0_ah: float, soh: float, v_cut: float) -> dict:
    log = cyc.log
    bp = cell_model(c0_ah, soh)
    loaded = log.current_a > 0.5 * np.max(log.current_a)
    i_load = float(np.median(log.current_a[loaded]))
    s_cut = aging.cutoff_soc(bp, v_cut, i_load)
    ocv = OCV(bp)
    if not 0.0 < s_cut < 1.0:
        drop = (bp.r_int_ohm + bp.r_d_ohm) * i_load
        raise UserError(f"--v-cut = {v_cut:g} V: the cell model under the cycle's {i_load:.2f} A load reaches it "
                        f"{'only empty' if s_cut <= 0 else 'already full'}; allowed between "
                        f"{ocv.voltage(0.0) - drop:.2f} and {ocv.voltage(1.0) - drop:.2f} V")
    cfg = Config(battery=bp)
    cfg = Config(battery=bp, prognosis=cfg.prognosis.replace(svt_v_per_cell=ocv.voltage(s_cut)))
    soc0 = ocv.soc_from_voltage(float(log.voltage_v[0]))  # the first row is at rest
    run = run_offline(cfg, log.t_s, log.voltage_v, log.current_a, initial_soc=soc0)
    k_end = int(np.nonzero(loaded)[0][-1])
    t_true = aging.time_to_voltage(log.t_s[: k_end + 2], log.voltage_v[: k_end + 2], v_cut)
    preds = [p.to_dict() for p in run.predictions]
    return {"soh": soh, "soc_cutoff": s_cut, "initial_soc": soc0, "true_t_cut_s": t_true,
            "errors": aging.errors_at_fractions(preds, t_true, FRACTIONS) if t_true else [],
            "predictions": [{k: p[k] for k in ("t_s", "fe_s", "rmt_s", "soc", "accepted", "reason")}
                            for p in preds]}


def run(a) -> int:
    from ..logs.nasa import read_nasa_cycles
    path = pathlib.Path(a.data)
    if not path.exists():
        raise UserError(f"--data {path}: not found (the NASA PCoE B0005 CSV from ../shared/data/nasa_pcoe/)")
    cycles = read_nasa_cycles(path)
    try:
        want = [int(x) for x in a.cycles.split(",") if x.strip()]
    except ValueError:
        raise UserError(f"--cycles {a.cycles!r}: expected comma-separated cycle numbers") from None
    missing = [c for c in want if c not in cycles]
    if missing:
        raise UserError(f"--cycles: no cycle {missing[0]} in the data (1..{max(cycles)})")
    nums = np.array(sorted(cycles))
    cap = np.array([cycles[c].capacity_ah for c in nums])
    c0 = float(cycles[int(nums[0])].capacity_ah)
    sohs = aging.soh(cap, c0)
    results = []
    for c in want:
        cy = cycles[c]
        s = float(cy.capacity_ah / c0)
        results.append({"cycle": c, "capacity_ah": cy.capacity_ah, "soh": s,
                        "soh_given": replay_cycle(cy, c0, s, a.v_cut),
                        "soh_nominal": replay_cycle(cy, c0, 1.0, a.v_cut)})
    summary = {"data": str(path), "cell": "NASA PCoE B0005, 2 Ah 18650", "c0_ah": c0, "rated_ah": RATED_AH,
               "v_cut_v": a.v_cut, "cycles": [int(x) for x in nums], "capacity_ah": cap.tolist(),
               "soh": sohs.tolist(), "replays": results}
    if a.out:
        with staged_output(a.out) as d:
            (d / "summary.json").write_text(dumps(summary) + "\n")
            if not a.no_figures:
                figures(d, cycles, nums, cap, sohs, c0)
    if a.json:
        sys.stdout.write(dumps(summary) + "\n")
    else:
        print(format_table(summary))
        if a.out:
            print(f"report written to {a.out}")
    return 0


def format_table(s: dict) -> str:
    lines = [f"NASA B0005: C_0 = {s['c0_ah']:.3f} Ah (cycle 1); time to {s['v_cut_v']} V, error of the latest "
             f"prediction made at 25/50/75 % of the discharge",
             f"{'cycle':>5} {'C [Ah]':>7} {'SoH':>6} {'true [s]':>9} | {'SoH given: err [s] (%)':^36} | "
             f"{'nominal SoH: err [s] (%)':^36}"]

    def cells(r):
        out = []
        for e in r["errors"]:
            out.append("       -    " if e["error_s"] is None else f"{e['error_s']:+6.0f} ({e['error_pct']:+5.1f})")
        return " ".join(out)

    for r in s["replays"]:
        t = r["soh_given"]["true_t_cut_s"]
        tt = "  not hit" if t is None else f"{t:>9.0f}"
        lines.append(f"{r['cycle']:>5} {r['capacity_ah']:>7.3f} {r['soh']:>6.3f} {tt} | {cells(r['soh_given'])} | "
                     f"{cells(r['soh_nominal'])}")
    return "\n".join(lines)


def figures(d, cycles, nums, cap, sohs, c0) -> None:
    from .. import figures as F
    plt = F.plt
    fig, ax = plt.subplots(figsize=(7, 4.5))
    sel = sorted(set([int(nums[0])] + [int(c) for c in nums if c % 25 == 0] + [int(nums[-1])]))
    cmap = plt.get_cmap("viridis")
    for j, c in enumerate(sel):
        lg = cycles[c].log
        ax.plot(lg.t_s / 60, lg.voltage_v, color=cmap(j / max(len(sel) - 1, 1)), lw=1.0, label=f"N = {c}")
    ax.axhline(V_CUT, color="tab:red", ls=":", label=f"cut-off {V_CUT} V")
    ax.set_xlabel("time [min]")
    ax.set_ylabel("cell voltage [V]")
    ax.set_title("Fig. 6: voltage of cell B0005 over charge/discharge cycles (NASA PCoE)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, ncol=2)
    F._save(fig, d / "fig06_voltage_cycles.png")
    fig, ax = plt.subplots(figsize=(7, 4.5))
    ax.plot(nums, cap, "o-", ms=2.5, label="capacity C_a(N)")
    ax.axhline(RATED_AH, color="0.5", ls="--", label=f"rated {RATED_AH} Ah")
    ax.set_xlabel("cycle N")
    ax.set_ylabel("capacity [Ah]")
    ax.grid(alpha=0.3)
    ax2 = ax.twinx()
    ax2.plot(nums, sohs, "-", color="tab:orange", lw=1.0, label="SoH = C_a(N) / C_0")
    ax2.set_ylabel("SoH")
    ax2.set_ylim(ax.get_ylim()[0] / c0, ax.get_ylim()[1] / c0)
    h1, l1 = ax.get_legend_handles_labels()
    h2, l2 = ax2.get_legend_handles_labels()
    ax.legend(h1 + h2, l1 + l2)
    ax.set_title("Fig. 7: capacity loss and SoH of cell B0005 (NASA PCoE)")
    F._save(fig, d / "fig07_capacity_soh.png")
