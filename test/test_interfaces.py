"""The estimator and predictor protocols: one registry each, whole-state carry, label-identified predictors."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from uav_prognosis.core.baselines import Px4StyleBaseline
from uav_prognosis.core.estimator_base import (
    ESTIMATOR_KINDS,
    EstimatorBase,
    ModelState,
    estimator_column,
    estimator_kinds,
    estimator_label,
    make_estimator,
)
from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import Config, EstimatorParams
from uav_prognosis.core.pipeline import run_offline
from uav_prognosis.core.predictor_base import PREDICTORS, build_predictors
from uav_prognosis.core.prognosis import svt_soc

KINDS = estimator_kinds()
#: every estimator class the registry can build: the kinds, and kind "ekf" with adapt_resistance
VARIANTS = [(k, {}) for k in KINDS] + [("ekf", {"adapt_resistance": True})]


def _cli_choices(command: str, option: str):
    from uav_prognosis.cli import build_parser
    ap = build_parser()
    sub = next(a for a in ap._actions if a.dest == "command").choices[command]
    return tuple(next(a for a in sub._actions if option in a.option_strings).choices)


def test_one_registry_feeds_factory_config_cli_and_labels():
    assert KINDS == ("ekf", "coulomb", "ekf_health")
    field = {f.name: f for f in dataclasses.fields(EstimatorParams)}["kind"]
    assert tuple(field.metadata["choices"]) == KINDS
    assert _cli_choices("evaluate", "--estimator") == KINDS
    labels = {estimator_label(k) for k in KINDS}
    columns = {estimator_column(k) for k in KINDS}
    assert len(labels) == len(columns) == len(KINDS)
    assert estimator_column("ekf") == "soc_ekf" and estimator_column("coulomb") == "soc_cc"
    cfg = Config()
    for k in KINDS:
        e = make_estimator(cfg.battery, cfg.estimator, k)
        assert isinstance(e, EstimatorBase) and e.kind == k and callable(ESTIMATOR_KINDS[k].load())
        assert isinstance(e.model_state(), ModelState)
    with pytest.raises(ValueError, match="allowed 'ekf', 'coulomb', 'ekf_health'"):
        make_estimator(cfg.battery, cfg.estimator, "ukf")


@pytest.fixture(scope="module")
def flight():
    cfg = Config().with_overrides({"mission": {"max_time_s": 240.0}})
    m = simulate_mission(cfg, Truth(soh=0.85, resistance_scale=1.3), seed=4)
    return m.t_s, m.voltage_v, m.current_a


@pytest.mark.parametrize("kind,over", VARIANTS)
def test_state_restore_carries_everything(kind, over, flight):
    """An estimator rebuilt from state() mid-flight continues bit for bit as the original."""
    t, v, i = (a.tolist() for a in flight)
    cfg = Config().with_overrides({"estimator": over})
    a = make_estimator(cfg.battery, cfg.estimator, kind, 0.95)
    half = len(t) // 2 + 17  # mid-block for ekf_health
    for k in range(half):
        a.update(t[k], v[k], i[k])
    b = make_estimator(cfg.battery, cfg.estimator, kind)
    b.restore(a.state())
    st = a.state()
    for k in range(half, len(t)):
        ea, eb = a.update(t[k], v[k], i[k]), b.update(t[k], v[k], i[k])
        assert ea == eb, k
    assert a.model_state().__dict__.keys() == b.model_state().__dict__.keys()
    ma, mb = a.model_state(), b.model_state()
    assert ma.soc == mb.soc and np.array_equal(ma.cov, mb.cov) and ma.kappa == mb.kappa
    assert b.state()["values"] == a.state()["values"] and st != a.state()  # a deep copy, not a view


def test_health_model_state_learns_the_aged_pack(flight):
    t, v, i = flight
    cfg = Config()
    e = make_estimator(cfg.battery, cfg.estimator, "ekf_health")
    for a, b, c in zip(t.tolist(), v.tolist(), i.tolist()):
        e.update(a, b, c)
    ms = e.model_state()
    assert ms.capacity_estimated and ms.kappa_prior_std == cfg.estimator.health_initial_capacity_std
    assert ms.rho > 1.15 and ms.capacity_ah == pytest.approx(cfg.battery.capacity_total_ah / ms.kappa)
    assert ms.soc_nominal is not None and ms.cov.shape == (3, 3) and ms.cov[2, 2] > 0
    plain = make_estimator(cfg.battery, cfg.estimator, "ekf").model_state()
    assert not plain.capacity_estimated and plain.rho == plain.kappa == 1.0


def test_change_of_kind_carries_the_common_state(flight):
    t, v, i = (a.tolist() for a in flight)
    cfg = Config()
    a = make_estimator(cfg.battery, cfg.estimator, "ekf", 0.9)
    for k in range(2000):
        a.update(t[k], v[k], i[k])
    b = make_estimator(cfg.battery, cfg.estimator, "ekf_health")
    b.restore(a.state_with_common())
    assert b.soc == pytest.approx(a.soc) and b.v_d == a.v_d and b.t_last == a.t_last and b.samples == a.samples
    assert b.p00 == a.p00


def test_predictors_by_label_and_px4_through_the_adapter(tmp_path):
    """Every registered predictor builds by label, tags its predictions with it; the PX4-style
    baseline through the adapter gives what the baseline gives run on its own."""
    from uav_prognosis.core.power_profile import PowerProfile, write_power_profile
    cfg = Config().with_overrides({"mission": {"max_time_s": 600.0}})
    m = simulate_mission(cfg, seed=2)
    write_power_profile(tmp_path / "p.csv", m.t_s, m.current_true_a * m.voltage_true_v)
    labels = ["wls1", "wls2", "wls3", "model", "model_profile", "px4"]
    assert {"wls", "model", "model_profile", "px4"} == set(PREDICTORS)
    preds = build_predictors(cfg, labels, power_profile=PowerProfile.from_csv(tmp_path / "p.csv"))
    assert [p.label for p in preds] == labels
    run = run_offline(cfg, m.t_s, m.voltage_v, m.current_a, predictors=preds)
    got = {lab: [p for p in run.predictions if p.extra["predictor"] == lab] for lab in labels}
    n = len(got["wls1"])
    assert n >= 9 and all(len(got[lab]) == n for lab in labels)  # every minute
    assert all(p.method == "wls" and p.order == 3 for p in got["wls3"])
    base = Px4StyleBaseline(cfg.battery, svt_soc(cfg.battery, cfg.prognosis),
                            first_prediction_s=cfg.prognosis.update_period_s)
    for a, b, c in zip((m.t_s - m.t_s[0]).tolist(), m.voltage_v.tolist(), m.current_a.tolist()):
        base.update(a, b, c)
    assert [(p.t_s, p.fe_s, p.soc) for p in got["px4"]] == [(p.t_s, p.fe_s, p.soc) for p in base.predictions]
    with pytest.raises(ValueError, match="allowed"):
        build_predictors(cfg, ["wls2", "kalman"])
    with pytest.raises(ValueError, match="power profile"):
        build_predictors(cfg, ["model_profile"])


@pytest.mark.parametrize("kind,over", VARIANTS)
def test_node_reconfigure_carries_the_whole_state(kind, over, flight):
    """A run-time parameter change in battery_estimator (ignore_present) rebuilds the estimator from
    its whole state: every estimate after the change equals the estimate without it."""
    pytest.importorskip("rclpy")
    from uav_prognosis import ros_conversions as conv
    from uav_prognosis.nodes.base import ThrottledWarnings
    from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings
    cfg = Config().with_overrides({"estimator": {"kind": kind, **over}})
    t, v, i = flight
    msgs = [conv.sim_battery_state(1_700_000_000_000_000_000 + conv.s_to_ns(a), b, c, 4, "pack", 11.0)
            for a, b, c in zip(t.tolist(), v.tolist(), i.tolist())]
    runs = []
    for change in (False, True):
        logic = EstimatorLogic(cfg, EstimatorSettings(), ThrottledWarnings(lambda s: None))
        out = []
        for k, m in enumerate(msgs):
            if change and k == len(msgs) // 2 + 7:
                logic.reconfigure(cfg, EstimatorSettings(ignore_present=True))
            e = logic.on_battery_state(m, lambda: 0)
            out.append((e.msg.percentage, e.msg.capacity, e.v_model_v))
        runs.append((out, logic.estimator.state()["values"]))
    assert runs[0][0] == runs[1][0]
    assert runs[0][1] == runs[1][1]


@pytest.mark.parametrize("kind,over", VARIANTS)
def test_state_fields_list_every_attribute_that_moves(kind, over, flight):
    """Whatever changes while the estimator runs must be in its STATE_FIELDS (or state() loses it);
    attributes that only hold configuration may stay out (a rebuild takes them from the new one)."""
    t, v, i = (a.tolist() for a in flight)
    cfg = Config().with_overrides({"estimator": over})
    e = make_estimator(cfg.battery, cfg.estimator, kind, 0.9)
    fresh = dict(vars(make_estimator(cfg.battery, cfg.estimator, kind, 0.9)))
    for k in range(len(t)):
        e.update(t[k], v[k], i[k])
    # caches recomputed from the step and the configuration (and the innovation gate's OCV linearisation)
    derived = {"_n_dt", "_n_a", "_g_upd", "_g_n", "_g_s", "_g_e", "_g_c0", "_last_gain", "_last_proj"}
    moved = {k for k, x in vars(e).items() if k not in derived and not _same_value(x, fresh.get(k))}
    listed = set(e.STATE_FIELDS) | set(EstimatorBase._BASE_FIELDS)
    assert moved <= listed, sorted(moved - listed)


def _same_value(a, b) -> bool:
    if not isinstance(a, (int, float, str, type(None), dict, list, tuple)):
        return True  # an object built from the configuration (the OCV, the parameters)
    try:
        return bool(a == b) or (a != a and b != b)
    except Exception:
        return a is b
