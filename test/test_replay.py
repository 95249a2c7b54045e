"""``uav-prognosis replay``: same pipeline as the core, options, summary, bad input via the CLI."""
import json
import pathlib
import subprocess
import sys

import numpy as np
import pytest

from uav_prognosis.cli import main
from uav_prognosis.core.battery import OCV
from uav_prognosis.core.chemistry import preset
from uav_prognosis.core.params import BatteryParams, Config
from uav_prognosis.core.pipeline import run_offline
from uav_prognosis.logs.synthetic import synthetic_flight, write_plain_csv

SHARED = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data"


@pytest.fixture(scope="module")
def flight_csv(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    log = synthetic_flight(900, 10, soc0=0.95, seed=3)
    p = d / "flight.csv"
    write_plain_csv(p, log)
    return p, log


def run_json(capsys, *argv):
    rc = main(["replay", *map(str, argv), "--json"])
    out, err = capsys.readouterr()
    assert rc == 0, err
    return json.loads(out), err


def test_replay_equals_the_core_pipeline(flight_csv, capsys):
    p, log = flight_csv
    s, _ = run_json(capsys, p, "--capacity-ah", log.capacity_ah, "--cells", 4, "--initial-soc", 0.95)
    assert s["samples"] == len(log) and s["duration_s"] == pytest.approx(900.0)
    cfg = Config(battery=BatteryParams(capacity_ah=log.capacity_ah, cells=4))
    csv = np.loadtxt(p, delimiter=",", skiprows=1)
    ref = run_offline(cfg, csv[:, 0] - csv[0, 0], csv[:, 1], csv[:, 2], initial_soc=0.95)
    # replay reports WLS 1, WLS 2 and the model predictor; the default (primary) is the model's
    assert s["default_predictor"] == "model"
    assert all(p["primary"] == (p["method"] == "model") for p in s["predictions"])
    wls2 = [p for p in s["predictions"] if p["method"] == "wls" and p["order"] == 2]
    assert len(wls2) == len(ref.predictions) >= 10
    for got, want in zip(wls2, ref.predictions):
        assert got["t_s"] == want.t_s and got["method"] == "wls"
        assert got["fe_s"] == want.fe_s and got["rmt_s"] == want.rmt_s and got["soc"] == want.soc
    assert s["final_soc"] == ref.soc[-1]
    assert [e["name"] for e in s["events"]] == [e.name for e in ref.events]
    for key in ("samples", "duration_s", "predictions", "final_soc", "events"):
        assert key in s


def test_initial_soc_from_first_resting_voltage(flight_csv, capsys):
    p, log = flight_csv
    s, _ = run_json(capsys, p, "--capacity-ah", log.capacity_ah, "--cells", 4)
    bp = BatteryParams(capacity_ah=log.capacity_ah)
    csv = np.loadtxt(p, delimiter=",", skiprows=1)
    v_rest = float(np.median(csv[csv[:, 0] <= 2.9, 1]))  # the 3 s at rest before take-off
    assert s["initial_soc"] == pytest.approx(OCV(bp).soc_from_voltage(v_rest), abs=1e-9)
    assert abs(s["initial_soc"] - 0.95) < 0.03  # the truth started at 0.95
    assert "resting" in s["sources"]["initial_soc"]


def test_cells_inferred_and_capacity_required(flight_csv, capsys):
    p, log = flight_csv
    s, err = run_json(capsys, p, "--capacity-ah", log.capacity_ah)
    assert s["parameters"]["battery"]["cells"] == 4 and "inferred" in err
    rc = main(["replay", str(p)])
    _, err = capsys.readouterr()
    assert rc == 2 and err.startswith("error:") and "--capacity-ah" in err and len(err.splitlines()) == 1


def test_threshold_options_change_the_target(flight_csv, capsys):
    p, log = flight_csv
    base = ["--capacity-ah", log.capacity_ah, "--cells", 4, "--initial-soc", 0.95]
    s1, _ = run_json(capsys, p, *base, "--threshold-soc", 0.3)
    assert s1["soc_svt"] == pytest.approx(0.3, abs=1e-6)
    s2, _ = run_json(capsys, p, *base, "--svt-v-per-cell", 3.5)
    assert s2["soc_svt"] == pytest.approx(OCV(BatteryParams()).soc_from_cell_voltage(3.5))
    fe1 = [q["fe_s"] for q in s1["predictions"] if q["fe_s"]]
    fe2 = [q["fe_s"] for q in s2["predictions"] if q["fe_s"]]
    assert fe1[-1] < fe2[-1]  # SoC 0.3 comes before the 3.5 V/cell SoC (~0.1)
    rc = main(["replay", str(p), *map(str, base), "--threshold-soc", "1.5"])
    assert rc == 2 and "threshold-soc" in capsys.readouterr().err


def test_chemistry_presets_and_config_from_fit(flight_csv, tmp_path, capsys):
    p, log = flight_csv
    base = ["--capacity-ah", log.capacity_ah, "--cells", 4]
    s_lipo, _ = run_json(capsys, p, *base, "--chemistry", "lipo")
    s_lihv, _ = run_json(capsys, p, *base, "--chemistry", "lihv")
    assert s_lihv["parameters"]["battery"]["v_full_per_cell"] == 4.35
    assert s_lihv["initial_soc"] < s_lipo["initial_soc"]  # same voltage is less full on a 4.35 V curve
    cfg = tmp_path / "fitted.yaml"
    lam = list(preset("lihv")["ocv_lambdas"])
    cfg.write_text(f"battery:\n  ocv_lambdas: {lam}\n  capacity_ah: 9.0\n")
    s_cfg, _ = run_json(capsys, p, "--cells", 4, "--config", cfg)
    assert s_cfg["parameters"]["battery"]["capacity_ah"] == 9.0 and s_cfg["sources"]["ocv"] == "config"
    assert s_cfg["initial_soc"] == pytest.approx(s_lihv["initial_soc"])


def test_replay_out_writes_the_report(flight_csv, tmp_path, capsys):
    p, log = flight_csv
    out = tmp_path / "rep"
    rc = main(["replay", str(p), "--capacity-ah", str(log.capacity_ah), "--cells", "4", "--out", str(out)])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    ts = np.genfromtxt(out / "timeseries.csv", delimiter=",", names=True)
    assert len(ts) == s["samples"] and {"t_s", "voltage_v", "current_a", "soc_est", "voltage_est_v"} <= set(
        ts.dtype.names)
    assert (out / "fig15_fe.png").exists() or any(out.glob("fig15*.png"))
    assert "report written" in capsys.readouterr().out


def test_replay_real_logs(capsys):
    ulg = SHARED / "px4" / "sample_log_small.ulg"
    df = SHARED / "ardupilot" / "robert_lefebvre_octo_PM.log"
    if not ulg.exists() or not df.exists():
        pytest.skip("shared data not present (../shared is absent)")
    s, err = run_json(capsys, ulg, "--instance", 1)
    assert s["input"]["cells"] == 12 and s["parameters"]["battery"]["capacity_ah"] == 6.0
    s, err = run_json(capsys, df)
    assert s["parameters"]["battery"]["capacity_ah"] == pytest.approx(1.76)
    assert "no timestamp" in err and s["samples"] == 68


@pytest.mark.parametrize("content,needle", [
    ("time_s,voltage_v\n0,16\n", "unknown log format"),
    ("time_s,voltage_v,current_a\n0,16,nan\n1,16,nan\n2,16,nan\n", "no finite values"),
    ("time_s,voltage_v,current_a\n", "no data rows"),
])
def test_bad_csv_one_error_line(tmp_path, capsys, content, needle):
    p = tmp_path / "bad.csv"
    p.write_text(content)
    rc = main(["replay", str(p), "--capacity-ah", "5"])
    err = capsys.readouterr().err
    assert rc == 2 and needle in err and len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_console_script_never_prints_a_traceback(tmp_path):
    bad = tmp_path / "garbage.ulg"
    bad.write_bytes(b"ULog\x01\x12\x35\x01" + b"\xff" * 500)
    exe = pathlib.Path(sys.executable).with_name("uav-prognosis")
    r = subprocess.run([str(exe), "replay", str(bad)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and r.stderr.startswith("error:") and "Traceback" not in r.stderr


def test_progress_bar_reaches_100_percent():
    import io

    from uav_prognosis.commands.replay import ProgressBar, replay_log
    log = synthetic_flight(400, 100, seed=1)  # 40,001 samples: the bar updates every 16,384
    buf = io.StringIO()
    bar = ProgressBar(stream=buf)
    cfg = Config(battery=BatteryParams(capacity_ah=log.capacity_ah))
    replay_log(log, cfg, 1.0, bar)
    bar.done()
    out = buf.getvalue()
    assert "  0.0%" in out and " 41.0%" in out and out.endswith("100.0%\n")


def test_default_resistances_scale_with_the_cells_unless_configured(flight_csv, tmp_path, capsys):
    p, log = flight_csv
    s, _ = run_json(capsys, p, "--capacity-ah", 2.2, "--cells", 6, "--initial-soc", 1.0)
    b, d = s["parameters"]["battery"], BatteryParams()
    k = 6 / 4  # cells in series; not by capacity (C ratings differ)
    assert b["r_int_ohm"] == pytest.approx(d.r_int_ohm * k) and b["r_d_ohm"] == pytest.approx(d.r_d_ohm * k)
    assert b["r_d_ohm"] * b["c_d_f"] == pytest.approx(d.r_d_ohm * d.c_d_f)  # same time constant
    assert "scaled" in s["sources"]["resistances"]
    cfg = tmp_path / "r.yaml"
    cfg.write_text("battery:\n  r_int_ohm: 0.05\n")
    s, _ = run_json(capsys, p, "--capacity-ah", 2.2, "--cells", 6, "--initial-soc", 1.0, "--config", cfg)
    assert s["parameters"]["battery"]["r_int_ohm"] == 0.05 and "resistances" not in s["sources"]
