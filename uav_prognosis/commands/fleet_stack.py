"""``uav-prognosis fleet-stack``: N simulated vehicles on one ROS 2 graph, each against its offline run."""
from __future__ import annotations

import sys

from .. import argtypes
from ..report import dumps


def register(sub) -> None:
    p = sub.add_parser("fleet-stack", help="N namespaced vehicles (simulator, estimator, prognosis) in one DDS domain, "
                                           "one process each; every FE against the vehicle's offline run",
                       description=__doc__)
    p.add_argument("--vehicles", type=argtypes.number("--vehicles", 1, 100, integer=True), default=3, metavar="N",
                   help="number of vehicles (default 3)")
    p.add_argument("--config", metavar="FILE", help="core configuration for every vehicle (as for simulate)")
    p.add_argument("--seed", type=argtypes.node_param("sim_propulsion", "seed"), default=0,
                   help="vehicle K flies seed SEED+K-1 (default 0)")
    p.add_argument("--domain-id", type=argtypes.number("--domain-id", 0, 232, integer=True), default=None, metavar="N",
                   help="the fleet's ROS_DOMAIN_ID")
    p.add_argument("--processes", action="store_true", help="each vehicle's nodes as three processes")
    p.add_argument("--executor", choices=("events", "single"), default="events",
                   help="rclpy executor of each vehicle's nodes: events (rclpy.experimental.EventsExecutor, the "
                        "default) or single (SingleThreadedExecutor)")
    p.add_argument("--timeout", type=argtypes.number("--timeout", 0, 1e7, lo_open=True, unit="s"), default=1800.0,
                   metavar="S", help="each vehicle's stack gives up after this many seconds of wall time (default 1800)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run)


def run(a) -> int:
    from ..cli import UserError
    from ..core.params import load_config
    from ..nodes.fleet_graph import run_fleet
    from ..nodes.graph import default_domain_id
    load_config(a.config)  # a bad file: one error line here, not in every vehicle's process
    try:
        res = run_fleet(a.vehicles, domain_id=a.domain_id if a.domain_id is not None else default_domain_id(),
                        config=a.config, seed0=a.seed, processes=a.processes, executor=a.executor,
                        timeout_s=a.timeout)
    except RuntimeError as e:  # a vehicle's process failed or timed out: its own message
        raise UserError(str(e).strip().splitlines()[-1]) from None
    if a.json:
        sys.stdout.write(dumps(res.to_dict()) + "\n")
        return 0
    for v in res.vehicles:
        print(f"{v['namespace']:6} seed {v['seed']:3d}: {v['samples']} samples, {v['predictions_compared']} FE "
              f"compared with its offline run, max relative difference {100 * v['max_rel_diff']:.2e} % "
              f"({100 * v['max_rel_diff_float64']:.2e} % on float64 samples), {v['missing']} missing, "
              f"{v['lost']} lost")
    print(f"fleet of {len(res.vehicles)}: max relative FE difference {100 * res.max_rel_diff:.2e} % to the offline "
          f"run on the samples as received ({100 * res.max_rel_diff_float64:.2e} % on float64 samples); "
          f"{res.wall_s:.1f} s wall, {res.cpu_s:.1f} s CPU")
    return 0
