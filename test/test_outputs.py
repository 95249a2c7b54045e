"""Outputs an operator can plot (issue 10, item 3): typed messages, RMT counting down, stale input.

The typed messages come from this repository's interface package ``uav_prognosis_msgs``, built
with colcon from the PyPI wheels (``msg_packages`` fixture, once per session).
"""
from __future__ import annotations

import json
import math
import pathlib
import time
import xml.etree.ElementTree as ET

import pytest
import yaml

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402
from sensor_msgs.msg import BatteryState  # noqa: E402
from std_msgs.msg import Float64, String  # noqa: E402

from uav_prognosis import ros_conversions as conv  # noqa: E402
from uav_prognosis.nodes.prognosis import PrognosisNode  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
RELIABLE = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
T0_NS = 1_700_000_000 * conv.NS_PER_S


def soc_msg(t_ns: int, soc: float) -> BatteryState:
    m = BatteryState(percentage=float(soc), voltage=15.0, current=-20.0, present=True)
    m.header.stamp = conv.ns_to_stamp(t_ns)
    return m


def prognosis_rig(ros, **params):
    base = {"prognosis.initial_delay_s": 0.0, "prognosis.update_period_s": 5.0}
    pro = ros.add(PrognosisNode(context=ros.context, parameter_overrides=[
        Parameter(k, value=v) for k, v in {**base, **params}.items()]))
    probe = ros.node()
    pub = probe.create_publisher(BatteryState, "battery_estimate", RELIABLE)
    ros.spin_for_matches(pub)
    return pro, probe, pub


def feed_line(ros, pro, pub, n: int, dt_s: float = 0.5):
    """A straight discharge from 0.705 at 1 %/s (crosses the decision threshold at 10.5 s)."""
    for k in range(n):
        pub.publish(soc_msg(T0_NS + int(k * dt_s * 1e9), 0.705 - 0.01 * k * dt_s))
        assert ros.spin_until(lambda: pro.logic.received == k + 1, 5.0)


def test_typed_prediction_and_event_messages(ros, msg_packages):
    msg_packages()
    from uav_prognosis_msgs.msg import Prediction, PrognosisEvent
    pro, probe, pub = prognosis_rig(ros, typed_outputs="on")
    typed, js, prim = [], [], []
    probe.create_subscription(Prediction, "prognosis/prediction_msg", typed.append, RELIABLE)
    probe.create_subscription(Prediction, "prognosis/primary_prediction", prim.append, RELIABLE)
    probe.create_subscription(String, "prognosis/prediction", lambda m: js.append(json.loads(m.data)), RELIABLE)
    feed_line(ros, pro, pub, 61)
    assert ros.spin_until(lambda: len(typed) == len(js) >= 12, 5.0), (len(typed), len(js))
    for m, d in zip(typed, js):
        assert (m.t_s, m.method, m.order, m.accepted, m.primary) == (d["t_s"], d["method"], d["order"],
                                                                      d["accepted"], d["primary"])
        if d["accepted"]:
            assert m.fe_s == d["fe_s"] and m.rmt_s == d["rmt_s"] and m.fe_lo_s == d["fe_lo_s"]
            assert conv.stamp_to_ns(m.fe_stamp) == T0_NS + conv.s_to_ns(d["fe_s"])
        else:
            assert math.isnan(m.fe_s) and m.reason == d["reason"]
    # the default predictor's alone, the same messages (what PlotJuggler plots the bounds from)
    want = [m for m in typed if m.primary]
    assert ros.spin_until(lambda: len(prim) == len(want), 5.0), (len(prim), len(want))
    from rclpy.serialization import serialize_message as ser  # bytes: a NaN FE (not accepted) != itself
    assert len(want) < len(typed) and [ser(m) for m in prim] == [ser(m) for m in want]
    late = []  # TRANSIENT_LOCAL: a late subscriber still gets the events
    probe.create_subscription(PrognosisEvent, "prognosis_event_msg", late.append,
                              QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                         durability=DurabilityPolicy.TRANSIENT_LOCAL))
    assert ros.spin_until(lambda: late, 5.0)
    hold = pro.logic.cfg.prognosis.event_hold_s  # debounced: reported once the condition held this long
    assert late[0].name == PrognosisEvent.DECISION_THRESHOLD_CROSSED and 10.5 + hold <= late[0].t_s <= 11.0 + hold


def test_health_message_from_the_health_estimate(msg_packages):
    msg_packages()
    from uav_prognosis_msgs.msg import Health

    class H:
        capacity_ah, capacity_std_ah, soh, r_int_ohm, r_int_std_ohm, rho = 9.5, 0.2, 0.86, 0.041, 0.003, 1.28
    m = conv.health_msg(Health, T0_NS, H)
    assert (m.capacity_ah, m.soh, m.r_scale) == (9.5, 0.86, 1.28) and conv.stamp_to_ns(m.header.stamp) == T0_NS


def test_remaining_mission_time_counts_down_between_predictions(ros):
    pro, probe, pub = prognosis_rig(ros, **{"prognosis.update_period_s": 20.0, "typed_outputs": "off"})
    rmt, fe = [], []
    probe.create_subscription(Float64, "remaining_mission_time", lambda m: rmt.append(m.data), RELIABLE)
    probe.create_subscription(Float64, "flight_endurance", lambda m: fe.append(m.data), RELIABLE)
    feed_line(ros, pro, pub, 81)  # 40 s at 2 Hz: predictions at 0, 20, 40 s
    assert ros.spin_until(lambda: len(fe) >= 2 and len(rmt) >= 20, 5.0), (len(fe), len(rmt))
    # after the first accepted prediction: one message per second of data, each 1 s lower
    steps = [b - a for a, b in zip(rmt, rmt[1:])]
    countdown = [d for d in steps if abs(d + 1.0) < 1e-9]
    assert len(countdown) >= 0.8 * len(steps) and all(x >= 0 for x in rmt)


def test_prognosis_diagnostics_go_stale_when_the_input_stops(ros):
    pro, probe, pub = prognosis_rig(ros, **{"diagnostics_period_s": 0.05, "diagnostics.stale_s": 0.4,
                                            "typed_outputs": "off"})
    diags = []
    probe.create_subscription(DiagnosticArray, "/diagnostics", diags.append, RELIABLE)
    mine = pro.logic.diag_name  # this node's status only (another test's graph may share the domain)
    levels = lambda: [st.level for a in diags for st in a.status if st.name == mine]  # noqa: E731
    assert ros.spin_until(lambda: conv.DIAG_STALE in levels(), 3.0)  # nothing received yet
    feed_line(ros, pro, pub, 5)
    diags.clear()
    assert ros.spin_until(lambda: levels() and levels()[-1] != conv.DIAG_STALE, 3.0)
    t_stop = time.monotonic()
    diags.clear()
    assert ros.spin_until(lambda: levels() and levels()[-1] == conv.DIAG_STALE, 3.0)
    assert time.monotonic() - t_stop >= 0.35
    st = [st for a in diags for st in a.status if st.name == mine][-1]
    assert "no battery_estimate for" in st.message


def test_analyzer_and_plot_layouts_name_real_topics():
    """The diagnostic_aggregator analyzers, the Foxglove and the PlotJuggler layouts in config/."""
    from uav_prognosis.nodes.specs import NODES
    an = yaml.safe_load((ROOT / "config" / "diagnostic_aggregator.yaml").read_text())
    groups = an["/**"]["ros__parameters"]["analyzers"]
    assert {g["type"] for g in groups.values()} == {"diagnostic_aggregator/AnalyzerGroup"}
    subs = {k: v for g in groups.values() for k, v in g.items() if isinstance(v, dict)}
    assert {v["type"] for v in subs.values()} == {"diagnostic_aggregator/GenericAnalyzer"}
    assert any(v.get("contains") == [": input"] for v in subs.values())
    topics = {n for info in NODES.values() for _, n, _, _ in info.topics}
    fox = json.loads((ROOT / "config" / "foxglove_layout.json").read_text())
    paths = [s["value"] for p in fox["configById"].values() for s in p.get("paths", [])]
    paths += [p.get("topicPath", "") for p in fox["configById"].values()]
    used = {x.split(".")[0].split("{")[0].lstrip("/") for x in paths if x}
    for t in ("battery_estimate", "flight_endurance", "remaining_mission_time", "prognosis/prediction_msg",
              "prognosis_event_msg"):
        assert t in used, t
    xml = ET.parse(ROOT / "config" / "plotjuggler_layout.xml").getroot()
    curves = {c.get("name") for c in xml.iter("curve")}
    for c in ("/battery_estimate/percentage", "/flight_endurance/data", "/remaining_mission_time/data",
              "/prognosis/primary_prediction/fe_lo_s", "/prognosis/primary_prediction/fe_hi_s"):
        assert c in curves, c
    assert "prognosis_event_msg" in topics and "~/primary_prediction" in topics


NUMERIC = {"float", "double", "int8", "uint8", "int16", "uint16", "int32", "uint32", "int64", "uint64", "boolean",
           "octet"}


def _message_class(type_name: str):
    import importlib
    pkg, name = type_name.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


def _field_type(cls, fields: list[str]) -> str:
    """The rosidl type of ``cls.a.b...`` from the generated class's own introspection (KeyError if absent)."""
    t = None
    for f in fields:
        t = cls.get_fields_and_field_types()[f]
        if "/" in t:
            cls = _message_class(t)
    return t


def _layout_texts(tmp_path, ns: str) -> tuple[str, str]:
    """config/'s layouts at the root; under a namespace, what `uav-prognosis layouts` writes."""
    if not ns:
        return ((ROOT / "config" / "foxglove_layout.json").read_text(),
                (ROOT / "config" / "plotjuggler_layout.xml").read_text())
    from uav_prognosis.cli import main
    assert main(["layouts", "--namespace", ns, "--out", str(tmp_path)]) == 0
    return (tmp_path / "foxglove_layout.json").read_text(), (tmp_path / "plotjuggler_layout.xml").read_text()


def test_layouts_out_that_cannot_take_both_files_writes_neither(tmp_path, capsys, monkeypatch):
    """--out "" (an unset shell variable) wrote into the current folder; a folder where one layout goes
    failed after the other had been replaced (a new layout beside an old one) with the temporary file's name."""
    from uav_prognosis.cli import main
    monkeypatch.chdir(tmp_path)
    assert main(["layouts", "--namespace", "uav1", "--out", ""]) == 2
    assert "--out: an empty folder name" in capsys.readouterr().err and list(tmp_path.iterdir()) == []
    (tmp_path / "afile").write_text("x")
    assert main(["layouts", "--out", "afile"]) == 2
    assert "--out afile: not a folder" in capsys.readouterr().err
    old = tmp_path / "o"
    assert main(["layouts", "--namespace", "uav1", "--out", str(old)]) == 0
    before = (old / "foxglove_layout.json").read_text()
    (old / "plotjuggler_layout.xml").unlink()
    (old / "plotjuggler_layout.xml").mkdir()
    assert main(["layouts", "--namespace", "uav2", "--out", str(old)]) == 2
    err = capsys.readouterr().err
    assert "plotjuggler_layout.xml there is a folder" in err and err.count("error:") == 1, err
    assert (old / "foxglove_layout.json").read_text() == before  # untouched
    assert sorted(p.name for p in old.iterdir()) == ["foxglove_layout.json", "plotjuggler_layout.xml"]


@pytest.mark.parametrize("ns", ["", "/uav1", "fleet/uav_2"])
def test_every_plot_layout_path_is_a_numeric_field_of_the_published_type(msg_packages, tmp_path, ns):
    """Each curve of the PlotJuggler layout and each path of the Foxglove layout names a topic a node
    publishes and, in the generated message class of that topic's type, a numeric field (a Foxglove
    filter ``{f==v}`` a field of that message); PlotJuggler's ``/topic/field`` and Foxglove's
    ``/topic.field`` are both resolved the way the apps split them (longest topic that matches).
    Under a namespace (the layouts `uav-prognosis layouts --namespace` writes) the topics are the
    nodes' names resolved there: relative under it, ``~/`` under the node, ``/diagnostics`` global."""
    msg_packages()
    from uav_prognosis.nodes.specs import NODES
    pre = "/" + ns.strip("/") if ns else ""
    types = {}
    for node, info in NODES.items():
        for d, n, t, _ in info.topics:
            if d == "pub":
                types[n if n.startswith("/") else pre + "/" + (n.replace("~", node) if n.startswith("~") else n)] = t
    fox_text, pj_text = _layout_texts(tmp_path, ns)
    xml = ET.fromstring(pj_text)
    curves = [c.get("name") for c in xml.iter("curve")]
    assert len(curves) >= 6
    for c in curves:
        topic = max((t for t in types if c.startswith(t + "/")), key=len, default=None)
        assert topic, f"PlotJuggler curve {c}: no published topic"
        assert _field_type(_message_class(types[topic]), c[len(topic) + 1:].split("/")) in NUMERIC, c
    selected = {t.get("name") for t in xml.iter("topic")}
    assert selected <= set(types) and {c.rsplit("/", 1)[0] for c in curves} <= selected
    fox = json.loads(fox_text)
    paths = [s["value"] for p in fox["configById"].values() for s in p.get("paths", [])]
    assert len(paths) >= 6
    if ns:  # the same panels as the root's, every topic of them the vehicle's
        root = json.loads((ROOT / "config" / "foxglove_layout.json").read_text())
        assert [len(p.get("paths", [])) for p in fox["configById"].values()] == [
            len(p.get("paths", [])) for p in root["configById"].values()]
        assert all(x.startswith(pre + "/") for x in paths + curves)
    for p in paths:
        head, field = p.split(".", 1)
        topic, _, filt = head.partition("{")
        assert topic in types, f"Foxglove path {p}: {topic} is not published"
        cls = _message_class(types[topic])
        if filt:
            key, _, _ = filt.rstrip("}").partition("==")
            assert _field_type(cls, [key]) in NUMERIC, p
        assert _field_type(cls, field.split(".")) in NUMERIC, p
    for p in fox["configById"].values():
        if p.get("topicPath"):
            assert p["topicPath"] in types, p["topicPath"]
