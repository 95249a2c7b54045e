"""``convert`` then ``replay`` equals ``replay`` of the original; ``record-sim`` bags carry the truth."""
import json
import pathlib

import numpy as np
import pytest

from uav_prognosis.cli import main
from uav_prognosis.logs import read_log
from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"


def replay_json(capsys, src, *opts):
    rc = main(["replay", str(src), "--json", *map(str, opts)])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out)


def assert_same_replay(a, b, fe_tol_s):
    assert a["samples"] == b["samples"]
    assert a["duration_s"] == pytest.approx(b["duration_s"], abs=1e-6)
    assert a["initial_soc"] == pytest.approx(b["initial_soc"], abs=1e-5)
    assert a["final_soc"] == pytest.approx(b["final_soc"], abs=1e-5)
    assert len(a["predictions"]) == len(b["predictions"]) > 0
    for p, q in zip(a["predictions"], b["predictions"]):
        assert p["t_s"] == pytest.approx(q["t_s"], abs=1e-6)
        assert (p["fe_s"] is None) == (q["fe_s"] is None)
        if p["fe_s"] is not None:
            assert p["fe_s"] == pytest.approx(q["fe_s"], abs=fe_tol_s)
    assert [e["name"] for e in a["events"]] == [e["name"] for e in b["events"]]


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_convert_csv_then_replay_equals_replay(tmp_path, capsys, storage):
    log = synthetic_flight(600, 10, soc0=0.9, seed=5)
    csv = tmp_path / "f.csv"
    write_plain_csv(csv, log)
    bag = tmp_path / "bag"
    assert main(["convert", str(csv), str(bag), "--storage", storage, "--cells", "4",
                 "--capacity-ah", str(log.capacity_ah)]) == 0
    capsys.readouterr()
    a = replay_json(capsys, csv, "--cells", 4, "--capacity-ah", log.capacity_ah)
    b = replay_json(capsys, bag)  # cells and capacity now come from the bag
    assert b["input"]["cells"] == 4 and b["input"]["capacity_ah"] == log.capacity_ah
    # the bag holds float32 voltage/current: FE agrees to well under a second
    assert_same_replay(a, b, fe_tol_s=0.5)


def test_convert_real_dataflash_then_replay(tmp_path, capsys):
    df = SHARED / "ardupilot" / "robert_lefebvre_octo_PM.log"
    if not df.exists():
        pytest.skip("shared data not present (../shared is absent)")
    bag = tmp_path / "df"
    assert main(["convert", str(df), str(bag), "--storage", "mcap"]) == 0
    assert "no timestamp" in capsys.readouterr().err  # the derived time is still reported
    orig, conv = read_log(df), read_log(bag)
    np.testing.assert_allclose(conv.t_s, orig.t_s, atol=1e-6)
    np.testing.assert_allclose(conv.current_a, orig.current_a, rtol=1e-6)
    assert conv.capacity_ah == pytest.approx(1.76)
    assert_same_replay(replay_json(capsys, df), replay_json(capsys, bag), fe_tol_s=0.5)


def test_convert_lihv_log_warns_and_replays_equal_with_chemistry(tmp_path, capsys):
    """A DJI record reads as LiHV; BatteryState cannot say so: convert says how to replay the bag."""
    src = SHARED / "flights" / "dji_phantom3" / "phantom3_2.csv"
    if not src.exists():
        pytest.skip("shared data not present (../shared is absent)")
    bag = tmp_path / "p3"
    assert main(["convert", str(src), str(bag)]) == 0
    assert "--chemistry lihv" in capsys.readouterr().err
    a = replay_json(capsys, src)
    assert a["input"]["chemistry"] == "lihv"
    assert_same_replay(a, replay_json(capsys, bag, "--chemistry", "lihv"), fe_tol_s=0.5)


def test_record_sim_bag_has_measured_and_truth(tmp_path, capsys):
    bag = tmp_path / "sim"
    assert main(["record-sim", str(bag), "--duration-s", "120", "--storage", "mcap", "--seed", "2"]) == 0
    assert "true FE" in capsys.readouterr().out
    meas = read_log(bag)  # several BatteryState topics: battery_state is chosen
    assert any("using battery_state" in w for w in meas.warnings)
    truth = read_log(bag, topic="truth/battery_state")
    assert len(meas) == len(truth) == 12001 and meas.t0_s == pytest.approx(1_700_000_000.0)
    # noise only on the measured topic; both discharge positive after reading
    assert 0 < np.std(meas.voltage_v - truth.voltage_v) < 0.2 and np.mean(truth.current_a) > 5
    from rosbags.rosbag2 import Reader

    from uav_prognosis.logs.rosbag import typestore
    ts = typestore()
    with Reader(bag) as r:
        conns = [c for c in r.connections if c.topic == "truth/soc"]
        soc = [ts.deserialize_cdr(raw, c.msgtype).data for c, _, raw in r.messages(connections=conns)]
    assert soc[0] == 1.0 and 0.8 < soc[-1] < 1.0 and np.all(np.diff(soc) <= 1e-12)


def test_convert_refuses_existing_output(tmp_path, capsys):
    log = synthetic_flight(10, 5)
    csv = tmp_path / "f.csv"
    write_plain_csv(csv, log)
    (tmp_path / "out").mkdir()
    assert main(["convert", str(csv), str(tmp_path / "out")]) == 2
    assert "exists" in capsys.readouterr().err


def test_log_starting_at_zero_gets_no_unset_stamp(tmp_path, capsys):
    """A stamp of sec = nanosec = 0 means "unset" to ROS nodes; a log starting at t = 0 must not produce it."""
    log = synthetic_flight(30, 10, soc0=0.9, seed=1)
    csv = tmp_path / "f.csv"
    write_plain_csv(csv, log)
    assert read_log(csv).stamps_s[0] == 0.0
    bag = tmp_path / "bag"
    assert main(["convert", str(csv), str(bag), "--cells", "4", "--capacity-ah", str(log.capacity_ah)]) == 0
    capsys.readouterr()
    back = read_log(bag)
    assert 0.0 < back.stamps_s[0] < 1e-6
    np.testing.assert_allclose(np.diff(back.stamps_s), np.diff(read_log(csv).stamps_s), atol=1e-9)
