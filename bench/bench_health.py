"""Health filter (``ekf_health``) against the plain EKF on the real DJI flights and the scenarios.

``python bench/bench_health.py [--flights-only | --scenarios-only] [--seeds N] [--json]``

Real flights (``../shared/data/flights/``; skipped when absent), read as a user would
(pack from the log or the spec sheet, initial SoC from the first voltage through the OCV,
``core``'s default tuning): per flight the SoC error against the aircraft's own gauge
(worst / RMS over every gauge row, the Mini 2 at its 5 % steps) for ``ekf`` and
``ekf_health``, the share of gauge rows inside the estimate's +-2 sigma, whether the SoC
rises during the discharge (largest rise of the estimate over any stretch, while the
gauge does not rise), and the final capacity estimate against the gauge's learned
``full_mah``.  The Phantom 3 chains (3 -> 1 -> 0 and 7 -> 4 -> 2, one pack each) are run
twice: each flight alone, and with the health state carried from flight to flight
(``HealthEKF.save_state`` / ``load_state``, the files ``replay --health-in/--health-out`` use).

Scenarios (the simulator, ``evaluate``'s set): SoC RMSE / worst against the true SoC, the
+-2 sigma coverage and the final capacity / SoH, plus CPU microseconds per sample.
"""
from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time
from types import SimpleNamespace

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from uav_prognosis.core.estimators import make_estimator  # noqa: E402
from uav_prognosis.core.params import load_config  # noqa: E402
from uav_prognosis.logs.base import BatteryLog  # noqa: E402

FLIGHTS = ROOT.parent / "shared" / "data" / "flights"
P3_CHAINS = ((3, 1, 0), (7, 4, 2))
CONFIG = None  # --config FILE: tuning for every run
P3_CAPACITY = None  # --p3-capacity-ah X: the Phantom 3 packs configured with X Ah instead of the log's


# -- reading the flights (the package's readers, default options; the Mini 2 as in issue 9) ------
def _flight(name: str, path, gauge_steps=None, **opts) -> dict:
    from uav_prognosis.logs import read_log
    log = read_log(str(path))
    if gauge_steps is not None:  # the Mini 2's gauge: the first time at or below each 5 % step
        g_t = np.array([float(t) for t in gauge_steps.values()])
        g_soc = np.array([float(k) / 100.0 for k in gauge_steps])
    else:
        ok = np.isfinite(log.gauge_soc)
        g_t, g_soc = log.t_s[ok], log.gauge_soc[ok]
    return {"name": name, "log": log, "g_t": g_t, "g_soc": g_soc, "opts": opts,
            "full_ah": log.capacity_ah if log.info.get("capacity_source", "").startswith(("full", "CENTER")) else None}


def load_flights() -> list[dict]:
    if not FLIGHTS.is_dir():
        return []
    truth = json.loads((FLIGHTS / "dji_mini2" / "truth.json").read_text())
    out = [_flight("dji_mini2", FLIGHTS / "dji_mini2" / "flight.csv", truth["bms_percent_first_at_or_below_s"],
                   capacity_ah=truth["capacity_ah_spec"], cells=truth["cells"], chemistry="lihv")]
    # DJI intelligent flight batteries are LiHV (4.35 V per cell; the Phantom 3 reads 4.32 V per cell
    # under load at 100 %): --chemistry lihv, as the dji/txtlog readers will default to
    out += [_flight(f"phantom3_{k}", FLIGHTS / "dji_phantom3" / f"phantom3_{k}.csv", capacity_ah=P3_CAPACITY,
                    chemistry="lihv") for k in range(8)]
    out.append(_flight("dji_phantom4pro", FLIGHTS / "dji_phantom4pro" / "flight.csv", chemistry="lihv"))
    return out


def pack_config(log: BatteryLog, **opts):
    """(cfg, initial SoC) for a log as ``replay`` sets it up (options as replay's flags)."""
    from uav_prognosis.log_replay import prepare
    a = SimpleNamespace(config=CONFIG, capacity_ah=None, cells=None, chemistry=None, initial_soc=None,
                        svt_v_per_cell=None, threshold_soc=None)
    for k, v in opts.items():
        setattr(a, k, v)
    cfg, soc0, _notes, _src = prepare(log, a)
    return cfg, soc0


# -- scoring -----------------------------------------------------------------------------------
def _plain(est):
    """Eq. 14's plain EKF: with the resistance learned in flight switched off where that exists."""
    return est.replace(adapt_resistance=False) if hasattr(est, "adapt_resistance") else est


def run_estimator(cfg, kind, t, v, i, soc0, health_in=None, t0=None):
    """kind "ekf" is the default estimator (the configured ekf: it learns R); "ekf_plain" eq. 14's
    plain EKF.  ``health_in``: a health state file's object, the log's first stamp ``t0`` = (UNIX s, is_epoch)."""
    e = _plain(cfg.estimator) if kind == "ekf_plain" else cfg.estimator
    est = make_estimator(cfg.battery, e, "ekf" if kind == "ekf_plain" else kind, soc0)
    if health_in is not None:
        est.load_state(health_in, *(t0 or (None, False)))
    n = len(t)
    soc, var = np.full(n, np.nan), np.full(n, np.nan)
    tl, vl, il = t.tolist(), v.tolist(), i.tolist()
    c0 = time.process_time()
    for k in range(n):
        e = est.update(tl[k], vl[k], il[k])
        if e is not None:
            soc[k], var[k] = e.soc, e.soc_var
        elif k:  # a skipped sample (or a current spike held): the last estimate, as run_offline keeps it
            soc[k], var[k] = soc[k - 1], var[k - 1]
    cpu = time.process_time() - c0
    return est, soc, var, cpu / max(n, 1) * 1e6


def score_flight(t, soc, var, g_t, g_soc) -> dict:
    """SoC error against the gauge at the gauge's rows (estimate held from the last sample); the
    largest rise of the estimate over the flight."""
    k = np.clip(np.searchsorted(t, g_t, side="right") - 1, 0, len(t) - 1)
    e = soc[k] - g_soc
    sd = np.sqrt(np.maximum(var[k], 0.0))
    ok = np.isfinite(e)
    # a rise of the estimate while the gauge keeps falling: the largest climb over any stretch
    def rise_of(x):
        x = x[np.isfinite(x)]
        return float(np.max(x - np.minimum.accumulate(x))) if len(x) else 0.0
    s = soc[np.isfinite(soc)]
    rise = rise_of(soc)
    return {"worst": float(np.max(np.abs(e[ok]))), "rms": float(np.sqrt(np.mean(e[ok] ** 2))),
            "cov": float(np.mean(np.abs(e[ok]) <= 2.0 * sd[ok] + 0.01)),  # +-1 % gauge resolution
            "rise": rise, "final": float(s[-1])}


#: the RUL is scored to this gauge step [%] (issue 9: the flight's last 5 % step; 20 % for the Mini 2,
#: 30 % for phantom3_2 and phantom3_5, 45 % for phantom3_1); flights shorter than RUL_MIN_S to it are not
RUL_STEP = {"dji_mini2": 20, "phantom3_2": 30, "phantom3_5": 30, "phantom3_1": 45}
RUL_MIN_S = 150.0
RUL_AT = (0.25, 0.5, 0.75)


def rul_errors(f, cfg, soc0, kind, health_in=None) -> dict | None:
    """Relative RUL error [%] of the model predictor at 25 / 50 / 75 % of the time to the flight's
    RUL step (the latest accepted prediction at or before each point; predictions every 10 s)."""
    from uav_prognosis.core.battery import OCV
    from uav_prognosis.core.metrics import gauge_step_times
    from uav_prognosis.core.pipeline import run_offline
    from uav_prognosis.core.predictor_base import build_predictors, default_selection
    log = f["log"]
    steps = ({int(round(100 * g)): float(t) for t, g in zip(f["g_t"], f["g_soc"])} if f["name"] == "dji_mini2"
             else gauge_step_times(f["g_t"], f["g_soc"]))
    step = RUL_STEP.get(f["name"], min(steps) if steps else None)
    t_end = steps.get(step)
    if t_end is None or t_end < RUL_MIN_S:
        return None
    b = cfg.battery
    pr = cfg.prognosis.replace(svt_v_per_cell=OCV(b).voltage(step / 100.0) / b.cells, update_period_s=10.0)
    c = cfg.__class__(battery=b, vehicle=cfg.vehicle, mission=cfg.mission, noise=cfg.noise,
                      estimator=cfg.estimator.replace(kind=kind), prognosis=pr)
    if kind == "ekf_plain":
        c = c.__class__(**{**{k: getattr(c, k) for k in ("battery", "vehicle", "mission", "noise", "prognosis")},
                           "estimator": _plain(c.estimator)})
    run = run_offline(c, log.t_s, log.voltage_v, log.current_a, initial_soc=soc0,
                      predictors=build_predictors(c, default_selection(c, None, True)), health_in=health_in)
    preds = [p for p in run.predictions if p.extra.get("predictor") == "model" and p.accepted and p.fe_s]
    out = {"step": step, "t_end_s": t_end}
    for x in RUL_AT:
        t_a = x * t_end
        ok = [p for p in preds if p.t_s <= t_a + 1e-9]
        out[x] = None if not ok else 100.0 * ((ok[-1].fe_s - ok[-1].t_s) - (t_end - ok[-1].t_s)) / (t_end - ok[-1].t_s)
    return out


def flight_rows(flights, chain=None, rul=False) -> list[dict]:
    from uav_prognosis.core.health import HealthEKF
    chain = hasattr(HealthEKF, "save_state") if chain is None else chain
    rows = []
    by = {f["name"]: f for f in flights}
    carried = {}
    if chain:
        for ch in P3_CHAINS:
            state = None
            for k in ch:
                f = by.get(f"phantom3_{k}")
                if f is None:
                    continue
                log = f["log"]
                cfg, soc0 = pack_config(log, **f["opts"])
                est, soc, var, _ = run_estimator(cfg, "ekf_health", log.t_s, log.voltage_v, log.current_a,
                                                 soc0, state, (log.t0_s, log.t0_is_epoch))
                carried[f["name"]] = (score_flight(log.t_s, soc, var, f["g_t"], f["g_soc"]),
                                      est.health_state().capacity_ah, state is not None)
                state = est.save_state(t_end_s=log.t0_s + float(log.t_s[-1]), t_end_is_epoch=log.t0_is_epoch)
    for f in flights:
        log = f["log"]
        cfg, soc0 = pack_config(log, **f["opts"])
        row = {"flight": f["name"], "cap_cfg": cfg.battery.capacity_total_ah, "full_ah": f["full_ah"],
               "samples": len(log), "soc0": soc0}
        kinds = ("ekf", "ekf_health") + (("ekf_plain",) if _plain(cfg.estimator) != cfg.estimator else ())
        for kind in kinds:
            est, soc, var, us = run_estimator(cfg, kind, log.t_s, log.voltage_v, log.current_a, soc0)
            row[kind] = score_flight(log.t_s, soc, var, f["g_t"], f["g_soc"])
            row[kind]["us"] = us
            if rul and kind != "ekf_plain":
                row[kind]["rul"] = rul_errors(f, cfg, soc0, kind)
            if kind == "ekf_health":
                h = est.health_state()
                row["cap_est"], row["cap_std"], row["rho"] = h.capacity_ah, h.capacity_std_ah, h.rho
        if f["name"] in carried:
            sc, cap, _ = carried[f["name"]]
            row["chained"] = sc | {"cap_est": cap}
        rows.append(row)
    return rows


def print_rul(rows) -> None:
    print("\nreal flights: RUL error [%] of the model predictor at 25 / 50 / 75 % of the time to the gauge step")
    print(f"{'flight':<16} {'step':>4} {'t [s]':>6} | {'ekf + model':>20} | {'ekf_health + model':>20}")

    def f(r):
        return " ".join("   -  " if r[x] is None else f"{r[x]:+6.0f}" for x in RUL_AT)
    for r in rows:
        a, b = r["ekf"].get("rul"), r["ekf_health"].get("rul")
        if a is None or b is None:
            continue
        print(f"{r['flight']:<16} {a['step']:>3}% {a['t_end_s']:6.0f} | {f(a):>20} | {f(b):>20}")


def print_flights(rows) -> None:
    print("real flights (ekf: the default estimator, it learns R): SoC - gauge (worst / RMS), share of gauge rows within "
          "+-2 sigma (+1 % gauge step), largest SoC rise; ekf_health capacity vs the gauge's learned capacity; "
          "chained: ekf_health with the state carried (capacity at the end); eq. 14's plain EKF")
    print(f"{'flight':<16} {'ekf worst/rms':>14} {'cov':>5} {'rise':>5} | {'health worst/rms':>16} {'cov':>5} "
          f"{'rise':>5} | {'cap est':>8} {'+-1sd':>6} {'gauge':>6} {'err%':>6} | {'chained w/rms, cap':>20}")
    for r in rows:
        a, b = r["ekf"], r["ekf_health"]
        full = r["full_ah"]
        err = f"{100 * (r['cap_est'] / full - 1):+6.1f}" if full else "     -"
        ch = r.get("chained")
        chs = f"{ch['worst']:.3f}/{ch['rms']:.3f} {ch['cap_est']:.3f}" if ch else ""
        d = r.get("ekf_plain")
        chs += f" | eq. 14 ekf {d['worst']:.3f}/{d['rms']:.3f} rise {d['rise']:.3f}" if d else ""
        print(f"{r['flight']:<16} {a['worst']:6.3f}/{a['rms']:.3f} {a['cov']:5.2f} {a['rise']:5.3f} | "
              f"{b['worst']:8.3f}/{b['rms']:.3f} {b['cov']:5.2f} {b['rise']:.3f} | "
              f"{r['cap_est']:8.3f} "
              f"{r['cap_std']:6.3f} {full or 0:6.3f} {err} | {chs:>20}")


# -- scenarios -----------------------------------------------------------------------------------
def scenario_rows(seeds: int) -> list[dict]:
    from uav_prognosis.core.mission import simulate_mission
    from uav_prognosis.evaluation import SCENARIOS, scenario_setup
    from uav_prognosis.truth.scenarios import decimate
    cfg = load_config(CONFIG)
    rows = []
    for name in SCENARIOS:
        acc = {k: {"rmse": [], "worst": [], "cov": [], "rise": [], "us": []} for k in ("ekf", "ekf_health")}
        soh = []
        for seed in range(seeds):
            cfg_s, truth, dist, rate = scenario_setup(name, cfg, seed)
            m = simulate_mission(cfg_s, truth, seed=seed, noise=True, disturbance_w=dist)
            t, v, i, st = m.t_s, m.voltage_v, m.current_a, m.soc_true
            if rate is not None:
                idx = np.searchsorted(m.t_s, decimate(t, v, i, rate, seed)[0] - 1e-9)
                t, v, i = decimate(t, v, i, rate, seed)
                st = m.soc_true[np.clip(idx, 0, len(st) - 1)]
            t = t - t[0]
            for kind in acc:
                est, soc, var, us = run_estimator(cfg, kind, t, v, i, None)
                e = soc - st
                a = acc[kind]
                a["rmse"].append(float(np.sqrt(np.mean(e ** 2))))
                a["worst"].append(float(np.max(np.abs(e))))
                a["cov"].append(float(np.mean(np.abs(e) <= 2.0 * np.sqrt(var))))
                sw = soc
                a["rise"].append(float(np.max(sw - np.minimum.accumulate(sw))) if len(sw) else 0.0)
                a["us"].append(us)
                if kind == "ekf_health":
                    soh.append(est.health_state().soh)
        rows.append({"scenario": name, "true_soh": truth.soh if hasattr(truth, "soh") else None,
                     "soh_est": float(np.mean(soh)),
                     **{k: {m: float(np.mean(x)) if m != "worst" else float(np.max(x)) for m, x in a.items()}
                        for k, a in acc.items()}})
    return rows


def print_scenarios(rows, seeds) -> None:
    print(f"\nscenarios ({seeds} seeds): SoC - truth RMSE (mean) / worst (max), share within +-2 sigma, "
          f"largest SoC rise, CPU us/sample; ekf_health SoH")
    print(f"{'scenario':<18} {'ekf rmse/worst':>15} {'cov':>5} {'us':>4} | {'health rmse/worst':>17} {'cov':>5} "
          f"{'rise':>6} {'us':>4} | {'SoH est':>7} {'true':>5}")
    for r in rows:
        a, b = r["ekf"], r["ekf_health"]
        print(f"{r['scenario']:<18} {a['rmse']:7.4f}/{a['worst']:.4f} {a['cov']:5.2f} {a['us']:4.1f} | "
              f"{b['rmse']:9.4f}/{b['worst']:.4f} {b['cov']:5.2f} {b['rise']:6.4f} {b['us']:4.1f} | "
              f"{r['soh_est']:7.3f} {r['true_soh'] or 1.0:5.2f}")


def cpu_rows() -> list[dict]:
    """CPU [us] per sample (process time, best of 3) of ekf and ekf_health on the nominal mission
    at 100, 10 and 1 Hz (at 1 Hz every sample is an ekf_health filter step)."""
    from uav_prognosis.core.mission import Truth, simulate_mission
    cfg = load_config(CONFIG)
    m = simulate_mission(cfg, Truth(), seed=0)
    rows = []
    for step, hz in ((1, 100), (10, 10), (100, 1)):
        t, v, i = (np.asarray(a)[::step].tolist() for a in (m.t_s, m.voltage_v, m.current_a))
        row = {"rate_hz": hz}
        for kind in ("ekf", "ekf_health"):
            best = math.inf
            for _ in range(3):
                est = make_estimator(cfg.battery, cfg.estimator, kind)
                upd = est.update
                c0 = time.process_time()
                for a, b, c in zip(t, v, i):
                    upd(a, b, c)
                best = min(best, (time.process_time() - c0) / len(t) * 1e6)
            row[kind] = best
        rows.append(row)
    return rows


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--flights-only", action="store_true")
    p.add_argument("--scenarios-only", action="store_true")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--json", action="store_true")
    p.add_argument("--no-rul", action="store_true", help="skip the RUL scoring (model predictor) of the flights")
    p.add_argument("--config", metavar="FILE", help="YAML configuration (e.g. estimator.health_* tuning)")
    p.add_argument("--p3-capacity-ah", type=float, metavar="X",
                   help="configure the Phantom 3 packs with X Ah (default: the log's learned full_mah)")
    a = p.parse_args(argv)
    global CONFIG, P3_CAPACITY
    CONFIG, P3_CAPACITY = a.config, a.p3_capacity_ah
    out = {}
    if not a.scenarios_only:
        flights = load_flights()
        if not flights:
            print(f"no flights in {FLIGHTS}: skipped")
        else:
            out["flights"] = flight_rows(flights, rul=not a.no_rul)
            if not a.json:
                print_flights(out["flights"])
                if not a.no_rul:
                    print_rul(out["flights"])
    if not a.flights_only:
        out["scenarios"] = scenario_rows(a.seeds)
        if not a.json:
            print_scenarios(out["scenarios"], a.seeds)
    out["cpu_us_per_sample"] = cpu_rows()
    if not a.json:
        print("\nCPU us per sample (process time, best of 3; nominal mission): " + ", ".join(
            f"{r['rate_hz']} Hz ekf {r['ekf']:.1f} / ekf_health {r['ekf_health']:.1f}" for r in out["cpu_us_per_sample"]))
    if a.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
