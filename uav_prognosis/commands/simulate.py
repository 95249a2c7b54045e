"""``uav-prognosis simulate``: the paper's experiment on the built-in hexarotor simulator."""
from __future__ import annotations

import argparse
import sys

from .. import argtypes
from ..core.experiment import run_experiment
from ..core.mission import Truth
from ..core.params import load_config
from ..report import dumps, write_report
from ..run_report import experiment_report
from ..truth import add_truth_args, estimator_config, fly, spec_from_args


def add_common_sim_args(p: argparse.ArgumentParser) -> None:
    """Flags shared by every command that runs the simulator (simulate, stack, record-sim)."""
    p.add_argument("--config", metavar="FILE", help="YAML configuration (sections battery, vehicle, mission, "
                                                    "noise, estimator, prognosis)")
    p.add_argument("--seed", type=argtypes.node_param("sim_propulsion", "seed"), default=0,
                   help="noise seed (default 0)")
    p.add_argument("--true-soh", type=argtypes.field("truth.soh"), default=1.0, metavar="X",
                   help="truth only: state of health of the simulated pack, in (0, 1] (default 1)")
    p.add_argument("--true-resistance-scale", type=argtypes.field("truth.resistance_scale"), default=1.0, metavar="X",
                   help="truth only: factor on the pack resistances (default 1)")
    p.add_argument("--true-initial-soc", type=argtypes.field("truth.initial_soc"), default=1.0, metavar="X",
                   help="truth only: SoC the simulated pack starts at; the estimator still believes "
                        "estimator.initial_soc (default 1)")
    p.add_argument("--noise", dest="noise", action="store_true", default=None,
                   help="add measurement noise (default: noise.enabled of the config, true)")
    p.add_argument("--no-noise", dest="noise", action="store_false", help="no measurement noise")
    add_truth_args(p)


def truth_from_args(a) -> Truth:
    return Truth(soh=a.true_soh, resistance_scale=a.true_resistance_scale, initial_soc=a.true_initial_soc)


def register(sub) -> None:
    p = sub.add_parser("simulate", help="run the paper's mission with both estimators and both orders",
                       description=__doc__)
    add_common_sim_args(p)
    p.add_argument("--out", metavar="DIR", help="write summary.json, timeseries.csv and figures here")
    p.add_argument("--json", action="store_true", help="print the summary as JSON to stdout")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-model", action="store_true",
                   help="only the paper's WLS polynomial (no model-based predictions, method \"model\")")
    p.add_argument("--power-profile", metavar="FILE",
                   help="mission power profile (CSV t_s,power_w; see core/model_predictor.py): adds model-based "
                        "predictions under that plan (predictor \"model_profile\")")
    p.set_defaults(func=run)


def format_table(summary: dict, estimator: str) -> str:
    rows = {}
    for p in summary["predictions"]:
        if p.get("estimator") != estimator or (p["method"] != "wls" and p.get("predictor") != "model"):
            continue
        rows.setdefault(p["t_s"], {})[p["order"] if p["method"] == "wls" else "m"] = p
    true_fe = summary["true_fe_s"]
    dp = f"; default predictor {summary['default_predictor']}" if "default_predictor" in summary else ""
    lines = [f"estimator {estimator}{dp}; true FE {true_fe:.1f} s ({true_fe / 60:.2f} min)" if true_fe
             else f"estimator {estimator}{dp}; the truth did not reach the SVT",
             f"{'t [min]':>8} {'FE1 [s]':>9} {'RMT1 [s]':>9} {'err1':>7} {'FE2 [s]':>9} {'RMT2 [s]':>9} "
             f"{'err2':>7} {'true FE':>8} {'FEm [s]':>9} {'5-95 % [s]':>13} {'errm':>7}"]

    def cell(p):
        if p is None or p["fe_s"] is None:
            why = "" if p is None else p.get("reason", "")
            return f"{why[:9]:>9} {'':>9} {'':>7}"
        err = f"{100 * (p['fe_s'] - true_fe) / true_fe:+6.1f}%" if true_fe else ""
        mark = "" if p["accepted"] else "*"
        return f"{p['fe_s']:>8.1f}{mark or ' '}{p['rmt_s']:>9.1f} {err:>7}"

    for t in sorted(rows):
        r = rows[t]
        line = f"{t / 60:>8.1f} {cell(r.get(1))} {cell(r.get(2))} {true_fe or float('nan'):>8.1f}"
        pm = r.get("m")  # model-based predictor (recent average power)
        if pm is not None and pm["fe_s"] is not None:
            err = f"{100 * (pm['fe_s'] - true_fe) / true_fe:+6.1f}%" if true_fe else ""
            line += f" {pm['fe_s']:>9.1f} {pm['fe_lo_s']:>6.0f}-{pm['fe_hi_s']:<6.0f} {err:>7}"
        lines.append(line)
    return "\n".join(lines)


def run(a) -> int:
    cfg = load_config(a.config)
    truth = truth_from_args(a)
    profile = None
    if a.power_profile:
        from ..core.power_profile import PowerProfile
        profile = PowerProfile.from_csv(a.power_profile)
    spec = spec_from_args(a, truth)
    mission = None
    if spec.model != "ecm":  # the estimator believes the characterised new pack (uav_prognosis.truth)
        mission = fly(cfg, spec, seed=a.seed, noise=a.noise)
        cfg = estimator_config(cfg, spec)
    res = run_experiment(cfg, truth, seed=a.seed, noise=a.noise, model=not a.no_model, power_profile=profile,
                         mission=mission)
    if a.out:
        s = write_report(a.out, experiment_report(res), figures=not a.no_figures)
    else:
        s = res.summary()
    if a.json:
        sys.stdout.write(dumps(s) + "\n")
    else:
        print(format_table(s, cfg.estimator.kind))
        print(f"SoC RMSE: EKF {s['soc_rmse']['ekf']:.4f}, Coulomb counting {s['soc_rmse']['coulomb']:.4f}"
              + (f", EKF with health states {s['soc_rmse']['ekf_health']:.4f}" if "ekf_health" in s["soc_rmse"] else ""))
        for e in s["events"]:
            print(f"event at {e['t_s']:7.1f} s: {e['name']}")
        if a.out:
            print(f"report written to {a.out}")
    return 0
