"""``uav-prognosis evaluate``: every predictor over a set of scenarios and seeds, with PHM metrics.

Scenarios: uav_prognosis/truth/scenarios.py (the pack, the load and the sensors of each;
the estimator always believes the configured, new pack): ``nominal``, ``aged``,
``wrong_initial_soc``, ``heavy_payload``, ``load_steps``, ``low_rate``, the sensor scenarios
(``telemetry_1hz``, ``current_offset[_neg]``, ``current_gain[_neg]``, ``held_fields``, ``quantised``,
``real_sensors``) and ``high_resistance``.  ``--truth pybamm`` flies them on a PyBaMM pack
(uav_prognosis/truth/pybamm_truth.py) per ``--pybamm-sets`` (results keyed ``NAME`` for the first
set, ``NAME@SET`` for the others), plus ``cold``, ``hot`` and ``cold_soak``; the estimator then
believes the characterised new PyBaMM pack.

Predictors: ``wls1``, ``wls2`` (the paper's polynomial), ``model`` (battery model under the
recent average power), ``model_profile`` (battery model under the mission power profile:
the plan's power from a noiseless run of the configured mission -- the flight stack knows
its plan; it does not know the wind, the payload or the pack's age), ``px4`` (PX4-style
baseline, core/baselines.py).

Metrics (core/metrics.py, Saxena et al. 2010) over all seeds: ``coverage_90`` (share of the
predictions before the true FE whose 5-95 % bounds hold the true FE; a prediction without
an FE or without bounds is a miss; null for px4, which gives no bounds), ``alpha_lambda_pass`` (alpha = 0.2, lambda = 0.5, t0 = 0:
passed in every seed), ``relative_accuracy`` (at lambda = 0.5, mean over seeds),
``cumulative_relative_accuracy``, ``prognostic_horizon_s`` (alpha = 0.05, mean over seeds),
``convergence`` (centroid distance [s] of the absolute FE error curve, mean over seeds).
"""
from __future__ import annotations

import argparse
import math
import os
import sys

from .. import argtypes
from ..core.estimator_base import estimator_kinds
from ..core.params import load_config
from ..evaluation import (  # noqa: F401
    ALPHA,
    ALPHA_PH,
    LAMBDA,
    PREDICTORS,
    SCENARIOS,
    evaluate,
    planned_profile,
    predictor_metrics,
    run_one,
    scenario_setup,
    wind_steps,
)
from ..report import dumps
from ..truth.scenarios import ECM_SCENARIOS, scenario_names  # noqa: F401


def register(sub) -> None:
    p = sub.add_parser("evaluate", help="run every predictor over the scenario set and print PHM metrics",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="YAML configuration (as for simulate)")
    p.add_argument("--seeds", type=argtypes.number("--seeds", 1, 10000, integer=True), default=5, metavar="N",
                   help="seeds per scenario (default 5)")
    p.add_argument("--scenarios", default=None, metavar="LIST",
                   help=f"comma-separated subset of {','.join(ECM_SCENARIOS)} (with --truth pybamm also "
                        "cold, hot, cold_soak; default: " + ",".join(SCENARIOS) + ", with --truth pybamm "
                        "also cold,hot)")
    p.add_argument("--truth", choices=("ecm", "pybamm"), default="ecm",
                   help="the pack flown: ecm = the built-in simulator, pybamm = a PyBaMM cell model (extra 'pybamm')")
    p.add_argument("--pybamm-sets", default="Ai2020,Marquis2019", metavar="LIST",
                   help="--truth pybamm: parameter sets (default Ai2020,Marquis2019)")
    p.add_argument("--pybamm-model", default="SPMe", choices=("SPMe", "DFN"), help="--truth pybamm: model")
    p.add_argument("--estimator", default=None, choices=estimator_kinds(),
                   help="estimator all predictors run on (default: estimator.kind of --config, ekf as replay)")
    p.add_argument("--jobs", type=argtypes.number("--jobs", 1, 256, integer=True), default=min(2, os.cpu_count() or 1), metavar="N",
                   help="worker processes (default 2)")
    p.add_argument("--json", action="store_true", help="print the result as JSON to stdout")
    p.add_argument("--out", metavar="DIR", help="also write evaluate.json and the power profile here")
    p.set_defaults(func=run)


def format_tables(res: dict) -> str:
    lines = [f"default predictor (replay, simulate, the prognosis node): {res['default_predictor']}"] \
        if res.get("default_predictor") else []
    hdr = (f"{'scenario':<18} {'predictor':<14} {'cov90':>6} {'cov90>3m':>8} {'a-l':>5} {'RA':>6} {'CRA':>6} "
           f"{'PH [s]':>7} {'conv[s]':>8} {'max|e|>mid':>10} {'max|e|>2m':>9} {'w90/RMT':>7}")
    lines.append(hdr)

    def f(x, fmt):
        w = int(fmt.split(".")[0])
        if x is None:
            return f"{'-':>{w}}"
        if not math.isfinite(x):  # a prediction without an FE (R^2 gate, no crossing) in the range
            return f"{'miss':>{w}}"
        return format(x, fmt)

    def pct(x, w):
        return f(x, f"{w}.2f") if x is None or not math.isfinite(x) else f"{x:{w - 1}.2f}%"
    for s, preds in res["scenarios"].items():
        for k, m in preds.items():
            if m.get("true_fe_s") is None:
                lines.append(f"{s:<18} {k:<14} (truth never reached the SVT)")
                continue
            lines.append(f"{s:<18} {k:<14} {f(m['coverage_90'], '6.2f')} {f(m['coverage_90_after_3min'], '8.2f')} "
                         f"{'pass' if m['alpha_lambda_pass'] else 'FAIL':>5} {f(m['relative_accuracy'], '6.3f')} "
                         f"{f(m['cumulative_relative_accuracy'], '6.3f')} {f(m['prognostic_horizon_s'], '7.0f')} "
                         f"{f(m['convergence'], '8.0f')} {pct(m['max_abs_error_pct_after_midpoint'], 10)} "
                         f"{pct(m['max_abs_error_pct_from_2min'], 9)} "
                         f"{f(m.get('median_bound_width_rel_after_3min'), '7.2f')}")
    lines.append("(cov90: share of the 5-95 % bounds holding the true FE; a-l: alpha-lambda accuracy, alpha 0.2, "
                 "lambda 0.5; max|e|: worst |FE error| in % of the true FE from the midpoint / from minute 2; "
                 "miss: a prediction without an FE in that range; w90/RMT: median width of the 5-95 % bounds over the true "
                 "remaining time, predictions after minute 3)")
    for s in ("nominal", "aged"):
        if s not in res["scenarios"]:
            continue
        preds = res["scenarios"][s]
        minutes = sorted({int(k) for m in preds.values() for k in m.get("mean_abs_error_pct_by_minute", {})})
        lines.append("")
        lines.append(f"{s}: mean |FE error| [% of true FE] over seeds, per minute of the prediction")
        lines.append(f"{'min':>4} " + " ".join(f"{k:>13}" for k in preds))
        for mi in minutes:
            row = []
            for m in preds.values():
                e = m.get("mean_abs_error_pct_by_minute", {}).get(str(mi))
                row.append(f"{e:13.2f}" if e is not None and math.isfinite(e) else f"{'-':>13}")
            lines.append(f"{mi:>4} " + " ".join(row))
    for s, evs in res.get("events", {}).items():
        early = [e for e in evs if e["name"] in ("svt_reached", "end_of_discharge_reached") and e["soc_true"] > 0.25]
        if early or s.startswith("high_resistance"):
            lines.append(f"threshold events of {s} while the true SoC > 0.25: {len(early)}" +
                         "".join(f"; {e['name']} at {e['t_s']:.0f} s (true SoC {e['soc_true']:.2f})" for e in early[:3]))
    for s, h in res.get("health", {}).items():
        if h:
            pts = [x for x in h if int(round(x["t_s"])) in (60, 180, 300, 600)]
            lines.append(f"health {s}: " + ", ".join(f"{x['t_s'] / 60:.0f} min SoH {x['soh']:.3f} "
                                                     f"R_int {1000 * x['r_int_ohm']:.1f} mOhm" for x in pts))
    t = res["timing"]
    lines.append(f"{t['wall_s']:.1f} s wall on {t['jobs']} worker(s); pipeline with all predictors "
                 f"{t['cpu_per_sample_us']:.1f} us CPU per sample")
    return "\n".join(lines)


def run(a) -> int:
    cfg = load_config(a.config)
    default = SCENARIOS + (("cold", "hot") if a.truth == "pybamm" else ())
    scen = tuple(s.strip() for s in a.scenarios.split(",") if s.strip()) if a.scenarios is not None else default
    if not scen:
        raise ValueError("--scenarios: empty list")
    if a.jobs < 1:
        raise ValueError(f"--jobs = {a.jobs}: must be >= 1")

    truth_kw = {"truth": a.truth, "pybamm_model": a.pybamm_model,
                "pybamm_sets": tuple(x.strip() for x in a.pybamm_sets.split(",") if x.strip())}
    show = not a.json and sys.stderr.isatty()

    def progress(k, n):
        if show:
            print(f"\r{k}/{n} runs", end="", file=sys.stderr, flush=True)
    if a.out:
        from ..report import staged_output
        with staged_output(a.out) as d:
            res = evaluate(cfg, scen, a.seeds, a.estimator, a.jobs, workdir=d, progress=progress, **truth_kw)
            (d / "evaluate.json").write_text(dumps(res) + "\n")
    else:
        res = evaluate(cfg, scen, a.seeds, a.estimator, a.jobs, progress=progress, **truth_kw)
    if show:
        print("", file=sys.stderr)
    if a.json:
        sys.stdout.write(dumps(res) + "\n")
    else:
        print(format_tables(res))
    return 0
