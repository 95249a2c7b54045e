"""``uav-prognosis stack``: the three ROS 2 nodes as one graph on the built-in simulator.

``sim_propulsion`` -> ``battery_state`` -> ``battery_estimator`` -> ``battery_estimate`` ->
``prognosis``, on a private DDS domain with loopback-only discovery, in this process
(one SingleThreadedExecutor) or with ``--processes`` one OS process per node.  Prints
each FE/RMT update and each event as it arrives and, with ``--out``, writes the same
report as ``simulate`` from what the prognosis node published.

rclpy is imported only when the command runs, so the other commands work without it.
"""
from __future__ import annotations

import sys

from .. import argtypes
from ..cli import UserError
from ..core.params import load_config
from ..core.prognosis import prediction_label
from ..report import dumps, write_report
from ..run_report import stack_report
from ..truth import estimator_config, spec_from_args
from .simulate import add_common_sim_args, truth_from_args


def register(sub) -> None:
    p = sub.add_parser("stack", help="run sim_propulsion, battery_estimator and prognosis as a ROS 2 graph",
                       description=__doc__)
    add_common_sim_args(p)
    add_stack_args(p, default_rtf=0.0)
    p.set_defaults(func=run)


def add_stack_args(p, default_rtf: float) -> None:
    p.add_argument("--real-time-factor", type=argtypes.node_param("sim_propulsion", "real_time_factor"), default=default_rtf, metavar="X",
                   help=f"simulated seconds per wall second; 0 = as fast as the graph keeps up (default {default_rtf:g})")
    p.add_argument("--namespace", type=argtypes.ros_namespace, default="", metavar="NS",
                   help="ROS namespace of the vehicle (default none)")
    p.add_argument("--processes", action="store_true", help="one OS process per node (default: all in this one)")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="rclpy executor: events (EventsExecutor, default: ~4x less CPU per message) or single "
                        "(SingleThreadedExecutor); with --processes also the nodes' ($UAV_PROGNOSIS_EXECUTOR)")
    p.add_argument("--domain-id", type=argtypes.number("--domain-id", 0, 232, integer=True), default=None, metavar="N",
                   help="ROS_DOMAIN_ID (default: $ROS_DOMAIN_ID, else one derived from the process id in 34-37)")
    p.add_argument("--timeout", type=argtypes.number("--timeout", 0, 1e7, lo_open=True, unit="s"), default=3600.0,
                   metavar="S", help="give up after S wall seconds")
    p.add_argument("--out", metavar="DIR", help="write summary.json, timeseries.csv and figures here")
    p.add_argument("--json", action="store_true", help="print the summary as JSON to stdout")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--quiet", action="store_true", help="do not print updates as they arrive")


def _printer(stream):
    def on_prediction(p: dict, rec) -> None:
        if not p.get("primary"):
            return
        m = p["order"] if p.get("method") == "wls" else "m"  # FE2: WLS order 2, FEm: the model predictor
        if p.get("fe_s") is None:
            print(f"t = {p['t_s']:7.1f} s  {prediction_label(p)}: no prediction ({p.get('reason')})", file=stream, flush=True)
            return
        tf = rec.true_fe_s
        err = f"  ({100 * (p['fe_s'] - tf) / tf:+.1f} % vs true FE)" if tf else ""
        act = "" if p.get("actionable") else "  [before the decision threshold]"
        print(f"t = {p['t_s']:7.1f} s  FE{m} = {p['fe_s']:7.1f} s  RMT{m} = {p['rmt_s']:7.1f} s{err}{act}",
              file=stream, flush=True)

    def on_event(e: dict, rec) -> None:
        print(f"event at {e['t_s']:7.1f} s: {e['name']}  ({e.get('detail', '')})", file=stream, flush=True)
    return on_prediction, on_event


def run(a) -> int:
    return run_with_config(a, load_config(a.config))


def run_with_config(a, cfg) -> int:
    truth = truth_from_args(a)
    try:
        from ..nodes import graph
    except ImportError as e:
        raise UserError(f"the ROS 2 nodes need rclpy ({e}); install with: pip install '.[ros]'") from None
    spec = spec_from_args(a, truth)
    extra = None
    if spec.model == "pybamm":  # the simulator flies the PyBaMM pack; the estimator believes its characterisation
        from ..truth.pybamm_truth import parallel_count
        p = spec.pack
        extra = {"sim_propulsion": {"truth.model": "pybamm", "truth.pybamm.parameter_set": p.parameter_set,
                                    "truth.pybamm.model": p.model, "truth.pybamm.ambient_c": float(p.ambient_c),
                                    "truth.pybamm.initial_c": float(p.ambient_c if p.initial_c is None else p.initial_c),
                                    "truth.pybamm.parallel": int(parallel_count(cfg, p))}}
        cfg = estimator_config(cfg, spec)
    overrides = graph.node_overrides(cfg, truth, a.seed, a.noise, a.real_time_factor, extra=extra)
    domain = a.domain_id if a.domain_id is not None else graph.default_domain_id()
    stream = sys.stderr if a.json else sys.stdout
    on_pred, on_event = (None, None) if a.quiet else _printer(stream)
    if not a.quiet:
        where = "one process per node" if a.processes else "one process"
        print(f"stack: sim_propulsion -> battery_estimator -> prognosis ({where}, ROS_DOMAIN_ID {domain}, "
              f"loopback only, real-time factor {a.real_time_factor:g})", file=stream, flush=True)
    try:
        res = graph.run_stack(overrides, namespace=a.namespace, processes=a.processes, domain_id=domain,
                              timeout_s=a.timeout, on_prediction=on_pred, on_event=on_event,
                              executor=getattr(a, "executor", "events"))
    except RuntimeError as e:
        raise UserError(str(e)) from None
    s = graph.summarize(res, cfg, truth, a.seed, a.noise)
    if not res.complete:
        print(f"warning: the stack stopped before the prognosis processed the last sample "
              f"(messages: {s['messages']})", file=sys.stderr)
    if a.out:
        try:
            report = stack_report(res, s, cfg)
        except ValueError as e:
            raise UserError(str(e)) from None
        write_report(a.out, report, figures=not a.no_figures)
    if a.json:
        sys.stdout.write(dumps(s) + "\n")
    elif not a.quiet:
        tf = s["true_fe_s"]
        print(f"true FE {tf:.1f} s; SoC RMSE ({s['estimator']}) {s['soc_rmse'][s['estimator']]:.4f}; "
              f"messages {s['messages']}; {res.wall_time_s:.1f} s wall" if tf else f"messages {s['messages']}")
        if a.out:
            print(f"report written to {a.out}")
    return 0 if res.complete else 1
