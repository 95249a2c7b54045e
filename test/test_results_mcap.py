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
