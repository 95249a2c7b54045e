"""Benchmark: a fleet of N vehicles on one ROS 2 graph (issue 10, item 6).

    .venv/bin/python bench/bench_fleet.py [--vehicles 10] [--rate-hz 10] [--processes]

N namespaced vehicles (simulator + estimator + prognosis each, one OS process per vehicle, or
three with --processes) share one DDS domain on loopback; each vehicle's FE predictions are
compared with its own offline run (the core pipeline on the same simulated flight, on exactly the
samples its estimator received: float32 V and I, times from the integer-ns stamps; and on the
simulator's float64 samples).  Prints per vehicle the predictions compared and the largest relative
differences, then the fleet's wall and CPU time (the machine may be shared: CPU time is the figure that does not depend on the others).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
sys.path.insert(0, str(pathlib.Path(__file__).resolve().parents[1]))

from uav_prognosis.nodes.fleet_graph import run_fleet  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--vehicles", type=int, default=10)
    ap.add_argument("--rate-hz", type=float, default=10.0, help="battery sample rate of every vehicle")
    ap.add_argument("--max-time-s", type=float, default=None, help="shorter missions (default: to the SVT)")
    ap.add_argument("--processes", action="store_true", help="three processes per vehicle")
    ap.add_argument("--domain-id", type=int, default=39)
    ap.add_argument("--no-adapt-resistance", action="store_true",
                    help="the estimators without estimator.adapt_resistance (eq. 14's EKF)")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        cfg = pathlib.Path(d) / "fleet.yaml"
        text = f"mission:\n  sample_rate_hz: {a.rate_hz}\n"
        if a.max_time_s:
            text += f"  max_time_s: {a.max_time_s}\n"
        if a.no_adapt_resistance:
            text += "estimator:\n  adapt_resistance: false\n"
        cfg.write_text(text)
        res = run_fleet(a.vehicles, domain_id=a.domain_id, config=str(cfg), processes=a.processes)
    samples = 0
    for v in res.vehicles:
        samples += v["samples"] or 0
        print(f"{v['namespace']:6} seed {v['seed']:2d}: {v['samples']} samples, {v['predictions_compared']} FE compared, "
              f"max relative difference {100 * v['max_rel_diff']:.1e} % (to the offline run on the samples as "
              f"received; {100 * v['max_rel_diff_float64']:.1e} % on float64 samples), {v['missing']} missing, "
              f"{v['lost']} lost")
    print(f"fleet of {len(res.vehicles)} on ROS_DOMAIN_ID {a.domain_id} ({'3 processes' if a.processes else '1 process'} "
          f"per vehicle, {a.rate_hz:g} Hz): max relative FE difference {100 * res.max_rel_diff:.1e} % to the offline "
          f"run on the samples as received ({100 * res.max_rel_diff_float64:.1e} % to simulate's float64 samples); "
          f"{samples} samples in {res.wall_s:.1f} s wall, {res.cpu_s:.1f} s CPU ({samples / res.cpu_s:,.0f} samples "
          f"per CPU second); load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    return 0 if res.max_rel_diff < 1e-12 and res.max_rel_diff_float64 < 1e-4 else 1


if __name__ == "__main__":
    raise SystemExit(main())
