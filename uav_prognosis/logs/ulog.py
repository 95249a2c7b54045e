"""PX4 ULog: the ``battery_status`` topic, read with pyulog.

``timestamp`` is microseconds since boot; ``voltage_v`` and ``current_a`` are
discharge positive; PX4 marks an unknown current with -1 and an unknown voltage
with 0, and ``connected`` is false before a pack is detected: such rows are dropped
and counted.  Each battery is one ``multi_id`` instance (``--instance N``);
``cell_count`` and ``capacity`` (mAh) come from the messages, or from the
``BATn_N_CELLS`` / ``BATn_CAPACITY`` parameters; ``remaining`` is the gauge and
``temperature`` the battery temperature.
"""
from __future__ import annotations

import pathlib

import numpy as np

from .base import BatteryLog, LogError, finalize

ULOG_MAGIC = b"ULog\x01\x12\x35"


def sniff(path, head: bytes | None) -> str | None:
    """Format detector (``logs.register_format``): a PX4 ULog starts with its magic."""
    return "ulog" if head is not None and head.startswith(ULOG_MAGIC[:4]) else None


def read_ulog(path, instance: int | None = None) -> BatteryLog:
    path = pathlib.Path(path)
    try:
        from pyulog import ULog
    except ImportError as e:  # pragma: no cover - a dependency of the [logs] extra
        raise LogError(f"reading ULog needs pyulog (pip install 'uav_prognosis[logs]'): {e}") from None
    try:
        u = ULog(str(path), message_name_filter_list=["battery_status"], disable_str_exceptions=True)
    except Exception as e:  # pyulog raises bare Exceptions, struct.error, IndexError on damage
        raise LogError(f"{path}: not a readable ULog ({type(e).__name__}: {str(e)[:120]})") from None
    data = sorted((d for d in u.data_list if d.name == "battery_status"), key=lambda d: d.multi_id)
    if not data:
        raise LogError(f"{path}: the ULog has no battery_status messages")
    ids = [d.multi_id for d in data]
    warnings = []
    if instance is None:
        d = data[0]
        if len(data) > 1:
            warnings.append(f"{len(data)} battery_status instances ({', '.join(map(str, ids))}); "
                            f"using instance {d.multi_id} (choose with --instance)")
    else:
        match = [d for d in data if d.multi_id == instance]
        if not match:
            raise LogError(f"{path}: no battery_status instance {instance} (the log has {ids})")
        d = match[0]
    f = d.data
    t = f["timestamp"].astype(float) * 1e-6
    v = f["voltage_v"].astype(float)
    i = f["current_a"].astype(float)
    valid = i != -1.0  # PX4: -1 if unknown
    if "connected" in f:
        valid &= f["connected"].astype(bool)
    n_cells = None
    if "cell_count" in f:
        cc = f["cell_count"][valid] if np.any(valid) else f["cell_count"]
        cc = cc[cc > 0]
        if cc.size:
            n_cells = int(np.bincount(cc.astype(int)).argmax())
    prefix = f"BAT{d.multi_id + 1}_"
    params = u.initial_parameters
    if n_cells is None:
        n = params.get(prefix + "N_CELLS", params.get("BAT_N_CELLS"))
        n_cells = int(n) if n and n > 0 else None
    cap_mah = None
    if "capacity" in f and np.any(f["capacity"] > 0):
        cap_mah = float(np.median(f["capacity"][f["capacity"] > 0]))
    else:
        c = params.get(prefix + "CAPACITY", params.get("BAT_CAPACITY"))
        cap_mah = float(c) if c and c > 0 else None
    cell_v = None
    keys = [k for k in (f"voltage_cell_v[{j}]" for j in range(32)) if k in f]
    if keys and n_cells:
        cell_v = np.column_stack([f[k].astype(float) for k in keys[:n_cells]])
    # remaining: PX4's own gauge 0..1 (-1 unknown); temperature [degC] (NaN unknown)
    rem = f["remaining"].astype(float) if "remaining" in f else None
    tmp = f["temperature"].astype(float) if "temperature" in f else None
    # time_remaining_s: PX4's own remaining flight time estimate (NaN or 0 unknown)
    trem = f["time_remaining_s"].astype(float) if "time_remaining_s" in f else None
    info = {"instance": int(d.multi_id), "instances": ids}
    # identity: the smart battery's serial_number (0 = unknown), the autopilot's sys_uuid
    if "serial_number" in f:
        sn = f["serial_number"][f["serial_number"] > 0]
        if sn.size:
            info["pack_id"] = f"px4:{int(np.bincount(sn.astype(int)).argmax())}"
    uuid = u.msg_info_dict.get("sys_uuid")
    if uuid:
        info["aircraft_id"] = f"px4:{uuid}"
    log = finalize(t, v, i, fmt="ulog", source=str(path), valid=valid, drop_reason="bad_current",
                   gauge=rem, gauge_source="battery_status.remaining", temperature_c=tmp,
                   remaining_time_s=trem,
                   warnings=warnings, cell_voltage=cell_v, cells=n_cells,
                   capacity_ah=cap_mah / 1000.0 if cap_mah else None, info=info)
    return log
