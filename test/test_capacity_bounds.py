"""battery.capacity_rel_std: the usable capacity's prior uncertainty, considered by the estimators that do
not learn it (ekf, coulomb) and propagated into the model predictor's FE bounds (issue 9, aged packs)."""
import numpy as np
import pytest

from uav_prognosis.core.ekf_adaptive import ResistanceEKF
from uav_prognosis.core.estimators import CoulombCounter
from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import Config
from uav_prognosis.core.pipeline import run_offline
from uav_prognosis.core.predictor_base import build_predictors

CFG = Config()


@pytest.fixture(scope="module")
def flights():
    # the aged pack of `evaluate`'s "aged" scenario, unknown to the estimator; and the nominal pack
    return {"aged": simulate_mission(CFG, Truth(soh=0.85, resistance_scale=1.3), seed=1),
            "nominal": simulate_mission(CFG, Truth(), seed=1)}


def _soc_run(est, m, until_s):
    for t, v, i in zip(m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist()):
        if t > until_s:
            break
        e = est.update(t, v, i)
        est.last_estimate = e if e is not None else getattr(est, "last_estimate", None)
    return est


def test_sensitivity_is_the_filters_own_response_to_a_capacity_error(flights):
    """ks0 is d(SoC estimate)/d(kappa): two default EKFs on the same flight, configured 3 % apart in
    capacity, differ by ks0 * (their kappa difference) -- through every voltage update in between."""
    m = flights["aged"]
    t = 0.6 * m.true_fe_s
    a = _soc_run(ResistanceEKF(CFG.battery, CFG.estimator, 1.0), m, t)
    b = _soc_run(ResistanceEKF(CFG.battery.replace(soh=0.97), CFG.estimator, 1.0), m, t)
    dk = 1.0 / 0.97 - 1.0  # kappa of the truth seen by a minus that seen by b (C_a / C_true - C_b / C_true)
    d_soc = (a.soc - b.soc) / (dk * 0.97 / 0.85)  # ... over the true capacity 0.85 C_0
    assert a.ks0 > 0.05  # the charge counted is ~0.5 of C_0: the voltage takes some of it back
    assert d_soc == pytest.approx(a.ks0, rel=0.15)
    # the model state carries it: the truth is SoC - ks0 (kappa - 1), a smaller capacity a lower SoC
    ms = a.model_state()
    var_k = CFG.battery.capacity_rel_std ** 2
    assert ms.cov[2, 2] == pytest.approx(var_k) and ms.cov[0, 2] == pytest.approx(-a.ks0 * var_k)
    assert ms.cov[0, 0] == pytest.approx(a.p00 + a.ks0 ** 2 * var_k)
    assert ms.kappa == 1.0 and ms.soc == a.soc  # the point estimate is the filter's, unchanged
    assert a.last_estimate.soc_var == pytest.approx(ms.cov[0, 0], rel=1e-9)  # and reported (as ekf_health's)
    # the node's battery_model_state numbers (built by hand, without the arrays) are the same
    assert a.model_state_row()[:10] == pytest.approx(ms.row()[:10], rel=1e-12, abs=1e-18)
    # Coulomb counting: exactly the charge counted over C_T0
    c = _soc_run(CoulombCounter(CFG.battery, CFG.estimator, 1.0), m, t)
    assert c.ks0 == pytest.approx(1.0 - c.soc, rel=1e-9)


def _model_preds(cfg, m):
    run = run_offline(cfg, m.t_s, m.voltage_v, m.current_a, estimator_kind="ekf", initial_soc=1.0,
                      predictors=build_predictors(cfg, ["model"]))
    return [p for p in run.predictions if p.accepted and p.fe_s is not None and 180.0 <= p.t_s < m.true_fe_s]


def test_fe_bounds_know_the_capacity_may_be_wrong(flights):
    """With the capacity as labelled, an aged pack (SoH 0.85, R x1.3) is inside the 90 % bounds; with the
    capacity taken as exact (capacity_rel_std 0) it is outside all of them.  The point FE is the same."""
    m = flights["aged"]
    exact = Config(battery=CFG.battery.replace(capacity_rel_std=0.0))
    honest, blind = _model_preds(CFG, m), _model_preds(exact, m)
    # (a wider sigma point may need a longer horizon: the same FE on a coarser grid)
    assert [p.fe_s for p in honest] == pytest.approx([p.fe_s for p in blind], rel=1e-5)
    fe = m.true_fe_s

    def cover(ps):
        return np.mean([p.extra["fe_lo_s"] <= fe <= p.extra["fe_hi_s"] for p in ps])
    assert cover(blind) < 0.2 and cover(honest) >= 0.8
    p = honest[len(honest) // 2]
    assert p.extra["capacity_rel_std"] == pytest.approx(CFG.battery.capacity_rel_std)
    assert p.extra["fe_capacity_std_s"] > 0.5 * (p.extra["fe_hi_s"] - p.extra["fe_lo_s"]) / (2 * 1.645)


def test_bounds_stay_sensible_on_the_pack_as_configured(flights):
    """The nominal pack: inside the bounds, the bounds wider than without the capacity term but not absurd."""
    m = flights["nominal"]
    exact = Config(battery=CFG.battery.replace(capacity_rel_std=0.0))
    honest, blind = _model_preds(CFG, m), _model_preds(exact, m)
    fe = m.true_fe_s
    assert all(p.extra["fe_lo_s"] <= fe <= p.extra["fe_hi_s"] for p in honest)
    w = [(p.extra["fe_hi_s"] - p.extra["fe_lo_s"]) / (fe - p.t_s) for p in honest]
    w0 = [(p.extra["fe_hi_s"] - p.extra["fe_lo_s"]) / (fe - p.t_s) for p in blind]
    assert np.median(w) > np.median(w0)
    assert np.median(w) < 1.0  # 2 x 1.645 x 0.12 ~ 0.4 of the remaining time from the capacity at the start


def test_the_prior_is_narrower_above_the_label(flights):
    """battery.capacity_rel_std_above: packs fade, few hold more than their label, so the capacity's
    considered prior is a split normal: against a symmetric one (above = below) the lower FE bound is the
    same, the upper one nearer the central FE, the central FE unchanged, and the aged pack stays inside."""
    b = CFG.battery
    assert b.capacity_rel_std_above < b.capacity_rel_std
    sym = Config(battery=b.replace(capacity_rel_std_above=b.capacity_rel_std))
    for name in ("aged", "nominal"):
        m = flights[name]
        split, even = _model_preds(CFG, m), _model_preds(sym, m)
        assert [p.fe_s for p in split] == pytest.approx([p.fe_s for p in even], rel=1e-5)
        # (the same lower bound; a narrower sigma point may need a shorter horizon: a finer grid, 1e-4 apart)
        assert [p.extra["fe_lo_s"] for p in split] == pytest.approx([p.extra["fe_lo_s"] for p in even], rel=1e-3)
        up = np.array([p.extra["fe_hi_s"] - p.fe_s for p in split])
        up_even = np.array([p.extra["fe_hi_s"] - p.fe_s for p in even])
        assert np.all(up <= up_even + 1e-6) and np.median(up / up_even) < 0.8
        fe = m.true_fe_s
        assert np.mean([p.extra["fe_lo_s"] <= fe <= p.extra["fe_hi_s"] for p in split]) >= (0.8 if name == "aged" else 1.0)
        p = split[len(split) // 2]
        assert p.extra["capacity_rel_std_above"] == pytest.approx(b.capacity_rel_std_above)
    # capped at the side below: a measured capacity (fit's 0.03) stays symmetric
    from uav_prognosis.core.model_predictor import capacity_above_ratio
    assert capacity_above_ratio(b.replace(capacity_rel_std=0.03)) == 1.0
    assert capacity_above_ratio(b) == pytest.approx(b.capacity_rel_std_above / b.capacity_rel_std)


def test_a_pack_a_little_above_its_label_stays_inside(flights):
    """The upper side is narrower, not absent: a pack 5 % above its label (the nominal flight, the estimator
    configured 5 % low) is inside the default bounds (measured 0.95 after minute 3) and outside the ones
    without an upper side (capacity_rel_std_above 0: 0.37); 8 % above (2 sigma) it is 0.42 with the default."""
    m = flights["nominal"]
    b = CFG.battery.replace(capacity_ah=CFG.battery.capacity_ah / 1.05)
    fe = m.true_fe_s

    def cover(cfg):
        return np.mean([p.extra["fe_lo_s"] <= fe <= p.extra["fe_hi_s"] for p in _model_preds(cfg, m)])
    assert cover(Config(battery=b)) >= 0.8
    assert cover(Config(battery=b.replace(capacity_rel_std_above=0.0))) < 0.5


def test_ekf_health_bounds_use_its_own_capacity_prior_not_capacity_rel_std(flights):
    """Documented, not consistent (README "Bounds that know the capacity may be wrong"): ekf_health learns the
    capacity, so its uncertainty is its own filter state -- prior ``estimator.health_initial_capacity_std``, which
    also sets its capacity gate -- and its bounds the model average of "as configured" and what it learnt; the
    considered ``battery.capacity_rel_std`` of the filters that do not learn it plays no part (replay says so
    when one is given)."""
    m = flights["aged"]
    until = 0.7 * m.true_fe_s
    sel = m.t_s <= until

    def preds(**health_over):
        cfg = CFG.with_overrides({"estimator": {"kind": "ekf_health", **health_over.pop("est", {})},
                                  "battery": health_over})
        run = run_offline(cfg, m.t_s[sel], m.voltage_v[sel], m.current_a[sel], estimator_kind="ekf_health",
                          initial_soc=1.0, predictors=build_predictors(cfg, ["model"]))
        return [(p.t_s, p.fe_s, p.extra.get("fe_lo_s"), p.extra.get("fe_hi_s")) for p in run.predictions]
    base = preds()
    assert len(base) >= 5 and all(x[2] is not None for x in base)
    assert preds(capacity_rel_std=0.0) == base and preds(capacity_rel_std=0.5) == base
    # what does act: its own prior
    assert preds(est={"health_initial_capacity_std": 0.3}) != base
