"""``fit``: recovers known parameters from a synthetic HPPC test; the real Nissan Leaf test; bad input."""
import json
import pathlib

import numpy as np
import pytest

from uav_prognosis.cli import main
from uav_prognosis.core.battery import LiPoBattery
from uav_prognosis.core.fitting import fit_ecm, model_voltage
from uav_prognosis.core.params import BatteryParams, load_config
from uav_prognosis.logs import read_log

LEAF = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "nissan_leaf" / \
    "NissanLeaf-cell-Low-Current-HPPC-25C-2.csv"


def synthetic_hppc(bp: BatteryParams, noise_v=0.002, seed=0):
    """1 Hz HPPC on the core's own model: 1C/30 s pulse, 40 s rest, 0.5C/10 s regen, 0.1 SoC step, rest."""
    c = bp.capacity_ah
    prof = [(0.0, 300)]
    while sum(i * d for i, d in prof) / 3600 < 0.9 * c:
        prof += [(c, 30), (0.0, 40), (-0.5 * c, 10), (c, 360), (0.0, 300)]
    i = np.concatenate([np.full(d, i) for i, d in prof])
    t = np.arange(len(i), dtype=float)
    bat = LiPoBattery(bp, soc0=1.0)
    v = np.empty(len(t))
    for k in range(len(t)):
        if k:
            bat.step(i[k - 1], 1.0)
        v[k] = bat.terminal_voltage(i[k])
    return t, v + noise_v * np.random.default_rng(seed).standard_normal(len(t)), i


def test_fit_recovers_known_parameters():
    bp = BatteryParams(cells=1, capacity_ah=2.0, r_int_ohm=0.030, r_d_ohm=0.020, c_d_f=2000.0)  # tau 40 s
    t, v, i = synthetic_hppc(bp)
    res = fit_ecm(t, v, i, order=6)
    drawn = float(np.sum(i[:-1] * np.diff(t)) / 3600)
    assert res.capacity_ah == pytest.approx(drawn, rel=1e-9)  # measured: charge drawn full -> end
    # SoC is referenced to this test's end, not to 3.0 V: the resistances and tau do not depend on it
    assert res.r_int_ohm == pytest.approx(0.030, rel=0.03)
    assert res.r_d_ohm == pytest.approx(0.020, rel=0.05)
    assert res.tau_s == pytest.approx(40.0, rel=0.05)
    assert res.rmse_v < 0.004 and res.monotone  # near the 2 mV noise (the SoC axis is remapped)
    # the OCV shape is the truth's over the range the test covered
    s = np.linspace(0.15, 1.0, 50)
    soc_true = 1.0 - (1.0 - s) * res.capacity_ah / bp.capacity_ah
    from uav_prognosis.core.battery import OCV
    np.testing.assert_allclose(OCV(res.battery_params(1)).voltage_array(s), OCV(bp).voltage_array(soc_true),
                               atol=0.01)


def test_fit_leaf_writes_a_config_replay_accepts(tmp_path, capsys):
    if not LEAF.exists():
        pytest.skip("shared data not present (../shared is absent)")
    out = tmp_path / "leaf.yaml"
    assert main(["fit", str(LEAF), "--out", str(out), "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    pc = s["per_cell"]
    # MANIFEST: 33 Ah nominal cell, 31.9 Ah discharged in this test
    assert pc["capacity_ah"] == pytest.approx(31.9, rel=0.01)
    assert 0 < pc["r_int_ohm"] < 0.01 and 0 < pc["r_d_ohm"] < 0.01 and 1 < pc["tau_s"] < 3000
    assert s["rmse_v"] < 0.025 and s["monotone"]
    cfg = load_config(out)  # the config format of core/params.py
    assert cfg.battery.capacity_ah == pytest.approx(pc["capacity_ah"]) and cfg.battery.cells == 1
    # a measured capacity comes with its (smaller) prior std; one given on the command line stays the label's
    assert cfg.battery.capacity_rel_std == 0.03 < BatteryParams().capacity_rel_std
    # the YAML reproduces the fit through the core's own model code
    log = read_log(LEAF)
    soc = 1.0 - (np.r_[0, np.cumsum(log.current_a[:-1] * np.diff(log.t_s))] / 3600
                 - np.min(np.r_[0, np.cumsum(log.current_a[:-1] * np.diff(log.t_s))] / 3600)) / pc["capacity_ah"]
    vm = model_voltage(cfg.battery, log.t_s, log.current_a, soc0=soc[0])
    assert np.sqrt(np.mean((vm - log.voltage_v) ** 2)) == pytest.approx(s["rmse_v"], rel=1e-3)
    # and replay takes it
    assert main(["replay", str(LEAF), "--config", str(out), "--format", "lab", "--json"]) == 0
    r = json.loads(capsys.readouterr().out)
    assert r["parameters"]["battery"]["r_int_ohm"] == pytest.approx(pc["r_int_ohm"])


def test_fit_bad_inputs(tmp_path, capsys):
    p = tmp_path / "charge.csv"
    t = np.arange(400.0)
    np.savetxt(p, np.column_stack([t, 3.6 + t * 1e-4, np.full(400, -2.0)]), delimiter=",",
               header="time_s,voltage_v,current_a", comments="")
    assert main(["fit", str(p)]) == 2
    err = capsys.readouterr().err
    errors = [ln for ln in err.splitlines() if ln.startswith("error:")]
    assert len(errors) == 1 and "draws no net charge" in errors[0] and "Traceback" not in err
    p2 = tmp_path / "cc.csv"
    bp = BatteryParams(cells=1, capacity_ah=2.0)
    tt = np.arange(3000.0)
    vv = model_voltage(bp, tt, np.full(3000, 2.0))
    np.savetxt(p2, np.column_stack([tt, vv, np.full(3000, 2.0)]), delimiter=",",
               header="time_s,voltage_v,current_a", comments="")
    assert main(["fit", str(p2), "--order", "4"]) == 2  # constant current: R_int is not identifiable
    err = capsys.readouterr().err
    assert "pulse-discharge or HPPC test is needed" in err and "Traceback" not in err


def test_fit_ros_params_file_configures_the_nodes(tmp_path, capsys):
    """The --ros-params file, given to a node as --params-file, sets its battery model."""
    pytest.importorskip("rclpy")
    import os

    import rclpy

    from uav_prognosis.nodes.battery_estimator import BatteryEstimatorNode
    from uav_prognosis.nodes.prognosis import PrognosisNode
    bp = BatteryParams(cells=1, capacity_ah=2.0, r_int_ohm=0.030, r_d_ohm=0.020, c_d_f=2000.0)
    t, v, i = synthetic_hppc(bp)
    csv = tmp_path / "hppc.csv"
    np.savetxt(csv, np.column_stack([t, v, i]), delimiter=",", header="time_s,voltage_v,current_a", comments="")
    ros_file, cfg_file = tmp_path / "ros.yaml", tmp_path / "cfg.yaml"
    assert main(["fit", str(csv), "--pack-cells", "3", "--ros-params", str(ros_file), "--out", str(cfg_file)]) == 0
    capsys.readouterr()
    want = load_config(cfg_file).battery
    ctx = rclpy.Context()
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    rclpy.init(context=ctx, domain_id=40 + os.getpid() % 20, args=["x", "--ros-args", "--params-file", str(ros_file)])
    try:
        for cls in (BatteryEstimatorNode, PrognosisNode):
            node = cls(context=ctx)
            try:
                got = node.logic.cfg.battery
                assert got.cells == 3 and got == want
            finally:
                node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)


def test_block_fit_equals_the_whole_log_fit_on_the_real_hppc_test():
    """A long test is fitted block by block (bounded memory; core/fitting.py): on the real Nissan Leaf
    HPPC test, in blocks of 1,000 and 777 rows, the answer is the one-shot fit's (the same minimiser:
    only rounding differs, far below the fit's own uncertainty), SoC and model voltage included."""
    if not LEAF.exists():
        pytest.skip("shared data not present (../shared is absent)")
    log = read_log(LEAF)
    whole = fit_ecm(log.t_s, log.voltage_v, log.current_a)
    assert len(log) > 10_000
    by_rows = {}
    for rows in (1000, 777):
        by_rows[rows] = b = fit_ecm(log.t_s, log.voltage_v, log.current_a, chunk_rows=rows)
        assert b.capacity_ah == whole.capacity_ah and b.samples == whole.samples
        for k in ("r_int_ohm", "r_d_ohm", "c_d_f", "tau_s", "lambda_ln", "rmse_v", "max_abs_error_v",
                  "rmse_from_full_v"):
            assert getattr(b, k) == pytest.approx(getattr(whole, k), rel=1e-8), k
        np.testing.assert_allclose(b.lambdas, whole.lambdas, rtol=0, atol=1e-7)
        np.testing.assert_array_equal(b.soc, whole.soc)  # the carried charge sum: the same numbers
        np.testing.assert_allclose(b.v_model, whole.v_model, rtol=0, atol=1e-9)
    lean = fit_ecm(log.t_s, log.voltage_v, log.current_a, chunk_rows=1000, keep_series=False)
    assert lean.soc is None and lean.v_model is None
    assert (lean.r_int_ohm, lean.lambdas) == (by_rows[1000].r_int_ohm, by_rows[1000].lambdas)


def _resampled_leaf_csv(path, rows: int) -> None:
    """The real HPPC test resampled onto ``rows`` evenly spaced samples (current held, voltage
    interpolated): an HPPC-type log of any length, in the plain csv format."""
    log = read_log(LEAF)
    t = np.linspace(log.t_s[0], log.t_s[-1], rows)
    i = log.current_a[np.clip(np.searchsorted(log.t_s, t, side="right") - 1, 0, len(log) - 1)]
    np.savetxt(path, np.column_stack([t, np.interp(t, log.t_s, log.voltage_v), i]), fmt="%.4f,%.5f,%.3f",
               header="time_s,voltage_v,current_a", comments="")


@pytest.mark.skipif(not pathlib.Path("/proc/self/status").exists(), reason="needs Linux /proc for the peak memory")
def test_fit_memory_grows_by_under_40_bytes_per_row(tmp_path):
    """issue 12's 10-million-row bound for ``fit``: 600,000 rows against 300,000 of an HPPC-type log;
    the log's three float64 columns (24 bytes a row) are all that may grow with it (measured 23; the
    one-shot fit took about 460 bytes a row)."""
    if not LEAF.exists():
        pytest.skip("shared data not present (../shared is absent)")
    from test_log_sources import _peak_rss_kb
    rss = {}
    for rows in (300_000, 600_000):
        p = tmp_path / f"hppc_{rows}.csv"
        _resampled_leaf_csv(p, rows)
        rss[rows] = _peak_rss_kb(["fit", str(p), "--out", str(tmp_path / f"m{rows}.yaml")])
        assert "capacity_ah" in (tmp_path / f"m{rows}.yaml").read_text()
        p.unlink()
    per_row = (rss[600_000] - rss[300_000]) * 1024 / 300_000
    print(f"peak RSS {rss} KiB: {per_row:.1f} bytes per row")
    assert per_row < 40, f"fit: {per_row:.1f} bytes per row (peak RSS {rss} KiB)"


def test_fit_files_are_readable_like_any_file_the_user_writes(tmp_path, capsys):
    """`fit --out/--ros-params` replace the file in one step; the new file has the mode the umask gives
    (a temporary file's 0600 made a params file the vehicle's service user could not read), and no
    temporary file is left beside it."""
    import os
    import stat
    bp = BatteryParams(cells=1, capacity_ah=2.0, r_int_ohm=0.030, r_d_ohm=0.020, c_d_f=2000.0)
    t, v, i = synthetic_hppc(bp)
    csv = tmp_path / "hppc.csv"
    np.savetxt(csv, np.column_stack([t, v, i]), delimiter=",", header="time_s,voltage_v,current_a", comments="")
    out = tmp_path / "out"
    out.mkdir()
    (out / "cfg.yaml").write_text("old\n")
    old = os.umask(0o022)
    try:
        assert main(["fit", str(csv), "--out", str(out / "cfg.yaml"), "--ros-params", str(out / "ros.yaml")]) == 0
    finally:
        os.umask(old)
    capsys.readouterr()
    for name in ("cfg.yaml", "ros.yaml"):
        assert stat.S_IMODE((out / name).stat().st_mode) == 0o644, name
    assert sorted(p.name for p in out.iterdir()) == ["cfg.yaml", "ros.yaml"]
    assert load_config(out / "cfg.yaml").battery.capacity_ah > 0
