"""battery_estimator's raw path (CDR bytes in, serialized estimate and model state out) against the
typed path, message for message: the same estimates, counters, warnings and published fields, to the bit.

The raw path reads ``sensor_msgs/BatteryState`` from the bytes a raw subscription delivers
(``ros_conversions.battery_state_from_cdr``) and writes the estimate into a copy of them; whatever
the reader does not read (big endian, XCDR2, a string without its NUL, a bool byte other than 0/1,
truncated bytes) goes through rclpy's deserializer and the typed path.
"""
from __future__ import annotations

import math
import struct
from collections import deque
from types import SimpleNamespace

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.serialization import deserialize_message, serialize_message  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402
from std_msgs.msg import Float64MultiArray  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.core.mission import simulate_mission  # noqa: E402
from uav_prognosis.core.packcheck import PackCheckSettings  # noqa: E402
from uav_prognosis.core.params import Config  # noqa: E402
from uav_prognosis.logs.autopilot import autopilot_records  # noqa: E402
from uav_prognosis.nodes.base import ThrottledWarnings  # noqa: E402
from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings  # noqa: E402

T0_NS = 1_700_000_000 * conv.NS_PER_S
NAN, INF = math.nan, math.inf


def bits32(x: float) -> bytes:
    return struct.pack("<f", x)


def fields(m: BatteryState) -> tuple:
    """Every field of a BatteryState, floats as their float32 bits (NaN payloads included)."""
    return (m.header.stamp.sec, m.header.stamp.nanosec, m.header.frame_id,
            *(bits32(getattr(m, k)) for k in ("voltage", "temperature", "current", "charge", "capacity",
                                              "design_capacity", "percentage")),
            m.power_supply_status, m.power_supply_health, m.power_supply_technology, m.present,
            tuple(bits32(x) for x in m.cell_voltage), tuple(bits32(x) for x in m.cell_temperature),
            m.location, m.serial_number)


def canon(x, depth: int = 0):
    """An estimator's state comparable to the bit: floats as their bits, nested estimators and
    objects by their own state or attributes."""
    if depth > 8:
        return repr(x)
    if isinstance(x, float):
        return struct.pack("<d", x)
    if isinstance(x, dict):
        return tuple((k, canon(v, depth + 1)) for k, v in x.items())
    if isinstance(x, (list, tuple, deque, set, frozenset)):
        return tuple(canon(v, depth + 1) for v in (sorted(x, key=repr) if isinstance(x, (set, frozenset)) else x))
    if isinstance(x, np.ndarray):
        return x.tobytes()
    if x is None or isinstance(x, (bool, int, str, bytes)):
        return x
    if callable(getattr(x, "state", None)):
        return canon(x.state(), depth + 1)
    names = list(getattr(x, "__dict__", {})) + [n for c in type(x).__mro__ for n in getattr(c, "__slots__", ())]
    return (type(x).__name__, tuple((n, canon(getattr(x, n, None), depth + 1)) for n in names))


def sample_key(s) -> tuple:
    """A BatterySample comparable with NaN in it (floats as their bits)."""
    return tuple(struct.pack("<d", x) if isinstance(x, float) else x for x in
                 (s.stamp_ns, s.voltage_v, s.i_draw_a, s.present, s.cells, s.design_capacity_ah, s.sentinels,
                  s.temperature_c))


def battery(k: int, v: float, i_draw: float, **kw) -> BatteryState:
    m = BatteryState(voltage=v, current=-i_draw, present=True, power_supply_technology=3)
    m.header.stamp = conv.ns_to_stamp(T0_NS + k * 100_000_000)
    for name, x in kw.items():
        if name == "stamp_ns":
            m.header.stamp = conv.ns_to_stamp(x) if x else conv.Time()
        elif name == "frame_id":
            m.header.frame_id = x
        else:
            setattr(m, name, x)
    return m


def odd_stream(cells=(0, 1, 4)) -> list[BatteryState]:
    """A flight with every kind of odd input sprinkled in: strings of every length mod 4 (CDR
    alignment) and multi-byte characters, empty / one fake / 4 / 14 / 100 cells, NaN and inf in
    the arrays and the temperature, sentinels, bad V and I, present false, unset / duplicate /
    backward stamps, reported design capacities."""
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 10.0, "max_time_s": 40.0}})
    ms = simulate_mission(cfg, seed=4)
    out = []
    for k, (v, i) in enumerate(zip(ms.voltage_v.tolist(), ms.current_a.tolist())):
        n = cells[k % len(cells)]
        cv = [v / 4] * n if n != 1 else [v]
        if k % 7 == 3 and cv:
            cv[k % len(cv)] = (NAN, INF, -INF)[k % 3]
        ct = [(25.0, NAN, INF, 0.0, 31.5)[(k + j) % 5] for j in range((0, 4, 2)[k % 3])]
        kw = dict(frame_id="ab\u00e9cdefg"[:k % 8], location=("", "id1", "x", "loc\u00f6", "slot 12")[k % 5],
                  serial_number="s" * (k % 6), cell_voltage=cv, cell_temperature=ct,
                  temperature=(NAN, 24.0, INF, 0.0, -273.15, 200.0)[k % 6],
                  design_capacity=(NAN, 11.0, 0.0, -1.0)[k % 4], power_supply_status=k % 5,
                  power_supply_health=k % 8, charge=(NAN, 3.0)[k % 2], percentage=(NAN, 0.5, -0.01)[k % 3])
        bad = {13: dict(voltage=65.535, current=-0.01), 17: dict(voltage=65.535), 19: dict(current=0.01),
               23: dict(voltage=NAN), 29: dict(current=NAN), 31: dict(current=INF), 37: dict(voltage=-1.0),
               41: dict(present=False), 43: dict(stamp_ns=0), 47: dict(stamp_ns=T0_NS + 46 * 100_000_000),
               53: dict(voltage=0.0), 59: dict(current=-INF), 61: dict(voltage=INF)}.get(k % 64, {})
        out.append(battery(k, v, i, **{**kw, **bad}))
    return out


def autopilot_stream(style: str) -> list[BatteryState]:
    """What the autopilot adapters give the estimator (MAVROS, ArduPilot AP_DDS; PX4 through
    ``px4_to_battery_state``): sentinels, two packs, the boot -> GPS clock switch."""
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 1.0, "max_time_s": 120.0}})
    ms = simulate_mission(cfg, seed=2)
    recs = autopilot_records(ms.t_s, ms.voltage_v, ms.current_a, style, clock_switch_at_s=60.0)
    if style == "px4":
        return [conv.px4_to_battery_state(SimpleNamespace(**r.fields)) for r in recs]
    return [conv.record_to_msg(r) for r in recs]


def run_both(msgs, data=None, cfg: Config | None = None, settings=EstimatorSettings()):
    """Feed every message through the typed path (deserialized, in place: as the node did) and the raw
    path; assert equality after every message; returns (estimates published, the raw logic)."""
    cfg = cfg or Config()
    logs = ([], [])
    clock = [0.0]  # one clock for both: the throttling decides the same
    logics = [EstimatorLogic(cfg, settings, ThrottledWarnings(lg.append, clock=lambda: clock[0]))
              for lg in logs]
    for lg in logics:
        lg.in_place = True
    data = data if data is not None else [serialize_message(m) for m in msgs]
    published = 0
    for k, d in enumerate(data):
        raw_out = isinstance(conv.battery_state_from_cdr(d), conv.BatteryStateCDR)
        clock[0] = 0.05 * k
        typed = deserialize_message(d, BatteryState)
        raw = conv.battery_state_of(d)
        assert conv.pack_key(raw) == conv.pack_key(typed) and conv.pack_key(raw, "location") == \
            conv.pack_key(typed, "location")
        now = lambda: T0_NS + 5 * conv.NS_PER_S + k  # noqa: E731 (the node clock of unset stamps)
        a, b = (lg.messages(m, now) for lg, m in zip(logics, (typed, raw)))
        assert [t for t, _ in a] == [t for t, _ in b], k
        wire = (lambda x: x) if raw_out else serialize_message
        for (topic, ma), (_, mb) in zip(a, b):
            if topic in ("battery_estimate", "battery_model_state"):
                assert isinstance(mb, bytes) == raw_out  # raw in: serialized out
            if topic == "battery_estimate":
                assert fields(deserialize_message(serialize_message(ma), BatteryState)) == \
                    fields(deserialize_message(wire(mb), BatteryState)), k
                published += 1
            elif topic == "battery_model_state":
                x, y = deserialize_message(serialize_message(ma), Float64MultiArray), \
                    deserialize_message(wire(mb), Float64MultiArray)
                assert x.layout == y.layout
                assert struct.pack(f"<{len(x.data)}d", *x.data) == struct.pack(f"<{len(y.data)}d", *y.data), k
            else:
                assert ma == mb, (k, topic)
        ca, cb = (lg.counters() for lg in logics)
        assert ca == cb, k
        assert canon(logics[0].estimator.state()) == canon(logics[1].estimator.state()), k
        assert (logics[0].received, logics[0].published) == (logics[1].received, logics[1].published)
    assert logs[0] == logs[1]
    return published, logics[1]


@pytest.mark.parametrize("cells", [(0, 1, 4), (0, 1, 4, 14, 100)])
def test_the_raw_path_equals_the_typed_path_on_odd_input(cells):
    # long cell arrays are another pack than the configured 4S: the pack check would withhold the estimates
    settings = EstimatorSettings(pack_check=PackCheckSettings(enabled=len(cells) == 3))
    msgs = odd_stream(cells)
    published, lg = run_both(msgs, settings=settings)
    c = lg.counters()
    # the odd input was there and reached the checks (else this would test little)
    assert published > 0.7 * len(msgs)
    for key in ("skipped_unknown_marker", "skipped_bad_voltage", "skipped_bad_current", "skipped_not_present"):
        assert c.get(key, 0) + lg.warn.counts.get(key.replace("skipped_", ""), 0) > 0, key
    assert lg.warn.counts["unset_stamp"] and c["stamps_non_increasing_time"] > 0
    # every message the raw reader was given it read itself (none fell back to the deserializer)
    assert all(isinstance(conv.battery_state_of(serialize_message(m)), conv.BatteryStateCDR) for m in msgs)


@pytest.mark.parametrize("style", ["mavros", "ardupilot", "px4"])
def test_the_raw_path_equals_the_typed_path_on_autopilot_streams(style):
    msgs = autopilot_stream(style)
    published, lg = run_both(msgs)
    assert published > 100
    if style == "ardupilot":
        assert lg.resets["clock_switch"] == 1


def test_the_raw_path_equals_the_typed_path_with_health_coulomb_and_a_pack_mismatch():
    """ekf_health (the learnt capacity on battery_estimate.capacity, ~/health), coulomb, and a stream whose
    design_capacity does not match the configured pack (diagnostics ERROR, estimates withheld)."""
    for kind in ("ekf_health", "coulomb"):
        cfg = Config().with_overrides({"estimator": {"kind": kind}})
        published, _ = run_both(odd_stream()[:200], cfg=cfg)
        assert published > 100
    wrong = [battery(k, m.voltage, -m.current, design_capacity=5.0) for k, m in enumerate(odd_stream()[:60])]
    published, lg = run_both(wrong)
    assert published == 0 and lg.counters()["skipped_pack_mismatch"] > 0


def test_the_raw_path_equals_the_typed_path_on_unset_and_unnormalised_stamps():
    """A driver that never stamps (the node clock goes into the estimate's stamp) and stamps whose
    nanosec is 1e9 or more (the estimate carries them normalised)."""
    base = odd_stream()[:80]
    unset = [battery(k, m.voltage, -m.current, stamp_ns=0, cell_voltage=list(m.cell_voltage)) for k, m in enumerate(base)]
    published, lg = run_both(unset)
    assert published > 40 and lg.timebase.node_clock
    odd = []
    for k, m in enumerate(base):
        x = battery(k, m.voltage, -m.current, cell_voltage=list(m.cell_voltage))
        x.header.stamp.sec, x.header.stamp.nanosec = 1_700_000_000 + k // 20, 1_000_000_000 + (k % 20) * 100_000_000
        odd.append(x)
    published, _ = run_both(odd)
    assert published > 40


# --------------------------------------------------------------------------- the reader's own limits
def cdr(m: BatteryState, big_endian: bool = False, kind: int | None = None, pad: int = 0, present: int | None = None,
        nul: bool = True) -> bytes:
    """A BatteryState written by hand as XCDR1 (either endianness), with padding bytes ``pad``."""
    e = ">" if big_endian else "<"
    out = bytearray(bytes((0, (0 if big_endian else 1) if kind is None else kind, 0, 0)))

    def align(n):
        out.extend(bytes((pad,)) * (-(len(out) - 4) % n))

    def string(s):
        b = s.encode() + (b"\x00" if nul else b"")
        align(4)
        out.extend(struct.pack(e + "I", len(b)) + b)

    def floats(xs):
        align(4)
        out.extend(struct.pack(f"{e}I{len(xs)}f", len(xs), *xs))

    out.extend(struct.pack(e + "iI", m.header.stamp.sec, m.header.stamp.nanosec))
    string(m.header.frame_id)
    align(4)
    out.extend(struct.pack(e + "7f", m.voltage, m.temperature, m.current, m.charge, m.capacity, m.design_capacity,
                           m.percentage))
    out.extend(bytes((m.power_supply_status, m.power_supply_health, m.power_supply_technology,
                      int(m.present) if present is None else present)))
    floats(m.cell_voltage)
    floats(m.cell_temperature)
    string(m.location)
    string(m.serial_number)
    return bytes(out)


def test_the_hand_written_cdr_is_what_rclpy_reads_and_the_reader_reads_it_with_any_padding():
    for m in odd_stream()[:40]:
        for pad in (0, 0xAB):
            d = cdr(m, pad=pad)
            assert fields(deserialize_message(d, BatteryState)) == fields(m)
            r = conv.battery_state_from_cdr(d)
            assert r is not None and r.frame_id == m.header.frame_id and r.location == m.location
            assert sample_key(r.sample) == sample_key(conv.battery_state_to_sample(deserialize_message(d, BatteryState)))


def test_what_the_reader_does_not_read_goes_through_the_typed_path():
    m = battery(3, 16.1, 12.0, frame_id="abc", location="id1", cell_voltage=[4.0] * 4, serial_number="xy")
    be = cdr(m, big_endian=True)
    assert fields(deserialize_message(be, BatteryState)) == fields(m)  # rclpy reads big endian
    for d in (be, cdr(m, kind=7), cdr(m, nul=False), cdr(m, present=2), serialize_message(m)[:-3],
              serialize_message(m)[:40], b"", b"\x00\x01\x00\x00"):
        assert conv.battery_state_from_cdr(d) is None
    assert isinstance(conv.battery_state_of(be), BatteryState)
    with pytest.raises(Exception):  # what rclpy cannot deserialize either: the node's callback boundary warns
        conv.battery_state_of(serialize_message(m)[:40])
    # a stream in big endian: all of it through the fallback, the same answers
    msgs = odd_stream()[:120]
    published, _ = run_both(msgs, data=[cdr(x, big_endian=True) for x in msgs])
    assert published > 60
    # a string with a NUL inside: rclpy's strings end at the first NUL (strlen), the reader's too
    d = bytearray(serialize_message(battery(1, 16.0, 10.0, frame_id="abc")))
    d[16:20] = b"a\x00c\x00"  # the frame id "abc" -> "a", NUL, "c"
    d = bytes(d)
    assert conv.battery_state_from_cdr(d).frame_id == deserialize_message(d, BatteryState).header.frame_id == "a"


def test_the_model_state_cdr_is_the_typed_message():
    from uav_prognosis.core.estimator_base import ModelState
    ms = ModelState(0.4, 0.02, 1.3, 0.9, np.array([[1e-4, 2e-5, 3e-6], [2e-5, 0.01, 4e-7], [3e-6, 4e-7, 0.02]]),
                    0.41, 1e-3, 0.05, 10.2)
    for ns in (T0_NS + 123_456_789, 1_000, 0):
        x = deserialize_message(serialize_message(conv.model_state_msg(ns, ms)), Float64MultiArray)
        for row in (ms, ms.row()):
            y = deserialize_message(conv.model_state_cdr(ns, row), Float64MultiArray)
            assert x.layout == y.layout and list(x.data) == list(y.data)
        assert conv.model_state_values(y)[0] == ns


def test_the_reader_keeps_layouts_apart_that_have_the_same_length():
    """The reader keeps the last layout of each message length: messages of that length with other
    strings, counts or a bad bool byte must still be read field by field (or refused)."""
    base = dict(cell_voltage=[4.0] * 4, location="id1", serial_number="ab")
    msgs = [battery(1, 16.0, 10.0, frame_id="abcd", **base),
            battery(2, 16.0, 10.0, frame_id="abce", **base),  # another string, same length
            battery(3, 16.0, 10.0, frame_id="", **{**base, "cell_voltage": [4.0] * 5}),
            battery(4, 16.0, 10.0, frame_id="abcd", **{**base, "location": "id2"}),
            battery(5, 16.0, 10.0, frame_id="abcd", **{**base, "serial_number": "ac"}),
            battery(6, 16.0, 10.0, frame_id="abcd", **{**base, "cell_voltage": [4.0] * 3, "cell_temperature": [20.0]}),
            battery(7, 16.0, 10.0, frame_id="abcd", **base)]
    data = [serialize_message(m) for m in msgs]
    assert len({len(d) for d in data}) == 1
    for _ in range(2):
        for d in data:
            r, m = conv.battery_state_from_cdr(d), deserialize_message(d, BatteryState)
            assert len(d) in conv._CDR_LAYOUTS  # (the next of this length: one unpack)
            assert (r.frame_id, r.location, r._cv, r._ct) == (m.header.frame_id, m.location, tuple(m.cell_voltage),
                                                              tuple(m.cell_temperature))
            assert sample_key(r.sample) == sample_key(conv.battery_state_to_sample(m))
            assert conv.pack_key(r) == conv.pack_key(m)
            assert fields(deserialize_message(r.estimate(T0_NS, 0.5, 10.0, 11.0), BatteryState)) == fields(
                conv.estimate_to_battery_state(m, T0_NS, 0.5, 10.0, 11.0, m))
    assert conv.battery_state_from_cdr(cdr(msgs[-1])) is not None
    assert conv.battery_state_from_cdr(cdr(msgs[-1], present=2)) is None  # (the same length: the kept layout's)


def test_the_node_takes_the_bytes_and_publishes_what_the_typed_path_gives(ros):
    """The real node through DDS: its raw subscription, the estimate and model state it publishes as
    bytes, received typed, equal to the typed logic on the same messages, field for field."""
    from rclpy.parameter import Parameter
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode
    reliable = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    # pack.key none: the odd frame ids and locations are one pack (else the node keeps the first only)
    est = ros.add(BatteryEstimatorNode(context=ros.context, parameter_overrides=[Parameter("pack.key", value="none")]))
    assert est.subs[0].raw
    probe = ros.node()
    pub = probe.create_publisher(BatteryState, "battery_state", reliable)
    got = {"battery_estimate": [], "battery_model_state": []}
    probe.create_subscription(BatteryState, "battery_estimate", got["battery_estimate"].append, reliable)
    probe.create_subscription(Float64MultiArray, "battery_model_state", got["battery_model_state"].append, reliable)
    ros.spin_for_matches(pub)
    assert ros.spin_until(lambda: est.pub_estimate.get_subscription_count() >= 1
                          and est.pubs["battery_model_state"].get_subscription_count() >= 1)
    msgs = odd_stream()[:150]
    ref = EstimatorLogic(Config(), EstimatorSettings(), ThrottledWarnings(lambda s: None))
    want = {"battery_estimate": [], "battery_model_state": []}
    for k, m in enumerate(msgs):
        pub.publish(m)
        assert ros.spin_until(lambda: est.logic.received == k + 1, 5.0)
        for topic, x in ref.messages(deserialize_message(serialize_message(m), BatteryState), lambda: 0):
            if topic in want:
                want[topic].append(serialize_message(x))  # (now: the model state message is reused)
    assert len(want["battery_estimate"]) > 80
    assert ros.spin_until(lambda: all(len(got[t]) == len(want[t]) for t in got))
    assert [fields(m) for m in got["battery_estimate"]] == [
        fields(deserialize_message(d, BatteryState)) for d in want["battery_estimate"]]
    assert [list(m.data) for m in got["battery_model_state"]] == [
        list(deserialize_message(d, Float64MultiArray).data) for d in want["battery_model_state"]]
    assert est.logic.counters() == ref.counters()
