"""Every conversion between ROS messages and the core's plain numbers, in one module.

The core (``uav_prognosis.core``) takes time as float seconds, voltage in volts and
the current **discharge-positive** in amperes.  ``sensor_msgs/BatteryState`` defines
the current as *negative while discharging* and NaN as "unmeasured"; stamps are
``builtin_interfaces/Time`` (sec, nanosec), with 0/0 meaning "not set".  Only this
module flips the sign, maps NaN, and turns stamps into numbers, so a convention
is never applied twice or forgotten.

Stamps are kept as integer nanoseconds (:func:`stamp_to_ns`) and differences are
taken in integers before they become float seconds (:func:`rel_s`): seconds since
the flight's first stamp are then exact, whatever the epoch.

Also here: the JSON of ``~/prediction``, ``prognosis_event`` and ``~/mission_status``
(one definition for the node that writes it and the tools that read it) and the
``diagnostic_msgs/DiagnosticArray`` of the prognosis node.

Imported only by the nodes and the ``stack`` command, never by the core.
"""
from __future__ import annotations

import json
import math
import re
import struct
from collections import Counter
from dataclasses import dataclass

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rosgraph_msgs.msg import Clock
from sensor_msgs.msg import BatteryState
from std_msgs.msg import Float64, String

from .core.timeline import ClockSwitch  # noqa: F401 (re-exported: the nodes' time line)
from .logs.autopilot import (
    MAVROS_UNKNOWN_CURRENT_A,
    MAVROS_UNKNOWN_VOLTAGE_V,
    is_close,
    is_mavros_unknown,
    pack_id,
    reported_cells,
)

NS_PER_S = 1_000_000_000

# DiagnosticStatus levels (bytes in rclpy)
DIAG_OK = DiagnosticStatus.OK
DIAG_WARN = DiagnosticStatus.WARN
DIAG_ERROR = DiagnosticStatus.ERROR
DIAG_STALE = DiagnosticStatus.STALE


# --------------------------------------------------------------------------- stamps
def stamp_to_ns(stamp) -> int | None:
    """Header stamp as integer nanoseconds; None when unset (sec == nanosec == 0)."""
    sec, nsec = int(stamp.sec), int(stamp.nanosec)
    if sec == 0 and nsec == 0:
        return None
    return sec * NS_PER_S + nsec


def cdr_stamp_ns(data: bytes) -> int | None:
    """The header stamp of a serialized message that starts with std_msgs/Header (what a raw
    subscription delivers: CDR), read without deserializing it; None when unset (0/0)."""
    kind = data[1] if len(data) >= 12 and data[0] == 0 else -1
    if kind in (1, 7):  # CDR_LE, CDR2_LE
        sec, nsec = _LE_STAMP.unpack_from(data, 4)
    elif kind in (0, 6):  # CDR_BE, CDR2_BE
        sec, nsec = _BE_STAMP.unpack_from(data, 4)
    else:  # pragma: no cover - a parameter-list encoding: through the real deserializer
        from rclpy.serialization import deserialize_message
        return stamp_to_ns(deserialize_message(data, BatteryState).header.stamp)
    return None if sec == 0 and nsec == 0 else sec * NS_PER_S + nsec


_LE_STAMP, _BE_STAMP = struct.Struct("<iI"), struct.Struct(">iI")


def ns_to_stamp(ns: int) -> Time:
    sec, nsec = divmod(int(ns), NS_PER_S)
    return Time(sec=sec, nanosec=nsec)


def s_to_ns(t_s: float) -> int:
    return int(round(t_s * NS_PER_S))


def ns_to_s(ns: int) -> float:
    return ns / NS_PER_S


def rel_s(ns: int, t0_ns: int) -> float:
    """Seconds from t0 to ns, exact to the nanosecond (difference taken in integers)."""
    return (int(ns) - int(t0_ns)) / NS_PER_S


# --------------------------------------------------------------------------- BatteryState in
@dataclass(slots=True)
class BatterySample:
    """A BatteryState in the core's terms (built once per message: slots, not frozen, as it is cheaper)."""
    stamp_ns: int | None  # None: the header stamp was not set
    voltage_v: float  # may be non-finite or <= 0: the core refuses it
    i_draw_a: float  # discharge-positive; NaN = unmeasured (the message spec) or a sentinel
    present: bool
    cells: int | None = None  # cells the message reports (None: unknown, or one fake "cell" = the pack)
    design_capacity_ah: float | None = None  # None: not reported
    sentinels: tuple[str, ...] = ()  # fields that carried a driver's "unknown" number (now NaN)
    temperature_c: float = math.nan  # battery temperature [degC]; NaN: not reported

    @property
    def current_measured(self) -> bool:
        return not math.isnan(self.i_draw_a)


_isfinite = math.isfinite


def battery_state_vi(msg: BatteryState) -> tuple[float, float]:
    """(voltage [V], discharge-positive current [A]) of a BatteryState, MAVROS' unknown numbers as
    NaN: :func:`battery_state_to_sample`'s two numbers, for readers that need nothing else."""
    v, cur = float(msg.voltage), float(msg.current)
    unknown_v, unknown_i = is_mavros_unknown(v, cur)
    return (math.nan if unknown_v else v), (math.nan if unknown_i else -cur)


def battery_state_to_sample(msg) -> BatterySample:
    """BatteryState -> core sample: the sign flip (BatteryState: negative while discharging).

    MAVROS' unknown markers (65.535 V, +0.01 A) become NaN (the message's "unmeasured"),
    so they are skipped like any unknown, never folded in.  ``msg`` may also be a
    :class:`BatteryStateCDR` (a raw subscription's bytes): its sample was built by the same
    :func:`_sample` when it was read.
    """
    if type(msg) is BatteryStateCDR:
        return msg.sample
    st = msg.header.stamp
    return _sample(st.sec, st.nanosec, float(msg.voltage), float(msg.current), float(msg.design_capacity),
                   bool(msg.present), msg.cell_voltage, float(msg.temperature), msg.cell_temperature)


def _sample(sec: int, nsec: int, v: float, cur: float, dc: float, present: bool, cv, temperature: float,
            ct) -> BatterySample:
    """The fields of a BatteryState (typed or read from CDR) as the core sample (kept to plain float
    tests, the common case first: once per message in the node)."""
    sentinels = ()
    cells = reported_cells(v, cv) if len(cv) else None  # (the voltage as reported)
    if _MAVROS_V[0] <= v <= _MAVROS_V[1] or _MAVROS_I[0] <= cur <= _MAVROS_I[1]:  # (near them: the exact test)
        unknown_v, unknown_i = is_mavros_unknown(v, cur)
        if unknown_v or unknown_i:
            sentinels = tuple(name for name, u in (("voltage", unknown_v), ("current", unknown_i)) if u)
            v = math.nan if unknown_v else v
            cur = math.nan if unknown_i else cur
    lo, hi = TEMPERATURE_RANGE_C
    return BatterySample(None if sec == 0 and nsec == 0 else sec * NS_PER_S + nsec, v,
                         -cur if cur == cur else math.nan, present, cells,
                         dc if _isfinite(dc) and dc > 0.0 else None, sentinels,
                         temperature if lo <= temperature <= hi and temperature != 0.0
                         else _temperature_c(temperature, ct))


#: around MAVROS' unknown numbers (wider than is_mavros_unknown's tolerances: it decides)
_MAVROS_V = (MAVROS_UNKNOWN_VOLTAGE_V - 0.01, MAVROS_UNKNOWN_VOLTAGE_V + 0.01)
_MAVROS_I = (MAVROS_UNKNOWN_CURRENT_A - 0.001, MAVROS_UNKNOWN_CURRENT_A + 0.001)


#: a reported battery temperature outside this range [degC] is taken as "not reported"
TEMPERATURE_RANGE_C = (-60.0, 150.0)


def battery_temperature_c(msg: BatteryState) -> float:
    """``BatteryState.temperature`` [degC], else the mean of the finite ``cell_temperature``; NaN
    (the message's "not measured") when neither is finite and in range (drivers send 0 or -273)."""
    return _temperature_c(float(msg.temperature), msg.cell_temperature)


def _temperature_c(t: float, ct) -> float:
    lo, hi = TEMPERATURE_RANGE_C
    if lo <= t <= hi and t != 0.0:  # (NaN fails the comparison)
        return t
    if not len(ct):
        return math.nan
    cells = [float(x) for x in ct if math.isfinite(x) and lo <= x <= hi and x != 0.0]
    return sum(cells) / len(cells) if cells else math.nan


# --------------------------------------------------------------------------- BatteryState as CDR bytes
class BatteryStateCDR:
    """A ``sensor_msgs/BatteryState`` as a raw subscription delivers it (CDR bytes), read without
    building the message object: what the node needs (the core sample, frame id and location for
    the pack key) and, for the estimate, the same bytes with the estimate's fields written in
    (:meth:`estimate`).  Built by :func:`battery_state_from_cdr`, which answers None for what it does
    not read (then the bytes go through the real deserializer and the typed path)."""

    __slots__ = ("data", "sample", "frame_id", "location", "_keys", "_p", "_st", "_t", "_cv", "_ct", "_cv_at",
                 "_ct_at")

    def estimate(self, stamp_ns: int, soc: float, capacity_total_ah: float, design_capacity_ah: float) -> bytes:
        """:func:`_estimate_in_place` on the bytes: the serialized estimate (rclpy publishes bytes as they are)."""
        out = bytearray(self.data)
        p = self._p
        st = divmod(int(stamp_ns), NS_PER_S)
        if st != self._st:  # the node-clock fallback of an unset stamp
            _CDR_STAMP.pack_into(out, 4, *st)
        t = self._t
        if t - t != 0.0:  # inf (or NaN): the spec's NaN
            _F32.pack_into(out, p + 4, math.nan)
        soc, cap = float(soc), float(capacity_total_ah)
        _CDR_ESTIMATE.pack_into(out, p + 12, soc * cap, cap, float(design_capacity_ah), soc)
        out[p + 31] = 1  # present
        if self._cv or self._ct:
            for vals, at in ((self._cv, self._cv_at), (self._ct, self._ct_at)):
                if not all(map(_isfinite, vals)):
                    for k, x in enumerate(vals):
                        if not _isfinite(x):
                            _F32.pack_into(out, at + 4 * k, math.nan)
        return bytes(out)


_CDR_HEAD = struct.Struct("<iII")  # header stamp sec, nanosec, frame_id length (after the 4-byte encapsulation)
_CDR_STAMP = struct.Struct("<iI")
_CDR_BODY = struct.Struct("<7f4BI")  # voltage .. percentage, status, health, technology, present, len(cell_voltage)
_CDR_ESTIMATE = struct.Struct("<4f")  # charge, capacity, design_capacity, percentage
_F32 = struct.Struct("<f")
_U32 = struct.Struct("<I")
_F32_SEQ: dict[int, struct.Struct] = {}


def _cdr_string(data: bytes, q: int) -> tuple[str, int] | None:
    """The CDR string at ``q`` as rclpy makes it (up to the first NUL, UTF-8 with replacement) and the
    offset after it; None for what the reader leaves to the real deserializer (length 0, no NUL at the end)."""
    n = _U32.unpack_from(data, q)[0]
    end = q + 4 + n
    if n == 0 or end > len(data) or data[end - 1] != 0:
        return None
    raw = data[q + 4:end - 1]
    if 0 in raw:
        raw = raw[:raw.index(0)]
    return raw.decode("utf-8", "replace"), end


def _cdr_floats(data: bytes, q: int) -> tuple[tuple, int, int]:
    """A float32 sequence at ``q``: (values, offset of the first, offset after it)."""
    n = _U32.unpack_from(data, q)[0]
    q += 4
    if n == 0:
        return (), q, q
    if q + 4 * n > len(data):
        raise struct.error("sequence beyond the message")
    st = _F32_SEQ.get(n)
    if st is None:
        st = _F32_SEQ[n] = struct.Struct(f"<{n}f")
    return st.unpack_from(data, q), q, q + 4 * n


def battery_state_from_cdr(data: bytes) -> BatteryStateCDR | None:
    """A serialized ``sensor_msgs/BatteryState`` (little-endian XCDR1, what rclpy and Fast DDS write) read
    field by field into a :class:`BatteryStateCDR`; None for anything else (big endian, XCDR2,
    a string without its NUL, a bool byte other than 0/1, a truncated message): those go through
    ``rclpy.serialization.deserialize_message`` and the typed path.

    A driver sends the same strings and cell counts in every message: the layout of the last
    message of each length is kept (:class:`_CdrLayout`), and a message that has exactly its counts
    and strings is read with one ``unpack``; any other goes field by field."""
    if len(data) < 16 or data[0] != 0 or data[1] != 1:
        return None
    lay = _CDR_LAYOUTS.get(len(data))
    if lay is not None:
        f = lay.st.unpack_from(data)
        k = lay.k_nct
        if f[2] == lay.nf and f[3] == lay.frame and f[15] == lay.ncv and f[k] == lay.nct and f[-4:] == lay.tail \
                and f[14] <= 1:
            m = BatteryStateCDR()
            m.data, m.frame_id, m.location, m._keys, m._p = data, lay.frame_id, lay.location, lay.keys, lay.p
            m._st, m._t = f[:2], f[5]
            cv, ct = m._cv, m._ct = f[16:k], f[k + 1:-4]
            m._cv_at, m._ct_at = lay.cv_at, lay.ct_at
            m.sample = _sample(f[0], f[1], f[4], f[6], f[9], f[14] == 1, cv, f[5], ct)
            return m
    try:
        sec, nsec, n = _CDR_HEAD.unpack_from(data, 4)
        fr = _cdr_string(data, 12)
        if fr is None:
            return None
        frame_id, p = fr
        p += -p & 3  # (offsets after the 4-byte encapsulation: 4-alignment is the same)
        v, t, cur, _ch, _cap, dc, _pct, _st, _h, _tech, present, _n = _CDR_BODY.unpack_from(data, p)
        if present > 1:
            return None
        cv, cv_at, q = _cdr_floats(data, p + 32)
        ct, ct_at, q = _cdr_floats(data, q)
        q_loc = q
        loc = _cdr_string(data, q)
        if loc is None:
            return None
        location, q = loc
        q += -q & 3
        q_ser = q
        ser = _cdr_string(data, q)  # serial_number: only checked (as the deserializer would)
        if ser is None:
            return None
    except struct.error:
        return None
    m = BatteryStateCDR()
    m.data, m.frame_id, m.location, m._p, m._st, m._t = data, frame_id, location, p, (sec, nsec), t
    m._cv, m._ct, m._cv_at, m._ct_at = cv, ct, cv_at, ct_at
    m.sample = _sample(sec, nsec, v, cur, dc, bool(present), cv, t, ct)
    lay = _CdrLayout(data, n, frame_id, p, len(cv), len(ct), cv_at, ct_at, q_loc, location, q_ser, ser[1])
    m._keys = lay.keys
    if lay.st.size == len(data):
        if len(_CDR_LAYOUTS) >= 32:
            _CDR_LAYOUTS.clear()
        _CDR_LAYOUTS[len(data)] = lay
    return m


class _CdrLayout:
    """Where everything is in a BatteryState with given strings and cell counts: one Struct over the
    whole message (padding skipped), and what its constant fields must be."""

    __slots__ = ("st", "nf", "frame", "frame_id", "p", "ncv", "nct", "k_nct", "cv_at", "ct_at", "tail", "location",
                 "keys")

    def __init__(self, data: bytes, nf: int, frame_id: str, p: int, ncv: int, nct: int, cv_at: int, ct_at: int,
                 q_loc: int, location: str, q_ser: int, end: int):
        self.nf, self.frame, self.frame_id, self.p = nf, data[16:16 + nf], frame_id, p
        self.ncv, self.nct, self.k_nct, self.cv_at, self.ct_at = ncv, nct, 16 + ncv, cv_at, ct_at
        nloc, nser = _U32.unpack_from(data, q_loc)[0], _U32.unpack_from(data, q_ser)[0]
        self.tail = (nloc, data[q_loc + 4:q_loc + 4 + nloc], nser, data[q_ser + 4:end])
        self.location = location
        self.keys: dict[str, str] = {}  # pack_key's answers (frame id and location are the layout's)
        self.st = struct.Struct(f"<4xiII{nf}s{p - 16 - nf}x7f4BI{ncv}fI{nct}fI{nloc}s{q_ser - q_loc - 4 - nloc}x"
                                f"I{nser}s{len(data) - end}x")


_CDR_LAYOUTS: dict[int, _CdrLayout] = {}  # by message length


def battery_state_of(data: bytes):
    """A raw subscription's bytes as what :class:`EstimatorLogic` reads: a :class:`BatteryStateCDR`, or the
    deserialized BatteryState for what :func:`battery_state_from_cdr` does not read."""
    m = battery_state_from_cdr(data)
    if m is not None:
        return m
    from rclpy.serialization import deserialize_message
    return deserialize_message(data, BatteryState)


def pack_key(msg, key: str = "auto") -> str:
    """Which pack a BatteryState (or :class:`BatteryStateCDR`) is about (:func:`uav_prognosis.logs.autopilot.pack_id`)."""
    if type(msg) is BatteryStateCDR:
        k = msg._keys.get(key)
        if k is None:
            k = msg._keys[key] = pack_id(msg.frame_id, msg.location, key)
        return k
    return pack_id(str(msg.header.frame_id), str(msg.location), key)


def pack_topic_token(key: str) -> str:
    """A pack id as a ROS name token (per-pack output topics ``pack_<id>/battery_estimate``)."""
    return "pack_" + (re.sub(r"[^A-Za-z0-9_]", "_", key) or "default")


class PackSelector:
    """One pack out of a topic that several share: the configured id, else the first one seen."""

    def __init__(self, select: str = ""):
        self.select = str(select)
        self.chosen: str | None = self.select or None
        self.seen: Counter = Counter()

    def __call__(self, key: str) -> bool:
        self.seen[key] += 1
        if self.chosen is None:
            self.chosen = key
        return key == self.chosen


# --------------------------------------------------------------------------- PX4 BatteryStatus in
PX4_TOPICS = ("fmu/out/battery_status", "fmu/out/battery_status_v1")  # without / with message versioning
PX4_TYPE = "px4_msgs/msg/BatteryStatus"


def px4_battery_status_type():
    """``px4_msgs.msg.BatteryStatus``, imported only when a PX4 input is asked for."""
    try:
        from px4_msgs.msg import BatteryStatus
    except ImportError as e:
        raise ImportError("px4_msgs is not installed: build PX4's px4_msgs (e.g. python scripts/build_msgs.py "
                          "px4_msgs) and source/add its install prefix") from e
    return BatteryStatus


def px4_to_battery_state(msg) -> BatteryState:
    """PX4 ``BatteryStatus`` (uXRCE-DDS) as the ``sensor_msgs/BatteryState`` the rest of the package reads.

    PX4: ``timestamp`` in microseconds since boot (no header), current positive while
    discharging, unknowns as ``voltage_v`` 0, ``current_a`` -1, ``remaining`` -1,
    ``time_remaining_s``/``temperature`` NaN, ``cell_count`` 0, ``capacity`` 0 (mAh);
    several packs told apart by ``id``.  Here: stamp = timestamp (µs -> ns), voltage NaN when
    unknown, current negated (NaN when unknown), percentage NaN when unknown,
    ``cell_voltage`` the first ``cell_count`` cells (NaN for 0), ``design_capacity`` in Ah,
    ``present`` = ``connected``, ``header.frame_id`` = str(id), ``location`` = "id<id>".
    """
    m = BatteryState()
    m.header.stamp = ns_to_stamp(int(msg.timestamp) * 1000)
    m.header.frame_id = str(int(msg.id))
    v = float(msg.voltage_v)
    m.voltage = v if math.isfinite(v) and v > 0.0 else math.nan
    i = float(msg.current_a)
    m.current = -i if math.isfinite(i) and not is_close(i, -1.0, 1e-6) else math.nan
    m.temperature = _finite_or_nan(msg.temperature)
    r = float(msg.remaining)
    m.percentage = r if math.isfinite(r) and 0.0 <= r <= 1.0 else math.nan
    cap = int(msg.capacity)
    m.design_capacity = cap / 1000.0 if cap > 0 else math.nan
    m.charge = math.nan
    m.capacity = math.nan
    n = int(msg.cell_count)
    m.cell_voltage = [float(x) if math.isfinite(float(x)) and float(x) > 0.0 else math.nan
                      for x in list(msg.voltage_cell_v)[:n]]
    m.cell_temperature = [math.nan] * len(m.cell_voltage)
    m.power_supply_status = (BatteryState.POWER_SUPPLY_STATUS_DISCHARGING if math.isfinite(i) and i > 0.0
                             else BatteryState.POWER_SUPPLY_STATUS_UNKNOWN)
    m.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_UNKNOWN
    m.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_UNKNOWN
    m.present = bool(msg.connected)
    m.location = f"id{int(msg.id)}"
    return m


def _finite_or_nan(x: float) -> float:
    x = float(x)
    return x if math.isfinite(x) else math.nan


def sim_battery_state(stamp_ns: int, voltage_v: float, i_draw_a: float, cells: int, frame_id: str,
                      design_capacity_ah: float, out: BatteryState | None = None,
                      temperature_c: float = math.nan) -> BatteryState:
    """The simulator's measurement as a BatteryState (volts, amperes negative while discharging;
    ``temperature_c`` the pack's where the truth has one, NaN = not measured).

    ``out``: a message of an earlier call (same cells, frame and capacity), refilled: the simulator
    publishes one per sample (publish copies it)."""
    if out is not None:
        st = out.header.stamp
        st.sec, st.nanosec = divmod(int(stamp_ns), NS_PER_S)
        out.voltage = float(voltage_v)
        out.current = -float(i_draw_a)
        out.temperature = temperature_c
        out.power_supply_status = (BatteryState.POWER_SUPPLY_STATUS_DISCHARGING if i_draw_a > 0.0
                                   else BatteryState.POWER_SUPPLY_STATUS_NOT_CHARGING)
        out.cell_voltage = [float(voltage_v) / cells] * cells
        return out
    m = BatteryState()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    m.voltage = float(voltage_v)
    m.current = -float(i_draw_a)
    m.temperature = float(temperature_c)
    m.charge = math.nan  # the simulated sensor measures voltage, current and (a PyBaMM pack) temperature
    m.capacity = math.nan
    m.design_capacity = float(design_capacity_ah)
    m.percentage = math.nan
    m.power_supply_status = (BatteryState.POWER_SUPPLY_STATUS_DISCHARGING if i_draw_a > 0.0
                             else BatteryState.POWER_SUPPLY_STATUS_NOT_CHARGING)
    m.power_supply_health = BatteryState.POWER_SUPPLY_HEALTH_GOOD
    m.power_supply_technology = BatteryState.POWER_SUPPLY_TECHNOLOGY_LIPO
    m.present = True
    m.cell_voltage = [float(voltage_v) / cells] * cells  # identical cells in series
    m.cell_temperature = [math.nan] * cells
    m.location = "sim"
    return m


def as_received(t_s, voltage_v, i_draw_a):
    """The samples ``(t_s, voltage_v, i_draw_a)`` as ``battery_estimator`` receives them from
    :func:`sim_battery_state`: time since the first stamp from the integer-nanosecond stamps (as the
    nodes' stamp gate computes it; the stamps' origin cancels), voltage and current rounded to
    BatteryState's float32.  The core pipeline on these gives the nodes' answers exactly (the offline
    reference of ``stack``, ``fleet-stack`` and the benchmarks)."""
    import numpy as np
    ns = [s_to_ns(t) for t in np.asarray(t_s, dtype=float).tolist()]
    t_rel = np.array([(x - ns[0]) / NS_PER_S for x in ns]) if ns else np.zeros(0)
    f32 = (np.asarray(a, dtype=float).astype(np.float32).astype(float) for a in (voltage_v, i_draw_a))
    return (t_rel, *f32)


# --------------------------------------------------------------------------- battery_estimate
def estimate_to_battery_state(src: BatteryState, stamp_ns: int, soc: float, capacity_total_ah: float,
                              design_capacity_ah: float, out: BatteryState | None = None) -> BatteryState:
    """battery_estimate: the input with percentage/charge/capacity from the estimate.

    Voltage and current are passed through unchanged (same sign convention); the
    stamp is the input's (or the node-clock fallback when it was unset); passed-
    through optional fields keep the spec's NaN for "unmeasured" (inf becomes NaN).
    A :class:`BatteryStateCDR` gives the same estimate serialized (bytes).
    """
    if type(src) is BatteryStateCDR:
        return src.estimate(stamp_ns, soc, capacity_total_ah, design_capacity_ah)
    if out is src:  # the node: the input message (its own, fresh from the take) becomes the estimate
        return _estimate_in_place(src, stamp_ns, soc, capacity_total_ah, design_capacity_ah)
    m = BatteryState() if out is None else out  # ``out``: a message reused
    st = m.header.stamp
    st.sec, st.nanosec = divmod(int(stamp_ns), NS_PER_S)
    m.header.frame_id = src.header.frame_id
    m.voltage = float(src.voltage)
    m.current = float(src.current)
    m.temperature = _finite_or_nan(src.temperature)
    m.percentage = float(soc)
    m.capacity = float(capacity_total_ah)
    m.charge = float(soc) * float(capacity_total_ah)
    m.design_capacity = float(design_capacity_ah)
    m.power_supply_status = src.power_supply_status
    m.power_supply_health = src.power_supply_health
    m.power_supply_technology = src.power_supply_technology
    m.present = True
    cv, ct = src.cell_voltage, src.cell_temperature
    m.cell_voltage = cv if all(map(math.isfinite, cv)) else [_finite_or_nan(x) for x in cv]
    m.cell_temperature = ct if all(map(math.isfinite, ct)) else [_finite_or_nan(x) for x in ct]
    m.location = src.location
    m.serial_number = src.serial_number
    return m


def _estimate_in_place(m: BatteryState, stamp_ns: int, soc: float, capacity_total_ah: float,
                       design_capacity_ah: float) -> BatteryState:
    """:func:`estimate_to_battery_state` with ``out = src``: only the fields that differ are written."""
    st = m.header.stamp
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    if st.sec != sec or st.nanosec != nsec:  # the node-clock fallback of an unset stamp
        st.sec, st.nanosec = sec, nsec
    t = m.temperature
    if t - t != 0.0:  # inf (or NaN): the spec's NaN
        m.temperature = math.nan
    soc, cap = float(soc), float(capacity_total_ah)
    m.percentage = soc
    m.capacity = cap
    m.charge = soc * cap
    m.design_capacity = float(design_capacity_ah)
    m.present = True
    cv, ct = m.cell_voltage, m.cell_temperature
    if len(cv) and not all(map(math.isfinite, cv)):
        m.cell_voltage = [_finite_or_nan(x) for x in cv]
    if len(ct) and not all(map(math.isfinite, ct)):
        m.cell_temperature = [_finite_or_nan(x) for x in ct]
    return m


@dataclass(frozen=True)
class SocSample:
    stamp_ns: int | None
    soc: float  # may be NaN or outside [0, 1]: the prognosis node refuses it


def battery_estimate_to_soc(msg: BatteryState) -> SocSample:
    return SocSample(stamp_to_ns(msg.header.stamp), float(msg.percentage))


# --------------------------------------------------------------------------- scalars, clock
def float64(x: float) -> Float64 | None:
    """Float64 message, or None for a non-finite value (never published)."""
    x = float(x)
    return Float64(data=x) if math.isfinite(x) else None


def clock(ns: int) -> Clock:
    return Clock(clock=ns_to_stamp(ns))


# --------------------------------------------------------------------------- JSON topics
def _num(x):
    if x is None:
        return None
    x = float(x)
    return x if math.isfinite(x) else None


def prediction_json(pred, stamp_ns: int, t0_ns: int, primary: bool) -> String:
    """One ``~/prediction`` message: the core Prediction as JSON (see README, 'Nodes').

    ``t_s``, ``fe_s`` are seconds since the flight's first estimate (``t0_stamp_s``, an
    absolute stamp); ``alpha`` are the fitted polynomial coefficients in
    ``uav_prognosis.core.prognosis.T_SCALE``-scaled time, lowest power first.
    """
    alpha = pred.extra.get("_alpha")
    # further numbers the core attaches (e.g. fe_lo_s/fe_hi_s bounds); "_x" keys are in-memory only
    extra = {k: (_num(v) if isinstance(v, float) else v) for k, v in pred.extra.items()
             if not k.startswith("_") and (v is None or isinstance(v, (bool, int, float, str)))}
    d = {**extra,
        "t_s": _num(pred.t_s), "method": pred.method, "order": int(pred.order),
        "fe_s": _num(pred.fe_s), "rmt_s": _num(pred.rmt_s), "r2": _num(pred.r2),
        "accepted": bool(pred.accepted), "reason": pred.reason, "actionable": bool(pred.actionable),
        "soc": _num(pred.soc), "primary": bool(primary),
        "stamp_s": ns_to_s(stamp_ns), "t0_stamp_s": ns_to_s(t0_ns),
        "alpha": None if alpha is None else [_num(a) for a in alpha],
    }
    return String(data=json.dumps(d, allow_nan=False))


def event_json(ev, stamp_ns: int, t0_ns: int) -> String:
    """One ``prognosis_event`` message: ``{t_s, name, detail, stamp_s, t0_stamp_s}``."""
    d = {"t_s": _num(ev.t_s), "name": ev.name, "detail": ev.detail,
         "stamp_s": ns_to_s(stamp_ns), "t0_stamp_s": ns_to_s(t0_ns)}
    return String(data=json.dumps(d, allow_nan=False))


def json_dict(msg: String) -> dict:
    return json.loads(msg.data)


def status_json(d: dict) -> String:
    return String(data=json.dumps({k: _num(v) if isinstance(v, float) else v for k, v in d.items()},
                                  allow_nan=False))


# --------------------------------------------------------------------------- diagnostics
def diagnostic_array(stamp_ns: int, name: str, hardware_id: str, level: bytes, message: str,
                     values: dict) -> DiagnosticArray:
    """A one-status DiagnosticArray; values -> key/value strings ('' for None)."""
    st = DiagnosticStatus(level=level, name=name, message=message, hardware_id=hardware_id)

    def fmt(v):
        if v is None:
            return ""
        if isinstance(v, float):
            return f"{v:.6g}" if math.isfinite(v) else ""
        return str(v)

    st.values = [KeyValue(key=k, value=fmt(v)) for k, v in values.items()]
    arr = DiagnosticArray()
    arr.header.stamp = ns_to_stamp(stamp_ns)
    arr.status = [st]
    return arr


def diagnostic_values(arr: DiagnosticArray) -> dict[str, str]:
    return {kv.key: kv.value for st in arr.status for kv in st.values}


# --------------------------------------------------------------------------- recorded / generated streams
def fields_to_battery_state(f: dict) -> BatteryState:
    """A BatteryState from plain fields (``uav_prognosis.logs.autopilot.battery_state_fields``)."""
    m = BatteryState()
    m.header.stamp = ns_to_stamp(f["stamp_ns"]) if f["stamp_ns"] else Time()
    m.header.frame_id = f["frame_id"]
    for k in ("voltage", "current", "temperature", "charge", "capacity", "design_capacity", "percentage"):
        setattr(m, k, float(f[k]))
    for k in ("power_supply_status", "power_supply_health", "power_supply_technology"):
        setattr(m, k, int(f[k]))
    m.present = bool(f["present"])
    m.cell_voltage = [float(x) for x in f["cell_voltage"]]
    m.cell_temperature = [float(x) for x in f["cell_temperature"]]
    m.location, m.serial_number = f["location"], f["serial_number"]
    return m


def record_to_msg(rec):
    """One :class:`uav_prognosis.logs.autopilot.StreamRecord` as the rclpy message it stands for."""
    if rec.msgtype == PX4_TYPE:
        msg = px4_battery_status_type()()
        for k, x in rec.fields.items():
            setattr(msg, k, x)
        return msg
    return fields_to_battery_state(rec.fields)


# --------------------------------------------------------------------------- typed outputs (uav_prognosis_msgs)
def typed_types():
    """(Prediction, PrognosisEvent, Health) of ``uav_prognosis_msgs``, or None when it is not built.

    Imported only here and only when asked: the package runs without it (JSON topics only).
    """
    import sys
    try:
        from uav_prognosis_msgs.msg import Health, Prediction, PrognosisEvent
    except ImportError:
        # the source folder uav_prognosis_msgs/ of a checkout on sys.path imports as an empty
        # namespace package: forget it, so a built copy added later is found
        for name in [n for n in sys.modules if n == "uav_prognosis_msgs" or n.startswith("uav_prognosis_msgs.")]:
            if getattr(sys.modules[name], "__file__", None) is None:
                del sys.modules[name]
        return None
    return Prediction, PrognosisEvent, Health


def _nan(x) -> float:
    if x is None:
        return math.nan
    x = float(x)
    return x if math.isfinite(x) else math.nan


def prediction_msg(cls, pred, stamp_ns: int, t0_ns: int, primary: bool, frame_id: str = ""):
    """``uav_prognosis_msgs/Prediction`` of a core Prediction (NaN where not known)."""
    m = cls()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    ex = pred.extra
    m.t_s = float(pred.t_s)
    m.predictor = str(ex.get("predictor") or f"{pred.method}{pred.order or ''}")
    m.method = str(pred.method)
    m.order = max(0, min(255, int(pred.order or 0)))
    m.primary, m.accepted, m.actionable = bool(primary), bool(pred.accepted), bool(pred.actionable)
    m.reason = "" if pred.accepted else str(pred.reason or "")
    ok = pred.accepted and pred.fe_s is not None
    m.fe_s = _nan(pred.fe_s) if ok else math.nan
    m.rmt_s = _nan(pred.rmt_s) if ok else math.nan
    for k in ("fe_lo_s", "fe_hi_s", "rmt_lo_s", "rmt_hi_s"):
        setattr(m, k, _nan(ex.get(k)) if ok else math.nan)
    m.soc, m.r2 = _nan(pred.soc), _nan(pred.r2)
    if ok and math.isfinite(m.fe_s):
        m.fe_stamp = ns_to_stamp(t0_ns + s_to_ns(m.fe_s))
    return m


def event_msg(cls, ev, stamp_ns: int, frame_id: str = ""):
    m = cls()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.header.frame_id = frame_id
    m.t_s, m.name, m.detail = float(ev.t_s), str(ev.name), str(ev.detail or "")
    return m


def health_msg(cls, stamp_ns: int, h):
    m = cls()
    m.header.stamp = ns_to_stamp(stamp_ns)
    m.capacity_ah, m.capacity_std_ah, m.soh = _nan(h.capacity_ah), _nan(h.capacity_std_ah), _nan(h.soh)
    m.r_int_ohm, m.r_int_std_ohm, m.r_scale = _nan(h.r_int_ohm), _nan(h.r_int_std_ohm), _nan(h.rho)
    return m


# --------------------------------------------------------------------------- model state (estimator -> prognosis)
#: layout of ``battery_model_state`` (std_msgs/Float64MultiArray, one per battery_estimate, same stamp):
#: what the prognosis stage needs from the estimator at full precision.  Never NaN: the optional
#: values (``kappa_prior_std``, ``soc_nominal``, ``soc_nominal_var``, ``capacity_ah``) are -1 when
#: the estimator has none (it does not learn the capacity, gives no "as configured" SoC).
MODEL_STATE_FIELDS = ("stamp_sec", "stamp_nanosec", "soc", "soc_var", "v_d", "r_scale", "kappa",
                      "cov_soc_r_scale", "cov_soc_kappa", "var_r_scale", "cov_r_scale_kappa", "var_kappa",
                      "kappa_prior_std", "soc_nominal", "soc_nominal_var", "capacity_ah")
_MS_N = len(MODEL_STATE_FIELDS)


def model_state_msg(stamp_ns: int, ms, reuse=None):
    """The estimator's ModelState (core/estimator_base.py) as ``battery_model_state`` (``reuse``: a
    message from an earlier call, refilled)."""
    if reuse is None:
        reuse = _model_state_empty()
    reuse.data = _model_state_list(stamp_ns, ms)
    return reuse


def _model_state_empty():
    from std_msgs.msg import Float64MultiArray, MultiArrayDimension, MultiArrayLayout
    return Float64MultiArray(layout=MultiArrayLayout(dim=[MultiArrayDimension(label="model_state", size=_MS_N,
                                                                              stride=_MS_N)]))


def model_state_cdr(stamp_ns: int, ms) -> bytes:
    """:func:`model_state_msg` (``ms``: a ModelState or an estimator's ``model_state_row()``) serialized
    (bytes, what rclpy publishes as they are): the numbers packed after the CDR of everything before
    them (the layout's, never changes)."""
    head = _MS_HEAD
    if head is None:
        head = _model_state_head()
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    soc, v_d, rho, kappa, c00, c01, c02, c11, c12, c22, kps, sn, snv, cap = ms if type(ms) is tuple else ms.row()
    return head + _MS_CDR.pack(sec, nsec, soc, c00, v_d, rho, kappa, c01, c02, c11, c12, c22,
                               -1.0 if kps is None else kps, -1.0 if sn is None else sn,
                               -1.0 if snv is None else snv, -1.0 if cap is None else cap)


def _model_state_head() -> bytes:
    global _MS_HEAD
    from rclpy.serialization import serialize_message
    m = _model_state_empty()
    m.data = [0.0] * _MS_N
    _MS_HEAD = serialize_message(m)[:-_MS_CDR.size]
    return _MS_HEAD


_MS_CDR = struct.Struct(f"<{_MS_N}d")  # Float64MultiArray.data: the last field, 8-aligned, after its count
_MS_HEAD: bytes | None = None


def _model_state_list(stamp_ns: int, ms) -> list[float]:
    """``ms``: a ModelState, or an estimator's ``model_state_row()`` (its numbers, no arrays)."""
    sec, nsec = divmod(int(stamp_ns), NS_PER_S)
    soc, v_d, rho, kappa, c00, c01, c02, c11, c12, c22, kps, sn, snv, cap = ms if type(ms) is tuple else ms.row()
    return [float(sec), float(nsec), float(soc), c00, float(v_d), float(rho), float(kappa), c01, c02, c11, c12, c22,
            -1.0 if kps is None else float(kps), -1.0 if sn is None else float(sn),
            -1.0 if snv is None else float(snv), -1.0 if cap is None else float(cap)]


def model_state_values(msg) -> tuple[int, list] | None:
    """(stamp_ns, the values in MODEL_STATE_FIELDS order) of a ``battery_model_state``, or None if it
    is not one.  Cheap: the ModelState itself is built only when a prediction needs it."""
    d = msg.data.tolist() if hasattr(msg.data, "tolist") else list(msg.data)
    if len(d) != _MS_N or not all(math.isfinite(x) for x in d):
        return None
    return int(d[0]) * NS_PER_S + int(d[1]), d


def model_state_of(d: list):
    """The ModelState of :func:`model_state_values`' values."""
    import numpy as np

    from .core.estimator_base import ModelState
    cov = np.array([[d[3], d[7], d[8]], [d[7], d[9], d[10]], [d[8], d[10], d[11]]])

    def opt(x):
        return None if x < 0.0 else x
    return ModelState(d[2], d[4], d[5], d[6], cov, opt(d[13]), opt(d[14]), opt(d[12]), opt(d[15]))


def model_state_from_msg(msg):
    """(stamp_ns, ModelState) of a ``battery_model_state`` message, or None if it is not one."""
    r = model_state_values(msg)
    return None if r is None else (r[0], model_state_of(r[1]))
