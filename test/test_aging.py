"""Aging: the core helpers, the liion preset (rerunnable from the data) and ``uav-prognosis aging`` on NASA B0005."""
import importlib.util
import json
import pathlib

import numpy as np
import pytest

from uav_prognosis.cli import main
from uav_prognosis.core import aging
from uav_prognosis.core.battery import OCV
from uav_prognosis.core.chemistry import preset
from uav_prognosis.core.params import BatteryParams

ROOT = pathlib.Path(__file__).resolve().parents[1]
NASA = ROOT.parent / "shared" / "data" / "nasa_pcoe" / "B0005_discharge_all_cycles.csv"


def test_time_to_voltage_interpolates():
    t = np.array([0.0, 10.0, 20.0, 30.0])
    v = np.array([4.0, 3.0, 2.8, 2.6])
    assert aging.time_to_voltage(t, v, 2.7) == pytest.approx(25.0)
    assert aging.time_to_voltage(t, v, 2.0) is None


def test_cutoff_soc_solves_the_loaded_voltage():
    bp = BatteryParams(cells=1, capacity_ah=2.0, r_int_ohm=0.1, r_d_ohm=0.05, c_d_f=600.0)
    s = aging.cutoff_soc(bp, 3.4, 2.0)
    assert OCV(bp).voltage(s) - 0.15 * 2.0 == pytest.approx(3.4, abs=2e-3)
    assert aging.cutoff_soc(bp, 1.0, 2.0) == 0.0


def test_errors_at_fractions_take_the_latest_prediction_before():
    preds = [{"t_s": 60.0, "fe_s": 900.0}, {"t_s": 120.0, "fe_s": None}, {"t_s": 180.0, "fe_s": 1100.0},
             {"t_s": 600.0, "fe_s": 1000.0}]
    e = aging.errors_at_fractions(preds, 1000.0, (0.1, 0.25, 0.05))
    assert e[0]["made_at_s"] == 60.0 and e[0]["error_s"] == -100.0
    assert e[1]["made_at_s"] == 180.0 and e[1]["error_pct"] == pytest.approx(10.0)
    assert e[2]["fe_s"] is None


def test_liion_preset_is_rerunnable_from_the_data():
    if not NASA.exists():
        pytest.skip("shared data not present (../shared is absent)")
    spec = importlib.util.spec_from_file_location("fit_liion_ocv", ROOT / "scripts" / "fit_liion_ocv.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    r = mod.fit(NASA, 6)
    p = preset("liion")
    np.testing.assert_allclose(r["lambdas"], p["ocv_lambdas"], rtol=1e-9)
    assert r["monotone"] and r["rmse_v"] < 0.01
    assert OCV(BatteryParams(cells=1, **p)).monotone


def test_aging_command_on_nasa(tmp_path, capsys):
    if not NASA.exists():
        pytest.skip("shared data not present (../shared is absent)")
    out = tmp_path / "aging"
    assert main(["aging", "--data", str(NASA), "--out", str(out)]) == 0
    assert "25/50/75" in capsys.readouterr().out
    s = json.loads((out / "summary.json").read_text())
    assert (out / "fig06_voltage_cycles.png").exists() and (out / "fig07_capacity_soh.png").exists()
    assert len(s["cycles"]) == 168 and s["soh"][0] == 1.0
    assert s["capacity_ah"][-1] < 0.8 * s["capacity_ah"][0]  # MANIFEST: 1.86 -> 1.33 Ah
    by = {r["cycle"]: r for r in s["replays"]}
    assert sorted(by) == [1, 50, 100, 168]
    # the true time to 2.7 V shrinks with age
    t_true = [by[c]["soh_given"]["true_t_cut_s"] for c in (1, 50, 100, 168)]
    assert all(a > b for a, b in zip(t_true, t_true[1:]))
    for r in s["replays"]:
        for kind in ("soh_given", "soh_nominal"):
            assert [e["fraction"] for e in r[kind]["errors"]] == [0.25, 0.5, 0.75]
    # knowing the aged capacity helps late in the discharge of the most aged cycle
    late = lambda k: abs(by[168][k]["errors"][2]["error_s"])  # noqa: E731
    assert late("soh_given") < late("soh_nominal")
    assert main(["aging", "--data", str(NASA), "--cycles", "1,999"]) == 2
    assert "no cycle 999" in capsys.readouterr().err
