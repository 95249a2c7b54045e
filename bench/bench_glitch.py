"""Single-glitch bench (issue 12): >= 1,000 random single-sample faults in the simulated and every real flight.

    python bench/bench_glitch.py [--n 1000] [--seed 0] [--estimator ekf] [--json]

Each injection changes one sample of one flight -- a finite or non-finite value in the
voltage or current (sentinels 3.4e38, 65.535 V, 1e6 A, a 0.01 V dropout, ...), a scaled
value, or a stamp fault (unset, negative, sec = 1, back 2 s, duplicate, 1e6 s or a year
ahead, ns once, NaN) -- anywhere from the second sample (the first minute included) to the
evaluation time, and runs the flight as ``replay`` does (:mod:`uav_prognosis.faults`).  The
evaluation time is minute 8, or 2/3 of a flight shorter than 8 min 20 s (the prediction
nearest it; ``t_eval`` in the table).  Printed per flight: the worst relative move of the FE
of the default predictor (what replay and the prognosis node answer) and, beside it, of the
paper's WLS; how many injections moved it > 1 % and how far beyond the move of the sample
simply left out; whether any event fired that the clean flight does not fire, or fires
later (than with the sample left out).  Targets: FE move <= 1 %, no event.  CPU time is
reported (the machine may be loaded).
"""
from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np

from uav_prognosis import faults


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=1000, help="injections in all (default 1000)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--estimator", default=None, help="estimator kind (default: the configured ekf)")
    ap.add_argument("--sim-share", type=float, default=0.3, help="share of the injections on the simulated flight")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args(argv)
    rng = np.random.default_rng(a.seed)
    t_cpu = time.process_time()
    flights = [faults.simulated_flight()] + faults.dji_flights()
    # a share of the injections per flight: --sim-share on the simulated flight, the rest over the real ones
    n_sim = int(a.n * a.sim_share)
    n_real = a.n - n_sim
    shares = [n_sim] + [n_real // (len(flights) - 1) + (1 if k < n_real % (len(flights) - 1) else 0)
                        for k in range(len(flights) - 1)]
    rows = []
    worst_all = 0.0
    excess_all = 0.0
    events_all = 0
    total = 0
    worst_wls_all = 0.0
    for fl, n in zip(flights, shares):
        ref = faults.answer(fl, fl.t, fl.v, fl.i, estimator_kind=a.estimator)
        if ref.refused:
            rows.append({"flight": fl.name, "error": ref.refused})
            continue
        # faults before the evaluation time (the whole flight where it has no accepted prediction)
        t_eval = ref.t_eval_s if ref.t_eval_s is not None else float(fl.t[-1] - fl.t[0])
        k_max = int(np.searchsorted(fl.t - fl.t[0], t_eval))
        worst, worst_what, n_ev, ev_what, refused = 0.0, "", 0, [], 0
        worst_wls = 0.0
        over, excess = 0, 0.0  # injections moving the FE > 1 %; worst move beyond the sample left out
        for _ in range(n):
            what, fault = faults.random_single_glitch(rng, faults.first_index(fl), k_max)
            got = faults.answer(fl, *fault(fl.t, fl.v, fl.i), t_eval_s=ref.t_eval_s, estimator_kind=a.estimator)
            total += 1
            if got.refused:
                refused += 1
                worst, worst_what = math.inf, f"{what}: refused: {got.refused}"
                continue
            mv = faults.fe_move(ref, got)
            worst_wls = max(worst_wls, faults.fe_move(ref, got, "fe_wls_s"))
            if mv > worst:
                worst, worst_what = mv, what
            early = faults.early_events(ref, got)
            gone = None
            if mv > 0.01 or early:  # compare with the faulty sample simply absent
                k = int(what.split("[")[1].split("]")[0])
                gone = faults.answer(fl, *faults.drop_samples(fl.t, fl.v, fl.i, k), t_eval_s=ref.t_eval_s,
                                     estimator_kind=a.estimator)
            if mv > 0.01:
                over += 1
                excess = max(excess, mv - faults.fe_move(ref, gone))
            early = [e for e in early if gone is None or e in faults.early_events(gone, got)]
            if early:
                n_ev += 1
                ev_what.append(f"{what}: {early}")
        worst_all = max(worst_all, worst)
        worst_wls_all = max(worst_wls_all, worst_wls)
        excess_all = max(excess_all, excess)
        events_all += n_ev
        rows.append({"flight": fl.name, "pack": faults.pack(fl.cfg.battery), "injections": n,
                     "t_eval_s": ref.t_eval_s, "fe_s": ref.fe_s, "worst_fe_move": worst, "worst": worst_what,
                     "worst_wls_fe_move": worst_wls, "runs_with_event": n_ev, "events": ev_what[:3],
                     "refused": refused, "over_1pct": over, "worst_excess_over_left_out": excess})
    cpu = time.process_time() - t_cpu
    if a.json:
        print(json.dumps({"flights": rows, "injections": total, "worst_fe_move": worst_all,
                          "worst_wls_fe_move": worst_wls_all, "worst_excess_over_left_out": excess_all,
                          "runs_with_event": events_all, "cpu_s": cpu}, indent=1, default=str))
        return 0
    print(f"{'flight':22} {'pack':12} {'n':>5} {'t_eval':>7} {'FE [s]':>8} {'worst FE move':>14} {'>1 %':>5} "
          f"{'beyond left-out':>15} {'WLS worst':>10}  event  worst case")
    for r in rows:
        if "error" in r:
            print(f"{r['flight']:22} clean flight refused: {r['error']}")
            continue
        fe = f"{r['fe_s']:.1f}" if r["fe_s"] is not None else "-"
        te = f"{r['t_eval_s']:.0f}" if r["t_eval_s"] is not None else "-"
        print(f"{r['flight']:22} {r['pack']:12} {r['injections']:>5} {te:>7} {fe:>8} {100 * r['worst_fe_move']:>13.3f}%"
              f" {r['over_1pct']:>5} {100 * r['worst_excess_over_left_out']:>14.3f}% {100 * r['worst_wls_fe_move']:>9.2f}%"
              f"  {'YES' if r['runs_with_event'] else 'no':5}  {r['worst']}")
        for e in r["events"]:
            print(f"{'':22}   event: {e}")
    print(f"{total} single-glitch injections: worst FE move (default predictor) {100 * worst_all:.3f} % "
          f"(target <= 1 %); where above, at most {100 * excess_all:.3f} % beyond the move of the sample simply "
          f"left out; WLS (the paper's) worst {100 * worst_wls_all:.2f} %; {events_all} runs with an event fired "
          f"early (target 0); CPU {cpu:.1f} s (shared, loaded machine)")
    return 0 if worst_all <= 0.01 and events_all == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
