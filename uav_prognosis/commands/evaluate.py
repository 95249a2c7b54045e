"""``uav-prognosis evaluate``: every predictor over a set of scenarios and seeds, with PHM metrics.

Scenarios (the estimator always believes the configured, new pack):

* ``nominal``            -- the paper's mission, as configured;
* ``aged``               -- true SoH 0.85, true resistances x1.3;
* ``wrong_initial_soc``  -- the pack starts at SoC 0.7, the estimator believes 1.0;
* ``heavy_payload``      -- 1 kg payload the plan does not include;
* ``load_steps``         -- wind-like steps of extra rotor power (0-80 W, every 30-90 s, seeded);
* ``low_rate``           -- 1 Hz input with +-20 ms stamp jitter (as MAVROS delivers), noise on.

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
import pathlib
import sys
import tempfile
import time

import numpy as np

from ..core import metrics as M
from ..core.baselines import Px4StyleBaseline
from ..core.health import health_of
from ..core.mission import Truth, simulate_mission
from ..core.model_predictor import AverageForecast, ModelPredictor, PowerProfile, ProfileForecast, \
    write_power_profile
from ..core.params import Config, load_config
from ..core.pipeline import OnlinePipeline
from ..core.prognosis import WlsPrognoser, svt_soc
from ..report import dumps

SCENARIOS = ("nominal", "aged", "wrong_initial_soc", "heavy_payload", "load_steps", "low_rate")
PREDICTORS = ("wls1", "wls2", "model", "model_profile", "px4")
ALPHA, LAMBDA, ALPHA_PH = 0.2, 0.5, 0.05


def scenario_setup(name: str, cfg: Config, seed: int):
    """(config, truth, disturbance, input rate [Hz] or None) of a scenario."""
    truth, dist, rate = Truth(), None, None
    if name == "aged":
        truth = Truth(soh=0.85, resistance_scale=1.3)
    elif name == "wrong_initial_soc":
        truth = Truth(initial_soc=0.7)
    elif name == "heavy_payload":
        cfg = cfg.with_overrides({"vehicle": {"payload_kg": cfg.vehicle.payload_kg + 1.0}})
    elif name == "load_steps":
        dist = wind_steps(seed)
    elif name == "low_rate":
        rate = 1.0
    elif name != "nominal":
        raise ValueError(f"scenario {name!r}: allowed {', '.join(SCENARIOS)}")
    return cfg, truth, dist, rate


def wind_steps(seed: int, max_w: float = 80.0, t_end: float = 7200.0):
    """Piecewise-constant extra rotor power: a new level in [0, max_w] W every 30-90 s."""
    rng = np.random.default_rng(10_000 + seed)
    edges = [0.0]
    while edges[-1] < t_end:
        edges.append(edges[-1] + rng.uniform(30.0, 90.0))
    edges = np.array(edges)
    levels = rng.uniform(0.0, max_w, len(edges))

    def power(t: float) -> float:
        return float(levels[np.searchsorted(edges, t, side="right") - 1])
    return power


def planned_profile(cfg: Config, path: pathlib.Path) -> pathlib.Path:
    """The mission plan's power profile: a noiseless run of the configured mission, as a file."""
    m = simulate_mission(cfg, Truth(), seed=0, noise=False)
    write_power_profile(path, m.t_s, m.current_true_a * m.voltage_true_v, step_s=1.0)
    return path


def decimate(t, v, i, rate_hz: float, seed: int):
    """Every (f_sim / rate)-th sample, stamps jittered by +-20 ms."""
    step = max(1, int(round(1.0 / (rate_hz * (t[1] - t[0])))))
    idx = np.arange(0, len(t), step)
    rng = np.random.default_rng(20_000 + seed)
    tj = t[idx] + rng.uniform(-0.02, 0.02, len(idx))
    tj[0] = t[0]
    return tj, v[idx], i[idx]


def make_predictors(cfg: Config, soc_svt: float, profile: PowerProfile | None):
    p = cfg.prognosis
    preds = {"wls1": WlsPrognoser(p, soc_svt, 1), "wls2": WlsPrognoser(p, soc_svt, 2),
             "model": ModelPredictor(cfg.battery, p, soc_svt, AverageForecast(), label="model")}
    if profile is not None:
        preds["model_profile"] = ModelPredictor(cfg.battery, p, soc_svt, ProfileForecast(profile),
                                                label="model_profile")
    return preds


def run_one(job) -> dict:
    """One scenario and seed: simulate, run every predictor, return its predictions."""
    name, seed, cfg, estimator, profile_path = job
    cfg_s, truth, dist, rate = scenario_setup(name, cfg, seed)
    m = simulate_mission(cfg_s, truth, seed=seed, noise=True, disturbance_w=dist)
    t, v, i = m.t_s, m.voltage_v, m.current_a
    if rate is not None:
        t, v, i = decimate(t, v, i, rate, seed)
    soc_svt = svt_soc(cfg.battery, cfg.prognosis)
    profile = PowerProfile.from_csv(profile_path) if profile_path else None
    preds = make_predictors(cfg, soc_svt, profile)
    names = list(preds)
    pipe = OnlinePipeline(cfg, estimator, predictors=[preds[k] for k in names])
    px4 = Px4StyleBaseline(cfg.battery, soc_svt, update_period_s=cfg.prognosis.update_period_s,
                           first_prediction_s=max(cfg.prognosis.update_period_s, cfg.prognosis.initial_delay_s))
    health = []
    next_h = 60.0
    c0 = time.process_time()
    for tk, vk, ik in zip(t.tolist(), v.tolist(), i.tolist()):
        out = pipe.step(tk, vk, ik)
        if out is not None and out.t_rel_s >= next_h:
            h = health_of(pipe.estimator)
            if h is not None:
                health.append({"t_s": out.t_rel_s, "soh": h.soh, "capacity_ah": h.capacity_ah,
                               "capacity_std_ah": h.capacity_std_ah, "r_int_ohm": h.r_int_ohm,
                               "r_scale": h.rho})
            next_h += 60.0
    cpu_pipeline = time.process_time() - c0
    for tk, vk, ik in zip((t - t[0]).tolist(), v.tolist(), i.tolist()):
        px4.update(tk, vk, ik)
    by = {k: [] for k in names}
    for p in pipe.engine.predictions:
        by[_label_of(p)].append(p)
    by["px4"] = px4.predictions
    out = {k: [_pdict(p) for p in ps] for k, ps in by.items()}
    return {"scenario": name, "seed": seed, "true_fe_s": m.true_fe_s, "predictions": out, "health": health,
            "samples": len(t), "cpu_pipeline_s": cpu_pipeline}


def _label_of(p) -> str:
    return p.extra.get("predictor") or f"{p.method}{p.order}"


def _pdict(p) -> dict:
    e = p.extra
    return {"t_s": p.t_s, "fe_s": p.fe_s, "fe_lo_s": e.get("fe_lo_s"), "fe_hi_s": e.get("fe_hi_s"),
            "rmt_s": p.rmt_s, "accepted": p.accepted, "reason": p.reason}


# -- aggregation -----------------------------------------------------------------------------
def _err_pct(p, fe_true):
    return None if p["fe_s"] is None else 100.0 * (p["fe_s"] - fe_true) / fe_true


def predictor_metrics(runs: list[dict], key: str) -> dict:
    """Metrics of one predictor over the runs (seeds) of one scenario."""
    runs = [r for r in runs if r["true_fe_s"] is not None]
    if not runs:
        return {"true_fe_s": None, "predictions": [], "note": "the truth never reached the SVT"}
    first = runs[0]
    cov_all, cov_3 = [], []
    al, ra, cra, ph, conv = [], [], [], [], []
    after_mid, from_2 = [], []
    by_minute: dict[int, list[float]] = {}
    for r in runs:
        fe_true = r["true_fe_s"]
        ps = [p for p in r["predictions"][key] if p["t_s"] < fe_true]
        for p in ps:
            inside = p["fe_lo_s"] is not None and p["fe_s"] is not None and p["fe_lo_s"] <= fe_true <= p["fe_hi_s"]
            cov_all.append(inside)
            if p["t_s"] >= 180.0:
                cov_3.append(inside)
            e = _err_pct(p, fe_true)
            ae = math.inf if e is None else abs(e)
            if p["t_s"] >= 0.5 * fe_true:
                after_mid.append(ae)
            if p["t_s"] >= 120.0 - 1e-6:
                from_2.append(ae)
            by_minute.setdefault(int(round(p["t_s"] / 60.0)), []).append(ae)
        al.append(M.alpha_lambda(ps, fe_true, ALPHA, LAMBDA))
        ra.append(M.relative_accuracy(ps, fe_true, LAMBDA))
        cra.append(M.cumulative_relative_accuracy(ps, fe_true))
        ph.append(M.prognostic_horizon(ps, fe_true, ALPHA_PH))
        conv.append(M.convergence(ps, fe_true))

    def mean(x):
        x = [a for a in x if a is not None and math.isfinite(a)]
        return float(np.mean(x)) if x else None

    def share(x):
        return float(np.mean(x)) if x else None

    has_bounds = any(p["fe_lo_s"] is not None for r in runs for p in r["predictions"][key])
    if not has_bounds:  # a point predictor (px4): no calibration to measure
        cov_all, cov_3 = [], []
    return {
        "true_fe_s": first["true_fe_s"],
        "predictions": [{k: p[k] for k in ("t_s", "fe_s", "fe_lo_s", "fe_hi_s", "rmt_s")}
                        for p in first["predictions"][key]],
        "seeds": len(runs),
        "n_predictions": len(cov_all),
        "coverage_90": share(cov_all),
        "coverage_90_after_3min": share(cov_3),
        "alpha_lambda_pass": bool(all(al)),
        "alpha_lambda_pass_rate": share(al),
        "relative_accuracy": mean(ra),
        "cumulative_relative_accuracy": mean(cra),
        "prognostic_horizon_s": mean(ph),
        "convergence": mean(conv),
        "max_abs_error_pct_after_midpoint": max(after_mid) if after_mid else None,
        "max_abs_error_pct_from_2min": max(from_2) if from_2 else None,
        "mean_abs_error_pct_by_minute": {str(k): mean(v) for k, v in sorted(by_minute.items())},
    }


def evaluate(cfg: Config, scenarios=SCENARIOS, seeds: int = 5, estimator: str = "ekf_health", jobs: int = 2,
             workdir: pathlib.Path | None = None, progress=None) -> dict:
    if seeds < 1:
        raise ValueError(f"--seeds = {seeds}: must be >= 1")
    for s in scenarios:
        scenario_setup(s, cfg, 0)  # validates the name
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="uav-prognosis-eval-")
        workdir = pathlib.Path(tmp.name)
    try:
        profile = planned_profile(cfg, pathlib.Path(workdir) / "power_profile.csv")
        job_list = [(s, seed, cfg, estimator, str(profile)) for s in scenarios for seed in range(seeds)]
        t0 = time.perf_counter()
        results = []
        if jobs > 1 and len(job_list) > 1:
            import multiprocessing as mp
            with mp.get_context("fork").Pool(min(jobs, len(job_list))) as pool:
                for r in pool.imap_unordered(run_one, job_list):
                    results.append(r)
                    if progress:
                        progress(len(results), len(job_list))
        else:
            for j in job_list:
                results.append(run_one(j))
                if progress:
                    progress(len(results), len(job_list))
        wall = time.perf_counter() - t0
    finally:
        if tmp is not None:
            tmp.cleanup()
    results.sort(key=lambda r: (r["scenario"], r["seed"]))
    out = {"scenarios": {}, "health": {}}
    for s in scenarios:
        runs = [r for r in results if r["scenario"] == s]
        out["scenarios"][s] = {k: predictor_metrics(runs, k) for k in runs[0]["predictions"]}
        out["health"][s] = runs[0]["health"]
    out["parameters"] = {"seeds": seeds, "estimator": estimator, "alpha": ALPHA, "lambda": LAMBDA,
                         "alpha_prognostic_horizon": ALPHA_PH, "bounds": "5 % and 95 %",
                         "config": cfg.to_dict()}
    out["timing"] = {"wall_s": wall, "jobs": jobs,
                     "cpu_per_sample_us": 1e6 * sum(r["cpu_pipeline_s"] for r in results)
                     / max(1, sum(r["samples"] for r in results))}
    return out


# -- CLI -------------------------------------------------------------------------------------
def register(sub) -> None:
    p = sub.add_parser("evaluate", help="run every predictor over the scenario set and print PHM metrics",
                       description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--config", metavar="FILE", help="YAML configuration (as for simulate)")
    p.add_argument("--seeds", type=int, default=5, metavar="N", help="seeds per scenario (default 5)")
    p.add_argument("--scenarios", default=",".join(SCENARIOS), metavar="LIST",
                   help=f"comma-separated subset of {','.join(SCENARIOS)} (default all)")
    p.add_argument("--estimator", default="ekf_health", choices=("ekf_health", "ekf", "coulomb"),
                   help="estimator all predictors run on (default ekf_health)")
    p.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1), metavar="N",
                   help="worker processes (default 2)")
    p.add_argument("--json", action="store_true", help="print the result as JSON to stdout")
    p.add_argument("--out", metavar="DIR", help="also write evaluate.json and the power profile here")
    p.set_defaults(func=run)


def format_tables(res: dict) -> str:
    lines = []
    hdr = (f"{'scenario':<18} {'predictor':<14} {'cov90':>6} {'cov90>3m':>8} {'a-l':>5} {'RA':>6} {'CRA':>6} "
           f"{'PH [s]':>7} {'conv[s]':>8} {'max|e|>mid':>10} {'max|e|>2m':>9}")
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
                         f"{pct(m['max_abs_error_pct_from_2min'], 9)}")
    lines.append("(cov90: share of the 5-95 % bounds holding the true FE; a-l: alpha-lambda accuracy, alpha 0.2, "
                 "lambda 0.5; max|e|: worst |FE error| in % of the true FE from the midpoint / from minute 2; "
                 "miss: a prediction without an FE in that range)")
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
    scen = tuple(s.strip() for s in a.scenarios.split(",") if s.strip())
    if not scen:
        raise ValueError("--scenarios: empty list")
    if a.jobs < 1:
        raise ValueError(f"--jobs = {a.jobs}: must be >= 1")

    show = not a.json and sys.stderr.isatty()

    def progress(k, n):
        if show:
            print(f"\r{k}/{n} runs", end="", file=sys.stderr, flush=True)
    if a.out:
        from ..report import staged_output
        with staged_output(a.out) as d:
            res = evaluate(cfg, scen, a.seeds, a.estimator, a.jobs, workdir=d, progress=progress)
            (d / "evaluate.json").write_text(dumps(res) + "\n")
    else:
        res = evaluate(cfg, scen, a.seeds, a.estimator, a.jobs, progress=progress)
    if show:
        print("", file=sys.stderr)
    if a.json:
        sys.stdout.write(dumps(res) + "\n")
    else:
        print(format_tables(res))
    return 0
