"""Real flights (../shared/data/flights/): the DJI readers, the column mapping, the log's gauge."""
import json
import pathlib

import numpy as np
import pytest

from uav_prognosis.logs import LogError, detect_format, read_log
from uav_prognosis.logs.csvlog import parse_columns

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"
FLIGHTS = SHARED / "flights"
P3 = FLIGHTS / "dji_phantom3"
P4P = FLIGHTS / "dji_phantom4pro" / "flight.csv"
MINI2 = FLIGHTS / "dji_mini2"


def need(p):
    if not p.exists():
        pytest.skip(f"shared data {p} not present (../shared is absent)")
    return p


def _raw(path):
    import csv
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


# ---------------------------------------------------------------- Phantom 3 battery records

def test_phantom3_records_detected_and_read_as_the_file_says():
    p = need(P3 / "phantom3_5.csv")
    assert detect_format(p) == "dji"
    log = read_log(p)
    rows = _raw(p)
    assert log.format == "dji" and len(log) == len(rows)
    # current is negative discharging in the file: discharge positive here
    np.testing.assert_allclose(log.current_a, [-float(r["current_a"]) for r in rows])
    np.testing.assert_allclose(log.voltage_v, [float(r["voltage_v"]) for r in rows])
    np.testing.assert_allclose(log.t_s, [float(r["t_s"]) for r in rows])
    assert log.cells == 4  # cell5 empty, cell6 0.002 V: not cells
    assert log.cell_voltage_v.shape == (len(rows), 4)
    assert log.capacity_ah == pytest.approx(4.412)  # full_mah: the battery's learned capacity
    np.testing.assert_allclose(log.gauge_soc, [float(r["percent"]) / 100 for r in rows])
    assert log.gauge_source == "percent"
    np.testing.assert_allclose(log.temperature_c, [float(r["temp_c"]) for r in rows])
    assert log.current_a.mean() > 5 and not any("negative" in w for w in log.warnings)


def test_every_flight_reads_with_gauge_and_temperature():
    need(FLIGHTS)
    for p in sorted(P3.glob("*.csv")) + [P4P]:
        log = read_log(p)
        assert log.gauge_soc is not None and log.temperature_c is not None, p
        assert log.cells == 4 and 4.0 < log.capacity_ah < 6.0, p
        assert np.nanmax(log.gauge_soc) <= 1.0 and np.nanmin(log.gauge_soc) > 0.2, p
        assert 15 < np.nanmean(log.temperature_c) < 60, p
        assert np.median(log.current_a) > 5.0, p  # discharge positive after reading


def test_txtlog_export_detected_and_read():
    p = need(P4P)
    assert detect_format(p) == "txtlog"
    log = read_log(p)
    assert log.format == "txtlog" and log.gauge_source == "CENTER_BATTERY.relativeCapacity"
    assert log.capacity_ah == pytest.approx(5.66)
    assert log.dropped["bad_voltage"] == 1  # the first row has no battery fields
    assert log.duration_s == pytest.approx(245.8, abs=0.01)  # OSD.flyTime from 0.1 s to 245.9 s
    assert log.gauge_soc[0] == pytest.approx(0.98) and log.gauge_soc[-1] == pytest.approx(0.83)
    assert 14.0 < log.voltage_v.min() and log.voltage_v.max() < 17.1
    assert log.current_a.max() == pytest.approx(18.92)


# ---------------------------------------------------------------- column mapping

def test_parse_columns_syntax():
    m = parse_columns("time=t_s,voltage=voltage_v, current=-current_a ,gauge=soc*100,temperature_f=T(F)")
    assert m == {"time": ("t_s", 1.0), "voltage": ("voltage_v", 1.0), "current": ("current_a", -1.0),
                 "gauge": ("soc", 100.0), "temperature_f": ("T(F)", 1.0)}
    assert parse_columns("time=time_ms*0.001")["time"] == ("time_ms", 0.001)
    for bad, what in (("time", "KEY="), ("speed=x", "unknown key"), ("time=a,time=b", "twice"), ("time=-", "no column")):
        with pytest.raises(LogError, match=what):
            parse_columns(bad)


def test_columns_read_any_csv(tmp_path):
    p = tmp_path / "odd.csv"
    p.write_text("stamp_ms,pack_V,amps_in,soc,degF\n0,16.0,-10.0,0.9,77\n100,15.9,-11.0,0.89,77\n"
                 "200,15.8,-12.0,0.88,78.8\n")
    with pytest.raises(LogError, match="--columns"):
        read_log(p)  # unknown columns: the message says how to map them
    log = read_log(p, columns="time=stamp_ms*0.001,voltage=pack_V,current=-amps_in,gauge=soc*100,"
                              "temperature_f=degF")
    np.testing.assert_allclose(log.t_s, [0.0, 0.1, 0.2])
    np.testing.assert_allclose(log.current_a, [10.0, 11.0, 12.0])
    np.testing.assert_allclose(log.gauge_soc, [0.9, 0.89, 0.88])
    np.testing.assert_allclose(log.temperature_c, [25.0, 25.0, 26.0])
    assert log.info["columns"]["current"] == "-amps_in"
    with pytest.raises(LogError, match="no such column"):
        read_log(p, columns="time=nope,voltage=pack_V,current=amps_in")
    with pytest.raises(LogError, match="applies to CSV"):
        read_log(need(SHARED / "px4" / "sample_log_small.ulg"), columns="time=t")


def test_columns_override_a_detected_dialect():
    p = need(P3 / "phantom3_5.csv")
    # the app's own percent instead of the battery's: a single override, the rest as detected
    log = read_log(p, columns="gauge=app_percent")
    assert log.format == "dji" and log.gauge_source == "app_percent"
    assert np.isnan(log.gauge_soc[0]) and log.gauge_soc[1] == pytest.approx(0.51)
    # a sign given by --columns is the file's truth: no second flip
    flipped = read_log(p, columns="current=current_a")
    np.testing.assert_allclose(flipped.current_a, -read_log(p).current_a)
    assert any("negative" in w for w in flipped.warnings)


# ---------------------------------------------------------------- replay report with the gauge

def test_replay_report_draws_the_gauge(tmp_path):
    import subprocess
    import sys
    p = need(P3 / "phantom3_2.csv")
    out = tmp_path / "r"
    r = subprocess.run([sys.executable, "-m", "uav_prognosis.cli", "replay", str(p), "--threshold-soc", "0.3",
                        "--out", str(out), "--json", "--no-figures"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    g = s["gauge"]
    assert g["source"] == "percent" and g["first"] == pytest.approx(0.66) and g["last"] == pytest.approx(0.26)
    assert list(g["steps_pct"]) == ["65", "60", "55", "50", "45", "40", "35", "30"]
    errs = [v for v in g["soc_error_at_steps"].values()]
    assert g["worst_abs_error"] == pytest.approx(max(abs(e) for e in errs), abs=2e-4)
    assert s["temperature_c"]["max"] == pytest.approx(46.95)
    import csv
    rows = list(csv.DictReader(open(out / "timeseries.csv")))
    assert float(rows[0]["soc_gauge"]) == pytest.approx(0.66) and "temperature_c" in rows[0]
