"""Benchmark of the ROS 2 nodes (the figures of issue 3).

    .venv/bin/python bench/bench_nodes.py            # all three, the stack on the default 100 Hz mission
    .venv/bin/python bench/bench_nodes.py --quick    # the stack comparison on a 10 Hz mission

1. Latency BatteryState in -> battery_estimate out, in-process (one SingleThreadedExecutor:
   a probe publishes, battery_estimator estimates and publishes, the probe receives):
   median and p99, next to the executor floor (the same probe round trip with no node
   in between, a plain echo).
2. Highest sustained input rate with no message lost, in-process: the probe publishes
   BatteryState at R Hz for a few seconds while the same executor runs the estimator;
   R is raised until battery_estimate misses a message or the loop cannot publish at R.
3. ``uav-prognosis stack --json`` vs ``uav-prognosis simulate --json``, same seed and
   config: the largest relative difference of the FE predictions (EKF, both orders), and against
   the core pipeline on exactly the samples the estimator node received (float32 V and I, times
   from the integer-ns stamps; ``ros_conversions.as_received``): 0 when the graph is exact.
4. EventsExecutor vs SingleThreadedExecutor: the latency of 1. with each, against each one's echo floor
   (no node) and against an echo node between (republishes its input: the least any node there costs,
   one more hop than the floor; typed, and raw: bytes in and out as battery_estimator's subscription),
   ``--repeats`` interleaved runs of each, medians.  Floor, echo nodes and estimator run on the same
   executor kind with the same BatteryState, received by the same typed probe subscription; the
   floor's hop is reliable/volatile (the node publishes transient local, depth 1000: the floor
   published that way measured the same).  Messages go back to back (see :func:`latency`): the figure
   is the node's whole work per message plus the hops.
5. The 100 Hz simulated stack in one process with each executor: samples per CPU second (x real
   time; the machine is shared, so CPU time, not wall time, is the figure), same predictions.

    .venv/bin/python bench/bench_nodes.py --executors-only [--stack-max-time-s 300]

DDS stays on loopback (ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST) on a private domain.
"""
from __future__ import annotations

import argparse
import json
import os
import pathlib
import statistics
import subprocess
import sys
import tempfile
import time

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"

import rclpy  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.nodes.base import best_effort_qos, latched_qos, make_executor  # noqa: E402
from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
T0_NS = 1_700_000_000 * conv.NS_PER_S


class EchoNode(Node):
    """The least a node between BatteryState in and battery_estimate out can do: publish what it
    receives (same topics and QoS as battery_estimator).  Its latency is the floor of any node there.
    ``raw``: it takes and publishes the serialized bytes (no message object each way, as
    battery_estimator's raw subscription): the floor of a node that reads the CDR itself."""

    def __init__(self, context, raw: bool = False):
        super().__init__("bench_echo", context=context, start_parameter_services=False)
        self.pub_estimate = self.create_publisher(BatteryState, "battery_estimate", latched_qos(1000))
        self.create_subscription(BatteryState, "battery_state", self.pub_estimate.publish, best_effort_qos(100),
                                 raw=raw)


class Graph:
    """``with_estimator``: True (battery_estimator between), False (no node: the probe hears its own
    topic, the executor's floor), "echo" or "raw_echo" (:class:`EchoNode` between, typed or raw)."""

    def __init__(self, domain: int, with_estimator, executor: str = "single"):
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.ex = make_executor(executor, self.ctx)
        self.nodes = []
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.probe = self._add(Node("bench_probe", context=self.ctx, start_parameter_services=False))
        if with_estimator:
            self.est = self._add(EchoNode(self.ctx, with_estimator == "raw_echo")
                                 if with_estimator in ("echo", "raw_echo") else
                                 BatteryEstimatorNode(context=self.ctx, start_parameter_services=False))
            out_topic = "battery_estimate"
        else:  # the floor: the probe hears its own topic
            out_topic = "battery_state"
        self.pub = self.probe.create_publisher(BatteryState, "battery_state", qos)
        self.t_pub: dict[int, float] = {}
        self.lat: list[float] = []
        self.received = 0
        self.probe.create_subscription(BatteryState, out_topic, self._on_out, qos)
        deadline = time.monotonic() + 10
        while self.pub.get_subscription_count() < 1 and time.monotonic() < deadline:
            self.ex.spin_once(timeout_sec=0.01)
        if with_estimator:
            while self.est.pub_estimate.get_subscription_count() < 1 and time.monotonic() < deadline:
                self.ex.spin_once(timeout_sec=0.01)
        self.k = 0

    def _add(self, n):
        self.nodes.append(n)
        self.ex.add_node(n)
        return n

    def _on_out(self, m: BatteryState) -> None:
        t = time.perf_counter()
        self.received += 1
        t0 = self.t_pub.pop(conv.stamp_to_ns(m.header.stamp), None)
        if t0 is not None:
            self.lat.append(t - t0)

    def publish(self) -> None:
        self.k += 1
        ns = T0_NS + self.k * 10_000_000
        m = BatteryState(voltage=16.4 - 1e-5 * self.k, current=-15.0, present=True)
        m.header.stamp = conv.ns_to_stamp(ns)
        self.t_pub[ns] = time.perf_counter()
        self.pub.publish(m)

    def close(self):
        self.ex.shutdown()  # before the nodes: an EventsExecutor still holding them keeps them alive
        for n in self.nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=self.ctx)


def latency(domain: int, n: int, with_estimator, executor: str = "single") -> tuple[float, float, float]:
    """(median, p90, p99) [ms] of BatteryState in -> out over ``n`` messages (after 200 of warm-up), published
    back to back: the next message goes out when the last one came back (no idle time between messages, so
    work a node leaves for later lands in the next message's figure)."""
    g = Graph(domain, with_estimator, executor)
    try:
        for i in range(n + 200):
            before = g.received
            g.publish()
            while g.received == before:
                g.ex.spin_once(timeout_sec=1.0)
            if i == 199:
                g.lat.clear()  # warm-up
        lat = sorted(g.lat)
        return (statistics.median(lat) * 1e3, lat[int(0.90 * (len(lat) - 1))] * 1e3,
                lat[int(0.99 * (len(lat) - 1))] * 1e3)
    finally:
        g.close()


def sustained(domain: int, rate_hz: float, duration_s: float) -> tuple[int, int, float]:
    """(published, received, achieved rate) at the requested input rate."""
    g = Graph(domain, True)
    try:
        period = 1.0 / rate_hz
        t_start = time.perf_counter()
        due = t_start
        end = t_start + duration_s
        while True:
            now = time.perf_counter()
            if now >= end:
                break
            if now >= due:
                g.publish()
                due += period
            g.ex.spin_once(timeout_sec=0)
        achieved = g.k / (time.perf_counter() - t_start)
        drain = time.monotonic() + 2.0
        while g.received < g.k and time.monotonic() < drain:
            g.ex.spin_once(timeout_sec=0.01)
        return g.k, g.received, achieved
    finally:
        g.close()


def stack_in_process(domain: int, executor: str, max_time_s: float | None) -> tuple[int, float, float, list]:
    """The 100 Hz simulated stack in this process: (samples, wall s, CPU s, predictions)."""
    from uav_prognosis.core.mission import Truth
    from uav_prognosis.core.params import Config
    from uav_prognosis.nodes import graph
    over = {"mission": {"sample_rate_hz": 100.0}}
    if max_time_s:
        over["mission"]["max_time_s"] = float(max_time_s)
    cfg = Config().with_overrides(over)
    ov = graph.node_overrides(cfg, Truth(), seed=0, noise=None, real_time_factor=0.0)
    t, c = time.perf_counter(), time.process_time()
    run = graph.run_stack(ov, domain_id=domain, timeout_s=3600, executor=executor)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    key = [(p["t_s"], p["order"], p["fe_s"]) for p in run.record.predictions]
    if not run.complete:
        print(f"   {executor}: the stack stopped before the prognosis saw the last sample (stall guard or timeout)")
    published = run.record.status.get("samples_published")
    if published != len(run.record.t_stamp_ns):
        print(f"   {executor}: {published} samples published, {len(run.record.t_stamp_ns)} estimates received")
    return len(run.record.t_stamp_ns), wall, cpu, key


def executors(domain: int, n: int, max_time_s: float | None, repeats: int = 3, stack_repeats: int = 1) -> None:
    """EventsExecutor vs SingleThreadedExecutor: latency against the echo floor, and the stack."""
    lat = {}
    for ex in ("single", "events"):
        # interleaved repeats, the medians of each kind (the machine is shared: one run is noise)
        runs = {k: [] for k in ("floor", "echo", "raw_echo", "est")}
        c0 = time.process_time()
        for _ in range(repeats):
            for k, w in (("floor", False), ("echo", "echo"), ("raw_echo", "raw_echo"), ("est", True)):
                runs[k].append(latency(domain, n, with_estimator=w, executor=ex))
        cpu = time.process_time() - c0
        (fm, fp), (cm, cp), (rm, rp), (em, ep) = (
            (statistics.median(r[0] for r in runs[k]), statistics.median(r[2] for r in runs[k]))
            for k in ("floor", "echo", "raw_echo", "est"))
        e90, f90 = (statistics.median(r[1] for r in runs[k]) for k in ("est", "floor"))
        lat[ex] = (fm, em)
        print(f"4. {ex:6} executor ({repeats} runs of {n}, medians): latency BatteryState -> battery_estimate median "
              f"{em:.3f} ms (p90 {e90:.3f}, p99 {ep:.3f}; runs {', '.join(f'{r[0]:.3f}' for r in runs['est'])}); "
              f"echo floor (no node: the probe hears its own topic) median {fm:.3f} ms (p90 {f90:.3f}, p99 {fp:.3f}): "
              f"{em / fm:.2f}x "
              f"(target <= 2x: {'ok' if em <= 2 * fm else 'missed'}); echo node (republishes its input) median "
              f"{cm:.3f} ms (p99 {cp:.3f}): {cm / fm:.1f}x the floor, the estimator {em / cm:.2f}x the echo node "
              f"(<= 2x: {'ok' if em <= 2 * cm else 'missed'}); raw echo node (takes and publishes the bytes) median "
              f"{rm:.3f} ms (p99 {rp:.3f}): {rm / fm:.1f}x the floor; {em / lat['single'][1]:.2f}x the single "
              f"executor's latency; {cpu:.1f} s CPU for the {4 * repeats} runs, load average {os.getloadavg()[0]:.1f}")
    keys = {}
    for ex in ("single", "events"):
        rates, walls = [], []
        for _ in range(stack_repeats):
            k, wall, cpu, key = stack_in_process(domain, ex, max_time_s)
            if keys.setdefault(ex, key) != key:
                diff = [(a, b) for a, b in zip(keys[ex], key) if a != b]
                print(f"   {ex}: a repeat gave other predictions ({len(key)} vs {len(keys[ex])}, {k} samples; "
                      f"first differences {diff[:2]})")
            rates.append(k / cpu)
            walls.append(k / wall)
        rate = statistics.median(rates)
        print(f"5. {ex:6} executor: 100 Hz stack in one process, {k} samples: {rate:,.0f} samples/s of CPU "
              f"({rate / 100:.1f}x real time; target >= 25x: {'ok' if rate >= 2500 else 'missed'}; median of "
              f"{stack_repeats}: {', '.join(f'{r:,.0f}' for r in rates)}), {statistics.median(walls):,.0f} samples/s wall")
    print(f"   same predictions with both executors: {keys['single'] == keys['events']} ({len(keys['events'])})")


def _max_rel(preds: list, ref: dict) -> tuple[int, float]:
    diffs = [abs(p["fe_s"] - ref[(p["t_s"], p["order"])]) / ref[(p["t_s"], p["order"])]
             for p in preds if p["method"] == "wls" and p["fe_s"] is not None and ref.get((p["t_s"], p["order"]))]
    return len(diffs), max(diffs, default=float("nan"))


def stack_vs_simulate(domain: int, quick: bool, seed: int) -> None:
    from uav_prognosis.core.params import load_config
    from uav_prognosis.nodes.fleet_graph import offline_fe
    cli = [sys.executable, "-m", "uav_prognosis.cli"]
    args = ["--seed", str(seed), "--json"]
    with tempfile.TemporaryDirectory() as d:
        cfg = None
        if quick:
            cfg = pathlib.Path(d) / "c.yaml"
            cfg.write_text("mission:\n  sample_rate_hz: 10.0\n")
            args += ["--config", str(cfg)]
        # the core pipeline on exactly what the estimator node receives (float32 V and I, times from
        # the integer-ns stamps): the graph must give its FE to the bit
        exact = offline_fe(load_config(str(cfg) if cfg else None), seed)
        env = dict(os.environ, ROS_DOMAIN_ID=str(domain))
        t = time.perf_counter()
        st = subprocess.run([*cli, "stack", *args, "--quiet"], capture_output=True, text=True, env=env)
        t_stack = time.perf_counter() - t
        t = time.perf_counter()
        sim = subprocess.run([*cli, "simulate", *args], capture_output=True, text=True)
        t_sim = time.perf_counter() - t
    if st.returncode or sim.returncode:
        print("stack/simulate failed:", st.stderr[-800:], sim.stderr[-800:])
        return
    a, b = json.loads(st.stdout), json.loads(sim.stdout)
    # the prognosis node runs the paper's WLS; simulate may add other methods (compared: WLS, EKF)
    ref = {(p["t_s"], p["order"]): p["fe_s"] for p in b["predictions"]
           if p["estimator"] == "ekf" and p["method"] == "wls"}
    n, worst = _max_rel(a["predictions"], ref)
    n_exact, worst_exact = _max_rel(a["predictions"], exact)
    missing = len(ref) - len({(p["t_s"], p["order"]) for p in a["predictions"]} & set(ref))
    rate = b["parameters"]["mission"]["sample_rate_hz"]
    print(f"3. stack vs simulate, seed {seed}, {b['samples']} samples at {rate:g} Hz: "
          f"{n} FE predictions compared, max relative difference {100 * worst:.2e} % (simulate's float64 samples; "
          f"{100 * worst_exact:.2e} % over {n_exact} against the offline run on the samples as received), "
          f"{missing} missing; messages {a['messages']}; stack {t_stack:.1f} s wall "
          f"({b['samples'] / a['wall_time_s']:.0f} samples/s through the graph), simulate {t_sim:.1f} s")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--domain-id", type=int, default=38)
    ap.add_argument("--quick", action="store_true", help="stack comparison on a 10 Hz mission")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("-n", type=int, default=3000, help="messages for the latency figures")
    ap.add_argument("--executors-only", action="store_true", help="only the executor comparison (4., 5.)")
    ap.add_argument("--repeats", type=int, default=3, help="latency runs per kind in 4. (medians reported)")
    ap.add_argument("--stack-repeats", type=int, default=1, help="stack runs per executor in 5. (median reported)")
    ap.add_argument("--stack-max-time-s", type=float, default=None,
                    help="shorter mission for the in-process stack comparison (default: the whole flight)")
    a = ap.parse_args()
    if a.executors_only:
        print(f"ROS_DOMAIN_ID {a.domain_id}, loopback-only discovery, {os.cpu_count()} CPUs, "
              f"load average {os.getloadavg()[0]:.1f}")
        executors(a.domain_id, a.n, a.stack_max_time_s, a.repeats, a.stack_repeats)
        return 0
    print(f"ROS_DOMAIN_ID {a.domain_id}, loopback-only discovery, {os.cpu_count()} CPUs")
    fm, f90, fp = latency(a.domain_id, a.n, with_estimator=False)
    em, e90, ep = latency(a.domain_id, a.n, with_estimator=True)
    print(f"1. latency BatteryState -> battery_estimate, in-process: median {em:.3f} ms, p90 {e90:.3f}, p99 {ep:.3f} ms "
          f"(executor floor, plain echo: median {fm:.3f} ms, p90 {f90:.3f}, p99 {fp:.3f} ms; n = {a.n})")
    best = None
    for r in (250, 500, 1000, 1500, 2000, 2500, 3000, 4000, 5000, 6000, 8000):
        pub, rec, ach = sustained(a.domain_id, r, 3.0)
        ok = rec == pub and ach >= 0.98 * r
        print(f"   input {r:5d} Hz: published {pub}, received {rec}, achieved {ach:.0f} Hz"
              f"{'' if ok else '  <- lost or could not keep up'}")
        if not ok:
            break
        best = r
    print(f"2. highest sustained input rate with no message lost, in-process: {best} Hz")
    stack_vs_simulate(a.domain_id, a.quick, a.seed)
    executors(a.domain_id, a.n, a.stack_max_time_s, a.repeats, a.stack_repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
