"""rosbag2 bags of ``sensor_msgs/msg/BatteryState``, read and written with ``rosbags`` (no rclpy).

Both storages of Jazzy's rosbag2 are supported: ``sqlite3`` and ``mcap``.

Reading: the BatteryState topic (``--topic``; default the only one, or ``battery_state``
when there are several, e.g. next to ``truth/battery_state``), the time of a
sample is its ``header.stamp`` (the bag's receive time if the stamps are all zero,
with a warning).  BatteryState defines the current as **negative while
discharging**; it is flipped to the core's discharge-positive convention here.
``design_capacity`` gives C_0, ``capacity / design_capacity`` the SoH, the length
of ``cell_voltage`` the cell count and ``power_supply_technology`` the chemistry.

Messages are decoded by a small CDR fast path (stamp, voltage, current: the first
fields of the message) that is checked against the full ``rosbags`` deserializer
on the first messages; a bag it does not match is read with the full one.

Writing (:func:`write_battery_bag`): one BatteryState per sample with
``header.stamp`` = the log's own clock, the current negated, ``cell_voltage``
per cell (NaN for each cell when only the count is known, as the message
definition asks), plus any extra topics (e.g. the simulator's truth).
"""
from __future__ import annotations

import math
import pathlib
import shutil
import struct
from typing import Iterable

import numpy as np

from .base import BatteryLog, LogError, finalize

BATTERY_STATE = "sensor_msgs/msg/BatteryState"
STORAGES = ("sqlite3", "mcap")
DEFAULT_TOPIC = "battery_state"  # the nodes' input topic (relative, so namespaces work)
TECHNOLOGY = {"lipo": 3, "lihv": 3, "liion": 2}  # POWER_SUPPLY_TECHNOLOGY_LIPO / _LION
TECH_TO_CHEM = {3: "lipo", 2: "liion"}
_HEAD = struct.Struct("<iII")  # sec, nanosec, frame_id length
_VTC = struct.Struct("<fff")  # voltage, temperature, current


def typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def is_bag(path: pathlib.Path) -> bool:
    if path.is_dir():
        return (path / "metadata.yaml").exists() or any(path.glob("*.db3")) or any(path.glob("*.mcap"))
    return path.suffix in (".db3", ".mcap")


def _bag_dir(path: pathlib.Path) -> pathlib.Path:
    if path.is_file() and path.suffix in (".db3", ".mcap"):
        return path.parent
    return path


def fast_decode_ns(raw) -> tuple[int, float, float]:
    """(stamp_ns, voltage, current) from a little-endian CDR BatteryState (the message as stored)."""
    sec, nsec, slen = _HEAD.unpack_from(raw, 4)
    off = 16 + slen
    off += (-(off - 4)) & 3  # align to 4 relative to the CDR body
    v, _temp, i = _VTC.unpack_from(raw, off)
    return sec * 1_000_000_000 + nsec, v, i


def fast_decode_extra(raw) -> tuple[float, float]:
    """(temperature, percentage) of a little-endian CDR BatteryState.

    After the header the message is voltage, temperature, current, charge, capacity,
    design_capacity, percentage (float32 each)."""
    _sec, _nsec, slen = _HEAD.unpack_from(raw, 4)
    off = 16 + slen
    off += (-(off - 4)) & 3
    temp, = struct.unpack_from("<f", raw, off + 4)
    pct, = struct.unpack_from("<f", raw, off + 24)
    return temp, pct


def fast_decode(raw) -> tuple[float, float, float]:
    """(stamp_s, voltage, current): :func:`fast_decode_ns` with the stamp in seconds."""
    ns, v, i = fast_decode_ns(raw)
    return ns * 1e-9, v, i


def _open_reader(d: pathlib.Path):
    from rosbags.rosbag2 import Reader
    try:
        r = Reader(d)
        r.open()
    except Exception as e:  # rosbags raises ReaderError, sqlite3 errors, yaml errors ...
        raise LogError(f"{d}: not a readable rosbag2 ({type(e).__name__}: {str(e).splitlines()[0][:160]})") \
            from None
    return r


def battery_topics(r) -> list[str]:
    return sorted({c.topic for c in r.connections if c.msgtype == BATTERY_STATE})


def _recover_mcap(d: pathlib.Path):
    """Messages of a damaged mcap bag (no summary: a recorder that crashed) read front to back.

    Returns ({topic: msgtype}, {topic: [(t_ns, raw), ...]}, error text or None), or None if
    there is no mcap file.
    """
    from mcap.records import Channel, Message, Schema
    from mcap.stream_reader import StreamReader
    files = sorted(p for p in d.iterdir() if p.suffix == ".mcap")
    if not files:
        return None
    schemas, chans, types, msgs, err = {}, {}, {}, {}, None
    for f in files:
        try:
            with open(f, "rb") as fh:
                for rec in StreamReader(fh, skip_magic=False).records:
                    if isinstance(rec, Schema):
                        schemas[rec.id] = rec.name
                    elif isinstance(rec, Channel):
                        chans[rec.id] = rec.topic
                        types[rec.topic] = schemas.get(rec.schema_id, "")
                    elif isinstance(rec, Message) and rec.channel_id in chans:
                        msgs.setdefault(chans[rec.channel_id], []).append((rec.log_time, rec.data))
        except Exception as e:  # the damage: keep what came before it
            err = f"{type(e).__name__}: {str(e)[:80]}"
            break
    return types, msgs, err


def read_bag(path, topic: str | None = None) -> BatteryLog:
    path = pathlib.Path(path)
    d = _bag_dir(path)
    notes: list[str] = []
    try:
        r = _open_reader(d)
    except LogError as e:
        rec = _recover_mcap(d) if d.is_dir() else None
        if rec is None or not rec[1]:
            raise e from None
        types, msgs, err = rec
        topic = _choose_topic(d, sorted(t for t, ty in types.items() if ty == BATTERY_STATE),
                              sorted(f"{t} ({ty})" for t, ty in types.items()), topic, notes)
        got = sorted(msgs.get(topic, []), key=lambda x: x[0])
        notes.append(f"the mcap bag is damaged ({str(e).split('(', 1)[-1].rstrip(')')}): recovered "
                     f"{len(got)} messages of {topic} by reading it front to back"
                     + (f", up to the damage ({err})" if err else ""))
        log = _read_messages(got, len(got), d, topic, "mcap")
        log.warnings[:0] = notes
        return log
    try:
        topics = battery_topics(r)
        others = sorted({f"{c.topic} ({c.msgtype})" for c in r.connections})
        topic = _choose_topic(d, topics, others, topic, notes)
        conns = [c for c in r.connections if c.topic == topic]
        storage = "mcap" if any(p.suffix == ".mcap" for p in d.iterdir()) else "sqlite3"
        stream = ((t_ns, raw) for _c, t_ns, raw in r.messages(connections=conns))
        log = _read_messages(stream, sum(c.msgcount for c in conns), d, topic, storage)
        log.warnings[:0] = notes
        return log
    finally:
        try:
            r.close()
        except Exception:
            pass


def _choose_topic(d, topics: list[str], others: list[str], topic: str | None, notes: list[str]) -> str:
    if not topics:
        raise LogError(f"{d}: no {BATTERY_STATE} topic in the bag (topics: {', '.join(others) or 'none'})")
    if topic is None:
        if len(topics) == 1:
            return topics[0]
        plain = [t for t in topics if t.lstrip("/") == DEFAULT_TOPIC]
        if not plain:
            raise LogError(f"{d}: {len(topics)} BatteryState topics ({', '.join(topics)}); choose one with --topic")
        notes.append(f"{len(topics)} BatteryState topics ({', '.join(topics)}); using {plain[0]} "
                     f"(choose with --topic)")
        return plain[0]
    want = {topic, "/" + topic.lstrip("/"), topic.lstrip("/")}
    match = [t for t in topics if t in want]
    if not match:
        raise LogError(f"{d}: no BatteryState topic {topic!r} (BatteryState topics: {', '.join(topics)})")
    return match[0]


def _read_messages(stream, n: int, d, topic, storage) -> BatteryLog:
    """Decode (receive time ns, raw CDR) pairs of one BatteryState topic into a BatteryLog."""
    ts = typestore()
    stamp = np.empty(n, dtype=np.int64)  # ns: float seconds since 1970 would lose 0.2 us
    recv = np.empty(n, dtype=np.int64)
    volt = np.empty(n)
    curr = np.empty(n)
    temp = np.empty(n)
    pct = np.empty(n)
    k = 0
    first = None
    use_fast = True
    warnings = []
    deser = ts.deserialize_cdr
    try:
        for t_ns, raw in stream:
            if k >= n:  # msgcount in the metadata was short: grow
                stamp, recv, volt, curr, temp, pct = (np.resize(a, 2 * n + 16)
                                                      for a in (stamp, recv, volt, curr, temp, pct))
                n = len(stamp)
            if first is None:
                first = deser(raw, BATTERY_STATE)
                use_fast = len(raw) > 20 and raw[1] == 1  # CDR_LE
            if use_fast and k < 16:
                m = deser(raw, BATTERY_STATE) if k else first
                ref = (m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec, m.voltage, m.current)
                ref += (m.temperature, m.percentage)
                got = fast_decode_ns(raw) + fast_decode_extra(raw)
                if not all(a == b or (math.isnan(a) and math.isnan(b)) for a, b in zip(got, ref)):
                    use_fast = False
            if use_fast:
                stamp[k], volt[k], curr[k] = fast_decode_ns(raw)
                temp[k], pct[k] = fast_decode_extra(raw)
            else:
                m = deser(raw, BATTERY_STATE)
                stamp[k] = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                volt[k], curr[k], temp[k], pct[k] = m.voltage, m.current, m.temperature, m.percentage
            recv[k] = t_ns
            k += 1
    except LogError:
        raise
    except Exception as e:  # damaged storage part-way through
        if k == 0:
            raise LogError(f"{d}: cannot read messages of {topic} ({type(e).__name__}: {str(e)[:160]})") from None
        warnings.append(f"the bag is damaged after {k} messages of {topic} ({type(e).__name__}); "
                        f"using those {k}")
    stamp, recv, volt, curr, temp, pct = stamp[:k], recv[:k], volt[:k], curr[:k], temp[:k], pct[:k]
    if k == 0:
        raise LogError(f"{d}: the topic {topic} has no messages")
    if np.all(stamp == 0):
        warnings.append("all header stamps are zero: using the bag's receive times")
        stamp = recv
    ns0 = int(stamp[0])
    meta = {}
    if first is not None:
        dc, cap = float(first.design_capacity), float(first.capacity)
        if math.isfinite(dc) and dc > 0:
            meta["capacity_ah"] = dc
            if math.isfinite(cap) and 0 < cap <= dc:
                meta["soh"] = cap / dc
        if len(first.cell_voltage):
            meta["cells"] = int(len(first.cell_voltage))
        chem = TECH_TO_CHEM.get(int(first.power_supply_technology))
        if chem:
            meta["chemistry"] = chem
    info = {"topic": topic, "storage": storage}
    if first is not None and str(first.serial_number).strip():
        info["pack_id"] = str(first.serial_number).strip()
    # seconds from the first stamp, divided as the nodes do (ros_conversions.rel_s): same floats
    log = finalize((stamp - ns0) / 1e9, volt, curr, fmt="rosbag2", source=str(d), sign=-1.0,
                   warnings=warnings, info=info,
                   gauge=pct, gauge_source="BatteryState.percentage", temperature_c=temp, **meta)
    log.t0_s += ns0 * 1e-9
    log.t0_is_epoch = bool(log.t0_s > 1e8)
    return log


# --------------------------------------------------------------------------- writing

def _float32_array(values) -> np.ndarray:
    return np.asarray(values, dtype=np.float32).ravel()


def battery_messages(log: BatteryLog, frame_id: str = "battery", chemistry: str | None = None):
    """(stamp_ns, BatteryState) for every sample of a log, in the message's own conventions."""
    ts = typestore()
    B = ts.types[BATTERY_STATE]
    H = ts.types["std_msgs/msg/Header"]
    T = ts.types["builtin_interfaces/msg/Time"]
    nan = float("nan")
    cells = log.cells
    cv = log.cell_voltage_v if (log.cell_voltage_v is not None and cells and
                                log.cell_voltage_v.shape[1] == cells) else None
    nan_cells = _float32_array([nan] * cells) if cells else _float32_array([])
    empty = _float32_array([])
    cap = log.capacity_ah if log.capacity_ah else nan
    full = cap * log.soh if (log.capacity_ah and log.soh) else nan
    tech = TECHNOLOGY.get(chemistry or log.chemistry or "", 0)
    # the log's own gauge and temperature go out as percentage / temperature (NaN: unknown)
    temp = log.temperature_c if log.temperature_c is not None else np.full(len(log), nan)
    pct = log.gauge_soc if log.gauge_soc is not None else np.full(len(log), nan)
    stamps_ns = np.round(log.stamps_s * 1e9).astype(np.int64)
    if len(stamps_ns) and stamps_ns[0] < 0:
        raise LogError(f"{log.source}: the first sample is at {log.stamps_s[0]:.3f} s, before time 0; "
                       f"a ROS stamp cannot be negative")
    if len(stamps_ns) and stamps_ns[0] == 0:
        # sec == nanosec == 0 is ROS's "unset" stamp (nodes fall back to their clock); a log whose
        # time starts at exactly 0 is written 1 ns later, which no consumer of float seconds can see.
        stamps_ns = stamps_ns + 1
    for k in range(len(log)):
        ns = int(stamps_ns[k])
        i = float(log.current_a[k])
        status = 2 if i > 0 else (1 if i < 0 else 3)  # DISCHARGING / CHARGING / NOT_CHARGING
        msg = B(header=H(stamp=T(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=frame_id),
                voltage=float(log.voltage_v[k]), temperature=float(temp[k]), current=-i, charge=nan,
                capacity=full, design_capacity=cap, percentage=float(pct[k]), power_supply_status=status, power_supply_health=0,
                power_supply_technology=tech, present=True,
                cell_voltage=_float32_array(cv[k]) if cv is not None else nan_cells,
                cell_temperature=empty, location="", serial_number=str(log.info.get("pack_id") or ""))
        yield ns, msg


def write_bag(path, streams: Iterable[tuple[str, str, Iterable]], storage: str = "sqlite3") -> int:
    """Write ``streams`` of (topic, msgtype, iterable of (stamp_ns, msg)) merged in time order.

    Returns the number of messages written.  Refuses to overwrite an existing path.
    """
    import heapq

    from rosbags.rosbag2 import StoragePlugin, Writer
    if storage not in STORAGES:
        raise LogError(f"--storage {storage!r}: allowed {', '.join(STORAGES)}")
    path = pathlib.Path(path)
    if path.exists():
        raise LogError(f"{path}: exists; rosbag2 writes a new directory (remove it or choose another name)")
    ts = typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    def tagged(j, msgs):
        for ns, msg in msgs:
            yield ns, j, msg

    count = 0
    writer = Writer(path, version=9, storage_plugin=plugin)
    try:
        writer.open()
        try:
            conns = []
            iters = []
            for j, (topic, msgtype, msgs) in enumerate(streams):
                conns.append(writer.add_connection(topic, msgtype, typestore=ts))
                iters.append(tagged(j, msgs))
            ser = ts.serialize_cdr
            for ns, j, msg in heapq.merge(*iters, key=lambda x: (x[0], x[1])):
                writer.write(conns[j], ns, ser(msg, conns[j].msgtype))
                count += 1
        finally:
            writer.close()
    except BaseException:
        shutil.rmtree(path, ignore_errors=True)  # never leave a half-written bag
        raise
    return count


def write_battery_bag(path, log: BatteryLog, storage: str = "sqlite3", topic: str = DEFAULT_TOPIC,
                      extra_streams=(), frame_id: str = "battery", chemistry: str | None = None) -> int:
    return write_bag(path, [(topic, BATTERY_STATE, battery_messages(log, frame_id, chemistry)),
                            *extra_streams], storage)
