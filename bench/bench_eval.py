"""Issue 5 figures: calibration, alpha-lambda, the aged and nominal targets, and the cost of each part.

    .venv/bin/python bench/bench_eval.py [--seeds N]

1. Cost on this machine: estimator update per sample (ekf, ekf_health) over a whole
   simulated mission at 100 Hz, and one prediction with its 5-95 % bounds (WLS, model
   under the recent average power, model under the mission power profile).
2. ``uav-prognosis evaluate`` over all scenarios with the ekf_health estimator (the
   calibration table: coverage of the 5-95 % bounds; alpha-lambda pass/fail), and the
   issue's targets: ``aged`` FE error from the midpoint on and coverage after minute 3;
   ``nominal`` model FE from minute 2 under the mission power profile -- with ekf_health
   and with the plain EKF (capacity as configured) -- and per minute with the recent
   average.
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from uav_prognosis.commands.evaluate import format_tables  # noqa: E402
from uav_prognosis.core.estimators import make_estimator  # noqa: E402
from uav_prognosis.core.load import AverageForecast, ProfileForecast  # noqa: E402
from uav_prognosis.core.mission import simulate_mission  # noqa: E402
from uav_prognosis.core.model_predictor import ModelPredictor  # noqa: E402
from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.core.pipeline import OnlinePipeline  # noqa: E402
from uav_prognosis.core.power_profile import PowerProfile  # noqa: E402
from uav_prognosis.core.prognosis import svt_soc  # noqa: E402
from uav_prognosis.evaluation import evaluate  # noqa: E402


def cost(cfg: Config) -> None:
    m = simulate_mission(cfg, None, seed=1)
    tl, vl, il = m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist()
    print(f"estimator update, {len(tl)} samples at 100 Hz (CPU time per sample):")
    for kind in ("ekf", "ekf_health"):
        best = math.inf
        for _ in range(3):
            e = make_estimator(cfg.battery, cfg.estimator, kind)
            up = e.update
            c = time.process_time()
            for t, v, i in zip(tl, vl, il):
                up(t, v, i)
            best = min(best, time.process_time() - c)
        print(f"  {kind:<11} {1e6 * best / len(tl):6.2f} us")
    pipe = OnlinePipeline(cfg, "ekf_health")
    n_half = len(tl) // 2
    for k in range(n_half):
        pipe.step(tl[k], vl[k], il[k])
    s_svt = svt_soc(cfg.battery, cfg.prognosis)
    prof = PowerProfile(m.t_s[::100], (m.current_true_a * m.voltage_true_v)[::100])
    est = pipe.estimator
    t_a = tl[n_half - 1]
    wls = pipe.engine.predictors[0]
    ms = est.model_state()
    ctx = pipe.prognosis.context(ms.soc, ms.soc_var)  # what the engine hands every predictor
    cases = {"wls2 + bounds": lambda: wls.predict(t_a, ctx),
             "model (average) + bounds": lambda: ModelPredictor(cfg.battery, cfg.prognosis, s_svt, AverageForecast())
             .predict(t_a, ctx),
             "model (profile) + bounds": lambda: ModelPredictor(cfg.battery, cfg.prognosis, s_svt,
                                                                ProfileForecast(prof))
             .predict(t_a, ctx)}
    print(f"one prediction at t = {t_a:.0f} s with its 5-95 % bounds (CPU time, best of 5 x 200):")
    for name, f in cases.items():
        p = f()
        best = math.inf
        for _ in range(5):
            c = time.process_time()
            for _ in range(200):
                f()
            best = min(best, (time.process_time() - c) / 200)
        print(f"  {name:<26} {1e6 * best:7.0f} us   (FE {p.fe_s:.0f} s, bounds {p.extra['fe_lo_s']:.0f}-"
              f"{p.extra['fe_hi_s']:.0f} s)")


def targets(res: dict, res_ekf: dict) -> None:
    sc = res["scenarios"]
    print("\ncalibration: share of predictions (before the true FE) whose 5-95 % bounds hold the truth")
    preds = list(next(iter(sc.values())))
    print(f"{'scenario':<18} " + " ".join(f"{p:>13}" for p in preds))
    for s, d in sc.items():
        print(f"{s:<18} " + " ".join(f"{d[p]['coverage_90']:13.2f}" if d[p].get("coverage_90") is not None
                                      else f"{'-':>13}" for p in preds))
    print("\nalpha-lambda accuracy (alpha 0.2, lambda 0.5), pass in every seed / share of seeds")
    for s, d in sc.items():
        print(f"{s:<18} " + " ".join(f"{('pass' if d[p]['alpha_lambda_pass'] else 'FAIL'):>8} {d[p]['alpha_lambda_pass_rate']:.2f}"
                                      if d[p].get("alpha_lambda_pass_rate") is not None else f"{'-':>13}"
                                      for p in preds))
    if "aged" in sc:
        a = sc["aged"]
        print("\ntarget aged (<= 3 % from the midpoint; >= 80 % coverage after minute 3):")
        for p in ("model", "model_profile", "wls1", "wls2", "px4"):
            e, c = a[p]["max_abs_error_pct_after_midpoint"], a[p]["coverage_90_after_3min"]
            ok = e is not None and e <= 3.0 and c is not None and c >= 0.8
            cs = f"{c:.2f}" if c is not None else "-- (no bounds)"
            print(f"  {p:<14} max |FE error| from the midpoint {e:6.2f} %   coverage after 3 min "
                  f"{cs}   {'MET' if ok else 'missed'}")
    if "nominal" in sc:
        print("\ntarget nominal (model FE within 1 % from minute 2 under the mission power profile):")
        for label, r in (("ekf_health", res), ("ekf (capacity as configured)", res_ekf)):
            if r is None or "nominal" not in r["scenarios"]:
                continue
            e = r["scenarios"]["nominal"]["model_profile"]["max_abs_error_pct_from_2min"]
            print(f"  estimator {label:<30} max |FE error| from minute 2: {e:.2f} %   {'MET' if e <= 1.0 else 'missed'}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    a = ap.parse_args()
    cfg = Config()
    cost(cfg)
    print(f"\nuav-prognosis evaluate, {a.seeds} seeds per scenario, estimator ekf_health:")
    res = evaluate(cfg, seeds=a.seeds, estimator="ekf_health", jobs=a.jobs)
    print(format_tables(res))
    res_ekf = evaluate(cfg, scenarios=("nominal",), seeds=a.seeds, estimator="ekf", jobs=a.jobs)
    targets(res, res_ekf)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
