"""`replay` of bags recorded the way PX4, MAVROS and ArduPilot publish (issue 10, item 2).

Each bag holds the same flight as a clean single-pack BatteryState bag, plus what the autopilot
adds: its topic name and type (PX4's ``px4_msgs/msg/BatteryStatus``, read from the bag's own
message definition), the publisher's QoS in the metadata, its stamps (PX4 µs since boot,
ArduPilot's boot-time -> GPS-time switch), its "unknown" messages and a second pack interleaved.
``replay`` must give the clean bag's SoC and FE for the first pack, and the other with ``--battery``.
"""
from __future__ import annotations

import json

import pytest
import yaml

from uav_prognosis.cli import main
from uav_prognosis.core.mission import simulate_mission
from uav_prognosis.core.params import Config
from uav_prognosis.logs.autopilot import PACK_IDS, TOPICS, autopilot_records, clean_records, px4_msg_file
from uav_prognosis.logs.rosbag import write_autopilot_bag

pytest.importorskip("rosbags")
PACK = ["--capacity-ah", "11", "--cells", "4", "--no-figures"]  # MAVROS' stream states neither


@pytest.fixture(scope="module")
def flight():
    cfg = Config().with_overrides({"mission": {"sample_rate_hz": 1.0, "max_time_s": 360.0}})
    m = simulate_mission(cfg, seed=3)
    return m.t_s, m.voltage_v, m.current_a


def replay(capsys, bag, *extra) -> dict:
    capsys.readouterr()
    rc = main(["replay", str(bag), *PACK, *extra, "--json"])
    out = capsys.readouterr()
    assert rc == 0, out.err
    return json.loads(out.out)


@pytest.fixture(scope="module")
def clean_summary(flight, tmp_path_factory):
    bag = tmp_path_factory.mktemp("clean") / "clean"
    write_autopilot_bag(bag, clean_records(*flight))
    import contextlib
    import io
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["replay", str(bag), *PACK, "--json"]) == 0
    return json.loads(buf.getvalue())


def _fe(s: dict) -> list:
    return [(p["t_s"], p["method"], p["order"], p["fe_s"]) for p in s["predictions"]]


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("style", ["px4", "px4_v1", "mavros", "ardupilot"])
def test_autopilot_bag_replays_like_the_clean_flight(flight, clean_summary, tmp_path, capsys, style, storage):
    if style.startswith("px4") and not px4_msg_file().exists():
        pytest.skip(f"PX4's BatteryStatus.msg is not at {px4_msg_file()}")
    bag = tmp_path / style
    write_autopilot_bag(bag, autopilot_records(*flight, style), storage)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == storage
    (t,) = [x["topic_metadata"] for x in meta["topics_with_message_count"]]
    assert t["name"] == TOPICS[style]
    qos = yaml.safe_load(t["offered_qos_profiles"]) if isinstance(t["offered_qos_profiles"], str) \
        else t["offered_qos_profiles"]
    assert qos[0]["reliability"] == "best_effort"  # as every autopilot publishes its battery
    assert qos[0]["durability"] == ("transient_local" if style.startswith("px4") else "volatile")

    s = replay(capsys, bag)
    first, second = PACK_IDS[style]
    assert s["input"]["packs"] == [first, second] and s["input"]["pack"] == first
    assert s["samples"] == clean_summary["samples"]
    assert s["final_soc"] == clean_summary["final_soc"]
    assert _fe(s) == _fe(clean_summary) and len(s["predictions"]) >= 5
    if style == "ardupilot":
        assert s["input"]["clock_switches"] == 1
    other = replay(capsys, bag, "--battery", second)
    assert other["input"]["pack"] == second and other["final_soc"] != s["final_soc"]


def test_replay_names_the_packs_and_refuses_an_unknown_one(flight, tmp_path, capsys):
    bag = tmp_path / "ap"
    write_autopilot_bag(bag, autopilot_records(*flight, "ardupilot"))
    capsys.readouterr()
    assert main(["replay", str(bag), *PACK]) == 0
    out = capsys.readouterr()
    assert "packs found: 0, 1; this is 0" in out.out and "choose with --battery" in out.err
    assert main(["replay", str(bag), *PACK, "--battery", "7"]) == 2
    assert "no battery '7'" in capsys.readouterr().err


def test_bag_writing_commands_default_to_mcap(tmp_path, capsys):
    from uav_prognosis.cli import build_parser
    assert build_parser().parse_args(["record-sim", str(tmp_path / "x")]).storage == "mcap"
    out = tmp_path / "sim"
    csv = tmp_path / "f.csv"
    csv.write_text("time_s,voltage_v,current_a\n" + "".join(f"{k},{16.4 - 0.001 * k},10\n" for k in range(50)))
    assert main(["convert", str(csv), str(out)]) == 0
    meta = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == "mcap"
