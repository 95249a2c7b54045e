"""``uav-prognosis record-sim OUTPUT_BAG``: the simulated mission as a rosbag2, with the truth.

Topics:

- ``battery_state`` (sensor_msgs/BatteryState): the measured (noisy) voltage and
  current, as a real pack monitor would publish them (current negative while
  discharging), ``design_capacity`` = C_0 and NaN ``cell_voltage`` per cell.
- ``truth/battery_state`` (sensor_msgs/BatteryState): the noise-free voltage and
  current, ``percentage`` = the true SoC, ``charge`` = the true remaining charge [Ah].
- ``truth/soc`` (std_msgs/Float64): the true SoC.
- ``truth/flight_endurance`` (std_msgs/Float64): the true FE [s since the first
  sample], once, stamped when the truth reaches the SVT.

Stamps are ``--start-stamp-s`` + mission time (a fixed, reproducible epoch).
"""
from __future__ import annotations

import numpy as np

from .. import argtypes
from ..core.params import load_config
from ..logs.base import finalize
from ..logs.rosbag import BATTERY_STATE, STORAGES, battery_messages, typestore, write_bag
from ..truth import fly, spec_from_args
from .simulate import add_common_sim_args, truth_from_args

DEFAULT_START_STAMP_S = 1_700_000_000.0


def register(sub) -> None:
    p = sub.add_parser("record-sim", help="write a simulated mission as a rosbag2 (measured + truth topics)",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    add_common_sim_args(p)
    p.add_argument("output", metavar="OUTPUT_BAG", help="bag directory to create (must not exist)")
    p.add_argument("--storage", choices=STORAGES, default="mcap",
                   help="rosbag2 storage (default mcap, as Jazzy's ros2 bag)")
    p.add_argument("--start-stamp-s", type=argtypes.node_param("sim_propulsion", "start_stamp_s"), default=DEFAULT_START_STAMP_S, metavar="T",
                   help=f"stamp of the first sample [s] (default {DEFAULT_START_STAMP_S:.0f})")
    p.add_argument("--duration-s", type=argtypes.number("--duration-s", 0, None, lo_open=True, unit="s"), metavar="T",
                   help="keep only the first T seconds of the mission")
    p.set_defaults(func=run)


def mission_logs(cfg, m, start_stamp_s: float, duration_s: float | None = None):
    """(measured log, truth log, soc_true, true_fe_s) of a simulated mission."""
    n = len(m.t_s) if duration_s is None else int(np.searchsorted(m.t_s, duration_s, side="right"))
    if n < 2:
        raise ValueError(f"--duration-s = {duration_s}: keeps fewer than 2 samples")
    b = cfg.battery
    kw = dict(fmt="sim", source="record-sim", cells=b.cells, capacity_ah=b.capacity_ah)
    meas = finalize(m.t_s[:n], m.voltage_v[:n], m.current_a[:n], **kw)
    true = finalize(m.t_s[:n], m.voltage_true_v[:n], m.current_true_a[:n], **kw)
    meas.t0_s = true.t0_s = start_stamp_s
    return meas, true, m.soc_true[:n]


def run(a) -> int:
    cfg = load_config(a.config)
    truth = truth_from_args(a)
    spec = spec_from_args(a, truth)
    m = fly(cfg, spec, seed=a.seed, noise=a.noise)
    meas, true, soc = mission_logs(cfg, m, a.start_stamp_s, a.duration_s)
    ts = typestore()
    F64 = ts.types["std_msgs/msg/Float64"]
    stamps = np.round(meas.stamps_s * 1e9).astype(np.int64)
    cap_as = (cfg.battery.capacity_ah * truth.soh if spec.model == "ecm" else
                       m.extra["pybamm"]["cell_capacity_ah"] * m.extra["pybamm"]["parallel"])

    def truth_states():
        for (ns, msg), s in zip(battery_messages(true, "battery"), soc):
            msg.percentage = float(s)
            msg.charge = float(s * cap_as)
            msg.capacity = float(cap_as)
            yield ns, msg

    streams = [("battery_state", BATTERY_STATE, battery_messages(meas, "battery")),
               ("truth/battery_state", BATTERY_STATE, truth_states()),
               ("truth/soc", "std_msgs/msg/Float64", ((int(ns), F64(data=float(s))) for ns, s in zip(stamps, soc)))]
    if m.true_fe_s is not None and m.true_fe_s <= meas.duration_s:
        fe_ns = int(round((a.start_stamp_s + m.true_fe_s) * 1e9))
        streams.append(("truth/flight_endurance", "std_msgs/msg/Float64", [(fe_ns, F64(data=float(m.true_fe_s)))]))
    n = write_bag(a.output, streams, a.storage)
    fe = f"{m.true_fe_s:.1f} s" if m.true_fe_s is not None else "not reached"
    print(f"wrote {n} messages ({len(meas)} samples, {meas.duration_s:.1f} s) to {a.output} ({a.storage}); "
          f"true FE {fe}")
    return 0
