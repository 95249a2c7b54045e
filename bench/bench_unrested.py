"""A start that is not at rest, simulated: the SoC error at take-off with and without the unrested start.

    .venv/bin/python bench/bench_unrested.py [--json] [--seeds N] [--rate-hz R]

The reference pack (4S 11 Ah, the simulator's equivalent circuit) flies 300 s at 25 A from SoC 0.70
(not logged), rests ``rest`` seconds (not logged), then the log starts: ``idle`` seconds at 0.5 A
(ground idle, 10 Hz, voltage noise 0.05 V, current noise 0.3 A) and 120 s at 25 A.  Each log is set
up as ``replay`` sets it up (initial SoC from the first voltage through the OCV) and run with the
default EKF, once with ``estimator.unrested_start: false`` (off) and once with the defaults.  Printed:
the initial SoC's error and the worst |SoC error| from the first loaded sample on.

    .venv/bin/python bench/bench_unrested.py --real-flights [MEAN,STD ...]

The alternative that was not taken, on the real flights (``bench/bench_flights.py``'s scoring, ekf +
the default predictor): V_d started with the given mean and standard deviation [V per 4 cells] and
kept through take-off, the initial SoC shifted to match the mean (default: 0,0.05 = today's start,
0,0.15 and 0.14,0.05).
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
from types import SimpleNamespace

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_prognosis.core.battery import LiPoBattery  # noqa: E402
from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.core.pipeline import run_offline  # noqa: E402
from uav_prognosis.log_replay import prepare  # noqa: E402
from uav_prognosis.logs.base import BatteryLog  # noqa: E402

RATE_HZ = 10.0
LOAD_A = 25.0
IDLE_A = 0.5
CASES = ((10.0, 5.0), (10.0, 12.0), (10.0, 20.0), (10.0, 30.0), (10.0, 40.0), (10.0, 60.0), (30.0, 30.0),
         (60.0, 40.0), (120.0, 30.0), (3600.0, 20.0), (3600.0, 60.0))


def unrested_log(rest_s: float, idle_s: float, flight_s: float = 120.0, seed: int = 1, rate_hz: float = RATE_HZ):
    """(BatteryLog, true SoC per row, index of the first loaded row) of the flight described above."""
    b = Config().battery
    pack = LiPoBattery(b, soc0=0.70)
    dt = 1.0 / rate_hz
    for _ in range(int(300 * rate_hz)):
        pack.step(LOAD_A, dt)
    for _ in range(int(rest_s * rate_hz)):
        pack.step(0.0, dt)
    rng = np.random.default_rng(seed)
    n_idle = int(idle_s * rate_hz)
    rows = []
    for k in range(n_idle + int(flight_s * rate_hz)):
        cur = IDLE_A if k < n_idle else LOAD_A
        rows.append((k * dt, pack.terminal_voltage(cur) + rng.normal(0.0, 0.05), cur + rng.normal(0.0, 0.3), pack.soc))
        pack.step(cur, dt)
    t, v, i, soc = (np.array(c) for c in zip(*rows))
    return BatteryLog(t, v, i, "csv", "simulated unrested start", cells=b.cells, capacity_ah=b.capacity_ah), soc, n_idle


def replay_args() -> SimpleNamespace:
    return SimpleNamespace(config=None, capacity_ah=None, cells=None, chemistry=None, initial_soc=None,
                           svt_v_per_cell=None, threshold_soc=None)


def replay(log: BatteryLog, **estimator):
    """replay's own set-up (initial SoC from the first voltage) and pipeline: (cfg, soc0, OfflineRun)."""
    cfg, soc0, _notes, _src = prepare(log, replay_args())
    if estimator:
        cfg = cfg.with_overrides({"estimator": estimator})
    return cfg, soc0, run_offline(cfg, log.t_s, log.voltage_v, log.current_a, initial_soc=soc0)


def worst_after(run, soc: np.ndarray, k: int) -> float:
    """Worst |SoC error| from row k on."""
    return float(np.max(np.abs(run.soc[k:] - soc[k:])))


def real_flights(priors) -> None:
    """Print bench_flights' ekf row per flight for each V_d prior (mean, std) kept through take-off."""
    import importlib.util

    import uav_prognosis.core.pipeline as pipeline
    from uav_prognosis.core.battery import OCV
    spec = importlib.util.spec_from_file_location("bench_flights", ROOT / "bench" / "bench_flights.py")
    bf = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(bf)
    prep0, make0 = bf.prepare, pipeline.make_estimator
    try:
        for mean, std in priors:
            def prep(log, a, mean=mean, std=std):
                cfg, soc0, notes, src = prep0(log, a)
                b, k = cfg.battery, cfg.battery.cells / 4.0
                ocv = OCV(b)
                soc0 = ocv.soc_from_voltage(ocv.voltage(soc0) + mean * k)
                est = cfg.estimator.replace(initial_vd_std_v=max(std * k, 1e-6), unrested_start=False)
                return cfg.with_overrides({"estimator": est.to_dict()}), soc0, notes, src

            def make(battery, est, kind=None, initial_soc=None, mean=mean):
                e = make0(battery, est, kind, initial_soc)
                e.v_d = mean * battery.cells / 4.0
                return e
            bf.prepare, pipeline.make_estimator = prep, make
            print(f"V_d prior mean {mean:g} V, std {std:g} V (per 4 cells), kept through take-off:")
            for r in bf.score_all(bf.FLIGHTS, None, ("ekf",)):
                e = r["estimators"]["ekf"]
                ev = e["event_error_s"]
                evs = "-" if r["threshold_t_s"] is None else ("none" if ev is None else f"{ev:+.0f}")
                rul = e["rul"].get(bf.default_predictor())
                print(f"  {r['flight']:<12} SoC worst {e['soc_worst']:.3f}  event {evs:>5} s  RUL "
                      + ("/".join("-" if x is None else f"{x:+.0f}" for x in rul) if rul else "-"))
    finally:
        bf.prepare, pipeline.make_estimator = prep0, make0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--seeds", type=int, default=1, help="noise seeds 1..N (one row each)")
    ap.add_argument("--rate-hz", type=float, default=RATE_HZ, help="sample rate of the log")
    ap.add_argument("--real-flights", nargs="*", metavar="MEAN,STD",
                    help="the V_d prior through take-off on the real flights (see above)")
    a = ap.parse_args(argv)
    if a.real_flights is not None:
        real_flights([tuple(float(x) for x in p.split(",")) for p in a.real_flights]
                     or [(0.0, 0.05), (0.0, 0.15), (0.14, 0.05)])
        return 0
    rows = []
    for rest_s, idle_s in CASES:
        for seed in range(1, a.seeds + 1):
            log, soc, k = unrested_log(rest_s, idle_s, seed=seed, rate_hz=a.rate_hz)
            _, soc0, off = replay(log, unrested_start=False)
            _, _, on = replay(log)
            rows.append({"rest_s": rest_s, "idle_s": idle_s, "seed": seed, "initial_soc_error": soc0 - soc[0],
                         "worst_from_load_off": worst_after(off, soc, k),
                         "worst_from_load_on": worst_after(on, soc, k)})
    if a.json:
        print(json.dumps(rows, indent=1))
        return 0
    print(f"{a.rate_hz:g} Hz; worst |SoC error| from take-off without (off) and with the unrested start (on)")
    print(f"{'rest s':>7} {'idle s':>7} {'seed':>5} {'SoC0 error':>10} {'off':>7} {'on':>7}")
    for r in rows:
        print(f"{r['rest_s']:>7.0f} {r['idle_s']:>7.0f} {r['seed']:>5} {r['initial_soc_error']:>+10.3f} "
              f"{r['worst_from_load_off']:>7.3f} {r['worst_from_load_on']:>7.3f}")
    worse = sum(r["worst_from_load_on"] > r["worst_from_load_off"] for r in rows)
    print(f"{len(rows)} runs: {worse} worse with the unrested start")
    return 0


if __name__ == "__main__":
    sys.exit(main())
