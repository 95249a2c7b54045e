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
from uav_prognosis.core.params import BatteryParams, Config, EstimatorParams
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
    assert all(sd[1:] < sd[:-1]) and sd[-1] < 0.6 * sd[0]  # the estimate sharpens flight by flight
    # each flight started from the one before: its configured capacity is the logbook's after that one
    assert lb["capacity_ah"].iloc[1:].tolist() == pytest.approx(lb["capacity_logbook_ah"].iloc[:-1].tolist())
    err_lb = abs(lb["capacity_logbook_ah"].iloc[-1] - truth)
    err_no = abs(nolb["capacity_est_ah"].iloc[-1] - truth)
    assert err_lb < err_no and err_lb < 2 * sd[-1]
    # without the logbook every flight knows as little as the first
    assert nolb["capacity_std_ah"].min() > 0.9 * sd[0]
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
    assert after.loc["e", "capacity_ah"] == pytest.approx(before.loc["b", "capacity_logbook_ah"])
    assert after.loc["b", "capacity_est_ah"] == before.loc["b", "capacity_est_ah"]
    # a flight before all of them: the whole chain is redone from it
    _aged_flight(logs / "z", 102, -1)
    s = _batch(capsys, logs, "--out", out, "--config", chain / "cfg.yaml")
    assert (s["flights"], s["skipped"]) == (6, 0)
    again = _flights(out).set_index("name")
    assert again.loc["c", "capacity_ah"] == pytest.approx(again.loc["z", "capacity_logbook_ah"])
    assert again.loc["c", "capacity_logbook_std_ah"] < before.loc["c", "capacity_logbook_std_ah"]


def test_fuse_takes_only_the_flights_own_information():
    # an uninformative flight (posterior = prior) adds nothing; the state only widens by the walk
    mu, sd = L._fuse(9.0, 0.1, 0.0, 0.005, 9.0, 0.9, 9.0, 0.9)
    assert mu == 9.0 and sd == pytest.approx(math.hypot(0.1, 0.045))
    # an informative one: its likelihood (prior divided out) fused by inverse variance
    prior_mu, prior_sd, z, z_sd = 9.0, 0.9, 8.0, 0.2
    post_var = 1 / (1 / prior_sd ** 2 + 1 / z_sd ** 2)
    post_mu = post_var * (prior_mu / prior_sd ** 2 + z / z_sd ** 2)
    mu, sd = L._fuse(9.0, 0.2, 0.0, 0.0, prior_mu, prior_sd, post_mu, math.sqrt(post_var))
    assert mu == pytest.approx(8.5) and sd == pytest.approx(0.2 / math.sqrt(2))


def test_apply_state_carries_soc_only_across_a_short_gap():
    cfg = Config(estimator=EstimatorParams().replace(kind="ekf_health"))
    st = {"version": 1, "pack_id": "p", "flights": 2, "t_end_s": T0, "t_end_is_epoch": True, "capacity_ah": 9.0,
          "capacity_std_ah": 0.18, "r_int_ohm": 0.04, "r_int_std_ohm": 0.002, "r_d_ohm": 0.025, "soc": 0.6,
          "soc_std": 0.01, "source": "x"}
    c2, soc, notes = L.apply_state(cfg, 0.55, st, T0 + 60, True, soc_rest=0.55)
    assert soc == 0.6 and c2.battery.capacity_ah == 9.0 and c2.battery.r_int_ohm == 0.04
    assert c2.estimator.health_initial_capacity_std == cfg.estimator.health_initial_capacity_std
    assert c2.estimator.initial_soc_std == pytest.approx(0.01)
    # charged in between: the resting voltage wins
    _, soc, notes = L.apply_state(cfg, 0.98, st, T0 + 60, True, soc_rest=0.98)
    assert soc == 0.98 and any("charged" in n for n in notes)
    # days later: SoC from the voltage
    c3, soc, _ = L.apply_state(cfg, 0.9, st, T0 + 86400 * 10, True, soc_rest=0.9)
    assert soc == 0.9 and c3.battery.capacity_ah == 9.0
    with pytest.raises(ValueError, match="capacity_ah"):
        L.check_state(dict(st, capacity_ah=-1))


@pytest.mark.skipif(not SHARED.exists(), reason="../shared/data/flights/dji_phantom3 absent")
def test_phantom3_chains_logbook(tmp_path, capsys):
    """The real Phantom 3 chains 3 -> 1 -> 0 and 7 -> 4 -> 2 (one pack each), against the learned 4.434 Ah.

    Flight 1 starts 11 s after flight 3 ended: alone, its unrelaxed first voltage reads SoC 0.95
    (gauge 0.83) and its capacity comes out 15 % high; carried over, the SoC and the capacity
    are right.  The 7 -> 4 -> 2 chain is not within 5 % (see README): only flight 7 moves the
    health filter's capacity.
    """
    (tmp_path / "packs.yaml").write_text("'phantom3_[310].csv': P3-A\n'phantom3_[742].csv': P3-B\n")
    (tmp_path / "cfg.yaml").write_text("estimator:\n  kind: ekf_health\n")
    _batch(capsys, SHARED, "--out", tmp_path / "o", "--config", tmp_path / "cfg.yaml", "--packs", tmp_path / "packs.yaml")
    f = _flights(tmp_path / "o")
    got = {}
    for pack, order in (("P3-A", ["phantom3_3.csv", "phantom3_1.csv", "phantom3_0.csv"]),
                        ("P3-B", ["phantom3_7.csv", "phantom3_4.csv", "phantom3_2.csv"])):
        g = f[f["pack_id"] == pack]
        assert g["name"].tolist() == order
        assert g["cycle_count"].notna().all() and g["start_utc"].notna().all()
        st = L.read_state(tmp_path / "o" / "logbook" / f"{pack}.json")
        assert st["flights"] == 3 and st["capacity_ah"] == pytest.approx(g["capacity_logbook_ah"].iloc[-1])
        got[pack] = st["capacity_ah"] / 4.434 - 1
        print(f"{pack}: logbook capacity {st['capacity_ah']:.3f} +- {st['capacity_std_ah']:.3f} Ah "
              f"(learned 4.434 Ah: {100 * got[pack]:+.1f} %)")
    assert abs(got["P3-A"]) < 0.05
    one = f[f["name"] == "phantom3_1.csv"].iloc[0]
    assert one["soc_start"] < 0.9 and one["gauge_rmse"] < 0.08  # alone: 0.95 and 0.136
