#!/usr/bin/env python3
"""``uav-prognosis batch`` throughput: N generated logs through a plain loop and Dask (1 and 2 workers).

Usage:  .venv/bin/python bench/bench_batch.py [--n 1000] [--minutes 20] [--rate-hz 10] [--data DIR] [--no-mcap]

The logs (generated once into ``--data``, default ``out/bench_batch/logs-N-M-R``, and reused):
20-minute 10 Hz flights of the battery model (``logs/synthetic.py``, seeded), in mixed formats --
plain CSV, DJI battery records (CSV with the gauge), Airdata CSV, cycler CSV, rosbag2 mcap and
sqlite3 (the bags carry a pack serial number: 20 packs whose flights run as logbook chains) --
and about 1 % corrupt (truncated, garbage, empty, header only).  (ULog and DataFlash are not
generated: there is no writer for them here.)

Runs, each from an empty output folder, with the batch defaults (HTML pages, results bags with
``--no-mcap`` to leave them out, tables, logbook):

- ``plain``: the same work per log as batch (``batch.scan_flight`` / ``batch.replay_unit`` in
  chain order, then the tables) in one process, no Dask: the baseline;
- ``dask-1``, ``dask-2``: ``batch.run_batch`` on a LocalCluster of 1 and 2 single-threaded workers.

Printed per run: wall time, flights per minute, the CPU time of the work (summed over the
workers), the CPU time per flight, and the peak RSS per worker process.  Figures: speed-up
dask-1 / dask-2 by wall time and by CPU time (flights per wall minute divided by the workers'
CPU share: on a loaded machine the wall figure measures the other load too), and the Dask
overhead over the plain loop on one worker (wall, and CPU of the main + worker processes).
The load average before and after is printed: the machine may be shared.
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import pathlib
import resource
import shutil
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

FORMATS = ("csv", "dji", "airdata", "lab", "bag_mcap", "bag_sqlite3")
N_PACKS = 20
#: the options of every run (as ``batch --capacity-ah 11 --cells 4``: plain CSVs state neither; the
#: batch defaults otherwise: HTML pages, results bags unless ``--no-mcap``)
OPTS = {"capacity_ah": 11.0, "cells": 4, "reports": True, "standalone_reports": False, "mcap": True}


def _write_one(args) -> str:
    k, d, minutes, rate = args
    import numpy as np

    from uav_prognosis.core.params import BatteryParams
    from uav_prognosis.logs.rosbag import write_battery_bag
    from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv
    fmt = FORMATS[k % len(FORMATS)]
    rng = np.random.default_rng(k)
    bp = BatteryParams().replace(soh=float(rng.uniform(0.8, 1.0)))
    log = synthetic_flight(60.0 * minutes, rate, battery=bp, seed=k, soc0=float(rng.uniform(0.9, 1.0)),
                           t0_s=1.7e9 + 3600.0 * k)
    log.capacity_ah = 11.0
    base = pathlib.Path(d) / f"{k:05d}"
    t, v, i = log.stamps_s - log.stamps_s[0], log.voltage_v, log.current_a
    soc = np.clip(1.0 - np.cumsum(i) / rate / 3600.0 / (11.0 * bp.soh), 0, 1)
    if fmt == "csv":
        write_plain_csv(f"{base}.csv", log)
    elif fmt == "dji":
        np.savetxt(f"{base}_dji.csv", np.column_stack([t, np.round(100 * soc), v, -i, np.full_like(t, 11000.0)]),
                   delimiter=",", header="t_s,percent,voltage_v,current_a,full_mah", comments="",
                   fmt=["%.2f", "%.0f", "%.4f", "%.4f", "%.0f"])
    elif fmt == "airdata":
        np.savetxt(f"{base}_airdata.csv", np.column_stack([np.round(1000 * t), v, i, np.round(100 * soc)]),
                   delimiter=",", header="time(millisecond),voltage(v),current(A),battery_percent", comments="",
                   fmt=["%.0f", "%.4f", "%.4f", "%.0f"])
    elif fmt == "lab":
        np.savetxt(f"{base}_lab.csv", np.column_stack([t, v, -i]), delimiter=",",
                   header="Time(s),Voltage(V),Current(A)", comments="", fmt=["%.2f", "%.4f", "%.4f"])
    else:
        log.info["pack_id"] = f"pack-{k % N_PACKS:02d}"
        write_battery_bag(f"{base}_bag", log, storage="mcap" if fmt == "bag_mcap" else "sqlite3")
    return fmt


def _corrupt(d: pathlib.Path, n: int) -> int:
    """Turn about 1 % of the logs into corrupt ones (at least 4 kinds)."""
    files = sorted(p for p in d.iterdir() if p.suffix == ".csv")
    bags = sorted(p for p in d.iterdir() if p.is_dir())
    k = max(4, n // 100)
    bad = 0
    for j in range(k):
        kind = j % 4
        if kind == 0 and bags:
            b = bags[j % len(bags)]
            for f in b.glob("*.mcap"):  # truncated mcap
                f.write_bytes(f.read_bytes()[:2000])
                bad += 1
                break
            else:
                for f in b.glob("*.db3"):
                    f.write_bytes(b"SQLite format 3\0" + os.urandom(500))
                    bad += 1
        elif kind == 1:
            files[j].write_bytes(os.urandom(3000))  # garbage
            bad += 1
        elif kind == 2:
            files[j + 1].write_text("")  # empty
            bad += 1
        else:
            files[j + 2].write_text("time_s,voltage_v,current_a\n")  # header only
            bad += 1
    return bad


def make_logs(d: pathlib.Path, n: int, minutes: float, rate: float) -> pathlib.Path:
    done = d / "done.json"
    if done.exists():
        return d
    shutil.rmtree(d, ignore_errors=True)
    d.mkdir(parents=True)
    t = time.perf_counter()
    with mp.get_context("spawn").Pool(2) as pool:
        fmts = pool.map(_write_one, [(k, str(d), minutes, rate) for k in range(n)], chunksize=4)
    bad = _corrupt(d, n)
    done.write_text(json.dumps({"n": n, "formats": {f: fmts.count(f) for f in FORMATS}, "corrupt": bad}))
    print(f"generated {n} logs in {time.perf_counter() - t:.0f} s into {d}", flush=True)
    return d


def _maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run_plain(logs: pathlib.Path, out: pathlib.Path) -> dict:
    """batch's work per log in one process, no Dask (the baseline)."""
    from uav_prognosis import batch as B
    t_wall, t_cpu = time.perf_counter(), time.process_time()
    opts = {k: None for k in B.REPLAY_OPTIONS} | OPTS
    key = B.options_key(opts | {"packs": None, "logbook": True})
    out.mkdir(parents=True)
    from uav_prognosis.html_report import write_plotly_js
    write_plotly_js(out)
    ok = failed = 0
    chains: dict = {}
    for p in B.discover([logs], exclude=out):
        d = B.content_hash(p)
        r = B.scan_flight(str(p), d, opts, str(out), key, None, True)
        if "record" in r:
            ok += r["record"]["ok"]
            failed += not r["record"]["ok"]
            continue
        for u in r["units"]:
            chains.setdefault(u["pack_id"], []).append((str(p), d, u, r["multi"]))
    for pack, lst in chains.items():
        lst.sort(key=lambda x: B._order_key(x[2] | {"path": x[0]}))
        prev = None
        for path, d, u, multi in lst:
            unit = B.replay_unit(path, d, u["instance"], multi, opts, str(out), None, prev)
            prev = unit
            rec = B._record(path, d, key, [{k: v for k, v in unit.items() if k != "cpu_s"}])
            if rec["ok"]:
                B.write_record(out, rec)
            ok += rec["ok"]
            failed += not rec["ok"]
    B.write_outputs(out)
    return {"wall_s": time.perf_counter() - t_wall, "cpu_s": time.process_time() - t_cpu, "flights": ok,
            "failed": failed, "worker_cpu_s": time.process_time() - t_cpu, "rss_mb": [_maxrss_mb()]}


def _tree_cpu_s() -> float:
    """CPU time of this process and every process under it (the nannies and workers of a LocalCluster)."""
    import psutil
    me = psutil.Process()
    total = 0.0
    for p in [me, *me.children(recursive=True)]:
        try:
            c = p.cpu_times()
            total += c.user + c.system
        except psutil.NoSuchProcess:
            pass
    return total


def _own_cpu_s() -> float:
    """CPU time of this process and of its ended children and their children (the closed cluster's processes)."""
    c = resource.getrusage(resource.RUSAGE_CHILDREN)
    return time.process_time() + c.ru_utime + c.ru_stime


def _machine_busy_s() -> float:
    """CPU seconds the whole machine spent busy so far (/proc/stat: all but idle and iowait)."""
    f = [float(x) for x in pathlib.Path("/proc/stat").read_text().splitlines()[0].split()[1:]]
    return (sum(f[:8]) - f[3] - f[4]) / os.sysconf("SC_CLK_TCK")


def run_dask(logs: pathlib.Path, out: pathlib.Path, workers: int) -> dict:
    from distributed import Client

    from uav_prognosis import batch as B
    t_start = time.perf_counter()
    with B.local_cluster(workers) as cluster, Client(cluster) as client:
        client.wait_for_workers(workers, timeout=120)
        t_up = time.perf_counter() - t_start
        cpu0 = client.run(time.process_time)
        t_cpu = time.process_time()
        tree0 = _tree_cpu_s()
        res = B.run_batch([logs], out, OPTS, client=client)
        main_cpu = time.process_time() - t_cpu
        per_worker = [c - cpu0[w] for w, c in client.run(time.process_time).items()]
        tree = _tree_cpu_s() - tree0  # main + workers + nannies
        rss = sorted(client.run(_maxrss_mb).values())
    return {"wall_s": res.wall_s, "cpu_s": main_cpu + sum(per_worker), "worker_cpu_s": sum(per_worker),
            "per_worker_cpu_s": per_worker, "task_cpu_s": res.cpu_s, "main_cpu_s": main_cpu, "tree_cpu_s": tree,
            "cluster_start_s": t_up, "flights": res.flights, "failed": len(res.failed), "rss_mb": rss}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="number of logs (default 1000)")
    ap.add_argument("--minutes", type=float, default=20.0)
    ap.add_argument("--rate-hz", type=float, default=10.0)
    ap.add_argument("--data", help="folder of the generated logs (reused when complete)")
    ap.add_argument("--runs", default="plain,dask-1,dask-2", help="which runs, comma-separated")
    ap.add_argument("--json", action="store_true", help="print the figures as JSON too")
    ap.add_argument("--no-mcap", action="store_true", help="no results bag per flight (batch --no-mcap)")
    a = ap.parse_args(argv)
    OPTS["mcap"] = not a.no_mcap
    data = pathlib.Path(a.data or ROOT / "out" / "bench_batch" / f"logs-{a.n}-{a.minutes:g}-{a.rate_hz:g}")
    load0 = os.getloadavg()
    logs = make_logs(data, a.n, a.minutes, a.rate_hz)
    info = json.loads((logs / "done.json").read_text())
    print(f"{info['n']} logs of {a.minutes:g} min at {a.rate_hz:g} Hz: {info['formats']}, {info['corrupt']} corrupt")
    print(f"load average before: {load0[0]:.2f} {load0[1]:.2f} {load0[2]:.2f} on {os.cpu_count()} CPUs")
    res = {}
    for name in a.runs.split(","):
        with tempfile.TemporaryDirectory(prefix="bench-batch-") as tmp:
            out = pathlib.Path(tmp) / "out"
            t = time.perf_counter()
            busy0 = _machine_busy_s()
            own0 = _own_cpu_s()
            r = run_plain(logs, out) if name == "plain" else run_dask(logs, out, int(name.split("-")[1]))
            r["load1"] = os.getloadavg()[0]
            r.setdefault("tree_cpu_s", r["cpu_s"])
            r.setdefault("cluster_start_s", 0.0)
            # the other load: what the machine was busy with besides this run (the whole run, cluster start
            # included), in CPUs on average
            r["others_cpus"] = (_machine_busy_s() - busy0 - (_own_cpu_s() - own0)) / (time.perf_counter() - t)
            res[name] = r
            fpm = 60.0 * r["flights"] / r["wall_s"]
            print(f"{name}: {r['flights']} flights, {r['failed']} failed, wall {r['wall_s']:.1f} s "
                  f"({fpm:.0f} flights/min; cluster start {r['cluster_start_s']:.1f} s more), CPU {r['cpu_s']:.1f} s "
                  f"({1000 * r['cpu_s'] / max(r['flights'], 1):.0f} ms/flight; {r['tree_cpu_s']:.1f} s with the "
                  f"nannies), peak RSS per worker {', '.join(f'{x:.0f}' for x in r['rss_mb'])} MB, "
                  f"other load {r['others_cpus']:.2f} CPUs, load avg {r['load1']:.1f} "
                  f"({time.perf_counter() - t:.0f} s)", flush=True)
    fig = {}
    if "dask-1" in res and "dask-2" in res:
        d1, d2 = res["dask-1"], res["dask-2"]
        fig["speedup_wall"] = d1["wall_s"] / d2["wall_s"]
        # CPU-based: the work's CPU time is the same; 2 workers should finish it in half the wall time if
        # each got a whole core. Scale each run's wall time by the CPU share its workers actually got.
        # CPU-based: the wall time this run would take on the 2 cores alone = the longest of (the busiest
        # worker's CPU time, all the CPU time of the run -- workers, client/scheduler process -- over 2 cores)
        def alone(r):
            return max(max(r["per_worker_cpu_s"]), r["cpu_s"] / 2.0)
        fig["speedup_cpu"] = alone(d1) / alone(d2)
        fig["worker_cpu_share"] = [d1["worker_cpu_s"] / d1["wall_s"], d2["worker_cpu_s"] / d2["wall_s"]]
        print(f"speed-up 1 -> 2 workers: wall {fig['speedup_wall']:.2f}x (the workers got {fig['worker_cpu_share'][0]:.2f} "
              f"and {fig['worker_cpu_share'][1]:.2f} CPUs on average); CPU-based {fig['speedup_cpu']:.2f}x "
              f"(busiest worker {max(d2['per_worker_cpu_s']):.1f} s of {d2['worker_cpu_s']:.1f} s) (target >= 1.7)")
    if "plain" in res and "dask-1" in res:
        p, d1 = res["plain"], res["dask-1"]
        fig["overhead_wall"] = d1["wall_s"] / p["wall_s"] - 1.0
        fig["overhead_cpu"] = d1["cpu_s"] / p["cpu_s"] - 1.0
        fig["overhead_wall_with_start"] = (d1["wall_s"] + d1["cluster_start_s"]) / p["wall_s"] - 1.0
        fig["overhead_cpu_tree"] = d1["tree_cpu_s"] / p["cpu_s"] - 1.0
        print(f"Dask overhead over the plain loop on one worker: wall {100 * fig['overhead_wall']:+.1f} % "
              f"({100 * fig['overhead_wall_with_start']:+.1f} % with the cluster start), "
              f"CPU {100 * fig['overhead_cpu']:+.1f} % ({100 * fig['overhead_cpu_tree']:+.1f} % with the nannies) "
              f"(target <= 15 %)")
    load1 = os.getloadavg()
    print(f"load average after: {load1[0]:.2f} {load1[1]:.2f} {load1[2]:.2f}")
    if a.json:
        print(json.dumps({"runs": res, "figures": fig, "load_before": load0, "load_after": load1}, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
