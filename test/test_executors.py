"""rclpy's EventsExecutor (the nodes' default) gives exactly the SingleThreadedExecutor's answers (issue 10, item 5)."""
from __future__ import annotations

import pytest

pytest.importorskip("rclpy")

from test_stack import short_cfg  # noqa: E402

from uav_prognosis.core.mission import Truth  # noqa: E402
from uav_prognosis.nodes import graph  # noqa: E402
from uav_prognosis.nodes.base import DEFAULT_EXECUTOR  # noqa: E402


def test_events_executor_gives_the_same_stack_answers(node_test_domain):
    cfg = short_cfg()
    runs = {}
    for ex in ("single", "events"):
        ov = graph.node_overrides(cfg, Truth(), seed=4, noise=None, real_time_factor=0.0)
        runs[ex] = graph.run_stack(ov, domain_id=node_test_domain, timeout_s=120, executor=ex)
        assert runs[ex].complete, ex
    a, b = runs["single"].record, runs["events"].record
    rel = lambda r: [t - r.t_stamp_ns[0] for t in r.t_stamp_ns]  # noqa: E731 (stamps start at the wall clock)
    assert rel(a) == rel(b) and a.soc_est == b.soc_est and len(a.soc_est) > 100
    key = lambda p: (p["t_s"], p["order"], p["method"], p["fe_s"], p["accepted"])  # noqa: E731
    assert [key(p) for p in a.predictions] == [key(p) for p in b.predictions] and a.predictions
    assert [e["name"] for e in a.events] == [e["name"] for e in b.events]
    assert DEFAULT_EXECUTOR == "events"
