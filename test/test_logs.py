"""Log readers: every format from a real file where one exists, sign conventions, bad input."""
import pathlib
import struct

import numpy as np
import pytest

from uav_prognosis.logs import LogError, detect_format, read_log
from uav_prognosis.logs.base import finalize
from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"
ULG = SHARED / "px4" / "sample_log_small.ulg"
DFLOG = SHARED / "ardupilot" / "robert_lefebvre_octo_PM.log"
LEAF = SHARED / "nissan_leaf" / "NissanLeaf-cell-Low-Current-HPPC-25C-2.csv"


def need(p):
    if not p.exists():
        pytest.skip(f"shared data {p} not present (../shared is absent)")
    return p


# ---------------------------------------------------------------- ULog (real PX4 file)

def test_ulog_real_file_both_instances_match_pyulog():
    from pyulog import ULog
    p = need(ULG)
    u = ULog(str(p), message_name_filter_list=["battery_status"])
    for inst, cells, cap in ((0, 6, 30.0), (1, 12, 6.0)):
        d = next(x for x in u.data_list if x.multi_id == inst).data
        log = read_log(p, instance=inst)
        assert log.format == "ulog" and log.cells == cells and log.capacity_ah == pytest.approx(cap)
        # discharge positive in the file and in the result: same sign, same values
        np.testing.assert_allclose(log.current_a, d["current_a"].astype(float))
        np.testing.assert_allclose(log.voltage_v, d["voltage_v"].astype(float))
        np.testing.assert_allclose(log.t_s, (d["timestamp"] - d["timestamp"][0]) * 1e-6)
        assert np.all(log.current_a >= 0) and log.current_a.mean() > 0  # drawing current: positive
    assert "instance" in " ".join(read_log(p).warnings)  # two instances: the choice is reported
    with pytest.raises(LogError, match="no battery_status instance 5"):
        read_log(p, instance=5)


def test_ulog_truncated_is_clear_error_or_partial(tmp_path):
    raw = need(ULG).read_bytes()
    bad = tmp_path / "cut.ulg"
    bad.write_bytes(raw[:2000])  # header and definitions only: no battery_status data
    with pytest.raises(LogError):
        read_log(bad)
    junk = tmp_path / "junk.ulg"
    junk.write_bytes(b"ULog\x01\x12\x35" + bytes(range(256)) * 4)
    with pytest.raises(LogError):
        read_log(junk)


# ---------------------------------------------------------------- DataFlash text (real, old CURR)

def _parse_text_curr(path):
    """Independent parse: CURR Volt/Curr (cV/cA) and the GPS Time before and after each row."""
    rows, last_gps, pending = [], None, []
    for line in path.read_text(errors="replace").splitlines():
        f = [x.strip() for x in line.split(",")]
        if f[0] == "GPS" and len(f) > 3 and int(f[1]) >= 3:
            t = int(f[2]) * 1e-3
            for r in pending:
                r["next"] = t
            pending = []
            last_gps = t
        elif f[0] == "CURR" and len(f) == 7:
            r = {"v": int(f[3]) / 100, "i": int(f[4]) / 100, "prev": last_gps, "next": None}
            rows.append(r)
            pending.append(r)
    return rows


def test_dataflash_text_curr_real_file():
    p = need(DFLOG)
    log = read_log(p)
    ref = _parse_text_curr(p)
    assert log.format == "dataflash" and len(log) == len(ref) == 68
    np.testing.assert_allclose(log.voltage_v, [r["v"] for r in ref])
    np.testing.assert_allclose(log.current_a, [r["i"] for r in ref])  # positive while discharging
    assert log.current_a.max() == pytest.approx(25.64)
    assert log.capacity_ah == pytest.approx(1.760)  # PARM BATT_CAPACITY 1760 mAh
    w = " ".join(log.warnings)
    assert "no timestamp" in w and "GPS" in w  # the derived time is said
    assert np.all(np.diff(log.t_s) > 0)
    # a CURR row between two GPS rows gets a time between their GPS times
    for r, t in zip(ref, log.stamps_s):
        if r["prev"] is not None and r["next"] is not None:
            assert r["prev"] - 1e-6 <= t <= r["next"] + 1e-6


def _df_fmt(msg_id, name, fmt, cols):
    length = 3 + struct.calcsize("<" + "".join({"Q": "Q", "B": "B", "f": "f", "N": "16s", "n": "4s",
                                                      "Z": "64s"}[c] for c in fmt))
    return (b"\xa3\x95\x80" + struct.pack("<BB4s16s64s", msg_id, length, name.encode(), fmt.encode(),
                                          cols.encode()))


def write_binary_dataflash(path, t_us, volt, curr, inst=0, capacity_mah=5000.0):
    """A minimal modern ArduPilot .bin: FMT for BAT and PARM, a BATT_CAPACITY, then BAT rows."""
    out = bytearray()
    out += _df_fmt(0x80, "FMT", "BBnNZ", "Type,Length,Name,Format,Columns")
    out += _df_fmt(64, "PARM", "QNf", "TimeUS,Name,Value")
    out += _df_fmt(65, "BAT", "QBffff", "TimeUS,Inst,Volt,VoltR,Curr,CurrTot")
    out += b"\xa3\x95" + bytes([64]) + struct.pack("<Q16sf", 1, b"BATT_CAPACITY", capacity_mah)
    tot = 0.0
    for k, (t, v, i) in enumerate(zip(t_us, volt, curr)):
        if k:
            tot += i * (t - t_us[k - 1]) * 1e-6 / 3.6
        out += b"\xa3\x95" + bytes([65]) + struct.pack("<QBffff", int(t), inst, v, v + 0.1, i, tot)
    pathlib.Path(path).write_bytes(bytes(out))


def test_dataflash_binary_bat(tmp_path):
    t = np.arange(200) * 100_000 + 5_000_000  # 10 Hz, TimeUS
    v = 16.4 - np.arange(200) * 0.002
    i = 12.0 + np.sin(np.arange(200))
    p = tmp_path / "flight.bin"
    write_binary_dataflash(p, t, v, i)
    assert detect_format(p) == "dataflash"
    log = read_log(p)
    np.testing.assert_allclose(log.t_s, (t - t[0]) * 1e-6)
    np.testing.assert_allclose(log.voltage_v, v.astype(np.float32), rtol=1e-6)
    np.testing.assert_allclose(log.current_a, i.astype(np.float32), rtol=1e-6)  # discharge positive kept
    assert log.capacity_ah == pytest.approx(5.0)
    assert log.info["message"] == "BAT" and not any("no timestamp" in w for w in log.warnings)


def test_dataflash_truncated_binary_reads_what_is_there_or_fails_cleanly(tmp_path):
    t = np.arange(100) * 100_000
    p = tmp_path / "f.bin"
    write_binary_dataflash(p, t, np.full(100, 15.0), np.full(100, 5.0))
    raw = p.read_bytes()
    cut = tmp_path / "cut.bin"
    cut.write_bytes(raw[: len(raw) - 40])  # the last records cut off mid-way
    log = read_log(cut)
    assert 90 <= len(log) < 100
    junk = tmp_path / "junk.bin"
    junk.write_bytes(b"\xa3\x95" + b"\x00" * 300)
    with pytest.raises(LogError):
        read_log(junk)


# ---------------------------------------------------------------- Airdata (generated: no real file here)

AIRDATA_HEADER = (
    "time(millisecond),datetime(utc),latitude,longitude,height_above_takeoff(feet),"
    "height_above_ground_at_drone_location(feet),ground_elevation_at_drone_location(feet),"
    "altitude_above_seaLevel(feet),height_sonar(feet),speed(mph),distance(feet),mileage(feet),satellites,"
    "gpslevel,voltage(v),max_altitude(feet),max_ascent(feet),max_speed(mph),max_distance(feet), xSpeed(mph),"
    " ySpeed(mph), zSpeed(mph), compass_heading(degrees), pitch(degrees), roll(degrees),isPhoto,isVideo,"
    "rc_elevator,rc_aileron,rc_throttle,rc_rudder,rc_elevator(percent),rc_aileron(percent),"
    "rc_throttle(percent),rc_rudder(percent),gimbal_heading(degrees),gimbal_pitch(degrees),"
    "gimbal_roll(degrees),battery_percent,voltageCell1,voltageCell2,voltageCell3,voltageCell4,voltageCell5,"
    "voltageCell6,current(A),battery_temperature(f),altitude(feet),ascent(feet),flycStateRaw,flycState,message")


def write_airdata(path, n=300, cells=4):
    """An Airdata-style CSV with the documented column names (there is no real Airdata file in ../shared):
    10 Hz, a 4S DJI pack, current positive while discharging, unused cell columns zero."""
    import datetime as dt
    cols = [c.strip() for c in AIRDATA_HEADER.split(",")]
    rows = [AIRDATA_HEADER]
    t0 = dt.datetime(2024, 5, 1, 10, 0, 0)
    for k in range(n):
        cellv = 4.1 - 0.0005 * k
        vals = {c: "0" for c in cols}
        vals.update({"time(millisecond)": str(100 * k),
                     "datetime(utc)": (t0 + dt.timedelta(milliseconds=100 * k)).strftime("%Y-%m-%d %H:%M:%S"),
                     "latitude": "47.3977", "longitude": "8.5456", "voltage(v)": f"{cells * cellv:.3f}",
                     "current(A)": f"{0.3 if k < 20 else 18.5 + (k % 7) * 0.3:.2f}", "battery_percent": "95",
                     "flycState": "P-GPS", "message": ""})
        for j in range(1, 7):
            vals[f"voltageCell{j}"] = f"{cellv:.3f}" if j <= cells else "0"
        rows.append(",".join(vals[c] for c in cols))
    pathlib.Path(path).write_text("\n".join(rows) + "\n")


def test_airdata_generated_from_documented_columns(tmp_path):
    p = tmp_path / "DJIFlightRecord.csv"
    write_airdata(p)
    assert detect_format(p) == "airdata"
    log = read_log(p)
    assert len(log) == 300 and log.cells == 4 and log.cell_voltage_v.shape == (300, 4)
    np.testing.assert_allclose(log.t_s, np.arange(300) * 0.1)
    assert log.current_a[0] == pytest.approx(0.3) and log.current_a[-1] > 18  # positive while discharging
    assert log.t0_is_epoch and abs(log.t0_s - 1714557600.0) < 1.0  # datetime(utc) of the first row


# ---------------------------------------------------------------- plain CSV and cycler CSV

def test_plain_csv_roundtrip_and_sign(tmp_path):
    ref = synthetic_flight(60, 10)
    p = tmp_path / "f.csv"
    write_plain_csv(p, ref)
    assert detect_format(p) == "csv"
    log = read_log(p)
    np.testing.assert_allclose(log.t_s, ref.t_s, atol=1e-3)
    np.testing.assert_allclose(log.voltage_v, ref.voltage_v, atol=1e-4)
    np.testing.assert_allclose(log.current_a, ref.current_a, atol=1e-4)
    assert log.current_a[-1] > 0 and not log.warnings


def test_lab_csv_real_nissan_leaf_flips_discharge_negative():
    p = need(LEAF)
    assert detect_format(p) == "lab"
    log = read_log(p)
    import csv
    with open(p) as f:
        r = csv.DictReader(f)
        first_dchg = next(row for row in r if row["Mode"] == "DCHG")
    k = int(np.argmin(np.abs(log.stamps_s - float(first_dchg["Time(s)"]))))
    assert float(first_dchg["Current(A)"]) < 0 and log.current_a[k] == pytest.approx(-float(first_dchg["Current(A)"]))
    assert log.current_a[0] < 0  # the file starts with a charge: negative in discharge-positive terms


def test_csv_missing_columns(tmp_path):
    p = tmp_path / "x.csv"
    p.write_text("time_s,voltage_v\n0,16\n1,16\n")
    with pytest.raises(LogError, match="missing the column"):
        read_log(p, "csv")
    with pytest.raises(LogError, match="unknown log format"):
        read_log(p)


def test_csv_truncated_and_bad_rows_are_counted(tmp_path):
    p = tmp_path / "x.csv"
    lines = ["time_s,voltage_v,current_a"] + [f"{k * 0.1:.1f},{16 - k * 0.001:.3f},10" for k in range(50)]
    lines.insert(10, "4.0,abc,10")
    p.write_text("\n".join(lines) + "\n1.0,16")  # last line cut mid-way
    log = read_log(p)
    assert len(log) == 50
    assert any("malformed" in w and "2" in w for w in log.warnings)


def test_time_going_backwards_is_dropped_and_counted(tmp_path):
    t = np.r_[np.arange(100) * 0.1, np.arange(5) * 0.1 + 3.0, 10 + np.arange(50) * 0.1]
    log = finalize(t, np.full(t.size, 16.0), np.full(t.size, 5.0), fmt="csv", source="x")
    assert len(log) == 150 and log.dropped["time_backwards"] == 5
    assert any("5 time going backwards" in w for w in log.warnings)
    with pytest.raises(LogError, match="goes backwards"):
        finalize(np.r_[np.arange(10.0), np.arange(10.0) - 20, np.arange(10.0) - 40], np.full(30, 16.0),
                 np.full(30, 5.0), fmt="csv", source="x")


def test_times_that_repeat_by_float_precision_are_called_that_not_going_backwards(tmp_path, capsys):
    """1.7e18 + k * 0.1 (sub-ns steps on an ns epoch, or an epoch offset): a float64 there resolves 256, so
    the rows repeat; the message names precision and the time unit, not several recordings."""
    k = np.arange(3000)
    with pytest.raises(LogError, match="floating-point precision") as e:
        finalize(1.7e18 + k * 0.1, np.full(k.size, 16.0), np.full(k.size, 5.0), fmt="csv", source="x")
    assert "resolves only 256" in str(e.value) and "backwards" not in str(e.value)
    # through replay, as a user reads such a CSV: one error line
    from uav_prognosis.cli import main
    f = tmp_path / "ns.csv"
    f.write_text("time_s,voltage_v,current_a\n" + "".join(f"{1.7e18 + x * 0.1!r},16.0,5.0\n" for x in range(3000)))
    capsys.readouterr()
    assert main(["replay", str(f), "--capacity-ah", "5", "--json"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "floating-point precision" in err[0] and "time unit" in err[0], err
    # a held time column (repeats, exact steps elsewhere) and one that goes backwards keep their own words
    t = np.repeat(np.arange(10.0), 5)
    with pytest.raises(LogError, match="time repeats in 40 of 50 rows .a time column held"):
        finalize(t, np.full(t.size, 16.0), np.full(t.size, 5.0), fmt="csv", source="x")
    with pytest.raises(LogError, match="goes backwards"):
        finalize(np.r_[np.arange(10.0), np.arange(10.0) - 20, np.arange(10.0) - 40], np.full(30, 16.0),
                 np.full(30, 5.0), fmt="csv", source="x")


def test_all_nan_current_is_an_error_partial_nan_a_warning():
    t = np.arange(20.0)
    with pytest.raises(LogError, match="current has no finite values"):
        finalize(t, np.full(20, 16.0), np.full(20, np.nan), fmt="csv", source="x")
    i = np.full(20, 5.0)
    i[3:6] = np.nan
    log = finalize(t, np.full(20, 16.0), i, fmt="csv", source="x")
    assert len(log) == 17 and any("3 non-finite or unknown current" in w for w in log.warnings)


def test_negative_current_in_a_positive_format_is_flagged():
    log = finalize(np.arange(20.0), np.full(20, 16.0), np.full(20, -8.0), fmt="csv", source="x")
    assert any("check the sign" in w for w in log.warnings)


def test_detect_unknown_and_empty(tmp_path):
    (tmp_path / "e.csv").write_bytes(b"")
    with pytest.raises(LogError, match="empty"):
        read_log(tmp_path / "e.csv")
    with pytest.raises(LogError, match="no such file"):
        read_log(tmp_path / "missing.csv")
    (tmp_path / "dir").mkdir()
    with pytest.raises(LogError, match="not a rosbag2"):
        read_log(tmp_path / "dir")


def test_dataflash_text_truncated_copy(tmp_path):
    """The real text log cut mid-line (a copy in tmp_path only: the log's licence keeps it in ../shared)."""
    raw = need(DFLOG).read_bytes()
    cut = tmp_path / "cut.log"
    cut.write_bytes(raw[: int(len(raw) * 0.6)] + b"CURR, 4")
    log = read_log(cut)
    assert 10 < len(log) < 68 and np.all(np.diff(log.t_s) > 0)
    (tmp_path / "fmt_only.log").write_bytes(raw[:3000])  # formats and parameters, no battery rows
    with pytest.raises(LogError, match="no BAT or CURR"):
        read_log(tmp_path / "fmt_only.log")
