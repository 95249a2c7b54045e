"""replay --out DIR writes DIR/results/ (MCAP, ROS 2 schemas): input signals, estimate, predictions, events."""
from __future__ import annotations

import json
import math
import pathlib
import re

import numpy as np
import pytest

from uav_prognosis.cli import main
from uav_prognosis.logs import read_log
from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv

REPO = pathlib.Path(__file__).resolve().parents[1]
mcap_reader = pytest.importorskip("mcap.reader")
mcap_ros2_decoder = pytest.importorskip("mcap_ros2.decoder")


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    d = tmp_path_factory.mktemp("mcap")
    write_plain_csv(d / "f.csv", synthetic_flight(900, 10, seed=5, t0_s=1.7e9))
    assert main(["replay", str(d / "f.csv"), "--capacity-ah", "11", "--cells", "4", "--out", str(d / "out"),
                 "--no-figures"]) == 0
    return d / "out"


def _read(path):
    """Every message decoded by mcap_ros2 from the schemas in the file (not from any installed type)."""
    got: dict[str, list] = {}
    with open(path, "rb") as f:
        r = mcap_reader.make_reader(f, decoder_factories=[mcap_ros2_decoder.DecoderFactory()])
        schemas = {s.name: s.encoding for s in r.get_summary().schemas.values()}
        for _sch, ch, msg, dec in r.iter_decoded_messages():
            got.setdefault(ch.topic, []).append((msg.log_time, dec))
    return schemas, got


def test_results_mcap_holds_input_and_results(replayed):
    s = json.loads((replayed / "summary.json").read_text())
    ts = np.genfromtxt(replayed / "timeseries.csv", delimiter=",", names=True)
    files = list((replayed / "results").glob("*.mcap"))
    assert len(files) == 1 and (replayed / "results" / "metadata.yaml").exists()
    schemas, got = _read(files[0])
    assert set(schemas.values()) == {"ros2msg"} and "uav_prognosis_msgs/msg/Prediction" in schemas
    n = s["samples"]
    assert len(got["/battery_state"]) == n and len(got["/battery_estimate"]) == n
    # the input as in the log (BatteryState: discharge negative), stamps on the log's UNIX clock
    t_in, m_in = got["/battery_state"][100]
    assert m_in.voltage == pytest.approx(ts["voltage_v"][100], abs=1e-3) and m_in.current == pytest.approx(
        -ts["current_a"][100], abs=1e-3)
    assert t_in == pytest.approx((1.7e9 + ts["t_s"][100]) * 1e9, abs=2e3)
    soc = np.array([m.percentage for _, m in got["/battery_estimate"]])
    assert np.allclose(soc, ts["soc_est"], atol=1e-6)
    vm = np.array([m.data for _, m in got["/battery_estimator/voltage_model"]])
    assert np.allclose(vm, ts["voltage_est_v"], rtol=1e-5)
    # every prediction, typed and as JSON, with the summary's numbers
    typed = [m for _, m in got["/prognosis/prediction_msg"]]
    assert len(typed) == len(s["predictions"]) == len(got["/prognosis/prediction"])
    for m, p in zip(typed, s["predictions"]):
        assert m.t_s == pytest.approx(p["t_s"]) and m.accepted == p["accepted"]
        if p["accepted"] and p["fe_s"] is not None:
            assert m.fe_s == pytest.approx(p["fe_s"]) and m.fe_lo_s <= m.fe_s <= m.fe_hi_s
        else:
            assert math.isnan(m.fe_s)
    # the default predictor's alone: every typed prediction marked primary, nothing else
    want = [m for m in typed if m.primary]
    same = [(m.t_s, m.predictor, m.fe_s, m.fe_lo_s, m.fe_hi_s) for _, m in got["/prognosis/primary_prediction"]]
    got_b = np.array([x[2:] for x in same], dtype=float)
    assert 0 < len(want) < len(typed) and np.array_equal(
        got_b, np.array([(m.fe_s, m.fe_lo_s, m.fe_hi_s) for m in want]), equal_nan=True)
    assert [x[:2] for x in same] == [(m.t_s, m.predictor) for m in want]
    prim = [p for p in s["predictions"] if p["accepted"] and p["order"] == s["parameters"]["prognosis"]["polynomial_order"]
            and p["method"] == "wls"]
    assert [m.data for _, m in got["/flight_endurance"]] == pytest.approx([p["fe_s"] for p in prim])
    ev = [m for _, m in got["/prognosis_event_msg"]]
    assert [(e.name, e.t_s) for e in ev] == [(e["name"], pytest.approx(e["t_s"])) for e in s["events"]] and ev
    # our own bag reader gets the input back from the same file
    log = read_log(replayed / "results", topic="/battery_state")
    assert len(log) == n and np.allclose(log.voltage_v, ts["voltage_v"], atol=1e-3)


def test_foxglove_layout_topics_are_in_the_results(replayed):
    layout = (REPO / "config" / "foxglove_layout.json").read_text()
    topics = {re.split(r"[.{]", v)[0] for v in re.findall(r'"(/[^"]+)"', layout)}
    _, got = _read(next((replayed / "results").glob("*.mcap")))
    missing = topics - set(got) - {"/diagnostics"}  # diagnostics are the live node's, not a replay's
    assert not missing, missing


def _raw_messages(d: pathlib.Path):
    """(topic, log time, publish time, sequence, CDR bytes) of every message, in file order."""
    with open(next(d.glob("*.mcap")), "rb") as f:
        r = mcap_reader.make_reader(f)
        msgs = [(ch.topic, m.log_time, m.publish_time, m.sequence, bytes(m.data))
                for _, ch, m in r.iter_messages(log_time_order=False)]
        stats = r.get_summary().statistics
    return msgs, (stats.message_count, stats.channel_message_counts, stats.message_start_time, stats.message_end_time)


@pytest.mark.parametrize("flight", ["phantom3_1", "synthetic_from_0"])
def test_block_writer_equals_message_by_message(tmp_path, flight):
    """The fast results bag (per-sample topics as blocks of CDR records, uav_prognosis/cdr.py) holds
    exactly the messages, bytes and order of the one built message by message with rosbags, on a
    DJI record (cells, gauge, temperature, LiHV) and on a plain CSV whose time starts at 0 (the
    input's stamps then shift by 1 ns, so each estimate comes before its input message)."""
    import argparse

    from uav_prognosis.log_replay import prepare, replay_log
    from uav_prognosis.results_mcap import write_results_bag
    if flight == "phantom3_1":
        log = read_log(REPO.parent / "shared/data/flights/dji_phantom3/phantom3_1.csv")
        opts = {}
    else:
        write_plain_csv(tmp_path / "f.csv", synthetic_flight(900, 10, seed=2))
        log = read_log(tmp_path / "f.csv")
        opts = {"capacity_ah": 11.0, "cells": 4}
    a = argparse.Namespace(config=None, chemistry=None, initial_soc=None, svt_v_per_cell=None, threshold_soc=None,
                           capacity_ah=opts.get("capacity_ah"), cells=opts.get("cells"))
    cfg, soc0, _, _ = prepare(log, a)
    run, s = replay_log(log, cfg, soc0)
    assert s["predictions"] and s["events"]
    n_fast = write_results_bag(tmp_path / "fast", log, cfg, run, s, fast=True)
    n_slow = write_results_bag(tmp_path / "slow", log, cfg, run, s, fast=False)
    fast, slow = _raw_messages(tmp_path / "fast"), _raw_messages(tmp_path / "slow")
    assert n_fast == n_slow == len(slow[0]) > 5 * len(log)
    assert fast == slow


def test_block_records_deserialise_in_rclpy():
    """The CDR of uav_prognosis/cdr.py is read back by rclpy as the message written (and equals
    rosbags' serialisation byte for byte: test_block_writer_equals_message_by_message)."""
    rclpy_ser = pytest.importorskip("rclpy.serialization")
    from sensor_msgs.msg import BatteryState
    from std_msgs.msg import Float64

    from uav_prognosis import cdr
    ns = np.array([1_700_000_000_123_456_789, 5])
    rec = cdr.battery_state("battery", 3, serial_number="pack7").records(
        1, ns, voltage=[15.5, 16.0], temperature=[31.0, np.nan], current=[-12.5, 0.0], charge=np.nan, capacity=4.4,
        design_capacity=5.0, percentage=[0.5, 0.25], power_supply_status=[2, 3], power_supply_health=0,
        power_supply_technology=3, present=1, cell_voltage=[[3.9, 3.8, 3.85], [4.0, 4.1, 4.2]])
    for k in range(2):
        m = rclpy_ser.deserialize_message(bytes(rec[k, cdr.RECORD_HEAD:]), BatteryState)
        assert (m.header.stamp.sec, m.header.stamp.nanosec) == divmod(int(ns[k]), 10**9)
        assert m.header.frame_id == "battery" and m.serial_number == "pack7" and m.location == ""
        assert m.voltage == pytest.approx([15.5, 16.0][k]) and m.percentage == pytest.approx([0.5, 0.25][k])
        assert m.current == pytest.approx([-12.5, 0.0][k]) and m.power_supply_status == [2, 3][k] and m.present
        assert list(m.cell_voltage) == pytest.approx([[3.9, 3.8, 3.85], [4.0, 4.1, 4.2]][k], abs=1e-6)
        assert len(m.cell_temperature) == 0 and math.isnan(m.charge) and m.capacity == pytest.approx(4.4)
        # rclpy's own bytes of the message differ only in the padding (Fast CDR leaves it unset):
        # the same length, and what it reads back from them is the same message
        again = rclpy_ser.serialize_message(m)
        assert len(again) == len(rec[k, cdr.RECORD_HEAD:]) and repr(rclpy_ser.deserialize_message(again, BatteryState)) == repr(m)
    f = cdr.FLOAT64.records(4, ns, data=[0.123456789012345, -2.5])
    assert [rclpy_ser.deserialize_message(bytes(f[k, cdr.RECORD_HEAD:]), Float64).data for k in range(2)] == \
        [0.123456789012345, -2.5]


@pytest.mark.parametrize("flight", ["phantom3_1", "synthetic_from_0"])
def test_battery_bag_blocks_equal_message_by_message(tmp_path, flight):
    """``convert``'s MCAP bag (logs.rosbag.write_battery_bag) written in blocks of CDR records: the
    same messages, bytes and order as one BatteryState at a time (cells, gauge, temperature,
    pack id; a log starting at time 0, whose stamps shift by 1 ns)."""
    from uav_prognosis.logs.rosbag import write_battery_bag
    if flight == "phantom3_1":
        log = read_log(REPO.parent / "shared/data/flights/dji_phantom3/phantom3_1.csv", align=False)
        log.info["pack_id"] = "P3-0042"
    else:
        log = synthetic_flight(300, 10, seed=3)
    assert write_battery_bag(tmp_path / "fast", log, chemistry="lipo") == \
        write_battery_bag(tmp_path / "slow", log, chemistry="lipo", fast=False) == len(log)
    assert _raw_messages(tmp_path / "fast") == _raw_messages(tmp_path / "slow")


def test_window_row_copies_equal_the_byte_scatter():
    """logs/rosbag.py assembles the common window (array parts one record each per stamp in a fixed
    part order, single records between stamps) by row copies: the same bytes and offsets as the
    per-byte scatter; a single record that falls inside a stamp's group goes the scatter's way."""
    from uav_prognosis.logs.rosbag import window_bytes
    rng = np.random.default_rng(4)
    m = 300
    ns = np.cumsum(rng.integers(2, 9, m)) * 10

    def parts(sparse_ns, shift):
        p = [(j, ns + (shift if j == 0 else 0), rng.integers(0, 256, (m, w), dtype=np.uint8))
             for j, w in enumerate((41, 19, 27))]
        return p + [(3 + k % 2, [s], [rng.integers(0, 256, 10 + k, dtype=np.uint8).tobytes()])
                    for k, s in enumerate(sparse_ns)]

    cases = {"between stamps": (parts([ns[3] + 1, ns[3] + 1, ns[100] - 1, ns[-1] + 5, 0], 0), True),
             "input 1 ns late": (parts([ns[7] + 2, ns[200] + 3], 1), True),
             "inside a group": (parts([ns[10], ns[50] + 1], 1), False)}
    for name, (p, fast_path) in cases.items():
        fast, slow = window_bytes(p), window_bytes(p, fast=False)
        assert len(fast[4]) > 1 if fast_path else len(fast[4]) == 1, name
        for a, b in zip(fast[:4], slow[:4]):
            np.testing.assert_array_equal(a, b)
        assert b"".join(bytes(x) for x in fast[4]) == bytes(slow[4][0]), name
