"""The per-message shortcuts of the nodes' hot path give exactly what the general code gives.

``StampGate.plain`` (the plain next stamp, no decision object) against ``StampGate.admit``, and
``PackCheck`` (no median while no window value is outside the limits) against the median of its
window, on random streams with every kind of odd value (pure core, no ROS).
"""
from __future__ import annotations

import math
import random

import pytest

from uav_prognosis.core.packcheck import PackCheck, PackCheckSettings
from uav_prognosis.core.params import BatteryParams
from uav_prognosis.core.robust import StampGate

NS = 1_000_000_000


def odd_stamps(seed: int, n: int = 3000) -> list[int | None]:
    """A 10 Hz stream of stamps with duplicates, steps back, unset and negative stamps, gaps, lone
    stamps far ahead, clock switches and restarts."""
    rnd = random.Random(seed)
    ns, out = 1_700_000_000 * NS, []
    for _ in range(n):
        ns += 100_000_000
        r = rnd.random()
        if r < 0.03:
            out.append(ns - rnd.choice([0, 100_000_000, 500_000_000, 2 * NS]))  # duplicate / back
        elif r < 0.04:
            out.append(None)
        elif r < 0.045:
            out.append(-5)
        elif r < 0.06:
            out.append(ns + rnd.choice([100, 3000]) * NS)  # one stamp far ahead
        elif r < 0.07:
            ns += rnd.choice([2, 61, 1_700_000_000]) * NS  # a gap, a clock switch
            out.append(ns)
        elif r < 0.08:
            ns -= rnd.choice([3, 40]) * NS  # a bag restarted
            out.append(ns)
        else:
            out.append(ns)
    return out


@pytest.mark.parametrize("seed", range(6))
def test_plain_gives_what_admit_gives_and_changes_nothing_else(seed):
    a = StampGate(1.0, 60.0, 3, restart_back=True)
    b = StampGate(1.0, 60.0, 3, restart_back=True)
    plain = other = 0
    for ns in odd_stamps(seed):
        d = a.admit(ns)
        before = {k: list(x) if isinstance(x, list) else x for k, x in vars(b).items()}
        t = b.plain(ns) if ns is not None else None
        if t is None:  # not the plain case: plain() left the gate as it was
            assert vars(b) == before
            db = b.admit(ns)
            assert (db.t_s, db.reason) == (d.t_s, d.reason)
            other += 1
        else:  # the plain case: admit had nothing to say either
            assert d.reason == "" and d.t_s == t
            plain += 1
        assert vars(a) == vars(b)
    assert plain > 1000 and other > 100  # both cases were there


def test_plain_changes_nothing_when_it_declines():
    g = StampGate(1.0, 60.0, 3)
    g.admit(10 * NS)
    g.admit(11 * NS)
    for ns in (11 * NS, 10 * NS, 200 * NS, -1):  # duplicate, back, far ahead, impossible
        before = dict(vars(g))
        assert g.plain(ns) is None
        assert vars(g) == before
    g.admit(200 * NS)  # a forward jump pending confirmation: the next stamp is not plain
    before = dict(vars(g))
    assert g.plain(200 * NS + 100_000_000) is None and vars(g) == before


def median_check(battery: BatteryParams, s: PackCheckSettings, window: list[float]) -> tuple[bool, float | None]:
    """The check written out: the window's median per cell within the limits."""
    if not window:
        return True, None
    vs = sorted(window)
    med = vs[len(vs) // 2] if len(vs) % 2 else 0.5 * (vs[len(vs) // 2 - 1] + vs[len(vs) // 2])
    vpc = med / battery.cells
    return battery.v_eod_per_cell - s.sag_v_per_cell <= vpc <= battery.v_full_per_cell + s.over_v_per_cell, vpc


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("window", [1, 2, 5])
def test_pack_check_gives_the_median_check_of_its_window(seed, window):
    rnd = random.Random(seed)
    b = BatteryParams()  # 4S: 11.2-17.8 V plausible
    s = PackCheckSettings(window=window)
    pc = PackCheck(b, s)
    lo, hi = 4 * (b.v_eod_per_cell - s.sag_v_per_cell), 4 * (b.v_full_per_cell + s.over_v_per_cell)
    # right at the limits, a float either side (the division by the cell count decides)
    edges = [w for x in (lo / 4, hi / 4) for y in (math.nextafter(x, -math.inf), x, math.nextafter(x, math.inf))
             for w in (math.nextafter(4 * y, -math.inf), 4 * y, math.nextafter(4 * y, math.inf))]
    kept: list[float] = []
    flagged = 0
    for _ in range(4000):
        r = rnd.random()
        if r < 0.3:
            v = rnd.choice(edges)
        elif r < 0.45:
            v = rnd.choice([6.0, 25.0, 0.0, -1.0, math.nan, math.inf])
        else:
            v = rnd.uniform(lo - 1, hi + 1)
        probs = pc.update(v)
        if 0.0 < v < math.inf:
            kept = (kept + [v])[-window:]
        ok, vpc = median_check(b, s, kept)
        assert (probs == []) == ok and pc.ok == ok
        assert pc.v_per_cell == vpc
        flagged += not ok
    assert 100 < flagged < 3900


def test_pack_check_reported_cells_and_capacity_still_count():
    b = BatteryParams()
    pc = PackCheck(b)
    assert pc.update(16.0) == []
    assert any("reports 6 cells" in p for p in pc.update(16.0, 6))
    assert any("reports 6 cells" in p for p in pc.update(16.0))  # remembered
    assert pc.update(16.0, 4) == []
    assert any("design_capacity 5 Ah" in p for p in pc.update(16.0, None, 5.0))
    assert pc.update(16.0, None, 11.0) == []
    off = PackCheck(b, PackCheckSettings(enabled=False))
    assert off.update(40.0, 6, 5.0) == [] and off.v_per_cell is None


# --------------------------------------------------------------------------- battery_estimator's inline checks
def _logic(cfg=None, **settings):
    pytest.importorskip("rclpy")
    from uav_prognosis.core.params import Config
    from uav_prognosis.nodes.base import ThrottledWarnings
    from uav_prognosis.nodes.battery_estimator import EstimatorLogic, EstimatorSettings
    lg = EstimatorLogic(cfg or Config(), EstimatorSettings(**settings), ThrottledWarnings(lambda s: None))
    lg.in_place = True
    return lg


def _msg(k: int, v: float, i_draw: float):
    from sensor_msgs.msg import BatteryState

    from uav_prognosis import ros_conversions as conv
    m = BatteryState(voltage=v, current=-i_draw, present=True)
    m.header.stamp = conv.ns_to_stamp(1_700_000_000 * NS + k * 100_000_000)
    return m


@pytest.mark.parametrize("cells", [4, 10])
def test_the_inline_plausibility_skips_what_plausibility_why_not_says(cells):
    """Limits and drivers' markers (32.767 V is in a 10S pack's range; 65.535 A within 6C of 11 Ah)."""
    from uav_prognosis.core.params import Config
    from uav_prognosis.core.robust import SENTINELS
    cfg = Config().with_overrides({"battery": {"cells": cells}})
    pl = _logic(cfg).estimator.plausibility
    marks = sorted(x for x in SENTINELS if x < 1e4)
    vs = [pl.v_min, pl.v_max, math.nextafter(pl.v_min, 0), math.nextafter(pl.v_max, math.inf), 3.9 * cells,
          *(x for x in marks if pl.v_min <= x <= pl.v_max)]
    cs = [0.0, 20.0, -5.0, pl.i_max, -pl.i_max, math.nextafter(pl.i_max, math.inf), *(x for x in marks if x <= pl.i_max)]
    seen = set()
    for v in vs:
        for i in cs:
            lg = _logic(cfg, pack_check=PackCheckSettings(enabled=False))
            out = lg.on_battery_state(_msg(1, v, i), lambda: 0)
            why = pl.why_not(v, i)
            skipped = {k for k, n in lg.estimator.skipped.items() if n}
            said = {k for k, n in lg.warn.counts.items() if n}  # the node's own words, not the core's re-check
            assert (out is None and skipped == said == {why}) if why else skipped == said == set(), \
                (v, i, why, skipped, said)
            seen.add(why)
    assert {"implausible_voltage", "implausible_current", "sentinel_current", None} <= seen
    if cells == 10:
        assert "sentinel_voltage" in seen


def test_a_pack_swap_run_broken_by_one_normal_sample_starts_again():
    """pack_swap_samples (3) in a row: jump, jump, normal, jump, jump is no new pack; a third jump in a row is."""
    lg = _logic(pack_swap_hold_s=0.0)
    k = 0
    for _ in range(50):
        k += 1
        lg.on_battery_state(_msg(k, 15.6, 10.0), lambda: 0)
    for up in (True, True, False, True, True):
        k += 1
        lg.on_battery_state(_msg(k, 15.6 + (1.5 if up else 0.0), 10.0), lambda: 0)
    assert not lg.resets["pack_swap"]
    k += 1
    lg.on_battery_state(_msg(k, 17.1, 10.0), lambda: 0)
    assert lg.resets["pack_swap"] == 1


def test_the_ocv_written_out_is_the_horner_loop_to_the_bit():
    """OCV.voltage/slope for the default order 6 (the loop written out, once per sample in the EKF) against
    the loop itself, and another order through the loop."""
    import struct

    from uav_prognosis.core.battery import OCV, SOC_LOG_FLOOR

    def horner(cs, s):
        acc = 0.0
        for c in cs:
            acc = acc * s + c
        return acc

    def ref(o, soc):
        s = 0.0 if soc < 0.0 else (1.0 if soc > 1.0 else soc)
        lg = math.log(s if s > SOC_LOG_FLOOR else SOC_LOG_FLOOR)
        return horner(o._c, s) + o._ln * s * lg, horner(o._dc, s) + o._ln * (lg + 1.0)

    rnd = random.Random(3)
    socs = [rnd.random() for _ in range(20000)] + [0.0, 1.0, -0.5, 1.5, 1e-5, SOC_LOG_FLOOR, 0.999999, math.nan]
    b = BatteryParams()
    other = OCV(b)
    other._c, other._dc = other._c[2:], other._dc[2:]  # an order the loop evaluates
    for o in (OCV(b), other):
        for soc in socs:
            v, d = ref(o, soc)
            assert struct.pack("<d", o.voltage(soc)) == struct.pack("<d", v), soc
            assert struct.pack("<d", o.slope(soc)) == struct.pack("<d", d), soc
    assert len(OCV(b)._c) == 7  # the default is the order written out
