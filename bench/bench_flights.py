"""Real flights as a benchmark: every flight in ../shared/data/flights/ replayed with the default options.

    .venv/bin/python bench/bench_flights.py [--json] [--flights DIR] [--only NAME] [--config FILE]

Each log is read as a user would read it (``read_log``: format detected, the log's own
gauge and temperature), configured by ``replay``'s own option handling
(:func:`uav_prognosis.commands.replay.prepare`) with nothing but what a user would pass:
the capacity and cell count only where the log lacks them (the Mini 2's ``truth.json``
spec), ``--chemistry lihv`` for the Mini 2 (a 4.4 V/cell pack, as the issue's command
line), and ``--threshold-soc`` = the flight's threshold.  Every estimator (ekf,
ekf_health, coulomb) runs with the WLS predictors (order 1 and 2), the model-based
predictor and the PX4-style baseline (px4); the default predictor of ``replay`` is marked.

Scored against the aircraft's own gauge (a coulomb counter with a learned capacity: a
good reference, not a truth):

- SoC at the gauge's 5 % steps (the first time the gauge is at or below each step):
  worst absolute error and RMS;
- the threshold: the flight's last 5 % gauge step, not below 20 % (20 % Mini 2, 30 %
  phantom3_2 / phantom3_5, 45 % phantom3_1); the threshold-event time error is the
  estimator's ``svt_reached`` minus the gauge's time at the threshold (negative = early;
  ``none`` = never fired, late by at least the rest of the flight);
- RUL error at 25 / 50 / 75 % of the time to the threshold: the latest accepted
  prediction made at or before that time, (FE - t) / (t_thr - t) - 1 in percent.
  Flights whose threshold step is reached in the first 60 s carry no RUL or event score;
- coverage of the default predictor's 5-95 % bounds: the share of its accepted predictions made
  before the threshold time whose [fe_lo, fe_hi] holds the gauge's threshold time (from minute 1
  on: these flights are 2-20 min long), and the bounds' median width over the remaining time.

Targets (issue 9): SoC within 0.05 of the gauge at every step; RUL error within 10 % at
50 and 75 %; no threshold event early by more than 30 s.
"""
from __future__ import annotations

import argparse
import json
import pathlib
import sys
from types import SimpleNamespace

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_prognosis.core.metrics import gauge_step_times, soc_vs_gauge_steps  # noqa: E402
from uav_prognosis.core.pipeline import run_offline  # noqa: E402
from uav_prognosis.core.predictor_base import build_predictors  # noqa: E402
from uav_prognosis.core.prognosis import EV_SVT  # noqa: E402
from uav_prognosis.log_replay import prepare  # noqa: E402
from uav_prognosis.logs import read_log  # noqa: E402

FLIGHTS = ROOT.parent / "shared" / "data" / "flights"
ESTIMATORS = ("ekf", "ekf_health", "coulomb")
FRACTIONS = (0.25, 0.50, 0.75)
MIN_THRESHOLD_PCT = 20
MIN_THRESHOLD_T_S = 60.0


def default_predictor() -> str:
    """The label of the predictor ``replay`` uses by default (marked in the table)."""
    from uav_prognosis.core.params import PrognosisParams
    return PrognosisParams().default_predictor


def discover(root: pathlib.Path = FLIGHTS) -> list[dict]:
    """Every flight under ``root``: {name, path, options a user would pass, gauge steps if given apart}."""
    out = []
    for d in sorted(p for p in root.iterdir() if p.is_dir()):
        truth = d / "truth.json"
        tj = json.loads(truth.read_text()) if truth.exists() else None
        for f in sorted(d.glob("*.csv")):
            name = f.stem if f.stem != "flight" else d.name.replace("dji_", "")
            opts = {}
            steps = None
            if tj:
                opts["capacity_ah"] = tj.get("capacity_ah_spec")
                opts["cells"] = tj.get("cells")
                steps = {int(k): float(v) for k, v in tj["bms_percent_first_at_or_below_s"].items()}
                if tj.get("cells") == 2 and "mini" in d.name:
                    opts["chemistry"] = "lihv"
            out.append({"name": name, "path": f, "options": opts, "steps": steps})
    return out


def _args(**kw) -> SimpleNamespace:
    base = dict(config=None, capacity_ah=None, cells=None, chemistry=None, initial_soc=None,
                svt_v_per_cell=None, threshold_soc=None)
    base.update({k: v for k, v in kw.items() if v is not None})
    return SimpleNamespace(**base)


def _label(p) -> str:
    return p.method + (str(p.order) if p.method == "wls" else "")


def score_flight(fl: dict, estimators=ESTIMATORS, config: str | None = None) -> dict:
    log = read_log(fl["path"])
    if fl["steps"] is not None:
        steps = dict(fl["steps"])
    elif log.gauge_soc is not None:
        steps = gauge_step_times(log.t_s, log.gauge_soc)
    else:
        raise ValueError(f"{fl['path']}: no gauge in the log and no truth.json")
    thr_pct = max(min(steps), MIN_THRESHOLD_PCT)
    t_thr = steps.get(thr_pct)
    scored = t_thr is not None and t_thr >= MIN_THRESHOLD_T_S
    cfg, soc0, notes, src = prepare(log, _args(threshold_soc=thr_pct / 100.0, config=config, **fl["options"]))
    res = {"flight": fl["name"], "format": log.format, "duration_s": log.duration_s,
           "gauge": [max(steps), min(steps)], "threshold_pct": thr_pct,
           "threshold_t_s": t_thr if scored else None, "initial_soc": soc0,
           "options": fl["options"], "estimators": {}}
    predictors_for = lambda: build_predictors(cfg, ["wls1", "wls2", "model", "px4"])  # noqa: E731
    for kind in estimators:
        run = run_offline(cfg, log.t_s, log.voltage_v, log.current_a, estimator_kind=kind,
                          initial_soc=soc0, predictors=predictors_for(),
                          **({"temperature_c": log.temperature_c} if _takes_temperature() else {}))
        err = [e for e in soc_vs_gauge_steps(log.t_s, run.soc, steps).values() if e is not None]
        e = np.array(err)
        out = {"soc_worst": float(np.max(np.abs(e))), "soc_rms": float(np.sqrt(np.mean(e * e))),
               "final_soc": float(run.soc[np.isfinite(run.soc)][-1]), "event_error_s": None, "rul": {}}
        if scored:
            ev = next((x.t_s for x in run.events if x.name == EV_SVT), None)
            out["event_error_s"] = (ev - t_thr) if ev is not None else None
            out["event_none_after_s"] = None if ev is not None else log.duration_s - t_thr
            labels = sorted({_label(p) for p in run.predictions})
            for lab in labels:
                errs = []
                for f in FRACTIONS:
                    ta = f * t_thr
                    cand = [p for p in run.predictions if _label(p) == lab and p.t_s <= ta + 1e-9
                            and p.accepted and p.fe_s is not None]
                    if not cand:
                        errs.append(None)
                        continue
                    p = cand[-1]
                    errs.append(100.0 * ((p.fe_s - ta) / (t_thr - ta) - 1.0))
                out["rul"][lab] = errs
            out["coverage_90"], out["bound_width_rel"] = _coverage(run.predictions, default_predictor(), t_thr)
        res["estimators"][kind] = out
    return res


def _coverage(predictions, label: str, t_thr: float) -> tuple:
    """(share of the accepted ``label`` predictions made from minute 1 to the threshold whose 5-95 %
    bounds hold the threshold time, their median width over the remaining time); (None, None) if none."""
    inside, width = [], []
    for p in predictions:
        lo, hi = p.extra.get("fe_lo_s"), p.extra.get("fe_hi_s")
        if (_label(p) != label or not p.accepted or p.fe_s is None or lo is None or hi is None
                or not MIN_THRESHOLD_T_S <= p.t_s < t_thr):
            continue
        inside.append(lo <= t_thr <= hi)
        width.append((hi - lo) / (t_thr - p.t_s))
    if not inside:
        return None, None
    return float(np.mean(inside)), float(np.median(width))


def _takes_temperature() -> bool:
    import inspect
    return "temperature_c" in inspect.signature(run_offline).parameters


def score_all(root: pathlib.Path = FLIGHTS, only=None, estimators=ESTIMATORS, config: str | None = None) -> list[dict]:
    return [score_flight(f, estimators, config) for f in discover(root) if not only or f["name"] in only]


def targets(results: list[dict], estimator: str = "ekf", predictor: str | None = None) -> dict:
    """Which of the issue's targets the (estimator, predictor) meets on each flight."""
    predictor = predictor or default_predictor()
    out = {}
    for r in results:
        e = r["estimators"][estimator]
        rul = e["rul"].get(predictor)
        ok_rul = None if rul is None else all(x is not None and abs(x) <= 10.0 for x in rul[1:])
        ev = e["event_error_s"]
        ok_ev = None if r["threshold_t_s"] is None else (ev is None or ev >= -30.0)
        out[r["flight"]] = {"soc_within_0.05": e["soc_worst"] <= 0.05, "rul_within_10pct_50_75": ok_rul,
                            "event_not_early_30s": ok_ev}
    return out


def _f(x, fmt="{:+.0f}"):
    return "-" if x is None else fmt.format(x)


def format_table(results: list[dict]) -> str:
    dp = default_predictor()
    lines = [f"default predictor: {dp} (marked *); RUL error in % at 25/50/75 % of the time to the threshold; "
             f"event error in s (negative = early)",
             f"{'flight':<12} {'gauge %':>8} {'thr':>4} {'estimator':<11} {'SoC worst':>9} {'RMS':>6} "
             f"{'event s':>8}  " + "  ".join(f"{lab:>16}" for lab in ("wls1", "wls2", "model", "px4"))
             + f"  {'cov90':>5} {'w90/RUL':>7}"]
    for r in results:
        for kind, e in r["estimators"].items():
            ev = e["event_error_s"]
            evs = _f(ev) if ev is not None else ("-" if r["threshold_t_s"] is None
                                                 else f"none>{e['event_none_after_s']:.0f}")
            cells = []
            for lab in ("wls1", "wls2", "model", "px4"):
                v = e["rul"].get(lab)
                mark = "*" if lab == dp else " "
                cells.append(f"{mark}{'/'.join(_f(x) for x in v):>15}" if v else f"{'-':>16}")
            cov, wid = e.get("coverage_90"), e.get("bound_width_rel")
            lines.append(f"{r['flight']:<12} {r['gauge'][0]:>3}-{r['gauge'][1]:<4} {r['threshold_pct']:>4} "
                         f"{kind:<11} {e['soc_worst']:>9.3f} {e['soc_rms']:>6.3f} {evs:>8}  " + "  ".join(cells)
                         + f"  {_f(cov, '{:5.2f}'):>5} {_f(wid, '{:7.2f}'):>7}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flights", default=str(FLIGHTS), help="directory of flight folders")
    ap.add_argument("--only", nargs="*", help="flight names")
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--config", default=None, help="a parameter file (YAML, as replay's --config)")
    a = ap.parse_args(argv)
    root = pathlib.Path(a.flights)
    if not root.exists():
        print(f"no flights at {root}", file=sys.stderr)
        return 2
    res = score_all(root, a.only, config=a.config)
    if a.json:
        print(json.dumps({"default_predictor": default_predictor(), "flights": res,
                          "targets_ekf_default": targets(res)}, indent=1, default=str))
        return 0
    print(format_table(res))
    print()
    t = targets(res)
    for k in ("soc_within_0.05", "rul_within_10pct_50_75", "event_not_early_30s"):
        vals = {f: v[k] for f, v in t.items() if v[k] is not None}
        print(f"target {k} (ekf + {default_predictor()}): met on {sum(vals.values())}/{len(vals)}: "
              f"missed on {', '.join(f for f, v in vals.items() if not v) or 'none'}")
    cov = {r["flight"]: r["estimators"]["ekf"].get("coverage_90") for r in res}
    cov = {f: c for f, c in cov.items() if c is not None}
    if cov:
        wid = [r["estimators"]["ekf"]["bound_width_rel"] for r in res if r["flight"] in cov]
        print(f"90 % bounds of ekf + {default_predictor()} holding the gauge's threshold time (predictions from "
              f"minute 1): mean over {len(cov)} flights {np.mean(list(cov.values())):.2f} (per flight "
              f"{min(cov.values()):.2f}-{max(cov.values()):.2f}), median width over the remaining time "
              f"{np.median(wid):.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
