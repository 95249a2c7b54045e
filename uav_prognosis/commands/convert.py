"""``uav-prognosis convert INPUT OUTPUT_BAG``: any supported log to a rosbag2 of BatteryState.

The bag holds ``sensor_msgs/msg/BatteryState`` on ``battery_state`` (``--topic-out``)
with ``header.stamp`` on the log's own clock (the bag's receive time equals the
stamp), the current **negative while discharging** as the message defines it,
``design_capacity`` = C_0, ``cell_voltage`` per cell (NaN per cell when only the
count is known) and ``power_supply_technology`` from ``--chemistry`` (LiHV, which the message cannot say, as LIPO,
with a warning).  Play it into
the nodes with ``bag_player`` (or ``ros2 bag play`` on a full ROS install).
"""
from __future__ import annotations

import sys

from .. import argtypes
from ..logs import read_log
from ..logs.rosbag import STORAGES, write_battery_bag
from .replay import add_input_args


def register(sub) -> None:
    p = sub.add_parser("convert", help="convert a flight log to a rosbag2 of sensor_msgs/BatteryState",
                       description=__doc__)
    add_input_args(p)
    p.add_argument("output", metavar="OUTPUT_BAG", help="bag directory to create (must not exist)")
    p.add_argument("--storage", choices=STORAGES, default="mcap",
                   help="rosbag2 storage (default mcap, as Jazzy's ros2 bag)")
    p.add_argument("--topic-out", type=argtypes.ros_topic, default="battery_state",
                   help="topic to write (default battery_state)")
    p.add_argument("--cells", type=argtypes.field("battery.cells"), metavar="N",
                   help="cell count to record (default: from the log)")
    p.add_argument("--capacity-ah", type=argtypes.field("battery.capacity_ah"), metavar="X",
                   help="design capacity to record (default: from the log)")
    p.add_argument("--chemistry", choices=("lipo", "lihv", "liion"), help="technology to record")
    p.set_defaults(func=run)


def run(a) -> int:
    log = read_log(a.input, a.format, a.topic, a.instance, getattr(a, "columns", None), align=False)
    if a.cells is not None:
        log.cells = a.cells
        if log.cell_voltage_v is not None and log.cell_voltage_v.shape[1] != a.cells:
            log.cell_voltage_v = None
    if a.capacity_ah is not None:
        log.capacity_ah = a.capacity_ah
    for w in log.warnings:
        print(f"warning: {w}", file=sys.stderr)
    if (a.chemistry or log.chemistry) == "lihv":
        print("warning: BatteryState has no LiHV technology: the bag says LIPO, so replay it with --chemistry lihv "
              "(as this log reads) for the same answers", file=sys.stderr)
    n = write_battery_bag(a.output, log, a.storage, a.topic_out, chemistry=a.chemistry)
    print(f"wrote {n} BatteryState messages ({log.duration_s:.1f} s) on {a.topic_out} to {a.output} "
          f"({a.storage})")
    return 0
