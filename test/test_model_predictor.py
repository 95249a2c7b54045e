"""The model-based predictor (core/model_predictor.py) against independent computations."""
import math

import numpy as np
import pytest
from scipy.integrate import quad

from uav_prognosis.core.battery import LiPoBattery
from uav_prognosis.core.estimator_base import configured_model_state, make_estimator
from uav_prognosis.core.load import AverageForecast, LoadTracker, ProfileForecast
from uav_prognosis.core.model_predictor import ModelPredictor
from uav_prognosis.core.params import Config, ParameterError
from uav_prognosis.core.power_profile import PowerProfile, write_power_profile
from uav_prognosis.core.predictor_base import PredictContext
from uav_prognosis.core.prognosis import svt_soc

CFG = Config()
SVT = svt_soc(CFG.battery, CFG.prognosis)


def _Est(soc, v_d=0.0, var=0.0):
    """A plain-EKF-like state: SoC, V_d and its variance (no health states)."""
    return configured_model_state(soc, var, v_d)


def _ctx(state, load):
    """The prediction context of an estimator (its model_state()) or of a model state."""
    ms = state.model_state() if hasattr(state, "model_state") else state
    return PredictContext(ms.soc, ms.soc_var, ms, load)


def _tracker(power_w, seconds=300.0, noise=0.0, seed=0):
    tr = LoadTracker()
    rng = np.random.default_rng(seed)
    for k in range(int(seconds * 10)):
        tr.add(k * 0.1, 15.0, (power_w + noise * rng.normal()) / 15.0)
    return tr


def test_the_lowest_load_bin_is_left_out_so_one_sample_of_the_takeoff_bin_does_not_move_it():
    """At 1 Hz the first 10 s bin holds the ground idle and the take-off ramp: as a mean over its samples it
    moved with one of them more or less (phantom3_0: the FE a minute later by 1.2 %). From four bins on the
    mean power leaves out the lowest bin (never the highest: a power too low is the unsafe error)."""
    def tracker(drop=None):
        tr = LoadTracker()
        p = [10.0, 10.0, 14.0, 45.0, 157.0, 172.0, 172.0, 163.0, 160.0] + [150.0] * 52
        for k, pw in enumerate(p):
            if k != drop:
                tr.add(k + 0.1, 15.0, pw / 15.0)
        return tr
    mu = tracker().stats(600.0)[0]
    assert mu == pytest.approx(150.0, abs=1e-9)  # bins 1..5 and the open one
    assert all(tracker(k).stats(600.0)[0] == mu for k in range(1, 9))
    high = LoadTracker()
    for k, pw in enumerate([150.0] * 40 + [300.0] * 10 + [150.0] * 11):
        high.add(k + 0.1, 15.0, pw / 15.0)
    assert high.stats(600.0)[0] > 150.0  # a high bin stays in
    few = LoadTracker()
    for k, pw in enumerate([10.0] * 10 + [150.0] * 15):
        few.add(k + 0.1, 15.0, pw / 15.0)
    assert few.stats(600.0)[0] == pytest.approx((10.0 + 150.0 + 150.0) / 3)  # three bins: all kept


def test_one_wrong_sample_in_a_1hz_bin_barely_moves_it():
    """A bin's power is the mean of its samples without their lowest and highest (from five): at 1 Hz one
    sample is a tenth of a 10 s bin (a halved current there moved the minute-1 mean power by 1 %); at any
    rate add_many equals add one by one."""
    rng = np.random.default_rng(0)
    p = 150.0 + rng.normal(0.0, 3.0, 61)

    def tracker(pw, many=False):
        tr = LoadTracker()
        t = np.arange(len(pw)) + 0.1
        if many:
            tr.add_many(t[:25], np.full(25, 15.0), pw[:25] / 15.0)
            tr.add_many(t[25:], np.full(len(pw) - 25, 15.0), pw[25:] / 15.0)
        else:
            for a, x in zip(t.tolist(), pw.tolist()):
                tr.add(a, 15.0, x / 15.0)
        return tr
    mu = tracker(p).stats(600.0)[0]
    bad = p.copy()
    bad[33] *= 0.5
    assert abs(tracker(bad).stats(600.0)[0] - mu) / mu < 0.002  # (the plain bin mean: 0.8 %)
    for pw in (p, bad):
        one, many = tracker(pw), tracker(pw, many=True)
        assert one.values().tolist() == many.values().tolist()
        assert one.window_mean() == many.window_mean()


def test_constant_power_without_resistance_matches_the_energy_integral():
    bp = CFG.battery.replace(r_int_ohm=0.0, r_d_ohm=1e-9)
    mp = ModelPredictor(bp, CFG.prognosis, SVT, AverageForecast(), grid_steps=400)
    p_w, s0 = 400.0, 0.8
    pred = mp.predict(100.0, _ctx(_Est(s0), _tracker(p_w)))
    cap_as = 3600 * bp.capacity_total_ah
    # dSoC/dt = -P / (C OCV(SoC))  =>  t = C / P * integral OCV(s) ds from SVT to s0
    t_ref = cap_as / p_w * quad(lambda s: mp.ocv.voltage(s), SVT, s0)[0]
    assert pred.accepted and pred.method == "model"
    assert pred.rmt_s == pytest.approx(t_ref, rel=2e-3)


def test_constant_power_matches_the_truth_model_with_resistance():
    bp = CFG.battery
    p_w, s0 = 380.0, 0.9
    b = LiPoBattery(bp, soc0=s0)
    t, dt = 0.0, 0.1
    b.v_d = bp.r_d_ohm * b.current_for_power(p_w)  # start with V_d settled, as the model assumes
    while b.soc > SVT:
        b.step(b.current_for_power(p_w), dt)
        t += dt
    mp = ModelPredictor(bp, CFG.prognosis, SVT, AverageForecast())
    pred = mp.predict(0.0, _ctx(_Est(s0, v_d=bp.r_d_ohm * p_w / 15.0), _tracker(p_w)))
    assert pred.fe_s == pytest.approx(t, rel=3e-3)
    lo, hi = pred.extra["fe_lo_s"], pred.extra["fe_hi_s"]
    assert lo <= pred.fe_s <= hi


def test_profile_forecast_follows_a_power_step_and_bounds_widen_with_uncertainty(tmp_path):
    bp = CFG.battery
    # 300 W for 10 min, then 500 W: the profile forecast must end earlier than 300 W held
    t = np.arange(0, 4000, 1.0)
    p = np.where(t < 600, 300.0, 500.0)
    f = tmp_path / "plan.csv"
    write_power_profile(f, t, p)
    prof = PowerProfile.from_csv(f)
    assert prof.mean_power(0, 600) == pytest.approx(300.0, rel=1e-3)
    mp_avg = ModelPredictor(bp, CFG.prognosis, SVT, AverageForecast())
    mp_pro = ModelPredictor(bp, CFG.prognosis, SVT, ProfileForecast(prof, rescale=False))
    tr = _tracker(300.0)
    a = mp_avg.predict(300.0, _ctx(_Est(0.8), tr))
    b = mp_pro.predict(300.0, _ctx(_Est(0.8), tr))
    assert b.fe_s < a.fe_s
    assert b.extra["forecast"] == "profile" and a.extra["forecast"] == "average"
    narrow = mp_avg.predict(300.0, _ctx(_Est(0.8, var=1e-6), tr))
    wide = mp_avg.predict(300.0, _ctx(_Est(0.8, var=4e-4), tr))
    assert wide.extra["fe_hi_s"] - wide.extra["fe_lo_s"] > narrow.extra["fe_hi_s"] - narrow.extra["fe_lo_s"]
    noisy = mp_avg.predict(300.0, _ctx(_Est(0.8, var=1e-6), _tracker(300.0, noise=80.0)))
    assert noisy.extra["fe_hi_s"] - noisy.extra["fe_lo_s"] > narrow.extra["fe_hi_s"] - narrow.extra["fe_lo_s"]


def test_health_states_move_the_prediction():
    est = make_estimator(CFG.battery, CFG.estimator, "ekf_health")
    est.update(0.0, 15.5, 25.0)
    mp = ModelPredictor(CFG.battery, CFG.prognosis, SVT, AverageForecast())
    tr = _tracker(380.0)
    base = mp.predict(60.0, _ctx(est, tr)).rmt_s
    est.kappa = 1.0 / 0.85  # the filter found 15 % less capacity, and is sure of it
    est.p33 = 0.01 ** 2
    aged = mp.predict(60.0, _ctx(est, tr))
    assert aged.rmt_s == pytest.approx(0.85 * base, rel=0.02)
    assert aged.extra["p_as_configured"] < 1e-6
    # a 3 % difference the filter is unsure of (sd 8 %): mostly the configured capacity is kept
    est.kappa, est.p33 = 1.03, 0.08 ** 2
    unsure = mp.predict(60.0, _ctx(est, tr))
    assert unsure.extra["p_as_configured"] > 0.5
    assert abs(unsure.rmt_s - base) < 0.5 * abs(base / 1.03 - base)
    plain = ModelPredictor(CFG.battery, CFG.prognosis, SVT, AverageForecast(), p_nominal=0.0)
    assert plain.predict(60.0, _ctx(est, tr)).rmt_s == pytest.approx(base / 1.03, rel=0.01)


def test_as_configured_hypothesis_takes_the_conditional_soc():
    """H0 ("pack as configured") starts from the health filter's SoC conditioned on kappa = 1, H1
    from its own; the state predicted from is their mixture by P(H0 | data)."""
    est = make_estimator(CFG.battery, CFG.estimator, "ekf_health")
    est.update(0.0, 15.5, 25.0)
    mp = ModelPredictor(CFG.battery, CFG.prognosis, SVT, AverageForecast())
    tr = _tracker(380.0)
    est.soc, est.kappa, est.p33 = 0.7, 1.0, 0.05 ** 2  # H1 says nothing against H0
    same = mp.predict(60.0, _ctx(est, tr))
    assert same.soc == pytest.approx(0.7)
    # kappa 1.05 and correlated with the SoC: given kappa = 1 the pack reads 0.1 lower
    est.kappa, est.p33, est.p00, est.kappa_free = 1.05, 0.05 ** 2, 0.02, True
    est.p03 = 0.1 / 0.05 * est.p33
    assert est.model_state().soc_nominal == pytest.approx(0.6)
    low = mp.predict(60.0, _ctx(est, tr))
    w = low.extra["p_as_configured"]
    assert w > 0.5
    assert low.soc == pytest.approx(w * 0.6 + (1.0 - w) * 0.7, abs=1e-9)
    assert low.rmt_s < 0.95 * same.rmt_s
    est.kappa, est.p33, est.p03 = 1.0 / 0.85, 0.01 ** 2, 0.0  # clearly aged: H0 is out, its SoC with it
    aged = mp.predict(60.0, _ctx(est, tr))
    assert aged.extra["p_as_configured"] < 1e-6 and aged.soc == pytest.approx(0.7, abs=1e-6)


def test_below_the_svt_and_without_load():
    mp = ModelPredictor(CFG.battery, CFG.prognosis, SVT, AverageForecast())
    p = mp.predict(50.0, _ctx(_Est(SVT - 0.01), _tracker(300.0)))
    assert p.accepted and p.fe_s == 50.0 and p.rmt_s == 0.0
    p = mp.predict(50.0, _ctx(_Est(0.8), LoadTracker()))
    assert not p.accepted and p.reason == "no_load"


@pytest.mark.parametrize("text, match", [
    ("t_s,power_w\n0,100\n0,200\n", "strictly increasing"),
    ("t_s,power_w\n0,100\n1,-5\n", ">= 0"),
    ("time,watts\n0,100\n", "header"),
    ("t_s,power_w\n0,abc\n", "numbers"),
    ("# only a comment\n", "no rows"),
])
def test_bad_profile_files_are_refused(tmp_path, text, match):
    f = tmp_path / "p.csv"
    f.write_text(text)
    with pytest.raises(ParameterError, match=match):
        PowerProfile.from_csv(f)
    with pytest.raises(ParameterError, match="power profile"):
        PowerProfile.from_csv(tmp_path / "missing.csv")


def test_profile_without_header_and_energy_past_the_end(tmp_path):
    f = tmp_path / "p.csv"
    f.write_text("0,100\n10,300\n")
    prof = PowerProfile.from_csv(f)
    assert prof.energy(10.0) == pytest.approx(2000.0)  # trapezoid of a linear ramp
    assert prof.energy(20.0) == pytest.approx(2000.0 + 3000.0)  # last value held
    assert math.isclose(prof.mean_power(0, 10), 200.0)


def test_prognosis_node_logic_runs_the_model_predictor_on_an_aged_pack():
    """battery_estimator (ekf_health) -> prognosis (model.enabled) logic, no DDS: the model's
    predictions come out on ~/prediction with bounds, the WLS ones keep theirs, and the model
    finds the aged pack's FE that the configured capacity alone would miss."""
    pytest.importorskip("rclpy")
    import json

    from uav_prognosis import ros_conversions as conv
    from uav_prognosis.core.mission import Truth, simulate_mission
    from uav_prognosis.nodes.base import ThrottledWarnings
    from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings
    from uav_prognosis.nodes.prognosis import PrognosisLogic, PrognosisSettings

    # the simulated pack's OCV is the model's own (OCV error 5 mV rather than the lipo preset's 10 mV):
    # the capacity may be learned within minutes
    cfg = CFG.with_overrides({"estimator": {"kind": "ekf_health"}, "battery": {"ocv_error_v": 0.005}})
    m = simulate_mission(cfg, Truth(soh=0.85, resistance_scale=1.3), seed=0)
    quiet = ThrottledWarnings(lambda s: None)
    est = EstimatorLogic(cfg, EstimatorSettings(), quiet)
    pro = PrognosisLogic(cfg, PrognosisSettings(model_enabled=True), quiet)
    t0 = 1_700_000_000 * conv.NS_PER_S
    preds, bounds = [], []
    for k in range(0, len(m), 10):  # 10 Hz
        msg = conv.sim_battery_state(t0 + int(m.t_s[k] * 1e9), m.voltage_v[k], m.current_a[k], 4, "b", 11.0)
        for topic, out in est.messages(msg, lambda: t0):
            if topic != "battery_estimate":
                continue
            for ptopic, pout in pro.messages(out, lambda: t0):
                if ptopic == "~/prediction":
                    preds.append(json.loads(pout.data))
                elif ptopic == "~/flight_endurance_bounds":
                    bounds.append(list(pout.data))
    fe = m.true_fe_s
    model = [p for p in preds if p["method"] == "model" and p["fe_s"] is not None]
    wls = [p for p in preds if p["method"] == "wls" and p["fe_s"] is not None]
    assert model and wls and bounds
    assert all(p["fe_lo_s"] <= p["fe_s"] <= p["fe_hi_s"] for p in model + wls)
    assert all(lo <= f <= hi for lo, f, hi in bounds)
    late = [p for p in model if 0.5 * fe <= p["t_s"] < fe]
    assert late and max(abs(p["fe_s"] - fe) / fe for p in late) < 0.05
    assert pro.diagnostic()[2]["soh"] == pytest.approx(0.85, abs=0.04)


def test_replay_selects_the_model_predictor(tmp_path):
    """``replay --power-profile`` adds the model_profile predictor beside WLS 1/2 and the model
    (the profile one within 2 % from minute 5 on a noiseless flight); without it replay runs WLS
    1/2 and the model, the default (primary) predictor."""
    import json

    from uav_prognosis.cli import main
    from uav_prognosis.core.mission import simulate_mission
    from uav_prognosis.core.prognosis import prediction_label

    m = simulate_mission(CFG, None, seed=0, noise=False)
    k = np.arange(0, len(m), 50)  # 2 Hz is plenty here
    log = tmp_path / "flight.csv"
    np.savetxt(log, np.column_stack([m.t_s[k], m.voltage_v[k], m.current_a[k]]), delimiter=",",
               header="time_s,voltage_v,current_a", comments="")
    plan = tmp_path / "plan.csv"
    write_power_profile(plan, m.t_s, m.current_true_a * m.voltage_true_v)
    import contextlib
    import io
    for args, want in ((["--model", "--power-profile", str(plan)], {"wls1", "wls2", "model", "model_profile"}),
                       ([], {"wls1", "wls2", "model"})):
        buf = io.StringIO()
        with contextlib.redirect_stdout(buf):
            assert main(["replay", str(log), "--format", "csv", "--cells", "4", "--capacity-ah", "11",
                         "--initial-soc", "1.0", "--json", *args]) == 0
        s = json.loads(buf.getvalue())
        assert {prediction_label(p) for p in s["predictions"]} == want
        assert s["default_predictor"] == "model" and all(p["primary"] == (p["predictor"] == "model")
                                                         for p in s["predictions"])
        if args:
            prof = [p for p in s["predictions"] if p.get("predictor") == "model_profile" and p["fe_s"]]
            late = [p for p in prof if p["t_s"] >= 300]
            assert late and max(abs(p["fe_s"] - m.true_fe_s) for p in late) < 0.02 * m.true_fe_s
