"""The three nodes as one graph: in-process, namespaced vehicles, one process per node, the CLI."""
from __future__ import annotations

import csv
import json
import os
import subprocess
import sys

import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.parameter import Parameter  # noqa: E402

from uav_prognosis.core.mission import Truth  # noqa: E402
from uav_prognosis.core.params import Config, config_from_dict, load_config  # noqa: E402
from uav_prognosis.nodes import graph  # noqa: E402
from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode  # noqa: E402
from uav_prognosis.nodes.fleet_graph import offline_fe  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisNode  # noqa: E402
from uav_prognosis.nodes.sim_propulsion import SimPropulsionNode  # noqa: E402

CLI = [sys.executable, "-m", "uav_prognosis.cli"]

# a short version of the paper's mission: a 1.5 Ah pack (FE ~3 min), BatteryState at 10 Hz,
# predictions every 10 s -- same physics and code paths, seconds instead of minutes
SHORT = {"battery": {"capacity_ah": 1.5}, "mission": {"sample_rate_hz": 10.0, "segment_s": 10.0},
         "prognosis": {"initial_delay_s": 5.0, "update_period_s": 10.0}}


def short_cfg(**battery) -> Config:
    d = json.loads(json.dumps(SHORT))
    d["battery"].update(battery)
    return config_from_dict(d)


@pytest.fixture(scope="module")
def short_yaml(tmp_path_factory):
    import yaml
    f = tmp_path_factory.mktemp("cfg") / "short.yaml"
    f.write_text(yaml.safe_dump(SHORT))
    return f


def test_full_graph_in_process_fe_within_tolerance(node_test_domain):
    cfg = short_cfg()
    ov = graph.node_overrides(cfg, Truth(), seed=2, noise=None, real_time_factor=0.0)
    run = graph.run_stack(ov, domain_id=node_test_domain, timeout_s=120)
    assert run.complete
    r = run.record
    s = graph.summarize(run, cfg, Truth(), 2, None)
    assert s["messages"]["lost"] == 0 and s["messages"]["prognosis_estimates_received"] == s["samples"]
    # the estimator's own diagnostics were read: its skips are counted apart from transport losses
    assert s["messages"]["skipped_by_estimator"] == 0 and s["messages"]["lost_before_estimator"] == 0
    true_fe = r.true_fe_s
    assert true_fe and 150 < true_fe < 220
    primary = [p for p in r.predictions if p["primary"] and p["accepted"]]
    assert r.fe_topic and len(r.fe_topic) == len(primary)
    for p, fe in zip(primary, r.fe_topic):
        assert fe == pytest.approx(p["fe_s"]) and fe >= p["t_s"]
        # remaining_mission_time carries each accepted RMT, and counts it down in between
        assert any(rmt == pytest.approx(fe - p["t_s"]) for rmt in r.rmt_topic)
    assert len(r.rmt_topic) > 2 * len(primary) and min(r.rmt_topic) >= 0.0
    late = [p for p in primary if 0.6 * true_fe <= p["t_s"] < true_fe]
    assert late and all(abs(p["fe_s"] - true_fe) / true_fe < 0.03 for p in late)
    assert [e["name"] for e in r.events][:2] == ["decision_threshold_crossed", "svt_reached"]
    assert s["soc_rmse"]["ekf"] < 0.01


def test_same_answers_at_any_speed(node_test_domain):
    """Time comes from the stamps: as fast as possible, and at 100x with the estimator and the
    prognosis under use_sim_time following the simulator's /clock, give the same answers."""
    cfg = short_cfg()
    runs = []
    sim_time = {"battery_estimator": {"use_sim_time": True}, "prognosis": {"use_sim_time": True}}
    for rtf, extra in ((0.0, None), (100.0, sim_time)):
        ov = graph.node_overrides(cfg, Truth(), seed=3, noise=None, real_time_factor=rtf, extra=extra)
        runs.append(graph.run_stack(ov, domain_id=node_test_domain, timeout_s=120))
    fast, paced = runs
    assert fast.complete and paced.complete
    key = [(p["t_s"], p["order"], p["fe_s"]) for p in fast.record.predictions]
    assert key and key == [(p["t_s"], p["order"], p["fe_s"]) for p in paced.record.predictions]
    assert fast.record.soc_est == paced.record.soc_est
    duration = paced.record.status["duration_s"]
    assert paced.wall_time_s >= 0.9 * duration / 100.0  # paced by the wall clock: not faster than 100x


def test_two_namespaced_vehicles_do_not_mix(ros):
    """Two vehicles with different packs on one graph: each prognosis follows its own pack."""
    collectors, sims = {}, {}
    for ns, cap, seed in (("uav1", 1.5, 1), ("uav2", 2.0, 2)):
        ov = graph.node_overrides(short_cfg(capacity_ah=cap), Truth(), seed=seed, noise=None,
                                  real_time_factor=0.0, publish_clock=False)
        for cls, name in ((PrognosisNode, "prognosis"), (BatteryEstimatorNode, "battery_estimator"),
                          (SimPropulsionNode, "sim_propulsion")):
            n = ros.add(cls(context=ros.context, namespace=ns, start_parameter_services=False,
                            parameter_overrides=[Parameter(k, value=v) for k, v in ov[name].items()]))
            if name == "sim_propulsion":
                sims[ns] = n
        collectors[ns] = ros.add(graph.StackCollector(context=ros.context, namespace=ns))
    assert ros.spin_until(lambda: all(c.done() for c in collectors.values()), 120)
    fe_last = {}
    for ns, c in collectors.items():
        r = c.rec
        assert len(r.t_stamp_ns) == sims[ns].n  # only its own vehicle's estimates, none lost
        assert r.true_fe_s == pytest.approx(sims[ns].mission.true_fe_s)
        last = [p for p in r.predictions if p["primary"] and p["accepted"] and p["t_s"] < r.true_fe_s][-1]
        assert abs(last["fe_s"] - r.true_fe_s) / r.true_fe_s < 0.03
        fe_last[ns] = last["fe_s"]
    assert fe_last["uav2"] > fe_last["uav1"] * 1.2  # the bigger pack flies longer


def _stack(*args, domain: int, timeout=180):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(domain))
    return subprocess.run([*CLI, "stack", *args], capture_output=True, text=True, env=env, timeout=timeout)


def test_stack_json_agrees_with_simulate_and_writes_the_report(short_yaml, tmp_path, node_test_domain):
    out = tmp_path / "out"
    r = _stack("--config", str(short_yaml), "--seed", "5", "--json", "--out", str(out), domain=node_test_domain)
    assert r.returncode == 0, r.stderr
    st = json.loads(r.stdout)
    sim = subprocess.run([*CLI, "simulate", "--config", str(short_yaml), "--seed", "5", "--json"],
                         capture_output=True, text=True)
    assert sim.returncode == 0, sim.stderr
    ref = json.loads(sim.stdout)
    assert st["true_fe_s"] == pytest.approx(ref["true_fe_s"])
    want = {(p["t_s"], p["order"]): p for p in ref["predictions"] if p["estimator"] == "ekf" and p["method"] == "wls"}
    # the node's model predictor (the default, from battery_estimate) is compared by bench_nodes, not here
    got = {(p["t_s"], p["order"]): p for p in st["predictions"] if p["method"] == "wls"}
    assert set(got) == set(want)
    n = 0
    for k, p in want.items():
        q = got[k]
        assert q["accepted"] == p["accepted"] and q["method"] == p["method"] == "wls"
        if p["fe_s"] is not None:  # simulate's float64 samples: the graph carries float32 V and I
            assert abs(q["fe_s"] - p["fe_s"]) / p["fe_s"] < 1e-4, k
            assert q["rmt_s"] == pytest.approx(q["fe_s"] - q["t_s"])
            n += 1
    assert n >= 20
    # the offline run on exactly what the estimator received (float32 V and I, times from the ns stamps): to the bit
    exact = offline_fe(load_config(str(short_yaml)), 5)
    assert len(exact) == len(want) and {k: got[k]["fe_s"] for k in exact} == exact
    assert [e["name"] for e in st["events"]] == [e["name"] for e in ref["events"]]
    assert st["messages"]["lost"] == 0
    # the report, from what the graph published
    s = json.loads((out / "summary.json").read_text())
    assert s["predictions"] == st["predictions"]
    with open(out / "timeseries.csv") as f:
        header = next(csv.reader(f))
        rows = sum(1 for _ in f)
    for c in ("t_s", "current_a", "voltage_v", "voltage_est_v", "soc_true", "soc_ekf"):
        assert c in header
    assert rows == st["samples"]
    for fig in ("fig08", "fig11", "fig13", "fig14", "fig15", "fig16", "fig17", "fig18"):
        assert list(out.glob(fig + "*.png")), fig


def test_stack_one_process_per_node(short_yaml, node_test_domain):
    r = _stack("--config", str(short_yaml), "--processes", "--namespace", "uav7", "--json", "--quiet",
               "--real-time-factor", "0", domain=node_test_domain)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["processes"] and s["namespace"] == "/uav7" and s["complete"]
    # the simulator started once the prognosis process reported both its inputs matched: every estimate
    # was predicted with the estimator's model state (under load the first ~1,000 were not, before)
    assert s["messages"]["prognosis_without_model_state"] == 0, s["messages"]
    assert s["messages"]["flight_endurance_received"] > 5
    assert any(p["accepted"] and p["fe_s"] for p in s["predictions"])


def test_demo_prints_updates_and_writes_figures(short_yaml, tmp_path, node_test_domain):
    """What `make demo` runs (here as fast as possible, on the short mission)."""
    out = tmp_path / "demo"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", ROS_DOMAIN_ID=str(node_test_domain))
    r = subprocess.run([*CLI, "demo", "--config", str(short_yaml), "--real-time-factor", "0", "--out", str(out)],
                       capture_output=True, text=True, env=env, timeout=180)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    fe_lines = [x for x in lines if "FEm =" in x and "RMTm =" in x]  # the default predictor: model
    assert len(fe_lines) >= 10 and any("event at" in x and "svt_reached" in x for x in lines)
    assert "loopback only" in lines[0]
    s = json.loads((out / "summary.json").read_text())
    assert s["parameters"]["mission"]["sample_rate_hz"] == 10.0 and s["messages"]["lost"] == 0
    assert len([p for p in s["predictions"] if p["primary"] and p["fe_s"]]) == len(fe_lines)
    assert {f.name[:5] for f in out.glob("fig*.png")} >= {"fig08", "fig13", "fig14", "fig15", "fig17", "fig18"}


def test_stack_bad_options_one_line_error(short_yaml):
    for args, needle in ((["--real-time-factor", "-1"], "--real-time-factor"),
                         (["--true-soh", "1.5"], "truth.soh")):
        r = subprocess.run([*CLI, "stack", "--config", str(short_yaml), *args], capture_output=True, text=True)
        assert r.returncode == 2 and needle in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_commands_do_not_import_rclpy():
    code = ("import sys, uav_prognosis.cli as c; c.build_parser(); "
            "import uav_prognosis.commands.stack, uav_prognosis.commands.demo; "
            "assert 'rclpy' not in sys.modules, 'a command imported rclpy at import time'")
    subprocess.run([sys.executable, "-c", code], check=True)


@pytest.mark.parametrize("kind", [k for k in __import__("uav_prognosis.core.estimator_base",
                                                        fromlist=["x"]).estimator_kinds() if k != "ekf"])
def test_stack_out_for_every_estimator_kind(kind, tmp_path, node_test_domain):
    """stack --out writes the report for every registered kind (ekf: the test above); the SoC column
    and the figure label come from the registry."""
    import yaml

    from uav_prognosis.core.estimator_base import estimator_column
    cfg = json.loads(json.dumps(SHORT)) | {"estimator": {"kind": kind}}
    f = tmp_path / "cfg.yaml"
    f.write_text(yaml.safe_dump(cfg))
    out = tmp_path / "out"
    r = _stack("--config", str(f), "--json", "--quiet", "--out", str(out), domain=node_test_domain)
    assert r.returncode == 0, r.stderr
    s = json.loads((out / "summary.json").read_text())
    assert s["estimator"] == kind and any(p["accepted"] for p in s["predictions"])
    with open(out / "timeseries.csv") as fh:
        assert estimator_column(kind) in next(csv.reader(fh))
    assert list(out.glob("fig14*.png"))


def test_message_accounting_tells_skipped_from_lost():
    """stack's summary: samples the estimator skipped (by reason, from its diagnostics) are not "lost"."""
    diag = {"received": "98", "published": "95", "skipped_innovation_gate": "2", "skipped_current_spike": "1",
            "gaps": "0"}
    acc = graph.message_accounting(100, 94, diag)
    assert acc["skipped_by_estimator"] == 3 and acc["skipped_reasons"] == {"innovation_gate": 2, "current_spike": 1}
    assert acc["lost_before_estimator"] == 2 and acc["lost_after_estimator"] == 1 and acc["lost"] == 3
    assert graph.message_accounting(100, 94, {})["lost"] == 6  # no estimator diagnostics: all missing is lost
    assert graph.message_accounting(None, 0, diag)["lost"] is None
