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
import struct
from typing import Iterable

import numpy as np

from ..core.timeline import DEFAULT_SWITCH_S, continue_across_switches
from .autopilot import MAVROS_UNKNOWN_CURRENT_A, MAVROS_UNKNOWN_VOLTAGE_V, is_mavros_unknown, pack_id, reported_cells
from .base import BatteryLog, LogError, finalize

BATTERY_STATE = "sensor_msgs/msg/BatteryState"
PX4_BATTERY_STATUS = "px4_msgs/msg/BatteryStatus"
STORAGES = ("mcap", "sqlite3")  # mcap first: the Jazzy default, and the default of the bag-writing commands
DEFAULT_STORAGE = "mcap"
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


def is_px4_battery_status(msgtype: str) -> bool:
    return msgtype == PX4_BATTERY_STATUS


def battery_topics(r) -> list[str]:
    """Topics of BatteryState or PX4 BatteryStatus."""
    return sorted({c.topic for c in r.connections if c.msgtype == BATTERY_STATE or is_px4_battery_status(c.msgtype)})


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


def sniff(path, head: bytes | None) -> str | None:
    """Format detector (``logs.register_format``): a bag folder (or its ``.mcap``/``.db3``)."""
    return "rosbag2" if is_bag(pathlib.Path(path)) else None


def read_bag(path, topic: str | None = None, battery: str | None = None) -> BatteryLog:
    """One pack's samples from a bag of BatteryState or PX4 BatteryStatus.

    ``battery``: the pack id (MAVROS ``location`` "id<N>" -> "N", ArduPilot ``header.frame_id``,
    PX4 ``id``; default the first pack seen); ``info["packs"]`` lists the packs found.
    """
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
        if is_px4_battery_status(types.get(topic, "")):
            raise LogError(f"{d}: the damaged mcap bag holds PX4 BatteryStatus; only BatteryState is recovered")
        log = _read_messages(got, len(got), d, topic, "mcap", battery)
        log.warnings[:0] = notes
        return log
    try:
        topics = battery_topics(r)
        others = sorted({f"{c.topic} ({c.msgtype})" for c in r.connections})
        topic = _choose_topic(d, topics, others, topic, notes)
        conns = [c for c in r.connections if c.topic == topic]
        storage = "mcap" if any(p.suffix == ".mcap" for p in d.iterdir()) else "sqlite3"
        if any(is_px4_battery_status(c.msgtype) for c in conns):
            r.close()
            log = _read_px4(d, topic, storage, battery)
        else:
            stream = ((t_ns, raw) for _c, t_ns, raw in r.messages(connections=conns))
            log = _read_messages(stream, sum(c.msgcount for c in conns), d, topic, storage, battery)
        log.warnings[:0] = notes
        return log
    finally:
        try:
            r.close()
        except Exception:
            pass


def _choose_topic(d, topics: list[str], others: list[str], topic: str | None, notes: list[str]) -> str:
    if not topics:
        raise LogError(f"{d}: no {BATTERY_STATE} or {PX4_BATTERY_STATUS} topic in the bag "
                       f"(topics: {', '.join(others) or 'none'})")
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


def _read_messages(stream, n: int, d, topic, storage, battery: str | None = None) -> BatteryLog:
    """Decode (receive time ns, raw CDR) pairs of one BatteryState topic into a BatteryLog."""
    ts = typestore()
    stamp = np.empty(n, dtype=np.int64)  # ns: float seconds since 1970 would lose 0.2 us
    recv = np.empty(n, dtype=np.int64)
    volt = np.empty(n)
    curr = np.empty(n)
    temp = np.empty(n)
    pct = np.empty(n)
    keys: list = []  # per message: the pack (frame_id bytes on the fast path, else the pack id)
    firsts: dict = {}  # pack -> its first message with known values (what the pack info comes from)
    k = 0
    first = None
    use_fast = True
    by_location = False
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
                # MAVROS tells packs apart by location "id<N>" (at the end of the message): full decode
                by_location = pack_id(first.header.frame_id, first.location) != first.header.frame_id
                use_fast = use_fast and not by_location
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
                key = bytes(raw[16:15 + _HEAD.unpack_from(raw, 4)[2]])
            else:
                m = deser(raw, BATTERY_STATE)
                stamp[k] = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
                volt[k], curr[k], temp[k], pct[k] = m.voltage, m.current, m.temperature, m.percentage
                key = pack_id(m.header.frame_id, m.location)
            if key not in firsts and not any(is_mavros_unknown(volt[k], curr[k])) and volt[k] > 0:
                firsts[key] = deser(raw, BATTERY_STATE)
            keys.append(key)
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
    if use_fast and not by_location:  # frame_id bytes -> pack ids
        keys = [x.decode("utf-8", "replace") if isinstance(x, (bytes, memoryview)) else x for x in keys]
        firsts = {(x.decode("utf-8", "replace") if isinstance(x, (bytes, memoryview)) else x): m
                  for x, m in firsts.items()}
    sel, pack, packs = _select_pack(keys, battery, d, topic, warnings)
    if sel is not None:
        stamp, recv, volt, curr, temp, pct = (a[sel] for a in (stamp, recv, volt, curr, temp, pct))
    unk_v = np.abs(volt - MAVROS_UNKNOWN_VOLTAGE_V) <= 5e-4
    unk_i = np.abs(curr - MAVROS_UNKNOWN_CURRENT_A) <= 1e-6
    if unk_v.any() or unk_i.any():
        warnings.append(f"{int((unk_v | unk_i).sum())} messages carry MAVROS' 'unknown' numbers (65.535 V / "
                        "+0.01 A, before BATTERY_STATUS): dropped")
        volt = np.where(unk_v, np.nan, volt)
        curr = np.where(unk_i, np.nan, curr)
    if np.all(stamp == 0):
        warnings.append("all header stamps are zero: using the bag's receive times")
        stamp = recv
    meta = {}
    m0 = firsts.get(pack) or first
    if m0 is not None:
        dc, cap = float(m0.design_capacity), float(m0.capacity)
        if math.isfinite(dc) and dc > 0:
            meta["capacity_ah"] = dc
            if math.isfinite(cap) and 0 < cap <= dc:
                meta["soh"] = cap / dc
        cells = reported_cells(m0.voltage, m0.cell_voltage)
        if cells:
            meta["cells"] = cells
        chem = TECH_TO_CHEM.get(int(m0.power_supply_technology))
        if chem:
            meta["chemistry"] = chem
    info = {"topic": topic, "storage": storage, "packs": packs, "pack": pack}
    if m0 is not None and str(m0.serial_number).strip():
        info["pack_id"] = str(m0.serial_number).strip()
    return _finish(stamp, volt, curr, temp, pct, d, warnings, info, meta, sign=-1.0,
                   gauge_source="BatteryState.percentage")


def _select_pack(keys: list, battery: str | None, d, topic, warnings: list):
    """(row mask or None for all, chosen pack, packs in order of appearance)."""
    packs = list(dict.fromkeys(keys))
    if battery is not None:
        battery = str(battery)
        if battery not in packs:
            raise LogError(f"{d}: no battery {battery!r} on {topic} (packs found: "
                           f"{', '.join(repr(p) for p in packs)})")
        pack = battery
    else:
        pack = packs[0]
    if len(packs) == 1:
        return None, pack, packs
    if battery is None:
        warnings.append(f"{len(packs)} packs on {topic} ({', '.join(repr(p) for p in packs)}); using {pack!r} "
                        "(choose with --battery)")
    return np.fromiter((x == pack for x in keys), dtype=bool, count=len(keys)), pack, packs


def _finish(stamp, volt, curr, temp, pct, d, warnings, info, meta, sign, gauge_source) -> BatteryLog:
    """Stamps on one time line (a clock-source switch continued), then the shared clean-up."""
    stamp, switches = continue_across_switches(stamp)
    if switches:
        warnings.append(f"the stamps jumped forward {switches} time(s) by more than "
                        f"{DEFAULT_SWITCH_S:g} s (clock source switched, e.g. ArduPilot boot time -> GPS time): "
                        "the time line continues with the previous sample period")
        info["clock_switches"] = switches
    ns0 = int(stamp[0])
    # seconds from the first stamp, divided as the nodes do (ros_conversions.rel_s): same floats
    log = finalize((stamp - ns0) / 1e9, volt, curr, fmt="rosbag2", source=str(d), sign=sign,
                   warnings=warnings, info=info,
                   gauge=pct, gauge_source=gauge_source, temperature_c=temp, **meta)
    log.t0_s += ns0 * 1e-9
    log.t0_is_epoch = bool(log.t0_s > 1e8)
    return log


def _read_px4(d, topic, storage, battery: str | None) -> BatteryLog:
    """PX4 ``BatteryStatus`` (uXRCE-DDS) from the bag's own message definition (no px4_msgs needed)."""
    from rosbags.highlevel import AnyReader
    try:
        with AnyReader([d], default_typestore=typestore()) as r:
            conns = [c for c in r.connections if c.topic == topic]
            rows = [(r.deserialize(raw, c.msgtype), t_ns) for c, t_ns, raw in r.messages(connections=conns)]
    except Exception as e:
        raise LogError(f"{d}: cannot read {topic} as {PX4_BATTERY_STATUS} from the bag's message definition "
                       f"({type(e).__name__}: {str(e)[:160]})") from None
    if not rows:
        raise LogError(f"{d}: the topic {topic} has no messages")
    warnings: list[str] = []
    keys = [str(int(m.id)) for m, _ in rows]
    sel, pack, packs = _select_pack(keys, battery, d, topic, warnings)
    if sel is not None:
        rows = [x for x, keep in zip(rows, sel) if keep]
    stamp = np.array([int(m.timestamp) * 1000 for m, _ in rows], dtype=np.int64)  # µs since boot
    volt = np.array([float(m.voltage_v) for m, _ in rows])
    curr = np.array([float(m.current_a) for m, _ in rows])
    temp = np.array([float(m.temperature) for m, _ in rows])
    pct = np.array([float(m.remaining) for m, _ in rows])
    connected = np.array([bool(m.connected) for m, _ in rows])
    unknown = (volt <= 0) | (np.abs(curr + 1.0) <= 1e-6) | ~connected
    if unknown.any():
        warnings.append(f"{int(unknown.sum())} messages with PX4's 'unknown' values (voltage_v 0, current_a -1) "
                        "or not connected: dropped")
    volt = np.where(unknown, np.nan, volt)
    curr = np.where(unknown, np.nan, curr)
    meta = {}
    good = [m for (m, _), u in zip(rows, unknown) if not u]
    if good:
        if int(good[0].cell_count) > 0:
            meta["cells"] = int(good[0].cell_count)
        if int(good[0].capacity) > 0:
            meta["capacity_ah"] = int(good[0].capacity) / 1000.0
    info = {"topic": topic, "storage": storage, "packs": packs, "pack": pack, "msgtype": PX4_BATTERY_STATUS}
    return _finish(stamp, volt, curr, temp, pct, d, warnings, info, meta, sign=1.0,
                   gauge_source="BatteryStatus.remaining")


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


def write_bag(path, streams: Iterable[tuple[str, str, Iterable]], storage: str = DEFAULT_STORAGE,
              store=None, qos: dict | None = None) -> int:
    """Write ``streams`` of (topic, msgtype, iterable of (stamp_ns, msg)) merged in time order.

    ``store``: the typestore (default Jazzy's; one with PX4's types for BatteryStatus);
    ``qos``: {topic: (reliability, durability, depth)} offered QoS for the metadata.
    Returns the number of messages written.  Refuses to overwrite an existing path.
    """

    from rosbags.rosbag2 import StoragePlugin, Writer
    if storage not in STORAGES:
        raise LogError(f"--storage {storage!r}: allowed {', '.join(STORAGES)}")
    path = pathlib.Path(path)
    if path.exists():
        raise LogError(f"{path}: exists; rosbag2 writes a new directory (remove it or choose another name)")
    ts = store if store is not None else typestore()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    def tagged(j, msgs):
        for ns, msg in msgs:
            yield ns, j, msg

    count = 0
    from ..atomic import staged_path
    with staged_path(path) as tmp:  # written under a staging name, renamed into place on success only
        count = _write_streams(Writer(tmp, version=9, storage_plugin=plugin), streams, ts, qos, tagged)
    return count


def _write_streams(writer, streams, ts, qos, tagged) -> int:
    """Open ``writer``, write the streams merged in time order, close it; the message count."""
    import heapq
    count = 0
    writer.open()
    try:
        conns = []
        iters = []
        for j, (topic, msgtype, msgs) in enumerate(streams):
            q = (qos or {}).get(topic)
            conns.append(writer.add_connection(topic, msgtype, typestore=ts,
                                               offered_qos_profiles=[_qos(*q)] if q else ()))
            iters.append(tagged(j, msgs))
        ser = ts.serialize_cdr
        for ns, j, msg in heapq.merge(*iters, key=lambda x: (x[0], x[1])):
            writer.write(conns[j], ns, ser(msg, conns[j].msgtype))
            count += 1
    finally:
        writer.close()
    return count


def write_mcap_records(path, topics: list[tuple[str, str]], windows, store=None) -> int:
    """A rosbag2 folder with one MCAP file from message records built in blocks (:mod:`uav_prognosis.cdr`).

    ``topics``: [(topic, msgtype)], connection ``j`` = ``topics[j]``, channel id ``j + 1``.
    ``windows``: an iterable of lists of parts ``(j, stamps_ns, records)`` -- ``records`` an
    (m, L) uint8 array of m MCAP message records of channel ``j + 1`` (or a list of m
    ``bytes`` records) at ``stamps_ns`` -- consecutive in time: every part of a window is
    written before the next window's, merged in order of (stamp, j) as :func:`write_bag`
    merges its streams.  Chunks and their message indexes are those rosbags' writer makes
    (its writer opens and closes the bag; only the per-message work is done here in blocks).
    Returns the message count.  Without rosbags' MCAP writer internals: :class:`LogError`.
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.rosbag2 import storage_mcap as sm
    path = pathlib.Path(path)
    if path.exists():
        raise LogError(f"{path}: exists; rosbag2 writes a new directory (remove it or choose another name)")
    ts = store if store is not None else typestore()
    count = 0
    from ..atomic import staged_path
    with staged_path(path) as tmp:
        writer = Writer(tmp, version=9, storage_plugin=StoragePlugin.MCAP)
        writer.open()
        try:
            conns = [writer.add_connection(topic, msgtype, typestore=ts) for topic, msgtype in topics]
            if [c.id for c in conns] != list(range(1, len(conns) + 1)):
                raise LogError("rosbags numbered the connections other than 1, 2, ...")
            st = writer.storage
            if not (isinstance(st, sm.McapWriter) and hasattr(st, "chunk") and hasattr(st.chunk, "msgs")):
                raise LogError("rosbags' MCAP writer is not the one write_mcap_records knows")
            st.close_chunk = _close_chunk.__get__(st)
            for parts in windows:
                count += _write_window(writer, st, conns, parts)
        finally:
            writer.close()
    return count


def window_bytes(parts, fast: bool = True):
    """A window's parts (as :func:`write_mcap_records` takes them) merged in (stamp, j) order:
    (stamps, channels j, file order, each message's byte offset, the bytes as pieces), or None
    for a window without messages.  ``fast``: the common order assembled by row copies
    (:func:`_interleaved`); otherwise, or for any other order, every record's bytes are scattered
    to its offset (the same bytes, ``test/test_results_mcap.py``)."""
    ns, js, rows, lens = [], [], [], []
    for j, stamps, recs in parts:
        m = len(stamps)
        if not m:
            continue
        ns.append(np.asarray(stamps, dtype=np.int64))
        js.append(np.full(m, j, dtype=np.int64))
        rows.append(recs)
        lens.append(np.full(m, recs.shape[1], dtype=np.int64) if isinstance(recs, np.ndarray)
                    else np.array([len(r) for r in recs], dtype=np.int64))
    if not ns:
        return None
    ns_all, j_all, len_all = np.concatenate(ns), np.concatenate(js), np.concatenate(lens)
    order = np.lexsort((np.arange(len(ns_all)), j_all, ns_all))  # stable: in-stream order kept
    start = np.empty(len(order), dtype=np.int64)  # each message's offset in the window's bytes
    pos = np.cumsum(len_all[order]) - len_all[order]
    start[order] = pos
    pieces = _interleaved(rows, order) if fast else None
    if pieces is None:  # each record's bytes scattered to its offset
        out = np.empty(int(len_all.sum()), dtype=np.uint8)
        k = 0
        for recs in rows:
            m = len(recs)
            off = start[k:k + m]
            if isinstance(recs, np.ndarray):
                out[off[:, None] + np.arange(recs.shape[1])] = recs
            else:
                for o, r in zip(off.tolist(), recs):
                    out[o:o + len(r)] = np.frombuffer(r, dtype=np.uint8)
            k += m
        pieces = [out]
    return ns_all, j_all, order, start, pieces


def _write_window(writer, st, conns, parts) -> int:
    """One window's parts merged in (stamp, j) order into the open chunk (closed past 1 MiB)."""
    w = window_bytes(parts)
    if w is None:
        return 0
    ns_all, j_all, order, start, pieces = w
    chunk = st.chunk
    base = chunk.bio.tell()
    for piece in pieces:
        chunk.bio.write(piece)  # (C-contiguous arrays and bytes: no extra copy)
    lo, hi = int(ns_all.min()), int(ns_all.max())
    chunk.message_start_time = min(lo, chunk.message_start_time)
    chunk.message_end_time = max(hi, chunk.message_end_time)
    st.message_start_time = min(lo, st.message_start_time)
    st.message_end_time = max(hi, st.message_end_time)
    writer.min_timestamp = min(lo, writer.min_timestamp)
    writer.max_timestamp = max(hi, writer.max_timestamp)
    for j in np.flatnonzero(np.bincount(j_all)).tolist():  # (the channels present, in order)
        sel = order[j_all[order] == j]  # this channel's messages in file order
        cid = conns[j].id
        chunk.msgs[cid].append(np.column_stack([ns_all[sel], base + start[sel]]).astype("<u8"))
        st.channel_stats[cid] += len(sel)
        writer.counts[cid] += len(sel)
    if chunk.bio.tell() > 2**20:
        st.close_chunk()
    return len(ns_all)


def _interleaved(rows, order):
    """The window's bytes in file order as pieces, when they are the common case: P array parts of
    m records each whose merged order (``order``, over the parts' records in sequence) is sample
    by sample, one record of every array part per sample in one fixed part order, and every list
    part's record between two samples (results MCAP: input, estimate, SoC, std, model voltage at
    each stamp; a prediction or event now and then).  The samples' records are then rows of one
    concatenated array (memory copies, no per-byte offsets).  None for any other order."""
    P = 0
    while P < len(rows) and isinstance(rows[P], np.ndarray):
        P += 1
    if P == 0 or any(isinstance(r, np.ndarray) for r in rows[P:]):
        return None
    m = len(rows[0])
    if any(len(r) != m for r in rows[:P]):
        return None
    n_dense = P * m
    dense = order < n_dense  # the array parts' records come first in the parts' sequence
    od = order[dense].reshape(m, P)
    perm = od[0] // m
    if not np.array_equal(od, perm[None, :] * m + np.arange(m)[:, None]):
        return None
    sp = np.flatnonzero(~dense)
    before = sp - np.arange(len(sp))  # array records ahead of each list record
    if np.any(before % P):
        return None
    block = np.concatenate([rows[j] for j in perm.tolist()], axis=1)
    flat = [r for part in rows[P:] for r in part]
    pieces, g0 = [], 0
    for q, g in zip(order[sp].tolist(), (before // P).tolist()):
        if g > g0:
            pieces.append(block[g0:g])
            g0 = g
        pieces.append(flat[q - n_dense])
    pieces.append(block[g0:])
    return pieces


def _close_chunk(self) -> None:
    """rosbags' ``McapWriter.close_chunk`` with the message indexes written from arrays
    (entries: ``(stamp, offset)`` tuples or (m, 2) arrays of them): the same bytes."""
    from io import BytesIO

    from rosbags.rosbag2.storage_mcap import (
        PendingChunk,
        write_record,
        write_string,
        write_uint16,
        write_uint32,
        write_uint64,
    )
    rec = BytesIO()
    write_uint64(rec, self.chunk.message_start_time)
    write_uint64(rec, self.chunk.message_end_time)
    write_uint64(rec, self.chunk.bio.tell())
    write_uint32(rec, 0)
    compressed = self.compressor(self.chunk.bio.getvalue())
    write_string(rec, self.compression)
    write_uint64(rec, len(compressed))
    rec.write(compressed)
    chunk_start = self.bio.tell()
    write_record(self.bio, 0x06, rec)
    chunk_end = self.bio.tell()
    offsets = []
    for cid, msgs in self.chunk.msgs.items():
        offsets.append((cid, self.bio.tell()))
        entries = [m if isinstance(m, np.ndarray) else np.array([m], dtype="<u8") for m in msgs]
        table = np.concatenate(entries).astype("<u8") if entries else np.empty((0, 2), dtype="<u8")
        rec = BytesIO()
        write_uint16(rec, cid)
        write_uint32(rec, len(table) * 16)
        rec.write(table.tobytes())
        write_record(self.bio, 0x07, rec)
    rec = BytesIO()
    write_uint64(rec, self.chunk.message_start_time)
    write_uint64(rec, self.chunk.message_end_time)
    write_uint64(rec, chunk_start)
    write_uint64(rec, chunk_end - chunk_start)
    write_uint32(rec, len(offsets) * 10)
    for cid, offset in offsets:
        write_uint16(rec, cid)
        write_uint64(rec, offset)
    write_uint64(rec, self.bio.tell() - chunk_end)
    write_string(rec, self.compression)
    write_uint64(rec, len(compressed))
    write_uint64(rec, self.chunk.bio.tell())
    self.chunks.append(rec)
    self.chunk = PendingChunk(2**63 - 1, 0, BytesIO(), self.chunk.msgs.__class__(list))


def battery_state_blocks(log: BatteryLog, frame_id: str = "battery", chemistry: str | None = None):
    """``records(a, b, cid) -> (stamps_ns, records)``: rows a..b-1 of the log as MCAP records of
    channel ``cid`` (:mod:`uav_prognosis.cdr`), the messages :func:`battery_messages` builds."""
    from .. import cdr
    cells = log.cells or 0
    cv = log.cell_voltage_v if (log.cell_voltage_v is not None and cells and
                                log.cell_voltage_v.shape[1] == cells) else None
    cap = log.capacity_ah if log.capacity_ah else math.nan
    full = cap * log.soh if (log.capacity_ah and log.soh) else math.nan
    tech = TECHNOLOGY.get(chemistry or log.chemistry or "", 0)
    layout = cdr.battery_state(frame_id, cells, serial_number=str(log.info.get("pack_id") or ""))
    first = np.round((log.t0_s + log.t_s[:1]) * 1e9).astype(np.int64)  # (stamps_s[:1]: not a whole-log copy)
    if len(first) and first[0] < 0:
        raise LogError(f"{log.source}: the first sample is at {log.t0_s + log.t_s[0]:.3f} s, before time 0; "
                       f"a ROS stamp cannot be negative")
    shift = 1 if (len(first) and first[0] == 0) else 0  # 0/0 is ROS's unset stamp (battery_messages)
    t0 = log.t0_s

    def records(a: int, b: int, cid: int):
        ns = np.round((t0 + log.t_s[a:b]) * 1e9).astype(np.int64) + shift
        i = np.asarray(log.current_a[a:b], dtype=float)
        extra = {"cell_voltage": cv[a:b] if cv is not None else math.nan} if cells else {}
        return ns, layout.records(
            cid, ns, voltage=log.voltage_v[a:b], current=-i, charge=math.nan, capacity=full, design_capacity=cap,
            temperature=log.temperature_c[a:b] if log.temperature_c is not None else math.nan,
            percentage=log.gauge_soc[a:b] if log.gauge_soc is not None else math.nan,
            power_supply_status=np.where(i > 0, 2, np.where(i < 0, 1, 3)), power_supply_health=0,
            power_supply_technology=tech, present=1, **extra)
    return records


#: rows per block of the block writers (about 0.25-0.5 MB of records)
BLOCK_ROWS = 2048


def write_battery_bag(path, log: BatteryLog, storage: str = DEFAULT_STORAGE, topic: str = DEFAULT_TOPIC,
                      extra_streams=(), frame_id: str = "battery", chemistry: str | None = None,
                      fast: bool = True) -> int:
    """One BatteryState per sample (:func:`battery_messages`) on ``topic``; an MCAP bag without extra
    streams is written in blocks of CDR records (``fast``; the same messages and bytes)."""
    if fast and storage == "mcap" and not extra_streams:
        records = battery_state_blocks(log, frame_id, chemistry)
        blocks = ([(0, *records(a, min(a + BLOCK_ROWS, len(log)), 1))] for a in range(0, len(log), BLOCK_ROWS))
        return write_mcap_records(path, [(topic, BATTERY_STATE)], blocks)
    return write_bag(path, [(topic, BATTERY_STATE, battery_messages(log, frame_id, chemistry)),
                            *extra_streams], storage)


def _qos(reliability: str, durability: str, depth: int):
    from rosbags.interfaces import Qos, QosDurability, QosHistory, QosLiveliness, QosReliability, QosTime
    inf = QosTime(sec=2147483647, nsec=4294967295)
    return Qos(history=QosHistory.KEEP_LAST, depth=depth,
               reliability={"reliable": QosReliability.RELIABLE, "best_effort": QosReliability.BEST_EFFORT}[reliability],
               durability={"transient_local": QosDurability.TRANSIENT_LOCAL, "volatile": QosDurability.VOLATILE}[durability],
               deadline=inf, lifespan=inf, liveliness=QosLiveliness.AUTOMATIC, liveliness_lease_duration=inf,
               avoid_ros_namespace_conventions=False)


def px4_typestore(msg_file=None):
    """Jazzy's typestore plus PX4's ``px4_msgs/msg/BatteryStatus`` from its ``.msg`` definition."""
    from rosbags.typesys import get_types_from_msg

    from .autopilot import px4_msg_file
    ts = typestore()
    path = pathlib.Path(msg_file) if msg_file else px4_msg_file()
    if not path.exists():
        raise LogError(f"{path}: PX4's BatteryStatus.msg not found (set PX4_MSGS_DIR to a px4_msgs folder)")
    ts.register(get_types_from_msg(path.read_text(), PX4_BATTERY_STATUS))
    return ts


def _record_msg(rec, ts):
    """A StreamRecord (logs/autopilot.py) as a rosbags message."""
    f = rec.fields
    if rec.msgtype == PX4_BATTERY_STATUS:
        cls = ts.types[PX4_BATTERY_STATUS]
        kw = dict(f)
        kw["voltage_cell_v"] = _float32_array(f["voltage_cell_v"])
        return cls(**kw)
    B = ts.types[BATTERY_STATE]
    H = ts.types["std_msgs/msg/Header"]
    T = ts.types["builtin_interfaces/msg/Time"]
    ns = int(f["stamp_ns"])
    kw = {k: f[k] for k in ("voltage", "temperature", "current", "charge", "capacity", "design_capacity",
                            "percentage", "power_supply_status", "power_supply_health", "power_supply_technology",
                            "present", "location", "serial_number")}
    return B(header=H(stamp=T(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000), frame_id=f["frame_id"]),
             cell_voltage=_float32_array(f["cell_voltage"]), cell_temperature=_float32_array(f["cell_temperature"]),
             **kw)


def write_autopilot_bag(path, records, storage: str = DEFAULT_STORAGE, px4_msg_file=None, extra_streams=()) -> int:
    """A bag of :func:`uav_prognosis.logs.autopilot.autopilot_records`: topic, type and offered QoS as
    the autopilot publishes them, receive times as the bag's times."""
    from .autopilot import QOS, TOPICS
    records = list(records)
    if not records:
        raise LogError("no messages to write")
    r0 = records[0]
    ts = px4_typestore(px4_msg_file) if r0.msgtype == PX4_BATTERY_STATUS else typestore()
    style = next((k for k, t in TOPICS.items() if t == r0.topic), None)
    qos = {r0.topic: QOS[style]} if style else None
    msgs = ((rec.recv_ns, _record_msg(rec, ts)) for rec in records)
    return write_bag(path, [(r0.topic, r0.msgtype, msgs), *extra_streams], storage, store=ts, qos=qos)
