#!/usr/bin/env python3
"""Replay throughput on one core for a 20-minute 100 Hz flight (issue 4 targets).

Usage:  .venv/bin/python bench/bench_replay.py [--minutes 20] [--rate-hz 100] [--repeat 3]

The flight is the paper's simulated mission (noise on), cut to the first
``--minutes``, written as a plain CSV and as rosbag2 bags (sqlite3 and mcap).  The
timed part is what ``uav-prognosis replay INPUT --json`` does minus printing: read
and clean the log, set up the pack, run the estimator and the prognosis, build the
summary.  Time is the process's CPU time (``time.process_time``, pinned to one core),
so other load on the machine does not count against it; wall time is shown too.
Best of ``--repeat`` runs; the split read / pipeline is shown.

Targets: plain CSV >= 200,000 samples/s, rosbag2 >= 50,000 messages/s.

``--big [ROWS]`` (default 10,000,000): issue 12's big-file target instead, peak memory <= 500 MB at
>= 200,000 samples/s.  A 200 Hz plain CSV of ROWS rows (``logs.synthetic.write_long_flight_csv``,
100 Ah 4S, written once into ``--cache``) replayed by ``uav-prognosis replay`` in a child process
per mode: ``--json``, ``--out DIR --no-mcap``, ``--out DIR`` (with the results MCAP); printed per
mode: peak RSS (the child's own VmHWM), CPU time (user + system of the child), wall time,
samples per CPU second, and the load average before and after (the machine is shared).
"""
from __future__ import annotations

import argparse
import os
import pathlib
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--rate-hz", type=float, default=100.0)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--big", type=int, nargs="?", const=10_000_000, metavar="ROWS",
                    help="the big-file bench: peak memory and speed of replay on a ROWS-row CSV")
    ap.add_argument("--cache", default=os.path.expanduser("~/.cache/uav_prognosis/bench"),
                    help="where --big keeps its generated CSV (default %(default)s)")
    ap.add_argument("--modes", default="json,out-no-mcap,out", help="--big: which replay modes")
    a = ap.parse_args(argv)
    if a.big:
        return big(a.big, pathlib.Path(a.cache), a.modes.split(","))
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})  # one core
    except (AttributeError, OSError):
        pass
    from uav_prognosis.core.mission import simulate_mission
    from uav_prognosis.core.params import Config
    from uav_prognosis.log_replay import prepare, replay_log
    from uav_prognosis.logs import read_log
    from uav_prognosis.logs.base import finalize
    from uav_prognosis.logs.rosbag import write_battery_bag
    from uav_prognosis.logs.synthetic import write_plain_csv

    base = Config()
    cfg = base.with_overrides({"mission": {"sample_rate_hz": a.rate_hz, "stop": "eod",
                                           "max_time_s": max(60.0 * a.minutes, 10.0)}})
    t0 = time.perf_counter()
    m = simulate_mission(cfg, seed=0)
    n = int((m.t_s <= 60.0 * a.minutes + 1e-9).sum())
    log = finalize(m.t_s[:n], m.voltage_v[:n], m.current_a[:n], fmt="csv", source="sim", cells=4,
                   capacity_ah=cfg.battery.capacity_ah)
    print(f"flight: {n} samples, {log.duration_s / 60:.1f} min at {a.rate_hz:g} Hz "
          f"(simulated in {time.perf_counter() - t0:.1f} s)")
    opts = argparse.Namespace(config=None, capacity_ah=cfg.battery.capacity_ah, cells=4, chemistry=None,
                              initial_soc=None, svt_v_per_cell=None, threshold_soc=None)

    clock = time.process_time

    def replay(path, fmt):
        w = time.perf_counter()
        t = clock()
        lg = read_log(path, fmt)
        t_read = clock() - t
        c, soc0, _, _ = prepare(lg, opts)
        t1 = clock()
        _, s = replay_log(lg, c, soc0)
        t_pipe = clock() - t1
        return clock() - t, t_read, t_pipe, s, time.perf_counter() - w

    with tempfile.TemporaryDirectory() as d:
        d = pathlib.Path(d)
        csv = d / "flight.csv"
        write_plain_csv(csv, log)
        inputs = [("plain CSV", csv, "csv", "samples/s", 200_000)]
        for st in ("sqlite3", "mcap"):
            write_battery_bag(d / f"bag_{st}", log, st)
            inputs.append((f"rosbag2 {st}", d / f"bag_{st}", "rosbag2", "messages/s", 50_000))
        print(f"{'input':<16} {'CPU [s]':>9} {'read [s]':>9} {'pipeline [s]':>12} {'throughput (CPU)':>22} "
              f"{'target':>10}  {'wall [s]':>8}  predictions")
        for name, path, fmt, unit, target in inputs:
            best = min((replay(path, fmt) for _ in range(a.repeat)), key=lambda r: r[0])
            tot, tr, tp, s, wall = best
            rate = s["samples"] / tot
            ok = "ok" if rate >= target else "MISSED"
            print(f"{name:<16} {tot:>9.3f} {tr:>9.3f} {tp:>12.3f} {rate:>12,.0f} {unit:<10}{target:>9,} {ok:<6}"
                  f" {wall:>8.3f}  {len(s['predictions'])}; {1e6 * tp / s['samples']:.2f} us/sample in the pipeline")
    breakdown(cfg, log, a.repeat)
    print(f"load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} cores during the run")


#: a child that runs ``uav-prognosis ARGS`` and writes its own peak resident memory (VmHWM) to
#: stderr at exit (``ru_maxrss`` of a child counts the pages of the parent it was forked from)
_HWM = ("import atexit, sys\n"
        "def hwm():\n"
        "    sys.stderr.write([l for l in open('/proc/self/status') if l.startswith('VmHWM')][0])\n"
        "atexit.register(hwm)\n"
        "from uav_prognosis.cli import main\n"
        "sys.exit(main(sys.argv[1:]))\n")


def run_measured(args, root=ROOT) -> tuple[int, float, float, float, str]:
    """``uav-prognosis ARGS`` in a child: (exit status, peak RSS [MB], CPU [s], wall [s], stderr)."""
    import subprocess
    w = time.perf_counter()
    p = subprocess.Popen([sys.executable, "-c", _HWM, *args], env=dict(os.environ, PYTHONPATH=str(root)),
                         stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    err = p.stderr.read().decode()
    p.stderr.close()
    _, status, ru = os.wait4(p.pid, 0)
    p.returncode = rc = os.waitstatus_to_exitcode(status)
    peak = int(err.rsplit("VmHWM:", 1)[1].split()[0]) / 1024 if "VmHWM:" in err else float("nan")
    return rc, peak, ru.ru_utime + ru.ru_stime, time.perf_counter() - w, err


def big(rows: int, cache: pathlib.Path, modes: list[str]) -> int:
    """Peak memory and speed of ``uav-prognosis replay`` on a generated ``rows``-row CSV (200 Hz)."""
    import shutil

    from uav_prognosis.logs.synthetic import write_long_flight_csv
    cache.mkdir(parents=True, exist_ok=True)
    csv = cache / f"long_{rows}_200hz.csv"
    if not csv.exists():
        t = time.perf_counter()
        tmp = csv.with_suffix(".tmp")
        write_long_flight_csv(tmp, rows)
        tmp.replace(csv)
        print(f"generated {csv} ({csv.stat().st_size / 1e6:.0f} MB) in {time.perf_counter() - t:.0f} s")
    print(f"{rows:,} rows at 200 Hz ({rows / 200 / 3600:.1f} h), {csv}; targets: peak <= 500 MB, >= 200,000 samples/s")
    print(f"{'mode':<14} {'peak RSS [MB]':>13} {'CPU [s]':>8} {'wall [s]':>9} {'samples/s (CPU)':>16}  load before/after")
    worst = 0
    with tempfile.TemporaryDirectory(dir=cache) as d:
        for mode in modes:
            out = pathlib.Path(d) / mode
            args = ["replay", str(csv), "--capacity-ah", "100", "--cells", "4"]
            args += {"json": ["--json"], "out-no-mcap": ["--out", str(out), "--no-mcap"], "out": ["--out", str(out)]}[mode]
            la0 = os.getloadavg()[0]
            rc, peak, cpu, wall, err = run_measured(args)
            if rc != 0:
                print(f"{mode}: failed\n{err}")
                return 1
            ok = "ok" if (peak <= 500 and rows / cpu >= 200_000) else "MISSED"
            worst = max(worst, ok == "MISSED")
            print(f"{mode:<14} {peak:>13.0f} {cpu:>8.1f} {wall:>9.1f} {rows / cpu:>16,.0f}  {la0:.1f} / "
                  f"{os.getloadavg()[0]:.1f} {ok}")
            shutil.rmtree(out, ignore_errors=True)
    print(f"on {os.cpu_count()} cores")
    return worst


def breakdown(cfg, log, repeat: int) -> None:
    """Where the pipeline's time goes, CPU us per sample (same flight, no file reading)."""
    from uav_prognosis.core.pipeline import OnlinePipeline, run_offline
    t, v, i = log.t_s, log.voltage_v, log.current_a
    n = len(t)
    tl, vl, il = t.tolist(), v.tolist(), i.tolist()

    def best(f):
        b = float("inf")
        for _ in range(repeat):
            c = time.process_time()
            f()
            b = min(b, time.process_time() - c)
        return 1e6 * b / n

    def estimator_only():
        u = OnlinePipeline(cfg).estimator.update
        for k in range(n):
            u(tl[k], vl[k], il[k])

    def estimator_and_load():
        p = OnlinePipeline(cfg)
        u, la = p.estimator.update, p.load.add
        for k in range(n):
            e = u(tl[k], vl[k], il[k])
            if e is not None:  # (None: a skipped sample, or the spike hold's suspect)
                la(e.t_s, vl[k], il[k])

    print(f"per sample (CPU): estimator.update {best(estimator_only):.2f} us; + load tracker "
          f"{best(estimator_and_load):.2f} us; run_offline (the estimator's rows path, core/ekf_rows.py) "
          f"{best(lambda: run_offline(cfg, t, v, i)):.2f} us")
    return 0


if __name__ == "__main__":
    sys.exit(main())
