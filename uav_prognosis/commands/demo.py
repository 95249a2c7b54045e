"""``uav-prognosis demo``: what ``make demo`` runs -- the three ROS 2 nodes on the simulated mission.

``sim_propulsion`` -> ``battery_estimator`` -> ``prognosis`` as one graph on a private
domain with loopback-only discovery (``uav-prognosis stack``), the mission accelerated
(default 20x: the ~21-minute flight takes about a minute) with a 10 Hz BatteryState
(the rate MAVROS typically delivers), printing each FE/RMT update and each event as it
arrives, and writing the paper's figures from what the prognosis node published.
"""
from __future__ import annotations

import argparse

from .. import argtypes
from ..core.params import load_config
from . import stack


def register(sub) -> None:
    p = sub.add_parser("demo", help="the three ROS 2 nodes on the simulated mission (what `make demo` runs)",
                       description=__doc__)
    p.add_argument("--out", metavar="DIR", default="out/demo", help="report folder (default out/demo)")
    p.add_argument("--seed", type=argtypes.node_param("sim_propulsion", "seed"), default=0)
    p.add_argument("--real-time-factor", type=argtypes.node_param("sim_propulsion", "real_time_factor"), default=20.0, metavar="X",
                   help="simulated seconds per wall second; 0 = as fast as possible (default 20)")
    p.add_argument("--sample-rate-hz", type=argtypes.field("mission.sample_rate_hz"), default=10.0, metavar="HZ",
                   help="BatteryState rate of the simulator (default 10; the paper's 100 takes longer)")
    p.add_argument("--processes", action="store_true", help="one OS process per node")
    p.add_argument("--config", metavar="FILE", help="YAML configuration (as for simulate)")
    p.set_defaults(func=run)


def run(a) -> int:
    cfg = load_config(a.config)
    cfg = cfg.with_overrides({"mission": {"sample_rate_hz": a.sample_rate_hz}})
    args = argparse.Namespace(config=a.config, seed=a.seed, true_soh=1.0, true_resistance_scale=1.0,
                              true_initial_soc=1.0, noise=None, real_time_factor=a.real_time_factor,
                              namespace="", processes=a.processes, domain_id=None, timeout=3600.0, out=a.out,
                              json=False, no_figures=False, quiet=False)
    return stack.run_with_config(args, cfg)
