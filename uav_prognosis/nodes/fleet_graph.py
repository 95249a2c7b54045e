"""A fleet on one ROS 2 graph: N namespaced vehicles in one DDS domain, one OS process each.

Every vehicle is ``uav-prognosis stack --namespace uavK --seed S+K`` (its simulator, estimator,
prognosis and a collector, in its own process) and all of them share one ``ROS_DOMAIN_ID`` on
loopback, so they see each other's graph (``/uav1/...``, ``/uav2/...``; ``/diagnostics`` is
shared and told apart by name).  ``processes=True`` runs each vehicle's nodes as three processes.
:func:`run_fleet` returns each vehicle's summary next to its own offline run (the core pipeline,
``simulate``'s, on exactly the samples the vehicle's estimator received: float32 V and I, times from
the integer-ns stamps), and the largest relative FE difference between the two (0: equal to the bit),
beside the difference to the run on the simulator's float64 samples (``simulate --json``'s).
"""
from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from dataclasses import dataclass, field


@dataclass
class FleetResult:
    #: {namespace, seed, summary, offline_fe, max_rel_diff (against the offline run on the samples as
    #: received), max_rel_diff_float64 (against it on the simulator's float64 samples), ...}
    vehicles: list[dict] = field(default_factory=list)
    wall_s: float = 0.0
    cpu_s: float = 0.0  # children's CPU time (user + system)

    @property
    def max_rel_diff(self) -> float:
        return max((v["max_rel_diff"] for v in self.vehicles), default=float("nan"))

    @property
    def max_rel_diff_float64(self) -> float:
        return max((v["max_rel_diff_float64"] for v in self.vehicles), default=float("nan"))

    def to_dict(self) -> dict:
        return {"vehicles": [{k: v[k] for k in ("namespace", "seed", "predictions_compared", "max_rel_diff",
                                                 "max_rel_diff_float64", "missing", "samples", "lost")}
                             for v in self.vehicles],
                "max_rel_diff": self.max_rel_diff, "max_rel_diff_float64": self.max_rel_diff_float64,
                "wall_s": self.wall_s, "cpu_s": self.cpu_s}


def offline_fe(cfg, seed: int, truth=None, noise: bool | None = None, received: bool = True) -> dict:
    """{(t_s, order): fe_s} of the core pipeline (EKF, WLS) on the vehicle's own simulated flight.

    ``received`` (default): on exactly the samples its battery_estimator received (float32 voltage
    and current, times from the integer-nanosecond stamps: :func:`ros_conversions.as_received`), so
    the graph must give these answers to the last bit; else on the simulator's float64 samples
    (what ``simulate`` computes)."""
    import dataclasses

    from .. import ros_conversions as conv
    from ..core.experiment import run_experiment
    from ..core.mission import Truth, simulate_mission
    truth = truth or Truth()
    noise_on = cfg.noise.enabled if noise is None else noise
    m = simulate_mission(cfg, truth, seed=seed, noise=noise_on)
    if received:
        t, v, i = conv.as_received(m.t_s, m.voltage_v, m.current_a)
        m = dataclasses.replace(m, t_s=t, voltage_v=v, current_a=i)
    s = run_experiment(cfg, truth, seed=seed, noise=noise_on, estimators=("ekf",), model=False, mission=m).summary()
    return {(p["t_s"], p["order"]): p["fe_s"] for p in s["predictions"]
            if p["estimator"] == "ekf" and p["method"] == "wls"}


def compare(summary: dict, ref: dict) -> tuple[int, float, int]:
    """(predictions compared, largest relative FE difference, offline predictions the graph lacks)."""
    diffs = [abs(p["fe_s"] - ref[(p["t_s"], p["order"])]) / ref[(p["t_s"], p["order"])]
             for p in summary["predictions"] if p["fe_s"] is not None and ref.get((p["t_s"], p["order"]))]
    missing = len({k for k, v in ref.items() if v is not None} - {(p["t_s"], p["order"]) for p in summary["predictions"]})
    return len(diffs), max(diffs, default=float("nan")), missing


def run_fleet(n: int, *, domain_id: int, config: str | None = None, seed0: int = 0, processes: bool = False,
              executor: str = "events", timeout_s: float = 1800.0, watch=None,
              real_time_factor: float = 0.0) -> FleetResult:
    """``watch()``, if given, is called about every 50 ms while the vehicles fly (e.g. to look at the graph).

    ``real_time_factor`` 0 flies as fast as each graph keeps up; a watcher that must see every vehicle
    on the graph needs them alive for longer than discovery takes on a loaded machine (a short flight
    at 0 can be over in about a second)."""
    import tempfile

    from ..core.params import load_config
    cfg = load_config(config)
    env = dict(os.environ, ROS_DOMAIN_ID=str(domain_id), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    procs, files = [], []
    tmp = tempfile.TemporaryDirectory(prefix="uav-prognosis-fleet-")
    t0 = time.perf_counter()
    c0 = os.times()
    try:
        for k in range(n):
            cmd = [sys.executable, "-m", "uav_prognosis.cli", "stack", "--namespace", f"uav{k + 1}",
                   "--seed", str(seed0 + k), "--domain-id", str(domain_id), "--json", "--quiet",
                   "--executor", executor, "--timeout", str(timeout_s), "--no-figures",
                   "--real-time-factor", repr(float(real_time_factor))]
            if config:
                cmd += ["--config", str(config)]
            if processes:
                cmd.append("--processes")
            out = open(os.path.join(tmp.name, f"uav{k + 1}.json"), "w+")
            err = open(os.path.join(tmp.name, f"uav{k + 1}.err"), "w+")
            files.append((out, err))
            procs.append(subprocess.Popen(cmd, env=env, stdout=out, stderr=err, text=True))
        deadline = time.monotonic() + timeout_s + 60
        while any(p.poll() is None for p in procs):
            if time.monotonic() > deadline:
                raise RuntimeError(f"the fleet did not finish within {timeout_s + 60:g} s")
            if watch is not None:
                watch()
            time.sleep(0.05) if watch is None else None
        outs = []
        for out, err in files:
            out.seek(0)
            err.seek(0)
            outs.append((out.read(), err.read()))
    finally:
        for out, err in files:
            out.close()
            err.close()
        tmp.cleanup()
        for p in procs:
            if p.poll() is None:
                p.send_signal(2)
                try:
                    p.wait(timeout=10)
                except subprocess.TimeoutExpired:
                    p.kill()
    c1 = os.times()
    res = FleetResult(wall_s=time.perf_counter() - t0,
                      cpu_s=(c1.children_user - c0.children_user) + (c1.children_system - c0.children_system))
    for k, (p, (out, err)) in enumerate(zip(procs, outs)):
        if p.returncode != 0:
            raise RuntimeError(f"vehicle uav{k + 1} failed (exit {p.returncode}): {err.strip()[-1500:]}")
        s = json.loads(out)
        ref = offline_fe(cfg, seed0 + k)  # on what the vehicle's estimator received: equal to the bit
        n_cmp, worst, missing = compare(s, ref)
        worst64 = compare(s, offline_fe(cfg, seed0 + k, received=False))[1]  # simulate's float64 samples
        res.vehicles.append({"namespace": f"/uav{k + 1}", "seed": seed0 + k, "summary": s, "offline_fe": ref,
                             "predictions_compared": n_cmp, "max_rel_diff": worst, "missing": missing,
                             "max_rel_diff_float64": worst64,
                             "samples": s.get("samples"), "lost": s.get("messages", {}).get("lost")})
    return res
