"""uav_prognosis beside NASA ProgPy on the same simulated discharges (run through ``run.sh``).

The battery is ProgPy's own ``BatteryCircuit`` cell (Daigle & Sankararaman 2013), so
ProgPy's model matches the battery exactly in the nominal case.  It is flown with
the electrical power profile of uav_prognosis's hexarotor mission, scaled to the
cell (same C-rate, times ``--power-scale``, default 0.6), and measured at 10 Hz with noise (0.01 V, 0.05 A, 0.2 K).

* ``nominal``: the cell as ProgPy's defaults describe it;
* ``aged``: 15 % less capacity (qMax, CMax, x0 and the Cb polynomial x0.85) and 30 %
  more resistance (Rs, Rcp0, Rcp1 x1.3) -- both estimators still configured nominal.

The event predicted is the same for all: the cell's open-circuit voltage (ProgPy's
Vb = qb / Cb) reaching the SVT of 3.65 V (as uav_prognosis's SVT is an OCV level).

* ProgPy: ``UnscentedKalmanFilter`` on (t, v) with the current as input; predictions by
  ``UnscentedTransformPredictor`` and ``MonteCarlo`` (100 samples), dt = 1 s, under the
  recent average power (the same 300 s window ours uses), i = P / v(x).
* uav_prognosis: its battery model identified from an HPPC test of the *nominal* cell
  (core/fitting.py, as a user would characterise a pack), the ``ekf_health`` estimator,
  the model-based predictor (recent average power) and the paper's WLS (order 2);
  the model-based predictor on the plain EKF as well (``model_ekf``: capacity and
  resistance as identified, not estimated in flight); a PX4-style baseline
  (core/baselines.py).

Printed: FE error per prediction time, mean and worst error, 5-95 % coverage, CPU time
(process time, so other load on the machine does not count) per estimator update and
per prediction.  ``--json FILE`` also writes the numbers.
"""
from __future__ import annotations

import argparse
import json
import math
import time
import warnings

import numpy as np
from progpy.models import BatteryCircuit
from progpy.predictors import MonteCarlo, UnscentedTransformPredictor
from progpy.state_estimators import UnscentedKalmanFilter

from uav_prognosis.core.baselines import Px4StyleBaseline
from uav_prognosis.core.fitting import fit_ecm
from uav_prognosis.core.load import AverageForecast
from uav_prognosis.core.mission import simulate_mission
from uav_prognosis.core.model_predictor import ModelPredictor
from uav_prognosis.core.params import Config, EstimatorParams, PrognosisParams
from uav_prognosis.core.pipeline import OnlinePipeline
from uav_prognosis.core.prognosis import WlsPrognoser, svt_soc

SVT_V = 3.65
FS_HZ = 10.0
NOISE = {"v": 0.01, "i": 0.05, "t": 0.2}
Z90 = 1.6448536269514722


def vb_of(params, x) -> float:
    """ProgPy BatteryCircuit's open-circuit (bulk capacitor) voltage Vb = qb / Cb."""
    soc = (params["CMax"] - params["qMax"] + x["qb"]) / params["CMax"]
    cb = params["Cbp0"] * soc ** 3 + params["Cbp1"] * soc ** 2 + params["Cbp2"] * soc + params["Cbp3"]
    return float(x["qb"] / cb)


class BatteryCircuitSVT(BatteryCircuit):
    """ProgPy's BatteryCircuit with one more event: SVT, the open-circuit voltage at SVT_V."""

    events = ["EOD", "SVT"]

    def event_state(self, x):
        es = super().event_state(x)
        p = self.parameters
        es["SVT"] = np.clip((vb_of(p, x) - SVT_V) / (p["V0"] - SVT_V), 0.0, 1.0)
        return es

    def threshold_met(self, x):
        tm = super().threshold_met(x)
        tm["SVT"] = vb_of(self.parameters, x) <= SVT_V
        return tm


def make_cell(aged: bool) -> BatteryCircuitSVT:
    m = BatteryCircuitSVT()
    if aged:
        p = m.parameters
        k = 0.85
        changes = {n: p[n] * k for n in ("qMax", "CMax", "Cb0", "Cbp0", "Cbp1", "Cbp2", "Cbp3")}
        changes.update({n: p[n] * 1.3 for n in ("Rs", "Rcp0", "Rcp1")})
        x0 = dict(p["x0"])
        x0["qb"] = x0["qb"] * k
        changes["x0"] = x0
        for n, v in changes.items():
            m.parameters[n] = v
    return m


def power_profile_cell(qmax_ah: float, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """The hexarotor mission's electrical power, per cell, scaled to the cell's capacity (x scale)."""
    cfg = Config()
    ms = simulate_mission(cfg, None, seed=0, noise=False)
    p = ms.current_true_a * ms.voltage_true_v / cfg.battery.cells * (qmax_ah / cfg.battery.capacity_ah) * scale
    t1 = np.arange(0.0, ms.t_s[-1], 1.0)
    return t1, np.interp(t1, ms.t_s, p)


def fly(m: BatteryCircuitSVT, prof_t, prof_p, seed: int, dt: float = 1.0 / FS_HZ):
    """Truth: the ProgPy cell under the power profile (i = P / v of the last step) to the SVT + 20 s."""
    rng = np.random.default_rng(seed)
    x = m.initialize()
    t, v_prev = 0.0, m.output(x)["v"]
    rows = []
    t_fe = None
    while True:
        p = float(np.interp(t, prof_t, prof_p, period=prof_t[-1] + 1.0))
        i = p / max(v_prev, 2.0)
        z = m.output(x)
        rows.append((t, z["v"], i, z["t"], vb_of(m.parameters, x)))
        if t_fe is None and rows[-1][4] <= SVT_V:
            t_fe = t
        if t_fe is not None and t >= t_fe + 20.0:
            break
        if t > 7200:
            raise RuntimeError("truth did not reach the SVT")
        x = m.next_state(x, m.InputContainer({"i": i}), dt)
        v_prev = float(z["v"])
        t = round(t + dt, 9)
    a = np.array(rows)
    meas = {"t": a[:, 0], "v": a[:, 1] + rng.normal(0, NOISE["v"], len(a)),
            "i": a[:, 2] + rng.normal(0, NOISE["i"], len(a)), "temp": a[:, 3] + rng.normal(0, NOISE["t"], len(a))}
    return meas, t_fe


def hppc_fit():
    """Identify uav_prognosis's model of the nominal cell from a simulated HPPC-like test."""
    m = BatteryCircuitSVT()
    x = m.initialize()
    q_ah = m.parameters["qMax"] / 3600.0
    dt, t = 1.0, 0.0
    rows = []
    phase_t = 0.0
    pulse = True
    while True:
        i = q_ah if pulse else 0.0  # 1C for 6 min (10 %), then 10 min rest
        z = m.output(x)
        rows.append((t, z["v"], i))
        if z["v"] <= m.parameters["VEOD"]:
            break
        x = m.next_state(x, m.InputContainer({"i": i}), dt)
        t += dt
        phase_t += dt
        if pulse and phase_t >= 360.0 or not pulse and phase_t >= 600.0:
            pulse, phase_t = not pulse, 0.0
    a = np.array(rows)
    fit = fit_ecm(a[:, 0], a[:, 1], a[:, 2], order=6, v_eod_per_cell=float(a[-1, 1]))
    return fit


def our_config(fit) -> Config:
    bp = fit.battery_params(cells=1)
    # the package's default estimator tuning, unchanged: its R (0.01 V^2) stands for model
    # mismatch as much as for sensor noise -- set to the sensor's 1e-4 V^2 the health states
    # chase the BatteryCircuit's different dynamics (FE -4 .. -8 %, bounds too narrow)
    est = EstimatorParams(kind="ekf_health")
    pro = PrognosisParams(svt_v_per_cell=SVT_V, update_period_s=120.0, initial_delay_s=30.0)
    return Config(battery=bp, estimator=est, prognosis=pro)


def run_ours(cfg: Config, meas, kind: str = "ekf_health"):
    s_svt = svt_soc(cfg.battery, cfg.prognosis)
    preds = [WlsPrognoser(cfg.prognosis, s_svt, 2),
             ModelPredictor(cfg.battery, cfg.prognosis, s_svt, AverageForecast(), label="model")]
    pipe = OnlinePipeline(cfg, kind, predictors=preds)
    px4 = Px4StyleBaseline(cfg.battery, s_svt, update_period_s=120.0, first_prediction_s=120.0)
    t_upd = 0.0
    t_pred = {"wls2": [], "model": []}
    est = pipe.estimator
    for t, v, i in zip(meas["t"].tolist(), meas["v"].tolist(), meas["i"].tolist()):
        if t >= pipe.engine.next_update_s:  # time the predictions separately from the update
            c = time.process_time()
            e = est.update(t, v, i)
            t_upd += time.process_time() - c
            pipe.load.add(e.t_s, v, i)
            for pr in preds:
                pr.add(e.t_s, e.soc, e.soc_var, v, i)
            for name, pr in (("wls2", preds[0]), ("model", preds[1])):
                c = time.process_time()
                p = pr.predict(e.t_s, pipe.prognosis.context(e.soc, e.soc_var))
                t_pred[name].append(time.process_time() - c)
                p.extra.setdefault("predictor", name)
                pipe.engine.predictions.append(p)
            pipe.engine.next_update_s += cfg.prognosis.update_period_s
        else:
            c = time.process_time()
            e = est.update(t, v, i)
            t_upd += time.process_time() - c
            pipe.load.add(e.t_s, v, i)
            for pr in preds:
                pr.add(e.t_s, e.soc, e.soc_var, v, i)
        px4.update(t, v, i)
    out = {}
    for name in ("wls2", "model"):
        ps = [p for p in pipe.engine.predictions if p.extra.get("predictor") == name]
        out[name] = [(p.t_s, p.fe_s, p.extra.get("fe_lo_s"), p.extra.get("fe_hi_s")) for p in ps]
    out["px4"] = [(p.t_s, p.fe_s, None, None) for p in px4.predictions]
    h = est.health_state() if kind == "ekf_health" else None
    cost = {"update_us": 1e6 * t_upd / len(meas["t"]),
            "predict_ms": {k: 1e3 * float(np.mean(v)) for k, v in t_pred.items()}}
    return out, cost, ({"soh": h.soh, "r_scale": h.rho} if h else {})


def run_progpy(meas, pred_times, n_mc: int = 100, mc: bool = True):
    m = BatteryCircuitSVT()  # configured nominal, always
    x0 = m.initialize()
    filt = UnscentedKalmanFilter(m, x0, R=np.diag([NOISE["t"] ** 2, NOISE["v"] ** 2]))
    ut = UnscentedTransformPredictor(m)
    mcp = MonteCarlo(m)
    t_upd = 0.0
    n_upd = 0
    res = {"progpy_ut": [], "progpy_mc": []}
    cost_pred = {"progpy_ut": [], "progpy_mc": []}
    win = []
    pi, i_prev = 0, 0.0
    for k, (t, v, i, temp) in enumerate(zip(meas["t"], meas["v"], meas["i"], meas["temp"])):
        win.append((t, v * i))
        while win and win[0][0] < t - 300.0:
            win.pop(0)
        if k:
            c = time.process_time()
            filt.estimate(float(t), m.InputContainer({"i": float(i_prev)}),
                          m.OutputContainer({"t": float(temp), "v": float(v)}))
            t_upd += time.process_time() - c
            n_upd += 1
        i_prev = i
        if pi < len(pred_times) and t >= pred_times[pi] - 1e-9:
            pi += 1
            p_avg = float(np.mean([w[1] for w in win]))

            def load(_t, x=None, p_avg=p_avg):
                v_now = m.output(x)["v"] if x is not None else 3.8
                return m.InputContainer({"i": p_avg / max(float(np.mean(v_now)), 2.0)})
            for name, pred, kw in (("progpy_ut", ut, {}), ("progpy_mc", mcp, {"n_samples": n_mc})):
                if name == "progpy_mc" and not mc:
                    continue
                c = time.process_time()
                with warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    r = pred.predict(filt.x, load, dt=1.0, t0=float(t), events=["SVT"], horizon=7200.0, **kw)
                cost_pred[name].append(time.process_time() - c)
                toe = r.time_of_event
                if name == "progpy_ut":
                    mu = float(toe.mean["SVT"])
                    sd = float(np.sqrt(np.asarray(toe.cov)[list(toe.keys()).index("SVT")][list(toe.keys()).index("SVT")]))
                    res[name].append((float(t), mu, mu - Z90 * sd, mu + Z90 * sd))
                else:
                    s = np.array([d["SVT"] for d in toe if d["SVT"] is not None], dtype=float)
                    s = s[np.isfinite(s)]
                    if s.size:
                        res[name].append((float(t), float(np.mean(s)), float(np.percentile(s, 5)),
                                          float(np.percentile(s, 95))))
                    else:
                        res[name].append((float(t), None, None, None))
    cost = {"update_us": 1e6 * t_upd / max(n_upd, 1),
            "predict_ms": {k: 1e3 * float(np.mean(v)) for k, v in cost_pred.items() if v}}
    return res, cost


def summarise(preds, t_fe):
    errs, cov, after_mid = [], [], []
    rows = {}
    for t, fe, lo, hi in preds:
        if t >= t_fe:
            continue
        e = None if fe is None else 100.0 * (fe - t_fe) / t_fe
        rows[t] = e
        errs.append(math.inf if e is None else abs(e))
        if t >= 0.5 * t_fe:
            after_mid.append(math.inf if e is None else abs(e))
        if lo is not None:
            cov.append(lo <= t_fe <= hi)
    return {"mean_abs_err_pct": float(np.mean(errs)) if errs else None,
            "max_abs_err_pct_after_midpoint": max(after_mid) if after_mid else None,
            "coverage_90": float(np.mean(cov)) if cov else None, "err_pct_by_t": rows}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--mc-samples", type=int, default=100)
    ap.add_argument("--no-mc", action="store_true", help="skip ProgPy's Monte Carlo predictor (slow)")
    ap.add_argument("--power-scale", type=float, default=0.6,
                    help="factor on the mission's per-cell power (default 0.6: about 1.6C mean on this "
                         "2.2 Ah cell; 1.0 is the hexarotor's 2.7C, beyond what the single-RC model "
                         "identified at 1C follows -- see the notes)")
    ap.add_argument("--json", metavar="FILE", help="write the results here too")
    a = ap.parse_args()
    fit = hppc_fit()
    cfg = our_config(fit)
    q_ah = BatteryCircuitSVT().parameters["qMax"] / 3600.0
    prof_t, prof_p = power_profile_cell(q_ah, a.power_scale)
    print(f"uav_prognosis model of the ProgPy cell from an HPPC test: C {fit.capacity_ah:.3f} Ah, "
          f"R_int {1e3 * fit.r_int_ohm:.1f} mOhm, R_d {1e3 * fit.r_d_ohm:.1f} mOhm, tau {fit.tau_s:.0f} s, "
          f"fit RMSE {1e3 * fit.rmse_v:.1f} mV; mean cell power {np.mean(prof_p):.1f} W")
    out = {"scenarios": {}, "cost": {}}
    for scen in ("nominal", "aged"):
        cell = make_cell(scen == "aged")
        meas, t_fe = fly(cell, prof_t, prof_p, a.seed)
        ours, cost_ours, health = run_ours(cfg, meas, "ekf_health")
        plain, cost_plain, _ = run_ours(cfg, meas, "ekf")
        ours = {"wls2": ours["wls2"], "model": ours["model"], "model_ekf": plain["model"], "px4": ours["px4"]}
        times = [t for t, *_ in ours["model"]]
        pp, cost_pp = run_progpy(meas, times, a.mc_samples, mc=not a.no_mc)
        allp = {**ours, **pp}
        summ = {k: summarise(v, t_fe) for k, v in allp.items()}
        out["scenarios"][scen] = {"true_fe_s": t_fe, "health": health, "predictors": summ}
        out["cost"][scen] = {"uav_prognosis": cost_ours, "uav_prognosis_ekf": cost_plain, "progpy": cost_pp}
        print(f"\n== {scen}: true FE {t_fe:.0f} s; ekf_health end-of-flight SoH {health['soh']:.3f}, "
              f"resistance x{health['r_scale']:.2f}")
        names = list(allp)
        print(f"{'t [s]':>6} " + " ".join(f"{n:>11}" for n in names) + "   (FE error, % of true FE)")
        for t in times:
            if t >= t_fe:
                continue
            cells = []
            for n in names:
                e = summ[n]["err_pct_by_t"].get(t)
                cells.append(f"{e:+10.2f}%" if e is not None else f"{'-':>11}")
            print(f"{t:6.0f} " + " ".join(cells))
        for key, label in (("mean_abs_err_pct", "mean |err| %"), ("max_abs_err_pct_after_midpoint", "max |err| >mid"),
                           ("coverage_90", "5-95 % cov.")):
            print(f"{label:>14} " + " ".join(f"{summ[n][key]:>11.2f}" if summ[n][key] is not None else f"{'-':>11}"
                                             for n in names))
        print(f"CPU: estimator update  ours ekf_health {cost_ours['update_us']:.1f} us, ekf "
              f"{cost_plain['update_us']:.1f} us   ProgPy UKF {cost_pp['update_us']:.0f} us"
              f"   ({cost_pp['update_us'] / cost_ours['update_us']:.0f}x)")
        for k, v in {**cost_ours["predict_ms"], **cost_pp["predict_ms"]}.items():
            print(f"CPU: prediction {k:<11} {v:10.3f} ms")
        mp = cost_ours["predict_ms"]["model"]
        for k, v in cost_pp["predict_ms"].items():
            print(f"     model vs {k}: {v / mp:.0f}x cheaper")
    if a.json:
        with open(a.json, "w") as f:
            json.dump(out, f, indent=2, default=float)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
