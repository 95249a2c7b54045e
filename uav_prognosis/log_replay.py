"""Replaying a flight log: the pack set-up from the log and the options, and the pipeline over the log.

The library behind ``uav-prognosis replay`` (and ``batch``, the benchmarks): :func:`prepare` builds
the configuration for a :class:`~uav_prognosis.logs.BatteryLog`, :func:`replay_log` runs the
pipeline (:func:`uav_prognosis.core.pipeline.run_offline`) and builds the run summary.

Where the pack description comes from, first match wins:

- cells:     ``--cells``, ``battery.cells`` in ``--config``, the log (cell count or
             cell voltages), else the only cell count the first resting voltage allows.
- capacity:  ``--capacity-ah``, ``battery.capacity_ah`` in ``--config``, the log
             (``BATT_CAPACITY``, ULog ``capacity``, BatteryState ``design_capacity``);
             there is no silent default: without one the command stops.  Its std
             ``battery.capacity_rel_std``: ``--capacity-rel-std``, else the config's unless
             ``--capacity-ah`` replaces the config's capacity (then the label-only default:
             ``core/params.capacity_layer``).
- OCV:       ``--chemistry``, an OCV in ``--config`` (e.g. from ``uav-prognosis fit``),
             the log's chemistry (DJI records: ``lihv``), else ``lipo``.
- initial SoC: ``--initial-soc``, ``estimator.initial_soc`` in ``--config``, else the
             first resting voltage through the OCV, with a standard deviation of 0.05
             (0.10 if the log starts under load) unless the config sets one.
- resistances: ``--config`` (e.g. from ``uav-prognosis fit``), else the defaults of the
             4S reference pack scaled to this pack's cell count.

Times in the summary are seconds since the first sample of the log.
"""
from __future__ import annotations

import math

import numpy as np

from .core import chemistry
from .core.battery import OCV
from .core.metrics import gauge_step_times, soc_vs_gauge_steps
from .core.params import CAPACITY_REL_STD_LABEL, BatteryParams, Config, ParameterError, capacity_layer, load_config
from .core.pipeline import run_offline
from .core.prognosis import mark_primary, prediction_label, svt_soc
from .logs import BatteryLog


class PackSetupError(ValueError):
    """The log and the options do not describe the pack (the message says what to pass)."""


#: the log's own gauge in the figures (Fig. 14's reference panel: estimate - gauge)
GAUGE_LABEL = "log's gauge"
#: initial SoC standard deviation when the SoC comes from the first voltage through the OCV:
#: at light load (|I| <= LIGHT_LOAD_C_RATE * C: ground idle), and under load
OCV_INIT_STD = 0.05
OCV_INIT_STD_LOADED = 0.10
LIGHT_LOAD_C_RATE = 0.25
#: a sample is "at rest" when |I| is below this many amperes per Ah of capacity, or 0.5 A
REST_C_RATE = 0.05
REST_MIN_A = 0.5


def explicit_keys(path) -> dict[str, set]:
    """Which keys a config file sets (so the log's own values only fill in what it leaves open)."""
    if path is None:
        return {}
    import yaml
    try:
        data = yaml.safe_load(open(path).read()) or {}
    except Exception:
        return {}  # load_config reports the real error
    return {k: set(v) for k, v in data.items() if isinstance(v, dict)} if isinstance(data, dict) else {}


def _resting_voltage(log: BatteryLog, capacity_ah: float) -> tuple[float, float, bool]:
    """(voltage, current, at_rest) of the first resting stretch (up to 5 s), or of the first sample."""
    thr = max(REST_MIN_A, REST_C_RATE * capacity_ah) if capacity_ah else REST_MIN_A
    rest = np.abs(log.current_a) <= thr
    if rest[0]:
        k = int(np.argmin(rest)) if not rest.all() else len(rest)
        sel = slice(0, k)
        within = log.t_s[sel] <= log.t_s[0] + 5.0
        v = log.voltage_v[sel][within]
        i = log.current_a[sel][within]
        return float(np.median(v)), float(np.median(i)), True
    # not at rest: the first sample that agrees with the median of the first few (a glitch in the
    # very first sample must not set the SoC)
    v5, i5 = log.voltage_v[:5], log.current_a[:5]
    vm, im = float(np.median(v5)), float(np.median(np.abs(i5)))
    ok = (np.abs(v5 - vm) <= 0.1 * abs(vm)) & np.isfinite(i5) & (np.abs(i5) < 1e3 * max(1.0, abs(im)))
    k = int(np.argmax(ok)) if ok.any() else 0
    return float(v5[k]), float(i5[k]), False


def infer_cells(v_rest: float, v_full_cell: float) -> list[int]:
    return [n for n in range(1, 25) if 3.3 <= v_rest / n <= v_full_cell + 0.05]


def scale_default_resistances(b, config_keys: set, src: dict):
    """The default resistances are those of the 4S reference pack; scale them to this pack's cells.

    N cells in series have N times a cell's resistance (and 1/N of its capacitance, so the
    30 s time constant stays).  Nothing is scaled by capacity: hobby packs of the same
    capacity differ several-fold in C rating and resistance, and on the real ArduPilot log
    (4S 1.76 Ah, 25 A) a per-Ah scaling gave a model drop of 8 V against the 1 V measured.
    Values the config file sets are kept; fit the pack (``uav-prognosis fit``) for better.
    """
    d = BatteryParams()
    if {"r_int_ohm", "r_d_ohm", "c_d_f"} & config_keys or b.cells == d.cells:
        return b
    k = b.cells / d.cells
    src["resistances"] = (f"defaults of the {d.cells}S reference pack scaled to {b.cells}S: "
                          f"R_int {d.r_int_ohm * k:.4g} ohm, R_d {d.r_d_ohm * k:.4g} ohm")
    return b.replace(r_int_ohm=d.r_int_ohm * k, r_d_ohm=d.r_d_ohm * k, c_d_f=d.c_d_f / k)


def _first(key: str, cli_value, config_keys: set, log_value):
    """(value to set or None to keep the config's, source or None if nothing gives it)."""
    if cli_value is not None:
        return cli_value, "--" + key.replace("_", "-")
    if key in config_keys:
        return None, "config"
    if log_value:
        return log_value, f"log ({log_value:g})"
    return None, None


def prepare(log: BatteryLog, a) -> tuple[Config, float, list[str], dict]:
    """The configuration for a log from the options ``a``; returns (cfg, initial_soc, notes, sources)."""
    cfg = load_config(getattr(a, "config", None))
    exp = explicit_keys(getattr(a, "config", None))
    bexp = exp.get("battery", set())
    notes: list[str] = []
    src: dict = {}
    b = cfg.battery
    chem = getattr(a, "chemistry", None)
    if chem:
        b = chemistry.apply(b, chem)
        src["ocv"] = f"--chemistry {chem}"
    elif "ocv_lambdas" in bexp:
        src["ocv"] = "config"
    elif log.chemistry:
        b = chemistry.apply(b, log.chemistry)
        src["ocv"] = f"log ({log.chemistry})"
    else:
        src["ocv"] = "default (lipo)"
    cap, src["capacity_ah"] = _first("capacity_ah", getattr(a, "capacity_ah", None), bexp, log.capacity_ah)
    if src["capacity_ah"] is None:
        raise PackSetupError(f"{log.source}: the log does not state the pack capacity; pass --capacity-ah "
                        f"(or battery.capacity_ah in --config)")
    rel_std = getattr(a, "capacity_rel_std", None)
    if src["capacity_ah"].startswith("--") or rel_std is not None:  # the flags: a layer over the config
        flags = {"capacity_ah": cap} if src["capacity_ah"].startswith("--") else {}
        if rel_std is not None:
            flags["capacity_rel_std"] = rel_std
        reset = capacity_layer(flags, {"capacity_ah": b.capacity_ah, "soh": b.soh, "capacity_rel_std": b.capacity_rel_std})
        if reset:
            notes.append(f"battery.capacity_rel_std {reset['capacity_rel_std']:g} (a capacity that is only the label) "
                         f"for --capacity-ah {cap:g}: the config's {b.capacity_rel_std:g} was for its own capacity "
                         f"{b.capacity_ah:g} Ah (pass --capacity-rel-std to state another)")
        b = b.replace(**flags, **reset)
    elif cap is not None:  # the log's: under the config's word, which did not give one
        b = b.replace(capacity_ah=cap)
    health = getattr(a, "health_in", None) or getattr(a, "health_out", None) or cfg.estimator.kind == "ekf_health"
    if health and (rel_std is not None or ("capacity_rel_std" in bexp and b.capacity_rel_std != CAPACITY_REL_STD_LABEL)):
        notes.append(f"battery.capacity_rel_std {b.capacity_rel_std:g} is for the estimators that keep the configured "
                     f"capacity (ekf, coulomb): ekf_health learns it, from its own prior "
                     f"estimator.health_initial_capacity_std {cfg.estimator.health_initial_capacity_std:g}")
    if log.soh and "soh" not in bexp:
        b = b.replace(soh=min(1.0, log.soh))
        src["soh"] = f"log ({log.soh:.3f})"
    v_rest, i_rest, at_rest = _resting_voltage(log, b.capacity_ah)
    cells, src["cells"] = _first("cells", getattr(a, "cells", None), bexp, log.cells)
    if src["cells"] is None:
        cand = infer_cells(v_rest, b.v_full_per_cell)
        if len(cand) != 1:
            opts = " or ".join(f"{n}S at {v_rest / n:.2f} V/cell" for n in cand) or "no cell count fits"
            raise PackSetupError(f"{log.source}: the log does not state the cell count and {v_rest:.2f} V does not "
                            f"tell it ({opts}); pass --cells")
        cells = cand[0]
        src["cells"] = f"inferred from the first voltage {v_rest:.2f} V"
        notes.append(f"cell count not in the log: {cells}S inferred from the first voltage {v_rest:.2f} V "
                     f"({v_rest / cells:.2f} V/cell)")
    if cells is not None:
        b = b.replace(cells=cells)
    b = scale_default_resistances(b, bexp, src)
    if "ocv_error_v" in bexp:  # the config's word on how well the OCV fits this pack beats the preset's
        b = b.replace(ocv_error_v=cfg.battery.ocv_error_v)
    if v_rest / b.cells > b.v_full_per_cell + 0.1:
        notes.append(f"the first voltage {v_rest / b.cells:.2f} V/cell is above the full-charge "
                     f"{b.v_full_per_cell:.2f} V/cell of the OCV: wrong --cells or --chemistry?")
    # threshold
    pr = cfg.prognosis
    if getattr(a, "svt_v_per_cell", None) is not None:
        pr = pr.replace(svt_v_per_cell=a.svt_v_per_cell)
    elif getattr(a, "threshold_soc", None) is not None:
        x = a.threshold_soc
        if not (isinstance(x, float) and 0.0 < x < 1.0):
            raise ParameterError(f"--threshold-soc = {x!r} is out of range: allowed (0, 1)")
        # the prognosis maps a per-cell OCV to SoC; hand it the OCV of that SoC
        pr = pr.replace(svt_v_per_cell=OCV(b).voltage(x) / b.cells)
    est = cfg.estimator
    cfg = Config(battery=b, vehicle=cfg.vehicle, mission=cfg.mission, noise=cfg.noise,
                 estimator=est, prognosis=pr)
    # initial SoC
    ocv = OCV(b)
    if getattr(a, "initial_soc", None) is not None:
        soc0 = a.initial_soc
        if not (0.0 <= soc0 <= 1.0) or not math.isfinite(soc0):
            raise ParameterError(f"--initial-soc = {soc0!r} is out of range: allowed [0, 1]")
        src["initial_soc"] = "--initial-soc"
    elif "initial_soc" in exp.get("estimator", set()):
        soc0 = cfg.estimator.initial_soc
        src["initial_soc"] = "config"
    else:
        if at_rest:
            v_ocv = v_rest + b.r_int_ohm * i_rest
            src["initial_soc"] = f"first resting voltage {v_rest:.3f} V"
        else:
            v_ocv = v_rest + (b.r_int_ohm + b.r_d_ohm) * i_rest
            src["initial_soc"] = f"first sample {v_rest:.3f} V + (R_int + R_d) * {i_rest:.2f} A"
            notes.append(f"the log does not start at rest ({i_rest:.2f} A): initial SoC from the first "
                         f"voltage corrected by (R_int + R_d) * I")
        soc0 = ocv.soc_from_voltage(v_ocv)
        if "initial_soc_std" not in exp.get("estimator", set()):
            # a SoC read off the OCV is good to a few per cent near rest (OCV model, relaxation):
            # the EKF should not give it up for the take-off's sag (which is resistance)
            light = abs(i_rest) <= LIGHT_LOAD_C_RATE * b.capacity_total_ah
            std = OCV_INIT_STD if light else OCV_INIT_STD_LOADED
            cfg = Config(battery=b, vehicle=cfg.vehicle, mission=cfg.mission, noise=cfg.noise,
                         estimator=cfg.estimator.replace(initial_soc_std=std), prognosis=pr)
            src["initial_soc_std"] = f"{std:g} ({'light load' if light else 'under load'} at the first sample)"
        lo, hi = ocv.voltage(0.0), ocv.voltage(1.0)
        if at_rest and (v_ocv > hi + 0.05 * b.cells or v_ocv < lo - 0.05 * b.cells):
            notes.append(f"the first voltage {v_ocv:.2f} V is outside the OCV range [{lo:.2f}, {hi:.2f}] V "
                         f"of the {b.cells}S pack: initial SoC clamped to {soc0:.2f}")
    return cfg, float(soc0), notes, src


def replay_log(log: BatteryLog, cfg: Config, initial_soc: float, progress=None, predictors=None,
               health_in: dict | None = None):
    """Run the pipeline over the log; returns (OfflineRun, summary dict).  ``health_in``: a health
    state file's object (ekf_health) to start from.  ``predictors`` default to every one replay
    reports: WLS orders 1 and 2 and the model-based predictor; the summary marks the default
    predictor's (``prognosis.default_predictor``) predictions ``"primary": true``."""
    if predictors is None:
        from .core.predictor_base import build_predictors
        predictors = build_predictors(cfg, ["wls1", "wls2", "model"])
    run = run_offline(cfg, log.t_s, log.voltage_v, log.current_a, initial_soc=initial_soc, progress=progress,
                      predictors=predictors, health_in=health_in, t_start_s=log.t0_s,
                      t_start_is_epoch=log.t0_is_epoch, temperature_c=log.temperature_c)
    final = run.final_soc
    s = {
        "input": log.metadata(),
        "samples": int(len(log)),
        "duration_s": log.duration_s,
        "estimator": run.kind,
        "initial_soc": initial_soc,
        "final_soc": final,
        "soc_svt": svt_soc(cfg.battery, cfg.prognosis),
        "default_predictor": default_predictor(cfg, run.predictions),
        "predictions": [p.to_dict() for p in run.predictions],
        "events": [e.to_dict() for e in run.events],
        "skipped": run.skipped,
        "gaps": run.gaps,
        "filter_widened": run.widened,
        "warnings": list(log.warnings),
        "parameters": cfg.to_dict(),
    }
    mark_primary(s["predictions"], s["default_predictor"])
    if log.gauge_soc is not None:
        s["gauge"] = gauge_summary(log.t_s, run.soc, log.gauge_soc, log.gauge_source)
    if log.temperature_c is not None:
        tc = log.temperature_c[np.isfinite(log.temperature_c)]
        s["temperature_c"] = {"first": float(tc[0]), "min": float(tc.min()), "max": float(tc.max())}
    return run, s


def default_predictor(cfg: Config, predictions) -> str:
    """The configured default predictor if it ran, else the configured WLS order."""
    labels = {prediction_label(p) for p in predictions}
    d = cfg.prognosis.default_predictor
    return d if d in labels or not labels else f"wls{cfg.prognosis.polynomial_order}"


def gauge_summary(t_s, soc, gauge, source: str | None) -> dict:
    """The estimate against the log's own gauge at the gauge's 5 % steps (a reference, not a truth)."""
    steps = gauge_step_times(t_s, gauge)
    err = soc_vs_gauge_steps(t_s, soc, steps)
    e = np.array([x for x in err.values() if x is not None])
    g = gauge[np.isfinite(gauge)]
    return {"source": source, "first": float(g[0]), "last": float(g[-1]),
            "steps_pct": {str(k): round(v, 3) for k, v in steps.items()},
            "soc_error_at_steps": {str(k): (None if v is None else round(v, 4)) for k, v in err.items()},
            "worst_abs_error": float(np.max(np.abs(e))) if e.size else None,
            "rms_error": float(np.sqrt(np.mean(e * e))) if e.size else None}
