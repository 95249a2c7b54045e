#!/usr/bin/env python3
"""Benchmark of the algorithm core against the figures issue 2 asks for.

Usage:  .venv/bin/python bench/bench_core.py [--seeds 5] [--quick]

Prints:
  1. SoC RMSE of the EKF (default and paper profiles) and of Coulomb counting, nominal
     mission with noise, over several seeds;
  2. wrong initial SoC (truth 0.7, estimator believes 1.0): when the EKF error falls
     below 0.03 for good, and the Coulomb-counting error;
  3. FE prediction error per order and minute (nominal, seed 0), with the paper's Fig. 15
     description beside it;
  4. the aged case (true SoH 0.85, resistance x1.3, estimator nominal);
  5. estimator update cost per sample in microseconds (ours and filterpy's EKF);
  6. wall time of a full `uav-prognosis simulate --out DIR` run.
"""
from __future__ import annotations

import argparse
import math
import os
import pathlib
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_prognosis.core.ekf_adaptive import ResistanceEKF  # noqa: E402
from uav_prognosis.core.estimators import BatteryEKF, CoulombCounter  # noqa: E402
from uav_prognosis.core.experiment import run_experiment  # noqa: E402
from uav_prognosis.core.metrics import rmse  # noqa: E402
from uav_prognosis.core.mission import Truth, simulate_mission  # noqa: E402
from uav_prognosis.core.params import Config, EstimatorParams, MissionParams  # noqa: E402


def soc_track(est, m):
    """The estimate per sample; a sample the estimator skips or withholds (issue 12's sample gate and spike
    hold: the simulator's own current-sensor spikes) holds the last estimate."""
    out, last = [], math.nan
    for t, v, i in zip(m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist()):
        e = est.update(t, v, i)
        last = e.soc if e is not None else last
        out.append(last)
    return np.array(out)


def section_rmse(seeds):
    cfg = Config()
    rows = {"ekf (default: R adapted)": [], "ekf, R fixed (eq. 14)": [], "ekf (paper profile, eq. 15)": [],
            "coulomb counting": []}
    for s in seeds:
        m = simulate_mission(cfg, seed=s)
        rows["ekf (default: R adapted)"].append(rmse(soc_track(ResistanceEKF(cfg.battery, cfg.estimator), m),
                                                     m.soc_true))
        rows["ekf, R fixed (eq. 14)"].append(rmse(soc_track(BatteryEKF(cfg.battery, cfg.estimator), m), m.soc_true))
        rows["ekf (paper profile, eq. 15)"].append(
            rmse(soc_track(BatteryEKF(cfg.battery, EstimatorParams(profile="paper")), m), m.soc_true))
        rows["coulomb counting"].append(rmse(soc_track(CoulombCounter(cfg.battery, cfg.estimator), m), m.soc_true))
    print(f"\n1. SoC RMSE, nominal mission, noise on, seeds {list(seeds)} (target EKF <= 0.01)")
    for k, v in rows.items():
        print(f"   {k:<30} mean {np.mean(v):.5f}  max {np.max(v):.5f}")


def section_wrong_soc(seeds):
    cfg = Config()
    print("\n2. truth starts at SoC 0.7, estimator believes 1.0 (target: EKF < 0.03 within 120 s)")
    for s in seeds:
        m = simulate_mission(cfg, Truth(initial_soc=0.7), seed=s)
        cc = np.abs(soc_track(CoulombCounter(cfg.battery, cfg.estimator), m) - m.soc_true)
        after = m.t_s >= 120
        for name, est in (("EKF", ResistanceEKF(cfg.battery, cfg.estimator)),
                          ("EKF, R fixed", BatteryEKF(cfg.battery, cfg.estimator))):
            err = np.abs(soc_track(est, m) - m.soc_true)
            bad = np.nonzero(err >= 0.03)[0]
            t_ok = m.t_s[bad[-1] + 1] if bad.size else 0.0
            print(f"   seed {s}: {name} error < 0.03 for good from t = {t_ok:6.2f} s; max error after 120 s "
                  f"{err[after].max():.4f}")
        print(f"   seed {s}: Coulomb counting error after 120 s {cc[after].min():.4f}..{cc[after].max():.4f}")


def fe_table(res, label):
    fe = res.mission.true_fe_s
    print(f"\n   {label}: true FE {fe:.1f} s ({fe / 60:.2f} min)")
    print(f"   {'t [min]':>7} {'FE1 [s]':>8} {'err1':>7} {'FE2 [s]':>8} {'err2':>7}")
    by_t = {}
    for p in res.primary.predictions:
        by_t.setdefault(p.t_s, {})[p.order] = p
    worst2_from8 = 0.0
    for t in sorted(by_t):
        if t > fe:
            break
        cells = []
        for o in (1, 2):
            p = by_t[t].get(o)
            if p is None or p.fe_s is None:
                cells.append(f"{(p.reason if p else '-'):>8} {'':>7}")
            else:
                e = (p.fe_s - fe) / fe
                cells.append(f"{p.fe_s:8.1f} {100 * e:+6.1f}%")
                if o == 2 and t >= 480:
                    worst2_from8 = max(worst2_from8, abs(e))
        print(f"   {t / 60:7.0f} {cells[0]} {cells[1]}")
    return worst2_from8


def section_fe(quick):
    print("\n3. FE predictions, nominal mission, noise on, EKF (target: order 2 within 5 % from minute 8)")
    w = fe_table(run_experiment(Config(), seed=0, estimators=("ekf",)), "seed 0")
    print(f"   worst |error| of order 2 from minute 8 to the true FE: {100 * w:.2f} %")
    worst = []
    for s in range(1, 4 if quick else 11):
        res = run_experiment(Config(), seed=s, estimators=("ekf",))
        fe = res.mission.true_fe_s
        worst.append(max(abs(p.fe_s - fe) / fe if p.fe_s else 1.0 for p in res.primary.predictions
                         if p.order == 2 and 480 <= p.t_s <= fe))
    print(f"   over seeds 1..{len(worst)}: worst order-2 error from minute 8: max {100 * max(worst):.2f} %, "
          f"mean {100 * np.mean(worst):.2f} %")
    print("   paper, Fig. 15: order 1 closer in the first predictions (1-4 min); order 2 approaches the real FE "
          "from minute 6 on, closest at minute 8.")
    cfg90 = Config(mission=MissionParams(segment_s=90.0))
    w90 = fe_table(run_experiment(cfg90, seed=0, estimators=("ekf",)),
                   "sensitivity: same mission with 90 s speed segments (default 60 s)")
    print(f"   worst |error| of order 2 from minute 8 with 90 s segments: {100 * w90:.2f} %")


def section_aged():
    print("\n4. aged pack unknown to the estimator (true SoH 0.85, resistance x1.3), seed 0")
    res = run_experiment(Config(), Truth(soh=0.85, resistance_scale=1.3), seed=0, estimators=("ekf", "coulomb"))
    print(f"   SoC RMSE: EKF {rmse(res.runs['ekf'].soc, res.mission.soc_true):.4f}, "
          f"Coulomb counting {rmse(res.runs['coulomb'].soc, res.mission.soc_true):.4f}")
    fe_table(res, "aged")


def section_cost():
    cfg = Config(mission=MissionParams(max_time_s=600.0))
    m = simulate_mission(cfg, seed=0)
    t, v, i = m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist()
    print(f"\n5. estimator update cost per sample ({len(t)} samples, one core; target <= 10 us)")
    for name, mk in [("EKF, R adapted (default)", lambda: ResistanceEKF(cfg.battery, cfg.estimator)),
                     ("EKF, R fixed (scalar)", lambda: BatteryEKF(cfg.battery, cfg.estimator)),
                     ("Coulomb counting", lambda: CoulombCounter(cfg.battery, cfg.estimator))]:
        best = math.inf
        for _ in range(3):
            e = mk()
            upd = e.update
            t0 = time.perf_counter()
            for a, b, c in zip(t, v, i):
                upd(a, b, c)
            best = min(best, time.perf_counter() - t0)
        print(f"   {name:<26} {1e6 * best / len(t):6.2f} us/sample")
    from filterpy.kalman import ExtendedKalmanFilter

    from uav_prognosis.core.battery import OCV
    ocv = OCV(cfg.battery)
    f = ExtendedKalmanFilter(2, 1, 1)
    f.x = np.array([[1.0], [0.0]])
    f.F = np.diag([1.0, math.exp(-0.01 / 30)])
    f.B = np.array([[-0.01 / (3600 * 11)], [0.0002]])
    f.Q = np.diag([1e-9, 1e-6])
    f.R = np.array([[0.01]])
    n = 5000
    t0 = time.perf_counter()
    for k in range(n):
        f.predict(u=np.array([[i[k]]]))
        f.update(np.array([[v[k]]]), lambda x: np.array([[ocv.slope(x[0, 0]), -1.0]]),
                 lambda x: np.array([[ocv.voltage(x[0, 0]) - x[1, 0]]]))
    print(f"   {'filterpy EKF (reference)':<26} {1e6 * (time.perf_counter() - t0) / n:6.2f} us/sample")


def section_wall():
    with tempfile.TemporaryDirectory() as d:
        exe = pathlib.Path(sys.executable).with_name("uav-prognosis")
        cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "uav_prognosis.cli"]
        t0 = time.perf_counter()
        r = subprocess.run([*cmd, "simulate", "--out", os.path.join(d, "out")], capture_output=True, text=True)
        dt = time.perf_counter() - t0
    print(f"\n6. `uav-prognosis simulate --out DIR` (mission, 2 estimators x 2 orders, CSV, 9 figures): "
          f"{dt:.1f} s wall (target < 30 s), exit {r.returncode}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--quick", action="store_true")
    a = ap.parse_args()
    seeds = range(2 if a.quick else a.seeds)
    section_rmse(seeds)
    section_wrong_soc(seeds)
    section_fe(a.quick)
    section_aged()
    section_cost()
    section_wall()
    return 0


if __name__ == "__main__":
    sys.exit(main())
