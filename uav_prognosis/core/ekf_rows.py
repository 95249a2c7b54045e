"""The offline rows path of the default EKF (:class:`~.ekf_adaptive.ResistanceEKF`): many samples in one call.

``run_offline`` (``core/pipeline.py``) replays millions of rows through ``estimator.update``; per
sample that is six method calls, an :class:`~.estimator_base.Estimate` and some sixty attribute
reads and writes, about 4 us of the 5 us a row costs.  :func:`run_rows` does the same arithmetic
for the common sample with the filter state in local variables: a usable sample (every check of
``EstimatorBase._usable``) inside the open block (no correction due), that passes the innovation
gate, no gap longer than ``max_dt_s``, no current jump that the spike hold would suspect, no
temperature change, after the unrested start's window (a sample that completes a block: the block's
correction, ``ResistanceEKF._close_block``, on the state written back, then the sample goes on here).  Every expression is the one of
``SpikeHold.update`` / ``ResistanceEKF._step`` / ``_sample_innovation`` / ``_gate`` / ``predict`` /
``_accepted`` in the same order, so the numbers are bit for bit those of ``update``.  Any other
sample (a skip, a gate failure, a suspect, a gap, the first samples) writes the
state back and goes through ``estimator.update`` itself; the state is then read again.

``test/test_replay_fastpath.py`` replays real flights, the simulator and a log full of glitches
through both and asserts equal estimates, predictions, events, counters and final ``state()``.
A change of ``ResistanceEKF``'s per-sample arithmetic must be made here too (that test fails
otherwise).
"""
from __future__ import annotations

import math

from .battery import SOC_LOG_FLOOR
from .estimator_base import BLOCK_EDGE_S
from .robust import CURRENT_STEP_WEIGHT, SENTINELS, SpikeHold

#: the estimator attributes :func:`run_rows` keeps in local variables (read at entry and after every
#: sample that goes through ``update``, written back before it and at exit)
_MUTABLE = ("soc", "v_d", "ks0", "ks1", "p00", "p01", "p11", "p12", "p22", "t_last", "i_last", "samples",
            "_i_step_var", "_bn", "_bv", "_bi", "_bt0", "_bcell", "_fail_n", "max_chi2", "_dv_di",
            "_g_n", "_g_s", "_g_e", "_g_c0")


def applies(est) -> bool:
    """Whether :func:`run_rows` can take this estimator's samples (the default EKF exactly, with blocks)."""
    from .ekf_adaptive import ResistanceEKF
    return type(est) is ResistanceEKF and est._block_s > 0.0


def _limits(est):
    """(v_lo, v_hi, i_max, sentinel voltages, sentinel currents) of ``EstimatorBase._usable`` for a sample
    that is in range: v_lo > 0 (a voltage must be positive as well), the sentinels cut to the range
    (the same verdict as ``SENTINELS``)."""
    vlo, vhi, imax = est._vlo, est._vhi, est._imax
    vlo = vlo if vlo > 0.0 else 5e-324
    return (vlo, vhi, imax, frozenset(x for x in SENTINELS if vlo <= x <= vhi),
            frozenset(x for x in SENTINELS if x <= imax))


def plain_block(est, t_rel, v, i) -> bool:
    """Whether every row of a block (arrays: time since the first estimate, voltage, current) passes
    ``EstimatorBase._usable``'s value checks (finite time, voltage and current in range, no sentinel;
    the time's order is still checked row by row): :func:`run_rows` then skips them per row."""
    import numpy as np
    vlo, vhi, imax, sent_v, sent_i = _limits(est)
    ok = bool(np.isfinite(t_rel).all() and ((v >= vlo) & (v <= vhi)).all() and (np.abs(i) <= imax).all())
    if ok and sent_v:
        ok = not np.isin(v, list(sent_v)).any()
    if ok and sent_i:
        ok = not np.isin(np.abs(i), list(sent_i)).any()
    return ok


def run_rows(est, tl, vl, il, tc, t0, k, m, nxt, top, ks, ss, vs, ms, held, plain=False):
    """Rows ``k``.. ``m - 1`` of a block (lists: input times, voltages, currents, temperatures or None)
    through ``est.update(tl[k] - t0, vl[k], il[k])``, recorded as ``run_offline`` does (``ks``: kept,
    ``ss``/``vs``/``ms``: SoC, its variance, model voltage; skipped rows hold ``held``, the last
    estimate's (soc, var, v_est)).  Stops after the first estimate that is not quiet (its time at least
    ``nxt`` or its SoC at most ``top``: the prognosis must see it now).  ``plain``: every row passes
    the value checks (:func:`plain_block`) and there is no temperature.  Returns (next row, whether
    the row before it is such an estimate, held)."""
    sp = est._spike
    spike_on = sp is not None
    ls, lv, lm = held
    plain = plain and tc is None
    # constants of the run (they change only through update(): re-read after it)
    exp, floor, log, inf = math.exp, math.floor, math.log, math.inf
    w_step = CURRENT_STEP_WEIGHT
    rel, sig2, abs_a = SpikeHold.REL, SpikeHold.SIGMAS * SpikeHold.SIGMAS, SpikeHold.ABS_C * est.battery.capacity_ah
    vlo, vhi, imax, sent_v, sent_i = _limits(est)
    max_dt, block_s, gate2 = est.est.max_dt_s, est._block_s, est._gate2
    cap, qs, qv, qr, r0, kv = est.capacity_as, est._qs, est._qv, est._qr, est._r0, est._kappa_var
    r_d0, r_int0 = est.r_d0, est.r_int0
    ocv = est.ocv
    cs, ln = ocv._c, ocv._ln
    h7 = len(cs) == 7
    h0, h1, h2, h3, h4, h5, h6 = cs if h7 else (0.0,) * 7
    floor_s = SOC_LOG_FLOOR
    edge = BLOCK_EDGE_S
    update = est.update

    while True:
        # -- (re)load the state --------------------------------------------------------------
        (soc, v_d, ks0, ks1, p00, p01, p11, p12, p22, t_last, i_last, samples, isv, bn, bv, bi, bt0, bcell,
         fail_n, max_chi2, dv_last, g_n, g_s, g_e, g_c0) = [getattr(est, a) for a in _MUTABLE]
        fast = (est._rx is None and t_last is not None and (not spike_on or sp.pending is None)
                and samples > 0)
        f, tau, rho, p02, ks2 = est.temp_factor, est.tau, est.rho, est.p02, est.ks2
        temp_now = est.temperature_c
        fr = f * rho * r_int0  # f * rho * R_int: the gate's dv_di, the model voltage's resistance
        frr = fr * fr  # (fr 0: S + 0.0 * isv is S, as the gate's "if dv_di" leaves it)
        nfr = -f * r_int0  # c2 = nfr * i (_sample_innovation)
        cc, tc0 = g_c0 * g_c0, 2.0 * g_c0  # (c0 c0, 2 c0 of the gate's linearisation)
        need_g = g_n != bt0 or g_s is None  # _sample_innovation's "once per block"
        # the open block's cell as floats: a sample is in it while bcell <= (t + edge) / block_s < bcell + 1
        cell_lo, cell_hi = (float(bcell), float(bcell + 1)) if bn else (0.0, 0.0)
        dtp = -1.0  # the interval the propagation's constants below are for
        a = aa = ta = oma = qsd = qvd = qrd = 0.0
        slow = hit = close = False
        k1 = k
        if not fast:
            slow = k1 < m
        else:
            for k in range(k1, m):
                t = tl[k] - t0
                v = vl[k]
                i = il[k]
                if not t_last < t:  # (EstimatorBase._usable: time must increase)
                    slow = True
                    break
                if not plain:
                    if tc is not None:
                        x = tc[k]
                        if x == x and x != temp_now:  # a temperature change: update() after set_temperature()
                            slow = True
                            break
                    # EstimatorBase._usable's value checks (every reason is a skip: update() counts it)
                    if not (t < inf and vlo <= v <= vhi and -imax <= i <= imax) or \
                            (sent_v and v in sent_v) or (sent_i and (i if i >= 0.0 else -i) in sent_i):
                        slow = True
                        break
                # SpikeHold.update: a current jump it may suspect goes through update()
                if spike_on:
                    d = i - i_last
                    if not -abs_a <= d <= abs_a and (d if d >= 0.0 else -d) > rel * (i_last if i_last >= 0.0
                                                                                      else -i_last) \
                            and d * d > sig2 * isv:
                        slow = True
                        break
                dt = t - t_last  # (> 0)
                if dt > max_dt:  # a gap: counted and noticed by update()
                    slow = True
                    break
                x = (t + edge) / block_s
                if bn and not cell_lo <= x < cell_hi:  # the open block is complete: its correction, then on
                    close = True
                    break
                # ResistanceEKF._sample_innovation
                if need_g:
                    g_n, g_s = bt0, soc
                    g_e, g_c0 = ocv.voltage(soc), ocv.slope(soc)
                    cc, tc0 = g_c0 * g_c0, 2.0 * g_c0
                    need_g = False
                c2 = nfr * i
                y = v - (g_e + g_c0 * (soc - g_s) - v_d + c2 * rho)
                S = cc * p00 - tc0 * p01 + p11 + c2 * c2 * p22 + tc0 * c2 * p02 - 2.0 * c2 * p12 + r0
                # EstimatorBase._gate (a failure goes through update())
                S += frr * isv
                c2g = y * y / S if S > 0.0 else inf
                if not c2g <= gate2:
                    slow = True
                    break
                if c2g > max_chi2:
                    max_chi2 = c2g
                # ResistanceEKF.predict(dt, i_last)
                if dt != dtp:
                    dtp = dt
                    a = exp(-dt / tau)
                    aa, ta, oma = a * a, 2.0 * a, (1.0 - a) * f * r_d0
                    qsd, qvd, qrd = qs * dt, qv * dt, qr * dt
                b = oma * i_last
                q = i_last * dt / cap
                s = soc - q
                soc = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
                v_d = a * v_d + b * rho
                ks0 += q
                ks1 = a * ks1 + b * ks2
                p00 += qsd
                p01 = a * p01 + b * p02
                p11 = aa * p11 + ta * b * p12 + b * b * p22 + qvd
                p12 = a * p12 + b * p22
                p22 = p22 + qrd
                if bn == 0:
                    bt0 = t
                    bcell = floor(x)
                    cell_lo, cell_hi = float(bcell), float(bcell + 1)
                    need_g = g_n != bt0 or g_s is None
                bn += 1
                bv += v
                bi += i
                # EstimatorBase._accepted
                if i != i_last:
                    d = i - i_last
                    isv = isv + w_step * (d * d - isv)
                t_last = t
                i_last = i
                # the estimate (ResistanceEKF._step's Estimate; OCV.voltage of a SoC in [0, 1])
                if h7:  # (OCV.voltage's Horner loop over 7 coefficients, unrolled: the same operations)
                    acc = ((((((0.0 * soc + h0) * soc + h1) * soc + h2) * soc + h3) * soc + h4) * soc + h5) * soc + h6
                else:
                    acc = 0.0
                    for c in cs:
                        acc = acc * soc + c
                ss[k] = soc
                vs[k] = p00 + ks0 * ks0 * kv
                ms[k] = acc + ln * soc * log(soc if soc > floor_s else floor_s) - v_d - fr * i
                if t >= nxt or soc <= top:
                    hit = True
                    k += 1
                    break
            else:
                k = m
        # -- write the state back ------------------------------------------------------------
        n_fast = k - k1  # rows k1..k-1 went through here: each gave an estimate, each passed the gate
        if n_fast:
            ks[k1:k] = [True] * n_fast
            ls, lv, lm = ss[k - 1], vs[k - 1], ms[k - 1]
            samples += n_fast
            fail_n = 0
            if fr:
                dv_last = fr
            if spike_on:
                sp.v_last = vl[k - 1]
        for a_, x_ in zip(_MUTABLE, (soc, v_d, ks0, ks1, p00, p01, p11, p12, p22, t_last, i_last, samples, isv,
                                     bn, bv, bi, bt0, bcell, fail_n, max_chi2, dv_last, g_n, g_s, g_e, g_c0)):
            setattr(est, a_, x_)
        if close:  # ResistanceEKF._step: the open block corrected at its last sample (with this sample's
            est._close_block(est.t_last, il[k])  # current, the next reading's), this sample goes on
            continue
        if not slow:  # the end of the rows, or an estimate the prognosis must see
            return k, hit, (ls, lv, lm)
        if tc is not None and tc[k] == tc[k]:
            est.set_temperature(tc[k])
        e = update(tl[k] - t0, vl[k], il[k])
        if e is not None:
            ks[k] = True
            ss[k] = ls = e.soc
            vs[k] = lv = e.soc_var
            ms[k] = lm = e.v_est_v
        else:
            ss[k], vs[k], ms[k] = ls, lv, lm
        k += 1
        if e is not None and (e.t_s >= nxt or e.soc <= top):
            return k, True, (ls, lv, lm)
