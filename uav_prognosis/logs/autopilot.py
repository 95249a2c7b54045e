"""A flight's battery samples as each autopilot really publishes them on ROS 2 (no rclpy).

Used to write bags and to drive the nodes the way a vehicle would (tests, ``record-sim
--autopilot``).  Each :class:`StreamRecord` is one message: topic, type, receive time and the
message's fields (flat; ``stamp_ns``/``frame_id`` for a header).

| style | topic | type | stamps | unknowns before the data | packs |
|---|---|---|---|---|---|
| ``px4`` / ``px4_v1`` | ``/fmu/out/battery_status`` (``_v1`` with message versioning) | ``px4_msgs/msg/BatteryStatus`` | ``timestamp`` µs since boot | ``voltage_v`` 0, ``current_a`` -1, ``remaining`` -1 | ``id`` 1, 2 |
| ``mavros`` | ``/mavros/battery`` | ``sensor_msgs/msg/BatteryState`` | receive time (epoch) | 65.535 V, +0.01 A, percentage -0.01 | ``location`` "id0", "id1" |
| ``ardupilot`` | ``/ap/battery`` | ``sensor_msgs/msg/BatteryState`` | µs since boot, then GPS time (+~1.7e9 s) | ``present`` false | ``header.frame_id`` "0", "1" |

The first pack carries the flight as given; the second one (``second_pack``) the same flight
with its voltage ×1.01 and current ×0.8, interleaved message by message.  QoS as each
publisher offers it (:data:`QOS`), for a bag's metadata.
"""
from __future__ import annotations

import math
import os
import pathlib
import re
from dataclasses import dataclass, field

import numpy as np

# MAVROS (sys_status plugin) publishes SYS_STATUS's "unknown" markers as numbers until
# BATTERY_STATUS arrives: voltage UINT16_MAX mV -> 65.535 V, current -1 cA -> +0.01 A
# (BatteryState: negative while discharging), battery_remaining -1 % -> percentage -0.01.
MAVROS_UNKNOWN_VOLTAGE_V = 65.535
MAVROS_UNKNOWN_CURRENT_A = 0.01
MAVROS_UNKNOWN_PERCENTAGE = -0.01
PACK_KEYS = ("auto", "frame_id", "location", "none")
_ID_LOCATION = re.compile(r"id(\d+)")


def is_close(x: float, ref: float, tol: float) -> bool:
    return math.isfinite(x) and abs(x - ref) <= tol


def is_mavros_unknown(voltage: float, current: float) -> tuple[bool, bool]:
    """(voltage, current) carry MAVROS' "unknown" numbers (BatteryState convention)."""
    return is_close(voltage, MAVROS_UNKNOWN_VOLTAGE_V, 5e-4), is_close(current, MAVROS_UNKNOWN_CURRENT_A, 1e-6)


def pack_id(frame_id: str, location: str, key: str = "auto") -> str:
    """Which pack a BatteryState is about, as the battery id string ("0", "1", ...).

    ``auto``: MAVROS' ``location = "id<N>"`` gives N; else ``header.frame_id`` (ArduPilot
    AP_DDS: the instance "0", "1", ...; PX4 as converted by the nodes: its ``id``).
    ``none``: every message is the same pack ("").
    """
    if key == "none":
        return ""
    if key in ("auto", "location"):
        m = _ID_LOCATION.fullmatch(location)
        if m:
            return m.group(1)
        if key == "location":
            return location
    return frame_id


def reported_cells(voltage_v: float, cell_voltage) -> int | None:
    """Cells in series a BatteryState reports; None when it does not say.

    ArduPilot without cell monitoring (through MAVROS) sends one "cell" equal to the pack
    voltage: that is no cell count.
    """
    n = len(cell_voltage)
    if n == 0:
        return None
    c0, v = float(cell_voltage[0]), float(voltage_v)
    if n == 1 and (not math.isfinite(c0) or is_close(c0, v, max(0.05, 0.02 * abs(v)))):
        return None
    return n


STYLES = ("px4", "px4_v1", "mavros", "ardupilot")
PX4_TYPE = "px4_msgs/msg/BatteryStatus"
BATTERY_STATE = "sensor_msgs/msg/BatteryState"
TOPICS = {"px4": "/fmu/out/battery_status", "px4_v1": "/fmu/out/battery_status_v1",
          "mavros": "/mavros/battery", "ardupilot": "/ap/battery"}
# offered QoS (rosbag2 metadata fields): PX4 uXRCE-DDS best effort + transient local; MAVROS sensor
# data (best effort, volatile); AP_DDS best effort, depth 5
QOS = {"px4": ("best_effort", "transient_local", 1), "px4_v1": ("best_effort", "transient_local", 1),
       "mavros": ("best_effort", "volatile", 5), "ardupilot": ("best_effort", "volatile", 5)}
PACK_IDS = {"px4": ("1", "2"), "px4_v1": ("1", "2"), "mavros": ("0", "1"), "ardupilot": ("0", "1")}
BOOT_S = 25.0  # the autopilot booted this long before the first sample
GPS_EPOCH_S = 1_733_000_000.0  # UTC of the flight's start once GPS time is known


@dataclass
class StreamRecord:
    topic: str
    msgtype: str
    recv_ns: int  # the bag's receive time (the companion computer's clock)
    fields: dict = field(default_factory=dict)
    pack: str = ""
    clean_index: int | None = None  # the flight sample it carries (None: an "unknown" message)


def px4_msg_file() -> pathlib.Path:
    """PX4's ``BatteryStatus.msg`` (BSD-3): ``$PX4_MSGS_DIR/msg``, else ``../shared/data/px4/px4_msgs/msg``."""
    env = os.environ.get("PX4_MSGS_DIR")
    base = pathlib.Path(env) if env else pathlib.Path(__file__).resolve().parents[3] / "shared/data/px4/px4_msgs"
    return base / "msg" / "BatteryStatus.msg"


def _px4_fields(t_us: int, v: float, i: float, pack_id: str, cells: int, capacity_mah: int, remaining: float,
                unknown: bool = False) -> dict:
    cv = [0.0] * 14
    if not unknown:
        cv[:cells] = [v / cells] * cells
    return {"timestamp": int(t_us), "connected": True, "voltage_v": 0.0 if unknown else v,
            "current_a": -1.0 if unknown else i, "current_average_a": -1.0 if unknown else i,
            "discharged_mah": -1.0, "remaining": -1.0 if unknown else remaining, "scale": -1.0,
            "time_remaining_s": math.nan, "temperature": math.nan, "cell_count": 0 if unknown else cells,
            "source": 0, "priority": int(pack_id) - 1, "capacity": capacity_mah, "cycle_count": 0,
            "average_time_to_empty": 0, "manufacture_date": 0, "state_of_health": 0, "max_error": 0,
            "id": int(pack_id), "interface_error": 0, "voltage_cell_v": cv, "max_cell_voltage_delta": 0.0,
            "is_powering_off": False, "is_required": False, "warning": 0, "faults": 0,
            "full_charge_capacity_wh": math.nan, "remaining_capacity_wh": math.nan, "over_discharge_count": 0,
            "nominal_voltage": math.nan, "internal_resistance_estimate": math.nan, "ocv_estimate": math.nan,
            "ocv_estimate_filtered": math.nan, "volt_based_soc_estimate": math.nan, "voltage_prediction": math.nan,
            "prediction_error": math.nan, "estimation_covariance_norm": math.nan}


def battery_state_fields(stamp_ns: int, frame_id: str, v: float, i_draw: float, *, percentage=math.nan,
                         design_capacity=math.nan, cell_voltage=(), location="", present=True) -> dict:
    """A BatteryState as plain fields (current negative while discharging)."""
    return {"stamp_ns": int(stamp_ns), "frame_id": frame_id, "voltage": v,
            "current": -i_draw if not math.isnan(i_draw) else math.nan, "temperature": math.nan,
            "charge": math.nan, "capacity": math.nan, "design_capacity": design_capacity, "percentage": percentage,
            "power_supply_status": 2 if i_draw > 0 else 0, "power_supply_health": 0,
            "power_supply_technology": 3, "present": present, "cell_voltage": list(cell_voltage),
            "cell_temperature": [], "location": location, "serial_number": ""}


def clean_records(t_s, v, i, t0_ns: int = 1_700_000_000 * 1_000_000_000, topic: str = "battery_state",
                  cells: int = 4, capacity_ah: float = 11.0) -> list[StreamRecord]:
    """The same flight as a textbook single-pack BatteryState stream (the reference)."""
    out = []
    for k, (t, vv, ii) in enumerate(zip(t_s, v, i)):
        ns = t0_ns + int(round(float(t) * 1e9))
        out.append(StreamRecord(topic, BATTERY_STATE, ns, battery_state_fields(
            ns, "battery", float(vv), float(ii), design_capacity=capacity_ah,
            cell_voltage=[float(vv) / cells] * cells), "", k))
    return out


def autopilot_records(t_s, v, i, style: str, *, second_pack: bool = True, unknown_samples: int = 3,
                      clock_switch_at_s: float | None = None, cells: int = 4, capacity_ah: float = 11.0,
                      receive_t0_ns: int = 1_700_000_000 * 1_000_000_000) -> list[StreamRecord]:
    """The flight (t [s from 0], V, discharge-positive A) as ``style`` publishes it, with two packs.

    ``unknown_samples`` messages of "unknown" markers come first (one sample period apart, before
    t = 0); ``clock_switch_at_s`` (ArduPilot only; default: the middle of the flight) is when
    GPS time becomes known and the stamps jump from boot time to UTC.
    """
    if style not in STYLES:
        raise ValueError(f"unknown autopilot style {style!r}: one of {', '.join(STYLES)}")
    t_s, v, i = (np.asarray(x, dtype=float) for x in (t_s, v, i))
    dt = float(np.median(np.diff(t_s))) if len(t_s) > 1 else 1.0
    ids = PACK_IDS[style]
    packs = [(ids[0], 1.0, 1.0)] + ([(ids[1], 1.01, 0.8)] if second_pack else [])
    if style == "ardupilot" and clock_switch_at_s is None and len(t_s):
        clock_switch_at_s = float(t_s[len(t_s) // 2])
    topic, out = TOPICS[style], []
    pct = lambda k: max(0.0, 1.0 - float(t_s[k]) / max(float(t_s[-1]), 1.0))  # noqa: E731 (the FC's own guess)

    def stamp_ns(t: float) -> int:
        if style in ("px4", "px4_v1"):
            return int(round((BOOT_S + t) * 1e6)) * 1000  # µs resolution
        if style == "ardupilot":
            if clock_switch_at_s is not None and t >= clock_switch_at_s:
                return int(round((GPS_EPOCH_S + t) * 1e6)) * 1000
            return int(round((BOOT_S + t) * 1e6)) * 1000
        return receive_t0_ns + int(round(t * 1e9))

    def record(t: float, pid: str, vv: float, ii: float, k: int | None, unknown: bool) -> StreamRecord:
        recv = receive_t0_ns + int(round(t * 1e9)) + ids.index(pid) * 1000
        if style in ("px4", "px4_v1"):
            f = _px4_fields(stamp_ns(t) // 1000, vv, ii, pid, cells, int(round(capacity_ah * 1000)),
                            pct(k) if k is not None else -1.0, unknown)
            return StreamRecord(topic, PX4_TYPE, recv, f, pid, k)
        if style == "mavros":
            if unknown:
                f = battery_state_fields(stamp_ns(t), "", 65.535, -0.01, percentage=-0.01, location=f"id{pid}")
            else:  # ArduPilot without cell monitoring: one fake "cell" = the pack voltage
                f = battery_state_fields(stamp_ns(t), "", vv, ii, percentage=pct(k), cell_voltage=[vv],
                                         location=f"id{pid}")
            return StreamRecord(topic, BATTERY_STATE, recv, f, pid, k)
        f = battery_state_fields(stamp_ns(t), pid, vv if not unknown else 0.0, ii if not unknown else math.nan,
                                 percentage=pct(k) if k is not None else math.nan, design_capacity=capacity_ah,
                                 present=not unknown)
        return StreamRecord(topic, BATTERY_STATE, recv, f, pid, k)

    for n in range(unknown_samples, 0, -1):
        for pid, _, _ in packs:
            out.append(record(float(t_s[0]) - n * dt if len(t_s) else -n * dt, pid, 0.0, 0.0, None, True))
    for k in range(len(t_s)):
        for pid, sv, si in packs:
            vv = float(np.float32(v[k] * sv)) if sv != 1.0 else float(v[k])
            ii = float(np.float32(i[k] * si)) if si != 1.0 else float(i[k])
            out.append(record(float(t_s[k]), pid, vv, ii, k, False))
    return out
