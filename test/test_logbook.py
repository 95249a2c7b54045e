"""Battery logbook: a pack's health state carried from flight to flight in time order (batch, logbook.py)."""
from __future__ import annotations

import json
import math
import pathlib
import shutil

import pandas as pd
import pytest

from uav_prognosis import batch as B
from uav_prognosis import logbook as L
from uav_prognosis.cli import main
from uav_prognosis.core.params import BatteryParams
from uav_prognosis.logs.rosbag import write_battery_bag
from uav_prognosis.logs.synthetic import synthetic_flight

SHARED = pathlib.Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "flights" / "dji_phantom3"
TRUE_SOH = 0.85
T0 = 1.7e9


def _aged_flight(path, k, hours):
    log = synthetic_flight(600, 10, battery=BatteryParams().replace(soh=TRUE_SOH), seed=k, t0_s=T0 + 3600 * hours)
    log.info["pack_id"] = "aged"
    log.capacity_ah = 11.0  # the design capacity: the pack has lost 15 % of it
    write_battery_bag(path, log)


@pytest.fixture(scope="module")
def chain(tmp_path_factory):
    d = tmp_path_factory.mktemp("chain")
    # named against their time order: the logbook must follow the stamps, not the names
    for name, hours in (("c", 0), ("a", 1), ("d", 2), ("b", 3)):
        _aged_flight(d / "logs" / name, ord(name), hours)
    (d / "cfg.yaml").write_text("estimator:\n  kind: ekf_health\n")
    return d


def _batch(capsys, *args):
    assert main(["batch", *map(str, args), "--workers", "2", "--json", "--no-progress"]) == 0
    return json.loads(capsys.readouterr().out)


def _flights(out):
    f = pd.read_parquet(out / "flights.parquet")
    return f.assign(name=f["path"].map(lambda p: pathlib.Path(p).name))


def test_capacity_sharpens_over_the_packs_flights(chain, capsys):
    truth = 11.0 * TRUE_SOH
    _batch(capsys, chain / "logs", "--out", chain / "lb", "--config", chain / "cfg.yaml")
    _batch(capsys, chain / "logs", "--out", chain / "nolb", "--config", chain / "cfg.yaml", "--no-logbook")
    lb, nolb = _flights(chain / "lb"), _flights(chain / "nolb")
    assert lb["name"].tolist() == ["c", "a", "d", "b"]  # time order
    sd = lb["capacity_logbook_std_ah"].to_numpy()
    # the estimate sharpens flight by flight, down to what the OCV error allows over one flight's
    # signature (the same OCV curve every flight: that error does not average out)
    assert all(sd[1:] < sd[:-1]) and sd[-1] < 0.9 * sd[0]
    # each flight started from the one before
    assert lb["capacity_prior_ah"].iloc[1:].tolist() == pytest.approx(lb["capacity_logbook_ah"].iloc[:-1].tolist())
    err_lb = abs(lb["capacity_logbook_ah"].iloc[-1] - truth)
    err_no = abs(nolb["capacity_est_ah"].iloc[-1] - truth)
    assert err_lb < err_no and err_lb < 2 * sd[-1]
    # without the logbook every flight knows as little as the first
    assert nolb["capacity_std_ah"].min() > 0.9 * sd[0] and nolb["capacity_logbook_ah"].isna().all()
    st = L.read_state(chain / "lb" / "logbook" / "aged.json")
    assert st["flights"] == 4 and st["capacity_ah"] == pytest.approx(lb["capacity_logbook_ah"].iloc[-1])
    p = pd.read_parquet(chain / "lb" / "packs.parquet").set_index("pack_id")
    assert p.loc["aged", "capacity_est_ah"] == pytest.approx(st["capacity_ah"])
    assert p.loc["aged", "capacity_std_ah"] == pytest.approx(st["capacity_std_ah"])


def test_rerun_continues_the_chain_and_an_earlier_flight_redoes_the_later_ones(chain, tmp_path, capsys):
    logs = tmp_path / "logs"
    shutil.copytree(chain / "logs", logs)
    out = tmp_path / "out"
    _batch(capsys, logs, "--out", out, "--config", chain / "cfg.yaml")
    before = _flights(out).set_index("name")
    # a later flight: only it runs, from the last state
    _aged_flight(logs / "e", 101, 4)
    s = _batch(capsys, logs, "--out", out, "--config", chain / "cfg.yaml")
    assert (s["flights"], s["skipped"]) == (1, 4)
    after = _flights(out).set_index("name")
    assert after.loc["e", "capacity_prior_ah"] == pytest.approx(before.loc["b", "capacity_logbook_ah"])
    assert after.loc["b", "capacity_est_ah"] == before.loc["b", "capacity_est_ah"]
    # a flight before all of them: the whole chain is redone from it
    _aged_flight(logs / "z", 102, -1)
    s = _batch(capsys, logs, "--out", out, "--config", chain / "cfg.yaml")
    assert (s["flights"], s["skipped"]) == (6, 0)
    again = _flights(out).set_index("name")
    assert again.loc["c", "capacity_prior_ah"] == pytest.approx(again.loc["z", "capacity_logbook_ah"])
    assert again.loc["c", "capacity_logbook_std_ah"] < before.loc["c", "capacity_logbook_std_ah"]


def test_a_chained_flight_is_replay_with_health_in(chain, tmp_path, capsys):
    """Flight k of a pack in batch = ``replay --health-in <state after flight k-1, widened> --health-out``."""
    out = chain / "lb"
    if not (out / "flights.parquet").exists():
        _batch(capsys, chain / "logs", "--out", out, "--config", chain / "cfg.yaml")
    f = _flights(out)
    first, second = f.iloc[0], f.iloc[1]
    prev = json.loads((B.flight_dir(out, first["sha256"]) / "record.json").read_text())["units"][0]["health_out"]
    prev = L.between_flights(prev, T0 + 3600 * 1, True)  # the flights start an hour apart
    (tmp_path / "in.json").write_text(json.dumps(prev))
    assert main(["replay", second["path"], "--config", str(chain / "cfg.yaml"), "--health-in", str(tmp_path / "in.json"),
                 "--health-out", str(tmp_path / "out.json"), "--json"]) == 0
    ref = json.loads(capsys.readouterr().out)
    got = json.loads((B.flight_dir(out, second["sha256"]) / "summary.json").read_text())
    assert got["predictions"] == ref["predictions"] and got["final_soc"] == ref["final_soc"]
    assert L.read_state(tmp_path / "out.json")["capacity_ah"] == pytest.approx(second["capacity_logbook_ah"])


def test_between_flights_widens_by_the_walk():
    st = {"version": 1, "capacity_ah": 9.0, "capacity_std_ah": 0.1, "r_int_ohm": 0.04, "r_int_std_ohm": 0.001,
          "t_end_s": T0, "t_end_is_epoch": True, "r_scale": 1.25, "r_scale_std": 0.03}
    a = L.between_flights(st, T0 + 60, True)
    b = L.between_flights(st, T0 + 100 * 86400, True)
    assert a["capacity_std_ah"] == pytest.approx(math.hypot(0.1, 9.0 * 0.005 * (1 + 0.4 * math.sqrt(60 / 86400))))
    assert b["capacity_std_ah"] > 2 * a["capacity_std_ah"] and a["r_int_std_ohm"] == pytest.approx(math.hypot(0.001, 0.002))
    assert a["capacity_ah"] == 9.0 and st["capacity_std_ah"] == 0.1  # values kept, the input untouched
    assert L.between_flights(None, 0.0, False) is None


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data/flights/dji_phantom3 absent")
def test_phantom3_chains_logbook(tmp_path, capsys):
    """The real Phantom 3 chains 3 -> 1 -> 0 and 7 -> 4 -> 2 (one pack each), against the learned 4.434 Ah.

    The logbook follows the flights in time order.  With the LiHV OCV error (0.04 V/cell) the
    in-flight capacity gate does not open on these partial discharges.  Across flights, 7 -> 4 -> 2
    start after minutes of rest: the rested OCV at 7's and 2's starts and the charge counted between
    give a cross-flight capacity of 3.85 +- 0.63 Ah whatever is configured (-13 % of the gauge's
    4.434: the log's current integrates 7 % less than the BMS's own count), which moves the logbook
    within its sigma; 3 -> 1 -> 0 follow each other by seconds (no rested reading).  So from the log's
    own capacity the logbook stays within 5 %, from a wrong one it does not get there (README).  What
    the chain does change: flight 0 starts 10 s after flight 1 on an unrelaxed voltage; alone its SoC
    starts at 0.34 (gauge 0.44) and its SoC RMSE against the gauge is 0.096; carried over, the SoC is right.
    """
    (tmp_path / "packs.yaml").write_text("'phantom3_[310].csv': P3-A\n'phantom3_[742].csv': P3-B\n")
    _batch(capsys, SHARED, "--out", tmp_path / "o", "--packs", tmp_path / "packs.yaml")
    xf = L.read_state(tmp_path / "o" / "logbook" / "P3-B.json")["cross_flight_capacity"]
    assert abs(xf["capacity_ah"] - 3.85) < 0.1 and abs(xf["capacity_ah"] - 4.434) < 1.5 * xf["capacity_std_ah"]
    # configured 5.2 Ah: the same cross-flight measurement, and the logbook moves towards it
    _batch(capsys, SHARED, "--out", tmp_path / "o52", "--packs", tmp_path / "packs.yaml", "--capacity-ah", "5.2")
    st52 = L.read_state(tmp_path / "o52" / "logbook" / "P3-B.json")
    assert st52["cross_flight_capacity"]["capacity_ah"] == pytest.approx(xf["capacity_ah"], rel=0.02)
    assert 4.434 < st52["capacity_ah"] < 5.2 - 0.2 and st52["capacity_std_ah"] < 0.52
    msg = (f"P3-B from 5.2 Ah: {st52['capacity_ah']:.3f} +- {st52['capacity_std_ah']:.3f} Ah; cross-flight "
          f"{xf['capacity_ah']:.3f} +- {xf['capacity_std_ah']:.3f} Ah")
    f = _flights(tmp_path / "o")
    for pack, order in (("P3-A", ["phantom3_3.csv", "phantom3_1.csv", "phantom3_0.csv"]),
                        ("P3-B", ["phantom3_7.csv", "phantom3_4.csv", "phantom3_2.csv"])):
        g = f[f["pack_id"] == pack]
        assert g["name"].tolist() == order and (g["estimator"] == "ekf_health").all()
        assert g["cycle_count"].notna().all() and g["start_utc"].notna().all()
        st = L.read_state(tmp_path / "o" / "logbook" / f"{pack}.json")
        assert st["flights"] == 3 and st["capacity_ah"] == pytest.approx(g["capacity_logbook_ah"].iloc[-1])
        assert g["capacity_prior_ah"].iloc[1:].tolist() == pytest.approx(g["capacity_logbook_ah"].iloc[:-1].tolist())
        assert abs(st["capacity_ah"] / 4.434 - 1) < 0.05
        print(f"{pack}: logbook capacity {st['capacity_ah']:.3f} +- {st['capacity_std_ah']:.3f} Ah "
              f"(learned 4.434 Ah: {100 * (st['capacity_ah'] / 4.434 - 1):+.1f} %), "
              f"capacity learned: {st.get('capacity_learned')}")
    zero = f[f["name"] == "phantom3_0.csv"].iloc[0]
    assert abs(zero["soc_start"] - 0.44) < 0.03 and zero["gauge_rmse"] < 0.05
    print(msg)
    # the flights without a pack ran with replay's defaults
    assert (f[f["pack_id"].isna()]["estimator"] != "ekf_health").all()
