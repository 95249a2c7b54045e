"""The three nodes as one graph: in this process, or one OS process per node.

Used by ``uav-prognosis stack`` and ``demo``.  A :class:`StackCollector` node records
what the graph publishes (``battery_estimate``, ``~/prediction``, ``prognosis_event``,
``/diagnostics``, the simulator's truth) and reports predictions and events as they
arrive; :func:`run_stack` starts the nodes with parameters derived from one core
:class:`~uav_prognosis.core.params.Config`, waits until the prognosis has processed
the simulator's last sample, and tears everything down.

DDS: loopback-only discovery (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) and the
given domain, for this process and the children alike.
"""
from __future__ import annotations

import math
import os
import pathlib
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from typing import Any, Callable

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.node import Node
from rclpy.parameter import Parameter
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64, String

from .. import ros_conversions as conv
from ..core.mission import Truth
from ..core.params import Config
from .base import DEFAULT_EXECUTOR, latched_qos, make_executor, reliable_qos
from .params import values_from_config
from .specs import NODES

NODE_ORDER = ("prognosis", "battery_estimator", "sim_propulsion")  # downstream first


def ros_env(domain_id: int) -> dict[str, str]:
    """The environment every process of the stack runs with."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["ROS_DOMAIN_ID"] = str(int(domain_id))
    env.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; the range above says it
    return env


def node_overrides(cfg: Config, truth: Truth, seed: int, noise: bool | None, real_time_factor: float,
                   publish_clock: bool = True, extra: dict[str, dict] | None = None) -> dict[str, dict[str, Any]]:
    """Parameter values for the three nodes from one core Config (what ``simulate`` would use)."""
    if cfg.prognosis.weighting != "uniform":
        raise ValueError("prognosis.weighting = 'variance' needs the SoC variance, which battery_estimate "
                         "does not carry: the prognosis node fits with uniform weights only")
    sim = values_from_config(cfg, NODES["sim_propulsion"].specs())
    sim.update({"truth.soh": float(truth.soh), "truth.resistance_scale": float(truth.resistance_scale),
                "truth.initial_soc": float(truth.initial_soc), "seed": int(seed),
                "real_time_factor": float(real_time_factor), "publish_clock": bool(publish_clock),
                "wait_for_subscribers": 1, "wait_for_downstream": 2})
    if noise is not None:
        sim["noise.enabled"] = bool(noise)
    est = values_from_config(cfg, NODES["battery_estimator"].specs())
    pro = values_from_config(cfg, NODES["prognosis"].specs())
    primary = cfg.prognosis.polynomial_order
    pro["prognosis.additional_orders"] = [o for o in (1, 2) if o != primary] or [primary]
    pro["diagnostics_period_s"] = 0.2
    est["diagnostics_period_s"] = 0.2  # its skip counters, fresh at the end (summarize: skipped vs lost)
    pro["input_qos"] = "transient_local"  # no estimate lost while the processes discover each other
    out = {"sim_propulsion": sim, "battery_estimator": est, "prognosis": pro}
    for k, v in (extra or {}).items():
        out[k].update(v)
    return out


@dataclass
class StackRecord:
    """What the collector received."""
    t_stamp_ns: list = field(default_factory=list)
    voltage_v: list = field(default_factory=list)
    current_a: list = field(default_factory=list)  # discharge-positive
    soc_est: list = field(default_factory=list)
    voltage_model_v: list = field(default_factory=list)
    soc_true: list = field(default_factory=list)
    predictions: list = field(default_factory=list)
    events: list = field(default_factory=list)
    fe_topic: list = field(default_factory=list)
    rmt_topic: list = field(default_factory=list)
    status: dict = field(default_factory=dict)
    true_fe_s: float | None = None
    diag_stamp_ns: int | None = None
    diag_values: dict = field(default_factory=dict)
    estimator_diag: dict = field(default_factory=dict)  # the battery_estimator's last diagnostics values


class StackCollector(Node):
    """Subscribes to everything the stack publishes for one vehicle (its namespace)."""

    def __init__(self, on_prediction: Callable[[dict, StackRecord], Any] | None = None,
                 on_event: Callable[[dict, StackRecord], Any] | None = None, **kwargs):
        super().__init__("stack_collector", **kwargs)
        self.rec = StackRecord()
        self.on_prediction, self.on_event = on_prediction, on_event
        sub = self.create_subscription
        self.subs = [
            sub(BatteryState, "battery_estimate", self._estimate, latched_qos(1000)),
            sub(Float64, "battery_estimator/voltage_model", lambda m: self.rec.voltage_model_v.append(m.data),
                reliable_qos(1000)),
            sub(Float64, "sim_propulsion/true_soc", lambda m: self.rec.soc_true.append(m.data), reliable_qos(1000)),
            sub(String, "sim_propulsion/mission_status", self._status, latched_qos(1)),
            sub(String, "prognosis/prediction", self._prediction, reliable_qos(1000)),
            sub(String, "prognosis_event", self._event, latched_qos(10)),
            sub(Float64, "flight_endurance", lambda m: self.rec.fe_topic.append(m.data), reliable_qos(100)),
            sub(Float64, "remaining_mission_time", lambda m: self.rec.rmt_topic.append(m.data), reliable_qos(100)),
            sub(DiagnosticArray, "/diagnostics", self._diag, reliable_qos(100)),
            sub(Float64, "sim_propulsion/true_fe", self._true_fe, latched_qos(1)),
        ]
        ns = self.get_namespace().rstrip("/")
        self._diag_name = f"uav_prognosis: {ns}/prognosis"
        self._est_diag_name = f"{ns.lstrip('/') + '/' if ns.strip('/') else ''}battery_estimator: input"

    def _estimate(self, m: BatteryState) -> None:
        r = self.rec
        v, i = conv.battery_state_vi(m)
        r.t_stamp_ns.append(conv.stamp_to_ns(m.header.stamp))
        r.voltage_v.append(v)
        r.current_a.append(i)
        r.soc_est.append(float(m.percentage))

    def _true_fe(self, m: Float64) -> None:
        self.rec.true_fe_s = m.data

    def _status(self, m: String) -> None:
        self.rec.status = conv.json_dict(m)

    def _prediction(self, m: String) -> None:
        d = conv.json_dict(m)
        self.rec.predictions.append(d)
        if self.on_prediction:
            self.on_prediction(d, self.rec)

    def _event(self, m: String) -> None:
        d = conv.json_dict(m)
        if d in self.rec.events:  # a latched event seen again after a reconnect
            return
        self.rec.events.append(d)
        if self.on_event:
            self.on_event(d, self.rec)

    def _diag(self, m: DiagnosticArray) -> None:
        for st in m.status:
            if st.name == self._diag_name:
                self.rec.diag_stamp_ns = conv.stamp_to_ns(m.header.stamp)
                self.rec.diag_values = {kv.key: kv.value for kv in st.values}
            elif st.name == self._est_diag_name:
                self.rec.estimator_diag = {kv.key: kv.value for kv in st.values}

    def estimator_counts_final(self) -> bool:
        """The estimator's diagnostics account for every estimate this node received."""
        d = self.rec.estimator_diag
        try:
            return int(d.get("published", -1)) >= len(self.rec.t_stamp_ns)
        except ValueError:
            return False

    def connected(self) -> bool:
        """Every topic the collector needs has a publisher matched to it."""
        return all(s.get_publisher_count() >= 1 for s in self.subs)

    def done(self) -> bool:
        """The simulator finished, the prognosis has processed its last sample, and so has this node."""
        st = self.rec.status
        if st.get("state") != "finished" or self.rec.diag_stamp_ns is None:
            return False
        r, last = self.rec, st["last_stamp_ns"]
        return (r.diag_stamp_ns >= last and bool(r.t_stamp_ns) and r.t_stamp_ns[-1] >= last
                and len(r.soc_true) >= st["samples_published"])


@dataclass
class StackRun:
    record: StackRecord
    wall_time_s: float
    processes: bool
    namespace: str
    domain_id: int
    complete: bool  # False: stopped by the timeout or stall guard before the prognosis saw the last sample


def _parameters(values: dict[str, Any]) -> list[Parameter]:
    return [Parameter(k, value=v) for k, v in values.items()]


#: the executor runs the graph this long between the checks of :func:`_spin_until` (a check per
#: event, with the EventsExecutor, cost a tenth of the stack's CPU time)
SPIN_SLICE_S = 0.05


def _int_or_none(v) -> int | None:
    try:
        return int(v)
    except (TypeError, ValueError):
        return None


def _spin_until(ex, collector: StackCollector, timeout_s: float, stall_s: float,
                alive: Callable[[], None] = lambda: None) -> bool:
    from rclpy.task import Future
    deadline = time.monotonic() + timeout_s
    last_n, last_change = None, time.monotonic()
    never = Future()  # spin_until_future_complete with a timeout: a slice of events with no Python between
    while time.monotonic() < deadline:
        ex.spin_until_future_complete(never, timeout_sec=SPIN_SLICE_S)
        if collector.done():
            return True
        # progress: estimates, predictions, and the prognosis's own diagnostics stamp (the sample it is at:
        # with every estimate in, a loaded machine's prognosis process can take longer than stall_s to work
        # through them between two predictions -- seen at load 11 with one process per node)
        n = (len(collector.rec.t_stamp_ns), len(collector.rec.predictions), collector.rec.diag_stamp_ns)
        now = time.monotonic()
        if n != last_n:
            last_n, last_change = n, now
        elif collector.rec.status.get("state") in ("running", "finished") and now - last_change > stall_s:
            return False
        alive()
    return False


def _settle_estimator_counts(ex, collector: StackCollector, alive, wait_s: float = 3.0) -> None:
    """Spin (at most ``wait_s``) until the estimator's diagnostics count every estimate received,
    so summarize() tells samples the estimator skipped from samples lost in transport."""
    deadline = time.monotonic() + wait_s
    while not collector.estimator_counts_final() and time.monotonic() < deadline:
        ex.spin_once(timeout_sec=0.05)
        alive()


def run_stack(overrides: dict[str, dict[str, Any]], *, namespace: str = "", processes: bool = False,
              domain_id: int = 10, timeout_s: float = 3600.0, stall_s: float = 20.0,
              on_prediction=None, on_event=None, quiet_nodes: bool = True, executor: str = DEFAULT_EXECUTOR) -> StackRun:
    """Run the three nodes until the mission is through the prognosis; return what was received.

    ``executor``: ``single`` (SingleThreadedExecutor) or ``events`` (rclpy's EventsExecutor) for the
    in-process graph and the collector.
    """
    # discovery stays on loopback (read by the middleware when the context's participant is
    # created); the domain goes to rclpy.init, and to the children through their environment
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    ns = namespace.strip("/")
    # Ctrl-C sets a flag that the spin loops turn into KeyboardInterrupt between slices, in Python:
    # Python's own handler raises it at the next call into Python, which under the EventsExecutor is
    # often a callback from rclpy's C++ ("error: Unable to convert call argument '0' to Python
    # object", exit 2, instead of "interrupted", 130).  Installed before rclpy.init, whose own
    # handler (it shuts the context down) then calls this one.
    stop = threading.Event()
    previous = (signal.signal(signal.SIGINT, lambda signum, frame: stop.set())
                if threading.current_thread() is threading.main_thread() else None)
    ctx = rclpy.Context()
    # the collector reports; in-process nodes then say only what is wrong (their executables: INFO)
    rclpy.init(context=ctx, domain_id=int(domain_id),
               args=["--ros-args", "--log-level", "warn"] if quiet_nodes and not processes else None)
    nodes, children, tmp, ex = [], [], None, None
    t0 = time.monotonic()
    try:
        ex = make_executor(executor, ctx)
        # in one process nobody calls the parameter services: leaving them out shrinks the
        # executor's wait set, which is most of the per-message cost here
        lean = {"start_parameter_services": False}
        collector = StackCollector(on_prediction, on_event, context=ctx, namespace="/" + ns if ns else "", **lean)
        nodes.append(collector)
        ex.add_node(collector)
        children_alive = lambda: None  # noqa: E731

        def alive():
            if stop.is_set():
                raise KeyboardInterrupt
            children_alive()
        if processes:
            tmp = tempfile.TemporaryDirectory(prefix="uav-prognosis-stack-")
            # the simulator starts paused: across processes every pair of participants discovers
            # the other in its own time, so the collector first waits to see all the publishers
            overrides = {**overrides, "sim_propulsion": {**overrides["sim_propulsion"], "paused": True}}
            children = _start_children(overrides, ns, domain_id, pathlib.Path(tmp.name), executor)

            def children_alive():
                for name, p in children:
                    if p.poll() is not None:
                        raise RuntimeError(f"node {name} exited with status {p.returncode} "
                                           "(its messages are above)")
            _unpause_when_connected(ex, collector, alive, timeout_s=min(timeout_s, 60.0))
        else:
            from .battery_estimator import BatteryEstimatorNode
            from .prognosis import PrognosisNode
            from .sim_propulsion import SimPropulsionNode
            classes = {"sim_propulsion": SimPropulsionNode, "battery_estimator": BatteryEstimatorNode,
                       "prognosis": PrognosisNode}
            made = {}
            for name in NODE_ORDER:
                # the simulator starts paused (below): matching takes its time within one process too
                over = {**overrides[name], "paused": True} if name == "sim_propulsion" else overrides[name]
                n = made[name] = classes[name](context=ctx, namespace="/" + ns if ns else "",
                                               parameter_overrides=_parameters(over), **lean)
                nodes.append(n)
                ex.add_node(n)
            _start_when_matched(ex, collector, made, alive, timeout_s=min(timeout_s, 60.0))
        complete = _spin_until(ex, collector, timeout_s, stall_s, alive)
        _settle_estimator_counts(ex, collector, alive)
        return StackRun(collector.rec, time.monotonic() - t0, processes, "/" + ns if ns else "/", int(domain_id),
                        complete)
    except Exception:
        if stop.is_set():  # whatever the shut-down context made of the Ctrl-C
            raise KeyboardInterrupt from None
        raise
    finally:
        for name, p in children:
            _stop(p)
        if ex is not None:
            ex.shutdown()  # before the nodes: an EventsExecutor still holding them keeps them alive
        for n in nodes:
            n.destroy_node()
        rclpy.try_shutdown(context=ctx)
        if tmp is not None:
            tmp.cleanup()
        if previous is not None:
            signal.signal(signal.SIGINT, previous)


def _start_when_matched(ex, collector: StackCollector, nodes: dict, alive, timeout_s: float) -> None:
    """In one process: start the simulator once the collector's topics and the prognosis' two inputs have
    their publishers matched.  An estimate that reaches the prognosis before its battery_model_state
    subscription has matched is processed without its model state (the node cannot know one will come):
    under load that happened to the first ~1,000 estimates and moved the FE predictions."""
    pro = nodes["prognosis"]
    deadline = time.monotonic() + timeout_s
    while not (collector.connected() and pro.sub.get_publisher_count() >= 1
               and pro.sub_state.get_publisher_count() >= 1):
        if time.monotonic() > deadline:
            raise RuntimeError(f"the nodes did not connect within {timeout_s:g} s")
        ex.spin_once(timeout_sec=0.05)
        alive()
    results = nodes["sim_propulsion"].set_parameters([Parameter("paused", value=False)])
    if not all(r.successful for r in results):
        raise RuntimeError("sim_propulsion refused to start: " + "; ".join(r.reason for r in results))


def _unpause_when_connected(ex, collector: StackCollector, alive, timeout_s: float) -> None:
    from rclpy.parameter_client import AsyncParameterClient
    deadline = time.monotonic() + timeout_s
    from .prognosis import INPUT_PUBLISHERS_KEY, STATE_PUBLISHERS_KEY
    client = AsyncParameterClient(collector, "sim_propulsion")

    def prognosis_inputs_matched() -> bool:  # as the prognosis process reports it in its diagnostics
        d = collector.rec.diag_values or {}
        counts = [str(d.get(k, "")) for k in (INPUT_PUBLISHERS_KEY, STATE_PUBLISHERS_KEY)]
        return all(c.isdigit() and int(c) >= 1 for c in counts)
    while not (collector.connected() and collector.rec.status.get("state") == "waiting"
               and client.services_are_ready() and prognosis_inputs_matched()):
        if time.monotonic() > deadline:
            raise RuntimeError(f"the nodes did not connect within {timeout_s:g} s")
        ex.spin_once(timeout_sec=0.05)
        alive()
    fut = client.set_parameters([Parameter("paused", value=False)])
    while not fut.done():
        if time.monotonic() > deadline:
            raise RuntimeError("sim_propulsion did not answer the request to start")
        ex.spin_once(timeout_sec=0.05)
    if not all(r.successful for r in fut.result().results):
        raise RuntimeError("sim_propulsion refused to start: " + "; ".join(r.reason for r in fut.result().results))


def _params_file(path: pathlib.Path, values: dict[str, Any]) -> None:
    import yaml
    path.write_text(yaml.safe_dump({"/**": {"ros__parameters": values}}, default_flow_style=False))


def _start_children(overrides, ns: str, domain_id: int, tmp: pathlib.Path, executor: str = DEFAULT_EXECUTOR):
    env = {**ros_env(domain_id), "UAV_PROGNOSIS_EXECUTOR": executor}
    children = []
    for name in NODE_ORDER:
        f = tmp / f"{name}.yaml"
        _params_file(f, overrides[name])
        cmd = [sys.executable, "-m", f"uav_prognosis.nodes.{name}", "--ros-args", "--params-file", str(f)]
        if ns:
            cmd += ["-r", f"__ns:=/{ns}"]
        cmd += ["--log-level", "warn"]  # the collector reports; the nodes say only what is wrong
        # stderr is shared with this process: the nodes' warnings reach the user as they happen
        children.append((name, subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL)))
    return children


def _stop(p: subprocess.Popen) -> None:
    if p.poll() is None:
        p.send_signal(2)  # SIGINT: rclpy shuts down cleanly (no shared-memory segments left behind)
        try:
            p.wait(timeout=5)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def default_domain_id() -> int:
    """ROS_DOMAIN_ID if set, else a private one derived from the process id (34-37)."""
    env = os.environ.get("ROS_DOMAIN_ID", "").strip()
    if env.isdigit():
        return int(env)
    return 34 + os.getpid() % 4


def message_accounting(published, received: int, est_diag: dict) -> dict:
    """battery_state published -> battery_estimate received, split into what the estimator skipped
    (by reason: its diagnostics' ``skipped_*``) and what was lost in transport (to the estimator or
    from it).  Without the estimator's diagnostics everything missing counts as lost."""
    if not isinstance(published, int):
        return {"lost": None, "skipped_by_estimator": None, "skipped_reasons": {}}

    def num(k):
        try:
            return int(float(est_diag[k]))
        except (KeyError, TypeError, ValueError):
            return None
    est_recv, est_pub = num("received"), num("published")
    if est_recv is None or est_pub is None:
        return {"lost": published - received, "skipped_by_estimator": None, "skipped_reasons": {}}
    reasons = {k[len("skipped_"):]: n for k in sorted(est_diag) if k.startswith("skipped_")
               and (n := num(k))}
    return {"lost": (published - est_recv) + (est_pub - received), "lost_before_estimator": published - est_recv,
            "lost_after_estimator": est_pub - received, "skipped_by_estimator": est_recv - est_pub,
            "skipped_reasons": reasons}


def _soc_rmse(r: StackRecord, st: dict) -> float | None:
    """SoC RMSE against the simulator's true SoC (one per sample published), as ``simulate`` counts it:
    a sample without an estimate (skipped by the estimator, a current spike held, lost) holds the last
    one.  The estimates are placed by their stamps on the simulator's regular sample grid; without the
    grid (no status) by their order."""
    est, true, ts = r.soc_est, r.soc_true, r.t_stamp_ns
    n = len(true)
    t0, t1 = st.get("first_stamp_ns"), st.get("last_stamp_ns")
    if n > 1 and est and isinstance(t0, int) and isinstance(t1, int) and t1 > t0 and len(ts) == len(est):
        dt = (t1 - t0) / (n - 1)
        held = [math.nan] * n
        for s_ns, soc in zip(ts, est):
            k = int(round((s_ns - t0) / dt))
            if 0 <= k < n:
                held[k] = soc
        last = math.nan
        d = []
        for k in range(n):
            last = held[k] if held[k] == held[k] else last
            if last == last:
                d.append((last - true[k]) ** 2)
        return math.sqrt(sum(d) / len(d)) if d else None
    n = min(len(est), n)
    return math.sqrt(sum((a - b) ** 2 for a, b in zip(est[:n], true[:n])) / n) if n else None


def summarize(run: StackRun, cfg: Config, truth: Truth, seed: int, noise: bool | None) -> dict:
    """The ``stack --json`` summary (same key names as ``simulate``'s where they mean the same)."""
    r = run.record
    st = r.status
    kind = cfg.estimator.kind
    rmse = _soc_rmse(r, st)
    preds = [{**{k: p.get(k) for k in ("t_s", "method", "order", "fe_s", "rmt_s", "r2", "accepted", "reason",
                                       "actionable", "soc", "primary")}, "estimator": kind}
             for p in r.predictions]
    published = st.get("samples_published")
    received = len(r.t_stamp_ns)
    prog_recv = r.diag_values.get("estimates_received")
    acc = message_accounting(published, received, r.estimator_diag)
    return {
        "true_fe_s": r.true_fe_s if r.true_fe_s is not None else st.get("true_fe_s"),
        "true_eod_s": st.get("true_eod_s"),
        "soc_svt": st.get("soc_svt"),
        "soc_eod": st.get("soc_eod"),
        "duration_s": st.get("duration_s"),
        "samples": published,
        "soc_rmse": {kind: rmse},
        "estimator": kind,
        "predictions": preds,
        "events": [{"t_s": e["t_s"], "name": e["name"], "detail": e.get("detail", "")} for e in r.events],
        "messages": {
            "battery_state_published": published,
            "battery_estimate_received": received,
            "true_soc_received": len(r.soc_true),
            "prognosis_estimates_received": int(prog_recv) if prog_recv not in (None, "") else None,
            "prognosis_without_model_state": _int_or_none(r.diag_values.get("estimates_without_model_state")),
            "flight_endurance_received": len(r.fe_topic),
            **acc,
        },
        "complete": run.complete,
        "real_time_factor": st.get("real_time_factor"),
        "wall_time_s": run.wall_time_s,
        "processes": run.processes,
        "namespace": run.namespace,
        "ros_domain_id": run.domain_id,
        "parameters": {**cfg.to_dict(),
                       "truth": {"soh": truth.soh, "resistance_scale": truth.resistance_scale,
                                 "initial_soc": truth.initial_soc},
                       "seed": seed, "noise": cfg.noise.enabled if noise is None else noise},
    }
