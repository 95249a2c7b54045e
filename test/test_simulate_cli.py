"""`uav-prognosis simulate`: outputs, flags and bad input."""
import csv
import json
import subprocess
import sys

import pytest

CLI = [sys.executable, "-m", "uav_prognosis.cli"]


def run(*args, **kw):
    return subprocess.run([*CLI, *args], capture_output=True, text=True, **kw)


@pytest.fixture(scope="module")
def report(tmp_path_factory):
    out = tmp_path_factory.mktemp("sim") / "out"
    r = run("simulate", "--out", str(out), "--seed", "3")
    assert r.returncode == 0, r.stderr
    return out, r.stdout


def test_report_files_and_stable_names(report):
    out, stdout = report
    s = json.loads((out / "summary.json").read_text())
    for k in ("true_fe_s", "soc_rmse", "predictions", "events", "parameters"):
        assert k in s
    assert set(s["soc_rmse"]) == {"ekf", "coulomb"}
    assert s["soc_rmse"]["ekf"] <= 0.01
    p = s["predictions"][0]
    for k in ("t_s", "method", "order", "fe_s", "rmt_s", "r2", "accepted"):
        assert k in p
    wls = [q for q in s["predictions"] if q["method"] == "wls"]
    assert {(q["estimator"], q["order"]) for q in wls} == {("ekf", 1), ("ekf", 2), ("coulomb", 1), ("coulomb", 2)}
    # beside the paper's WLS: the model-based predictor (issue 5), with 5-95 % bounds
    assert {q["method"] for q in s["predictions"]} == {"wls", "model"}
    assert all(q["fe_lo_s"] <= q["fe_s"] <= q["fe_hi_s"] for q in s["predictions"]
               if q["method"] == "model" and q["fe_s"] is not None)
    assert [e["name"] for e in s["events"]][:2] == ["decision_threshold_crossed", "svt_reached"]
    assert s["parameters"]["seed"] == 3
    with open(out / "timeseries.csv") as f:
        header = next(csv.reader(f))
    for c in "t_s,current_a,voltage_v,voltage_est_v,soc_true,soc_ekf,soc_cc".split(","):
        assert c in header
    pngs = sorted(x.name for x in out.glob("*.png"))
    for fig in ("fig08", "fig11", "fig13", "fig14", "fig15", "fig16", "fig17", "fig18"):
        assert any(n.startswith(fig) for n in pngs), fig
    assert "true FE" in stdout


def test_second_order_within_5_percent_from_minute_8(report):
    s = json.loads((report[0] / "summary.json").read_text())
    fe = s["true_fe_s"]
    late = [p for p in s["predictions"] if p["estimator"] == "ekf" and p["order"] == 2
            and 480 <= p["t_s"] <= fe]
    assert late and all(p["accepted"] and abs(p["fe_s"] - fe) / fe <= 0.05 for p in late)
    for p in s["predictions"]:
        if p["fe_s"] is not None:
            assert p["fe_s"] >= p["t_s"] and p["rmt_s"] == pytest.approx(p["fe_s"] - p["t_s"])


def test_json_and_truth_flags():
    r = run("simulate", "--json", "--no-noise", "--true-initial-soc", "0.7")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["parameters"]["truth"]["initial_soc"] == 0.7 and s["parameters"]["noise"] is False
    assert s["soc_rmse"]["coulomb"] > 0.25 > s["soc_rmse"]["ekf"]


@pytest.mark.parametrize("args, needle", [
    (["--true-soh", "1.5"], "truth.soh"),
    (["--true-resistance-scale", "-1"], "truth.resistance_scale"),
])
def test_bad_flags_one_line_nonzero_nothing_written(tmp_path, args, needle):
    out = tmp_path / "out"
    r = run("simulate", "--out", str(out), *args)
    assert r.returncode == 2
    assert r.stderr.strip().count("\n") == 0 and needle in r.stderr and "Traceback" not in r.stderr
    assert not out.exists() and not list(tmp_path.glob(".out.staging-*"))


def test_bad_config_file(tmp_path):
    cfg = tmp_path / "bad.yaml"
    cfg.write_text("battery:\n  capacity_ah: -2\n")
    out = tmp_path / "out"
    r = run("simulate", "--config", str(cfg), "--out", str(out))
    assert r.returncode == 2 and "battery.capacity_ah" in r.stderr and "(0, 1000]" in r.stderr
    assert "Traceback" not in r.stderr and not out.exists()
