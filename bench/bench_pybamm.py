"""Issue 9 item 2/3 figures: every predictor on a PyBaMM pack (a battery that is not our model).

    .venv/bin/python bench/bench_pybamm.py [--seeds N] [--sets Ai2020,Marquis2019] [--estimators ekf,ekf_health]
        [--config FILE]

Runs ``uav-prognosis evaluate --truth pybamm`` over nominal, aged, cold, hot (and the
high-resistance and sensor scenarios with --all) on each parameter set, per estimator, and prints
per set x scenario x predictor: the worst |FE error| from the flight's midpoint (% of the true FE),
the coverage of the 5-95 % bounds after minute 3, and the targets (default predictor within 3 %
from the midpoint and >= 80 % coverage on nominal/aged, within 5 % on cold/hot); then the
threshold events fired while the true SoC was above 0.25 (high_resistance: the target is none).
Solved flights are cached (uav_prognosis/truth/pybamm_truth.py), so a second run takes a minute.
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import time

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from uav_prognosis.core.params import Config, load_config  # noqa: E402
from uav_prognosis.evaluation import evaluate  # noqa: E402

MAIN = ("nominal", "aged", "cold", "hot")
EXTRA = ("high_resistance", "real_sensors", "held_fields", "telemetry_1hz", "current_offset", "current_gain_neg")


def fmt(x, pct=True):
    if x is None:
        return "     -"
    if x != x or x == float("inf"):
        return "  miss"
    return f"{x:5.2f}%" if pct else f"{x:6.2f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=2)
    ap.add_argument("--sets", default="Ai2020,Marquis2019")
    ap.add_argument("--estimators", default="ekf,ekf_health")
    ap.add_argument("--all", action="store_true", help="also the high-resistance and sensor scenarios")
    ap.add_argument("--jobs", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--config", default=None, help="a parameter file (YAML, as replay's --config)")
    ap.add_argument("--capacity-known", action="store_true",
                    help="the estimator is given each pack's true capacity with a measured one's sigma (0.03): "
                         "a logbook or a capacity test, the oracle of what a capacity from outside the flight gives")
    a = ap.parse_args()
    sets = tuple(s for s in a.sets.split(",") if s)
    scen = MAIN + (EXTRA if a.all else ("high_resistance",))
    cfg = load_config(a.config) if a.config else Config()
    for est in a.estimators.split(","):
        c0, w0 = time.process_time(), time.perf_counter()
        res = evaluate(cfg, scen, seeds=a.seeds, estimator=est, jobs=a.jobs, truth="pybamm", pybamm_sets=sets,
                       capacity_known=a.capacity_known)
        sc = res["scenarios"]
        preds = [p for p in next(iter(sc.values()))]
        print(f"\nestimator {est}, {a.seeds} seeds, PyBaMM SPMe + lumped thermal "
              f"({time.perf_counter() - w0:.0f} s wall, {time.process_time() - c0:.0f} s CPU in this process; "
              f"machine shared)")
        print("max |FE error| from the midpoint / coverage of the 5-95 % bounds after minute 3 "
              "(model: and the bounds' median width over the true remaining time after minute 3)")
        print(f"{'set':<12} {'scenario':<16} {'true FE':>8} " + " ".join(f"{p:>16}" for p in preds))
        for key, d in sc.items():
            name, _, ps = key.partition("@")
            ps = ps or sets[0]
            fe = next((m["true_fe_s"] for m in d.values() if m.get("true_fe_s")), None)
            if fe is None:
                print(f"{ps:<12} {name:<16} {'none':>8}  (the pack never reached the SVT: it collapsed under the load)")
                continue
            cells = []
            for p in preds:
                m = d[p]
                cells.append(f"{fmt(m.get('max_abs_error_pct_after_midpoint'))}/{fmt(m.get('coverage_90_after_3min'), False)}")
            w = d.get("model", {}).get("median_bound_width_rel_after_3min")
            print(f"{ps:<12} {name:<16} {fe:8.0f} " + " ".join(f"{c:>16}" for c in cells)
                  + (f"   w90/RMT {w:.2f}" if w is not None else ""))
        print("threshold events (svt_reached, end_of_discharge_reached) while the true SoC > 0.25:")
        for key, evs in res["events"].items():
            early = [e for e in evs if e["name"] in ("svt_reached", "end_of_discharge_reached") and e["soc_true"] > 0.25]
            if early or key.startswith("high_resistance"):
                first = min(early, key=lambda e: -e["soc_true"]) if early else None
                print(f"  {key:<28} {len(early)} over {a.seeds} seeds" +
                      (f" (highest true SoC {first['soc_true']:.2f}: {first['name']} at {first['t_s']:.0f} s)"
                       if first else ""))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
