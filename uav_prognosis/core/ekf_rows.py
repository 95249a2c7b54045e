"""The offline rows path of the default EKF (:class:`~.ekf_adaptive.ResistanceEKF`): many samples in one call.

``run_offline`` (``core/pipeline.py``) replays millions of rows through ``estimator.update``; per
sample that is six method calls, an :class:`~.estimator_base.Estimate` and some sixty attribute
reads and writes, about 4 us of the 5 us a row costs.  :func:`run_rows` does the same arithmetic
for the common sample with the filter state in local variables: a usable sample (every check of
``EstimatorBase._usable``) inside the open block (no correction due), that passes the innovation
gate, no gap longer than ``max_dt_s``, no current jump that the spike hold would suspect, no
temperature change, after the unrested start's window.  Every expression is the one of
``SpikeHold.update`` / ``ResistanceEKF._step`` / ``_sample_innovation`` / ``_gate`` / ``predict`` /
``_accepted`` in the same order, so the numbers are bit for bit those of ``update``.  Any other
sample (a block's correction, a skip, a gate failure, a suspect, the first samples) writes the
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


def run_rows(est, tl, vl, il, tc, t0, k, m, nxt, top, ks, ss, vs, ms, held):
    """Rows ``k``.. ``m - 1`` of a block (lists: input times, voltages, currents, temperatures or None)
    through ``est.update(tl[k] - t0, vl[k], il[k])``, recorded as ``run_offline`` does (``ks``: kept,
    ``ss``/``vs``/``ms``: SoC, its variance, model voltage; skipped rows hold ``held``, the last
    estimate's (soc, var, v_est)).  Stops after the first estimate that is not quiet (its time at least
    ``nxt`` or its SoC at most ``top``: the prognosis must see it now).  Returns (next row, whether
    the row before it is such an estimate, held)."""
    sp = est._spike
    spike_on = sp is not None
    ls, lv, lm = held
    # constants of the run (they change only through update(): re-read after it)
    exp, floor, log = math.exp, math.floor, math.log
    sent = SENTINELS
    w_step = CURRENT_STEP_WEIGHT
    rel, sig2, abs_a = SpikeHold.REL, SpikeHold.SIGMAS * SpikeHold.SIGMAS, SpikeHold.ABS_C * est.battery.capacity_ah
    vlo, vhi, imax = est._vlo, est._vhi, est._imax
    max_dt, block_s, gate2 = est.est.max_dt_s, est._block_s, est._gate2
    cap, qs, qv, qr, r0, kv = est.capacity_as, est._qs, est._qv, est._qr, est._r0, est._kappa_var
    r_d0, r_int0 = est.r_d0, est.r_int0
    ocv = est.ocv
    cs, ln = ocv._c, ocv._ln
    edge = BLOCK_EDGE_S
    update = est.update

    while True:
        # -- (re)load the state --------------------------------------------------------------
        (soc, v_d, ks0, ks1, p00, p01, p11, p12, p22, t_last, i_last, samples, isv, bn, bv, bi, bt0, bcell,
         fail_n, max_chi2, dv_last, g_n, g_s, g_e, g_c0) = [getattr(est, a) for a in _MUTABLE]
        v_last = sp.v_last if spike_on else math.nan
        fast = (est._rx is None and t_last is not None and (not spike_on or sp.pending is None)
                and samples > 0)
        f, tau, rho, p02, ks2 = est.temp_factor, est.tau, est.rho, est.p02, est.ks2
        temp_now = est.temperature_c
        fr = f * rho * r_int0  # f * rho * R_int: the gate's dv_di, the model voltage's resistance
        nfr = -f * r_int0  # c2 = nfr * i (_sample_innovation)
        slow_k = -1
        hit = False
        while k < m:
            t = tl[k] - t0
            v = vl[k]
            i = il[k]
            if tc is not None:
                x = tc[k]
                if x == x and x != temp_now:
                    slow_k = k
                    break
            if not fast:
                slow_k = k
                break
            # EstimatorBase._usable (every reason is a skip: update() counts it)
            if not (t_last < t < math.inf and 0.0 < v and vlo <= v <= vhi and -imax <= i <= imax) or \
                    (v if v >= 0.0 else -v) in sent or (i if i >= 0.0 else -i) in sent:
                slow_k = k
                break
            # SpikeHold.update: a current jump it may suspect goes through update()
            if spike_on:
                d = i - i_last
                ad = d if d >= 0.0 else -d
                if ad > rel * (i_last if i_last >= 0.0 else -i_last) and ad * ad > sig2 * isv and ad > abs_a:
                    slow_k = k
                    break
            dt = t - t_last
            if dt > max_dt:  # a gap: counted and noticed by update()
                slow_k = k
                break
            cell = floor((t + edge) / block_s)
            if bn and cell != bcell:  # the open block is complete: its correction
                slow_k = k
                break
            # ResistanceEKF._sample_innovation
            if g_n != bt0 or g_s is None:
                g_n, g_s = bt0, soc
                g_e, g_c0 = ocv.voltage(soc), ocv.slope(soc)
            c0 = g_c0
            c2 = nfr * i
            y = v - (g_e + c0 * (soc - g_s) - v_d + c2 * rho)
            S = (c0 * c0 * p00 - 2.0 * c0 * p01 + p11 + c2 * c2 * p22
                 + 2.0 * c0 * c2 * p02 - 2.0 * c2 * p12 + r0)
            # EstimatorBase._gate (a failure goes through update())
            if fr:
                S += fr * fr * isv
            c2g = y * y / S if S > 0.0 else math.inf
            if not c2g <= gate2:
                slow_k = k
                break
            if fr:
                dv_last = fr
            fail_n = 0
            if c2g > max_chi2:
                max_chi2 = c2g
            # ResistanceEKF.predict(dt, i_last)
            if dt:
                a = exp(-dt / tau)
                b = (1.0 - a) * f * r_d0 * i_last
                q = i_last * dt / cap
                s = soc - q
                soc = 0.0 if s < 0.0 else (1.0 if s > 1.0 else s)
                v_d = a * v_d + b * rho
                ks0 += q
                ks1 = a * ks1 + b * ks2
                p00 += qs * dt
                p01 = a * p01 + b * p02
                p11 = a * a * p11 + 2.0 * a * b * p12 + b * b * p22 + qv * dt
                p12 = a * p12 + b * p22
                p22 = p22 + qr * dt
            if bn == 0:
                bt0 = t
                bcell = cell
            bn += 1
            bv += v
            bi += i
            # EstimatorBase._accepted
            if i != i_last:
                di = i - i_last
                isv = isv + w_step * (di * di - isv)
            t_last = t
            i_last = i
            samples += 1
            v_last = v
            # the estimate (ResistanceEKF._step's Estimate; OCV.voltage of a SoC in [0, 1])
            acc = 0.0
            for c in cs:
                acc = acc * soc + c
            ks[k] = True
            ss[k] = ls = soc
            vs[k] = lv = p00 + ks0 * ks0 * kv
            ms[k] = lm = acc + ln * soc * log(soc if soc > SOC_LOG_FLOOR else SOC_LOG_FLOOR) - v_d - fr * i
            k += 1
            if t >= nxt or soc <= top:
                hit = True
                break
        # -- write the state back ------------------------------------------------------------
        for a_, x_ in zip(_MUTABLE, (soc, v_d, ks0, ks1, p00, p01, p11, p12, p22, t_last, i_last, samples, isv,
                                     bn, bv, bi, bt0, bcell, fail_n, max_chi2, dv_last, g_n, g_s, g_e, g_c0)):
            setattr(est, a_, x_)
        if spike_on:
            sp.v_last = v_last
        if slow_k < 0:  # the end of the rows, or an estimate the prognosis must see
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
