"""estimator.capacity_evidence (opt-in, off by default): the capacity measured in flight from the OCV-derived
SoC drop against the charge counted between windows at comparable load (core/capacity_evidence.py), for the
model predictor's drain rate and bounds only -- never the filter's SoC, gain or events."""
import copy

import pytest

from uav_prognosis.core.ekf_adaptive import ResistanceEKF
from uav_prognosis.core.health import HealthEKF
from uav_prognosis.core.mission import Truth, simulate_mission
from uav_prognosis.core.params import Config

CFG = Config()
ON = CFG.estimator.replace(capacity_evidence=True)


@pytest.fixture(scope="module")
def flights():
    return {"aged": simulate_mission(CFG, Truth(soh=0.85, resistance_scale=1.3), seed=1),
            "nominal": simulate_mission(CFG, Truth(), seed=1)}


def _run(est, m, t0=-1.0, t1=None):
    t1 = m.true_fe_s if t1 is None else t1
    for t, v, i in zip(m.t_s.tolist(), m.voltage_v.tolist(), m.current_a.tolist()):
        if t0 < t <= t1:
            est.update(t, v, i)
    return est


def test_off_by_default():
    assert CFG.estimator.capacity_evidence is False
    assert ResistanceEKF(CFG.battery, CFG.estimator, 1.0)._cap_ev is None
    assert HealthEKF(CFG.battery, ON, 1.0)._cap_ev is None  # ekf_health learns the capacity itself


@pytest.mark.parametrize("name, kappa", [("aged", 1.0 / 0.85), ("nominal", 1.0)])
def test_the_capacity_measured_on_the_model_pack(flights, name, kappa):
    """On the built-in simulator (the estimator's own model) the measurement holds the truth within 2 sigma and
    the posterior moves from the label towards it by its weight; the filter's SoC is the same as without."""
    m = flights[name]
    on = _run(ResistanceEKF(CFG.battery, ON, 1.0), m)
    off = _run(ResistanceEKF(CFG.battery, CFG.estimator, 1.0), m)
    assert on.soc == off.soc and on.rho == off.rho and on.p00 == off.p00  # never in the filter
    ev = on._cap_ev
    k, s = ev.measured
    assert abs(k - kappa) < 2.0 * s and s < 0.5, (k, s)
    k_post, var = ev.posterior
    assert (k_post - 1.0) * (k - 1.0) >= 0.0 and abs(k_post - 1.0) <= abs(k - 1.0)  # towards it, not beyond
    assert var < CFG.battery.capacity_rel_std ** 2
    ms = on.model_state()
    assert ms.kappa == k_post and ms.cov[2, 2] == pytest.approx(var) and ms.soc == on.soc
    assert on.model_state_row()[:10] == pytest.approx(ms.row()[:10], rel=1e-12, abs=1e-18)  # the node's numbers


def test_state_carries_the_evidence(flights):
    """state()/restore carries the windows: a restored copy continues exactly as the original."""
    m = flights["aged"]
    t_mid = 0.6 * m.true_fe_s
    a = _run(ResistanceEKF(CFG.battery, ON, 1.0), m, t1=t_mid)
    b = ResistanceEKF(CFG.battery, ON, 1.0)
    b.restore(copy.deepcopy(a.state()))
    assert b._cap_ev is not a._cap_ev
    _run(a, m, t_mid)
    _run(b, m, t_mid)
    assert b._cap_ev.posterior == a._cap_ev.posterior and b._cap_ev.measured is not None


def test_a_parameter_change_switches_it(flights):
    """A rebuild with the option changed (a run-time parameter change restores the old state) follows the new
    configuration: off drops the evidence, on starts it (or keeps the windows it had)."""
    m = flights["nominal"]
    a = _run(ResistanceEKF(CFG.battery, ON, 1.0), m, t1=0.6 * m.true_fe_s)
    off = ResistanceEKF(CFG.battery, CFG.estimator, 1.0)
    off.restore(a.state())
    assert off._cap_ev is None and off.model_state().kappa == 1.0
    on = ResistanceEKF(CFG.battery, ON, 1.0)
    on.restore(off.state())
    assert on._cap_ev is not None and on._cap_ev.windows == []
    again = ResistanceEKF(CFG.battery, ON, 1.0)
    again.restore(a.state())
    assert len(again._cap_ev.windows) == len(a._cap_ev.windows) > 0
