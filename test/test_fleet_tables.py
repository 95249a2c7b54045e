"""batch's tables: flights.parquet (one row per flight and pack) and packs.parquet (trends, attention)."""
from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pandas as pd
import pytest

from uav_prognosis import fleet as F
from uav_prognosis.cli import main
from uav_prognosis.core.params import BatteryParams
from uav_prognosis.logs.rosbag import write_battery_bag
from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv

SHARED = pathlib.Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
DAY = 86400.0


def _bag(path, pack, k, r_scale=1.0, dur=600):
    bp = BatteryParams().replace(r_int_ohm=BatteryParams().r_int_ohm * r_scale)
    log = synthetic_flight(dur, 10, battery=bp, seed=k, t0_s=1.7e9 + DAY * k)
    log.info["pack_id"] = pack
    write_battery_bag(path, log)


@pytest.fixture(scope="module")
def fleet_out(tmp_path_factory):
    """Two packs named in their bags (one whose resistance grows flight by flight), CSVs named by a mapping."""
    d = tmp_path_factory.mktemp("packs")
    for k in range(3):
        _bag(d / f"steady{k}", "P-steady", k)
        _bag(d / f"worn{k}", "P-worn", k, r_scale=(1.0, 1.5, 2.0)[k])
    for k in range(2):
        write_plain_csv(d / f"mapped{k}.csv", synthetic_flight(300, 10, seed=10 + k, t0_s=1000.0 * k))
    write_plain_csv(d / "anon.csv", synthetic_flight(300, 10, seed=20))
    (d / "packs.yaml").write_text("'mapped*.csv': {pack: P-mapped, aircraft: hexa-1}\n")
    (d / "cfg.yaml").write_text("estimator:\n  kind: ekf_health\nbattery:\n  cells: 4\n  capacity_ah: 11.0\n")
    out = d / "out"
    rc = main(["batch", str(d), "--out", str(out), "--workers", "2", "--config", str(d / "cfg.yaml"),
               "--packs", str(d / "packs.yaml"), "--json", "--no-progress"])
    assert rc == 0
    return d, out


def test_flights_table_one_row_per_flight(fleet_out):
    d, out = fleet_out
    f = pd.read_parquet(out / "flights.parquet")
    assert len(f) == 9 and set(F.FLIGHT_COLUMNS) <= set(f.columns)
    by = f.set_index(f["path"].map(lambda p: pathlib.Path(p).name))
    assert by.loc["steady1", "pack_id"] == "P-steady" and by.loc["steady1", "identity_source"] == "log"
    assert by.loc["mapped0.csv", "pack_id"] == "P-mapped" and by.loc["mapped0.csv", "aircraft_id"] == "hexa-1"
    assert by.loc["mapped0.csv", "identity_source"] == "mapping" and pd.isna(by.loc["anon.csv", "pack_id"])
    # bag stamps are UNIX time: a UTC start; the plain CSVs' clock is not
    assert by.loc["worn2", "start_utc"] == pd.Timestamp(1.7e9 + 2 * DAY, unit="s", tz="UTC")
    assert pd.isna(by.loc["mapped1.csv", "start_utc"]) and by.loc["mapped1.csv", "start_s"] == 1000.0
    row = by.loc["steady0"]
    assert row["estimator"] == "ekf_health" and row["samples"] == 6001 and row["cells"] == 4
    # capacity used is the integral of the current; the estimate has a sigma
    assert 2.5 < row["used_ah"] < 4.5 and row["capacity_std_ah"] > 0 and row["r_int_std_ohm"] > 0
    assert row["soc_start"] > row["soc_end"] and row["truth_source"] == "estimate"
    assert row["fe_n_scored"] > 0 and math.isfinite(row["fe_mean_abs_err_rel"])
    assert by.loc["worn2", "r_int_est_ohm"] > 1.6 * by.loc["worn0", "r_int_est_ohm"]
    # the same numbers as the flight's summary.json
    rec = json.loads(next((out / "flights").glob(f"{row['sha256'][:16]}/record.json")).read_text())
    assert rec["units"][0]["row"]["capacity_est_ah"] == pytest.approx(row["capacity_est_ah"])


def test_packs_table_trends_and_attention(fleet_out):
    _, out = fleet_out
    p = pd.read_parquet(out / "packs.parquet").set_index("pack_id")
    assert sorted(p.index) == ["P-mapped", "P-steady", "P-worn"]  # the anonymous flight has no pack
    assert p.loc["P-steady", "flights"] == 3 and p.loc["P-mapped", "aircraft_ids"] == "hexa-1"
    worn, steady = p.loc["P-worn"], p.loc["P-steady"]
    # R_int doubles over 3 flights: a clear positive trend, beyond its sigma; the steady pack has none
    assert worn["r_int_trend_ohm_per_cycle"] > 5 * worn["r_int_trend_std_ohm_per_cycle"] > 0
    assert abs(steady["r_int_trend_ohm_per_cycle"]) < 3 * steady["r_int_trend_std_ohm_per_cycle"]
    assert bool(worn["attention"]) and "R_int" in worn["attention_reason"]
    # the steady pack's health raises nothing (its WLS predictions on the default ekf's SoC, which
    # ekf_health now is until its capacity gate opens, are off by 13-17 % on these 10-minute flights:
    # that reason may show)
    assert "capacity" not in steady["attention_reason"] and "R_int" not in steady["attention_reason"]
    assert steady["cycles"] == pytest.approx(3 * 3.3 / 11.0, rel=0.15)


def test_wls_slope_and_its_sigma():
    rng = np.random.default_rng(0)
    x = np.arange(50.0)
    y = 10 - 0.02 * x + 0.1 * rng.standard_normal(50)
    s, ss = F.wls_slope(x, y, np.full(50, 0.1))
    assert abs(s + 0.02) < 3 * ss and ss == pytest.approx(0.1 / np.sqrt(np.sum((x - x.mean()) ** 2)))
    assert all(math.isnan(v) for v in F.wls_slope([1.0], [2.0], [0.1]))


def test_mapping_file_errors(tmp_path):
    (tmp_path / "m.yaml").write_text("'*.csv': {pak: X}\n")
    with pytest.raises(ValueError, match="unknown key"):
        F.load_mapping(tmp_path / "m.yaml")


@pytest.mark.skipif(not (SHARED / "px4" / "sample_log_small.ulg").exists(), reason="../shared/data absent")
def test_two_battery_instances_are_two_rows(tmp_path, capsys):
    out = tmp_path / "o"
    assert main(["batch", str(SHARED / "px4" / "sample_log_small.ulg"), "--out", str(out), "--workers", "1",
                 "--capacity-ah", "5", "--json"]) == 0
    f = pd.read_parquet(out / "flights.parquet")
    assert sorted(f["instance"].tolist()) == [0, 1] and sorted(f["cells"].tolist()) == [6, 12]
    assert f["aircraft_id"].str.startswith("px4:").all()  # sys_uuid


def test_autopilot_remaining_time_scored_against_the_log():
    """PX4's time to empty, through the gauge, against when the log reached its lowest SoC."""
    from uav_prognosis.logs.base import finalize
    t = np.arange(0.0, 601.0)
    g = 1.0 - 0.5 * t / 600.0  # the gauge falls linearly to 0.5 at 600 s: empty at 1200 s
    rem = 1200.0 - t + 60.0  # the autopilot says one minute too much
    log = finalize(t, np.full_like(t, 16.0), np.full_like(t, 10.0), fmt="ulog", source="x", gauge=g,
                   remaining_time_s=rem)
    n, err = F.autopilot_error(log, 600.0, 0.5)
    # implied time to 0.5: t + rem * (g - 0.5) / g; its error is 60 s * (g - 0.5) / g, averaged
    want = np.mean(60.0 * (g[:-1] - 0.5) / g[:-1])
    assert n == 600 and err == pytest.approx(want)
    assert F.autopilot_error(log, math.nan, 0.5) == (0, pytest.approx(math.nan, nan_ok=True))


def test_progress_bar_on_stderr(fleet_out, capsys):
    from uav_prognosis import batch as B
    d, _ = fleet_out
    B.run_batch([d / "anon.csv"], d / "bar", {"capacity_ah": 11.0, "cells": 4, "reports": False}, workers=1,
                progress=True)
    err = capsys.readouterr().err
    assert "batch [" in err and "1/1" in err
