"""The evaluation harness behind ``uav-prognosis evaluate``: scenarios x seeds x predictors, PHM metrics.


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

import dataclasses
import math
import pathlib
import tempfile
import time

import numpy as np

from .core import metrics as M
from .core.health import health_of
from .core.mission import Truth, simulate_mission
from .core.params import Config
from .core.pipeline import OnlinePipeline
from .core.power_profile import PowerProfile, write_power_profile
from .core.predictor_base import build_predictors
from .truth import scenarios as _sc
from .truth.scenarios import BASE as SCENARIOS
from .truth.scenarios import (
    scenario_flight,
    scenario_names,
    wind_steps,  # noqa: F401  (decimate, wind_steps: kept importable from here)
)

PREDICTORS = ("wls1", "wls2", "model", "model_profile", "px4")
ALPHA, LAMBDA, ALPHA_PH = 0.2, 0.5, 0.05


def scenario_setup(name: str, cfg: Config, seed: int):
    """(truth-side config, Truth, disturbance, input rate [Hz] or None) of a scenario on the built-in
    simulator (without its sensor faults: truth.scenarios.scenario_flight applies those)."""
    cfg_s, _, spec, dist, _, rate = _sc.scenario_setup(name, cfg, seed)
    return cfg_s, spec.truth, dist, rate


def planned_profile(cfg: Config, path: pathlib.Path) -> pathlib.Path:
    """The mission plan's power profile: a noiseless run of the configured mission, as a file."""
    m = simulate_mission(cfg, Truth(), seed=0, noise=False)
    write_power_profile(path, m.t_s, m.current_true_a * m.voltage_true_v, step_s=1.0)
    return path


def capacity_known(cfg: Config, true_soh: float) -> Config:
    """What the estimator believes when the pack's capacity comes from outside the flight (a logbook, a
    capacity test: ``fit``'s σ): the true pack's C_T, ``battery.capacity_rel_std`` = the measured one."""
    from .core.fitting import MEASURED_CAPACITY_REL_STD
    return dataclasses.replace(cfg, battery=cfg.battery.replace(soh=cfg.battery.soh * true_soh,
                                                                capacity_rel_std=MEASURED_CAPACITY_REL_STD))


def run_one(job) -> dict:
    """One scenario and seed: simulate, run every predictor, return its predictions."""
    name, seed, cfg, estimator, profile_path, truth = job[:6]
    truth = truth or {"model": "ecm"}
    sf = scenario_flight(name, cfg, seed, truth["model"], truth.get("set", "Ai2020"), truth.get("pybamm_model", "SPMe"))
    m, cfg = sf.mission, sf.cfg
    if truth.get("capacity_known"):
        cfg = capacity_known(cfg, m.truth.soh)
    t, v, i = sf.t_s, sf.voltage_v, sf.current_a
    profile = PowerProfile.from_csv(profile_path) if profile_path else None
    names = [k for k in PREDICTORS if k != "model_profile" or profile is not None]
    pipe = OnlinePipeline(cfg, estimator, predictors=build_predictors(cfg, names, power_profile=profile))
    health = []
    next_h = 60.0
    c0 = time.process_time()
    temps = sf.temperature_c.tolist() if sf.temperature_c is not None else [math.nan] * len(t)
    for tk, vk, ik, ck in zip(t.tolist(), v.tolist(), i.tolist(), temps):
        out = pipe.step(tk, vk, ik, ck)
        if out is not None and out.t_rel_s >= next_h:
            h = health_of(pipe.estimator)
            if h is not None:
                health.append({"t_s": out.t_rel_s, "soh": h.soh, "capacity_ah": h.capacity_ah,
                               "capacity_std_ah": h.capacity_std_ah, "r_int_ohm": h.r_int_ohm,
                               "r_scale": h.rho})
            next_h += 60.0
    cpu_pipeline = time.process_time() - c0
    by = {k: [] for k in names}
    for p in pipe.engine.predictions:
        by[p.extra["predictor"]].append(p)
    out = {k: [_pdict(p) for p in ps] for k, ps in by.items()}
    key = name if not truth.get("suffix") else f"{name}@{truth['set']}"
    return {"scenario": key, "seed": seed, "true_fe_s": m.true_fe_s, "predictions": out, "health": health,
            "samples": len(t), "cpu_pipeline_s": cpu_pipeline, "events": _events(pipe, m)}


def _events(pipe, m) -> list:
    """The estimator's threshold events with the true SoC at each (an SVT/EoD event while the pack
    is still well charged is the sag read as an empty pack)."""
    out = []
    for e in getattr(pipe.engine, "events", []):
        k = min(len(m.t_s) - 1, int(np.searchsorted(m.t_s, e.t_s)))
        out.append({"t_s": e.t_s, "name": e.name, "soc_true": float(m.soc_true[k])})
    return out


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
    cov_all, cov_3, width_3 = [], [], []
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
                if p["fe_lo_s"] is not None and p["fe_hi_s"] is not None:
                    width_3.append((p["fe_hi_s"] - p["fe_lo_s"]) / (fe_true - p["t_s"]))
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
        cov_all, cov_3, width_3 = [], [], []
    return {
        "true_fe_s": first["true_fe_s"],
        "predictions": [{k: p[k] for k in ("t_s", "fe_s", "fe_lo_s", "fe_hi_s", "rmt_s")}
                        for p in first["predictions"][key]],
        "seeds": len(runs),
        "n_predictions": len(cov_all),
        "coverage_90": share(cov_all),
        "coverage_90_after_3min": share(cov_3),
        # the 5-95 % bounds' width over the true remaining time, median of the predictions after minute 3
        "median_bound_width_rel_after_3min": float(np.median(width_3)) if width_3 else None,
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


def pool_context():
    """The multiprocessing context of evaluate's workers: never "fork".  A forked child inherits the
    parent's locks but not its threads; with DDS threads in the parent (rclpy initialised: ``demo``, a
    test, a node process) a lock held by one of them at the fork stays held in the child for ever.
    "forkserver" forks the workers from a clean single-threaded server (spawn where there is none)."""
    import multiprocessing as mp
    return mp.get_context("forkserver" if "forkserver" in mp.get_all_start_methods() else "spawn")


def evaluate(cfg: Config, scenarios=SCENARIOS, seeds: int = 5, estimator: str | None = None, jobs: int = 2,
             workdir: pathlib.Path | None = None, progress=None, truth: str = "ecm",
             pybamm_sets=("Ai2020", "Marquis2019"), pybamm_model: str = "SPMe", capacity_known: bool = False) -> dict:
    """``truth``: "ecm" (the built-in simulator) or "pybamm" (each scenario on each of ``pybamm_sets``).
    ``estimator``: the kind every predictor runs on (None: ``cfg.estimator.kind``, as replay and simulate).
    ``capacity_known``: the estimator is given each pack's true capacity with a measured one's σ
    (:func:`capacity_known`: a logbook or a capacity test; the benches' oracle), not the new pack's."""
    if estimator is None:
        estimator = cfg.estimator.kind
    if seeds < 1:
        raise ValueError(f"--seeds = {seeds}: must be >= 1")
    for s in scenarios:
        if s not in scenario_names(truth):
            raise ValueError(f"scenario {s!r}: allowed {', '.join(scenario_names(truth))}")
    if truth == "pybamm":
        from .truth.pybamm_truth import PybammPack, estimator_config
        truths = [{"model": "pybamm", "set": ps, "pybamm_model": pybamm_model, "suffix": k > 0}
                  for k, ps in enumerate(pybamm_sets)]
        for tr in truths:  # characterise each set once (cached) before the workers start
            estimator_config(cfg, PybammPack(tr["set"], pybamm_model))
    else:
        truths = [{"model": "ecm"}]
    if capacity_known:
        truths = [{**tr, "capacity_known": True} for tr in truths]
    tmp = None
    if workdir is None:
        tmp = tempfile.TemporaryDirectory(prefix="uav-prognosis-eval-")
        workdir = pathlib.Path(tmp.name)
    try:
        profile = planned_profile(cfg, pathlib.Path(workdir) / "power_profile.csv")
        job_list = [(s, seed, cfg, estimator, str(profile), tr) for tr in truths for s in scenarios
                    for seed in range(seeds)]
        t0 = time.perf_counter()
        results = []
        if jobs > 1 and len(job_list) > 1:
            with pool_context().Pool(min(jobs, len(job_list))) as pool:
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
    # the predictor replay, simulate and the prognosis node answer with (prognosis.default_predictor)
    out = {"default_predictor": cfg.prognosis.default_predictor, "scenarios": {}, "health": {}, "events": {}}
    keys = list(dict.fromkeys(r["scenario"] for r in sorted(results, key=lambda r: (
        [tr.get("set") for tr in truths].index(r["scenario"].split("@")[1]) if "@" in r["scenario"] else 0,
        scenarios.index(r["scenario"].split("@")[0])))))
    for s in keys:
        runs = [r for r in results if r["scenario"] == s]
        out["scenarios"][s] = {k: predictor_metrics(runs, k) for k in runs[0]["predictions"]}
        out["health"][s] = runs[0]["health"]
        out["events"][s] = [e for r in runs for e in r["events"]]
    out["parameters"] = {"seeds": seeds, "estimator": estimator, "truth": truth, "capacity_known": capacity_known,
                         **({"pybamm_sets": list(pybamm_sets), "pybamm_model": pybamm_model} if truth == "pybamm"
                            else {}),
                         "alpha": ALPHA, "lambda": LAMBDA,
                         "alpha_prognostic_horizon": ALPHA_PH, "bounds": "5 % and 95 %",
                         "config": cfg.to_dict()}
    out["timing"] = {"wall_s": wall, "jobs": jobs,
                     "cpu_per_sample_us": 1e6 * sum(r["cpu_pipeline_s"] for r in results)
                     / max(1, sum(r["samples"] for r in results))}
    return out


# -- CLI -------------------------------------------------------------------------------------
