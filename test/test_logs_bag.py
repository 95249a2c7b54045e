"""rosbag2 BatteryState: written to tmp_path in both storages and read back equal; sign; bad bags."""
import shutil

import numpy as np
import pytest

from uav_prognosis.logs import LogError, detect_format, read_log
from uav_prognosis.logs.rosbag import BATTERY_STATE, STORAGES, fast_decode, typestore, write_bag, write_battery_bag
from uav_prognosis.logs.synthetic import synthetic_flight


def _raw_messages(path, topic="battery_state"):
    from rosbags.rosbag2 import Reader
    ts = typestore()
    with Reader(path) as r:
        conns = [c for c in r.connections if c.topic == topic]
        return [(t, ts.deserialize_cdr(raw, c.msgtype)) for c, t, raw in r.messages(connections=conns)]


@pytest.mark.parametrize("storage", STORAGES)
def test_bag_roundtrip_equal_values(tmp_path, storage):
    src = synthetic_flight(30, 20, t0_s=1_700_000_123.25)
    src.chemistry, src.soh = "lipo", 0.9
    src.cell_voltage_v = np.column_stack([src.voltage_v / 4] * 4)
    bag = tmp_path / f"b_{storage}"
    n = write_battery_bag(bag, src, storage)
    assert n == len(src)
    assert detect_format(bag) == "rosbag2"
    log = read_log(bag)
    assert log.info["storage"] == storage and log.info["topic"] == "battery_state"
    # BatteryState holds float32: equal to the float32 of what was written
    np.testing.assert_array_equal(log.voltage_v, src.voltage_v.astype(np.float32).astype(float))
    np.testing.assert_array_equal(log.current_a, src.current_a.astype(np.float32).astype(float))
    np.testing.assert_allclose(log.t_s, src.t_s, atol=1e-6)  # src.t_s itself was rounded near 1.7e9 s
    assert log.t0_s == pytest.approx(src.t0_s, abs=1e-6) and log.t0_is_epoch
    assert (log.cells, log.capacity_ah, log.chemistry) == (4, src.capacity_ah, "lipo")
    assert log.soh == pytest.approx(0.9, rel=1e-6)
    # the message itself: negative while discharging, stamp = bag time, per-cell voltages
    msgs = _raw_messages(bag)
    t_bag, m = msgs[-1]
    assert src.current_a[-1] > 0 and m.current == pytest.approx(-src.current_a[-1], rel=1e-6)
    assert m.power_supply_status == m.POWER_SUPPLY_STATUS_DISCHARGING
    assert t_bag == m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
    assert len(m.cell_voltage) == 4 and m.cell_voltage[0] == pytest.approx(src.voltage_v[-1] / 4, rel=1e-6)


def test_mcap_bag_readable_by_the_mcap_package(tmp_path):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    src = synthetic_flight(10, 10)
    bag = tmp_path / "m"
    write_battery_bag(bag, src, "mcap")
    (f,) = bag.glob("*.mcap")
    with open(f, "rb") as fh:
        got = [(m.current, m.voltage) for _, _, _, m in
               make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages()]
    np.testing.assert_allclose([c for c, _ in got], -src.current_a, rtol=1e-6, atol=1e-6)


def test_cell_count_only_is_written_as_nan_cells(tmp_path):
    src = synthetic_flight(5, 5)
    src.cell_voltage_v = None
    write_battery_bag(tmp_path / "b", src)
    m = _raw_messages(tmp_path / "b")[0][1]
    assert len(m.cell_voltage) == src.cells and np.all(np.isnan(m.cell_voltage))


@pytest.mark.parametrize("frame_id", ["", "b", "bat", "batt", "battery0", "a/long/frame_id"])
def test_fast_decode_matches_full_deserializer(frame_id):
    ts = typestore()
    B = ts.types[BATTERY_STATE]
    H, T = ts.types["std_msgs/msg/Header"], ts.types["builtin_interfaces/msg/Time"]
    e = np.array([], dtype=np.float32)
    m = B(header=H(stamp=T(sec=123, nanosec=456789), frame_id=frame_id), voltage=15.25, temperature=20.0,
          current=-12.5, charge=1.0, capacity=2.0, design_capacity=3.0, percentage=0.5, power_supply_status=2,
          power_supply_health=0, power_supply_technology=3, present=True, cell_voltage=e, cell_temperature=e,
          location="", serial_number="")
    raw = ts.serialize_cdr(m, BATTERY_STATE)
    assert fast_decode(raw) == pytest.approx((123.000456789, 15.25, -12.5), abs=1e-9)


def test_bag_without_batterystate(tmp_path):
    ts = typestore()
    F64 = ts.types["std_msgs/msg/Float64"]
    write_bag(tmp_path / "x", [("soc", "std_msgs/msg/Float64", [(1, F64(data=1.0))])])
    with pytest.raises(LogError, match="no sensor_msgs/msg/BatteryState or px4_msgs/msg/BatteryStatus topic.*soc"):
        read_log(tmp_path / "x")


def test_topic_choice(tmp_path):
    src = synthetic_flight(5, 5)
    from uav_prognosis.logs.rosbag import battery_messages
    write_bag(tmp_path / "b", [("a/battery", BATTERY_STATE, battery_messages(src)),
                               ("b/battery", BATTERY_STATE, battery_messages(src))])
    with pytest.raises(LogError, match="choose one with --topic"):
        read_log(tmp_path / "b")
    assert read_log(tmp_path / "b", topic="/b/battery").info["topic"] == "b/battery"
    with pytest.raises(LogError, match="no BatteryState topic 'c'"):
        read_log(tmp_path / "b", topic="c")


@pytest.mark.parametrize("storage", STORAGES)
def test_corrupt_bags_are_one_clear_error(tmp_path, storage):
    src = synthetic_flight(20, 10)
    bag = tmp_path / "b"
    write_battery_bag(bag, src, storage)
    (store,) = [p for p in bag.iterdir() if p.suffix in (".db3", ".mcap")]
    raw = store.read_bytes()
    store.write_bytes(raw[: len(raw) // 3])  # truncated storage file: nothing recoverable
    with pytest.raises(LogError, match="not a readable rosbag2"):
        read_log(bag)
    bag2 = tmp_path / "c"
    shutil.copytree(bag, bag2)
    (bag2 / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed")
    with pytest.raises(LogError, match="not a readable rosbag2"):
        read_log(bag2)


def test_truncated_mcap_is_recovered_up_to_the_damage(tmp_path):
    """A recorder that crashed leaves an mcap without its summary: the complete chunks are read."""
    src = synthetic_flight(2400, 10, t0_s=1_700_000_000.0)  # 24001 messages: several 1 MB chunks
    bag = tmp_path / "crashed"
    write_battery_bag(bag, src, "mcap")
    (store,) = bag.glob("*.mcap")
    raw = store.read_bytes()
    store.write_bytes(raw[: int(len(raw) * 0.7)])
    log = read_log(bag)
    assert 0 < len(log) < len(src) and any("damaged" in w and "recovered" in w for w in log.warnings)
    np.testing.assert_array_equal(log.voltage_v, src.voltage_v[: len(log)].astype(np.float32).astype(float))


def test_write_refuses_existing_and_leaves_nothing_on_failure(tmp_path):
    src = synthetic_flight(5, 5)
    (tmp_path / "exists").mkdir()
    with pytest.raises(LogError, match="exists"):
        write_battery_bag(tmp_path / "exists", src)

    def boom():
        yield 1, None  # not a message: serialization fails
    with pytest.raises(Exception):
        write_bag(tmp_path / "half", [("x", BATTERY_STATE, boom())])
    assert not (tmp_path / "half").exists()
