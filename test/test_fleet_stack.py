"""A fleet on one graph (issue 10, item 6): 3 namespaced vehicles in one DDS domain, one process each,
every vehicle's FE equal to its own offline run (`bench/bench_fleet.py` runs 10)."""
from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from test_stack import short_yaml  # noqa: E402,F401 (fixture)

from uav_prognosis.nodes.fleet_graph import run_fleet  # noqa: E402


def test_three_vehicles_on_one_graph_match_their_offline_runs(short_yaml, ros):  # noqa: F811 (the fixture)
    probe = ros.node("fleet_probe")  # on the fleet's domain: it sees every vehicle's nodes at once
    want = {f"/uav{k}/{n}" for k in (1, 2, 3) for n in ("sim_propulsion", "battery_estimator", "prognosis")}
    seen = set()

    def watch():
        ros.executor.spin_once(timeout_sec=0.05)
        seen.update(f"{ns.rstrip('/')}/{n}" for n, ns in probe.get_node_names_and_namespaces())
    # as fast as they can, the short flights are over in about a second, before a loaded machine's
    # discovery reaches the probe (it then missed 1-3 of the 3 vehicles in 5 of 5 tries): fly them at
    # 20x real time (about 10 s each), and again (at most 3 times) until the probe has seen the whole
    # graph; every flight must match its offline run
    for _ in range(3):
        res = run_fleet(3, domain_id=ros.domain_id, config=str(short_yaml), seed0=5, timeout_s=300, watch=watch,
                        real_time_factor=20.0)
        if want <= seen:
            break
    assert want <= seen, sorted(seen)
    assert [v["namespace"] for v in res.vehicles] == ["/uav1", "/uav2", "/uav3"]
    for v in res.vehicles:
        assert v["lost"] == 0 and v["missing"] == 0 and v["predictions_compared"] >= 3, v
        # the offline run on exactly the samples the estimator received (float32 V and I, times from
        # the integer-ns stamps) gives the graph's FE to the bit; the simulator's float64 samples
        # differ by float32's rounding only (1e-6 relative; the block-edge bug made it 2 %)
        assert v["max_rel_diff"] < 1e-12, v
        assert v["max_rel_diff_float64"] < 1e-4, v
    # three different flights (seeds), not one vehicle's answers three times
    fe = [tuple(p["fe_s"] for p in v["summary"]["predictions"]) for v in res.vehicles]
    assert len(set(fe)) == 3
