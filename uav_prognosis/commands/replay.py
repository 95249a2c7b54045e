"""``uav-prognosis replay INPUT``: the estimator and prognosis over a recorded flight, as fast as possible.

The log (rosbag2, PX4 ULog, ArduPilot DataFlash, Airdata CSV, plain CSV or a cycler
CSV; see :mod:`uav_prognosis.logs`) is read into time, voltage and discharge-positive
current and run through the same pipeline as ``simulate`` and the nodes
(:func:`uav_prognosis.core.pipeline.run_offline`).

Where the pack description comes from, first match wins:

- cells:     ``--cells``, ``battery.cells`` in ``--config``, the log (cell count or
             cell voltages), else the only cell count the first resting voltage allows.
- capacity:  ``--capacity-ah``, ``battery.capacity_ah`` in ``--config``, the log
             (``BATT_CAPACITY``, ULog ``capacity``, BatteryState ``design_capacity``);
             there is no silent default: without one the command stops.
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
import sys

import numpy as np

from .. import argtypes
from ..cli import UserError
from ..core import chemistry
from ..core.battery import OCV
from ..core.metrics import gauge_step_times, soc_vs_gauge_steps
from ..core.params import BatteryParams, Config, ParameterError, load_config
from ..core.pipeline import run_offline
from ..core.prognosis import mark_primary, prediction_label, svt_soc
from ..core.robust import check_log_plausibility, check_time_units
from ..logs import FORMATS, BatteryLog, read_log
from ..report import dumps, write_report
from ..run_report import replay_report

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


def add_input_args(p) -> None:
    """INPUT and the options that say how to read it (replay, convert, fit)."""
    p.add_argument("input", metavar="INPUT", help="log file or rosbag2 directory")
    add_read_args(p)


def add_read_args(p) -> None:
    """The options that say how to read a log (replay, batch, convert, fit)."""
    p.add_argument("--format", choices=FORMATS, help="input format (default: detected)")
    p.add_argument("--topic", help="rosbag2: the BatteryState topic (default: the only one)")
    p.add_argument("--instance", type=argtypes.number("--instance", 0, 255, integer=True), metavar="N",
                   help="ulog/dataflash: battery instance (default: first)")
    p.add_argument("--battery", metavar="ID",
                   help="the pack of a log with several (rosbag2: MAVROS location id<N> -> N, ArduPilot frame_id, "
                        "PX4 id; ulog/dataflash: the instance); default the first; the summary lists the packs")
    p.add_argument("--columns", metavar="MAP",
                   help="CSV column mapping KEY=[-]COLUMN[*FACTOR],... with KEY time [s], voltage [V], current "
                        "[A, discharge positive; '-' flips], gauge [%%], temperature [degC] or temperature_f, "
                        "e.g. time=t_s,voltage=voltage_v,current=-current_a,gauge=percent (default: the "
                        "detected dialect's columns)")


def add_pack_args(p) -> None:
    p.add_argument("--config", metavar="FILE", help="YAML configuration (sections battery, estimator, prognosis, ...)")
    p.add_argument("--capacity-ah", type=argtypes.field("battery.capacity_ah"), metavar="X",
                   help="pack capacity C_0 [Ah] (default: from the log)")
    p.add_argument("--cells", type=argtypes.field("battery.cells"), metavar="N",
                   help="cells in series (default: from the log)")
    p.add_argument("--chemistry", choices=chemistry.CHEMISTRIES,
                   help="OCV preset: lipo (4.20 V full), lihv (4.35 V full), liion (default: lipo)")


def register(sub) -> None:
    p = sub.add_parser("replay", help="run the estimator and prognosis over a recorded flight log",
                       description=__doc__, formatter_class=__import__("argparse").RawDescriptionHelpFormatter)
    add_input_args(p)
    add_pack_args(p)
    p.add_argument("--initial-soc", type=argtypes.field("estimator.initial_soc"), metavar="X",
                   help="SoC at the first sample (default: first resting voltage through the OCV)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--svt-v-per-cell", type=argtypes.field("prognosis.svt_v_per_cell"), metavar="V",
                   help="safety voltage threshold per cell (OCV)")
    g.add_argument("--threshold-soc", type=argtypes.number("--threshold-soc", 0, 1, lo_open=True, hi_open=True),
                   metavar="X", help="predict the time to this SoC instead of the SVT")
    p.add_argument("--health-in", metavar="FILE",
                   help="health state file of the pack's last flight (JSON: capacity, resistance, SoC at its "
                        "end): start from it (implies estimator ekf_health)")
    p.add_argument("--health-out", metavar="FILE",
                   help="write the pack's health state after this flight (same format; may equal --health-in)")
    p.add_argument("--out", metavar="DIR", help="write summary.json, timeseries.csv and figures here")
    p.add_argument("--json", action="store_true", help="print the summary as JSON to stdout")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.add_argument("--no-mcap", action="store_true",
                   help="skip DIR/results/ (input, estimate, predictions, events as a ROS 2 MCAP bag)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar even on a terminal")
    p.add_argument("--model", action="store_true",
                   help="kept for old command lines: the model-based predictor (method \"model\", "
                        "core/model_predictor.py) now always runs beside the WLS orders 1 and 2")
    p.add_argument("--predictor", choices=("model", "wls1", "wls2"),
                   help="the default predictor, whose predictions are \"primary\" (default: "
                        "prognosis.default_predictor, \"model\": best on the real flights, README \"Real flights\")")
    p.add_argument("--power-profile", metavar="FILE",
                   help="mission power profile (CSV t_s,power_w): also the model-based predictor under that plan")
    p.set_defaults(func=run)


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
        raise UserError(f"{log.source}: the log does not state the pack capacity; pass --capacity-ah "
                        f"(or battery.capacity_ah in --config)")
    if cap is not None:
        b = b.replace(capacity_ah=cap)
    if log.soh and "soh" not in bexp:
        b = b.replace(soh=min(1.0, log.soh))
        src["soh"] = f"log ({log.soh:.3f})"
    v_rest, i_rest, at_rest = _resting_voltage(log, b.capacity_ah)
    cells, src["cells"] = _first("cells", getattr(a, "cells", None), bexp, log.cells)
    if src["cells"] is None:
        cand = infer_cells(v_rest, b.v_full_per_cell)
        if len(cand) != 1:
            opts = " or ".join(f"{n}S at {v_rest / n:.2f} V/cell" for n in cand) or "no cell count fits"
            raise UserError(f"{log.source}: the log does not state the cell count and {v_rest:.2f} V does not "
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


class ProgressBar:
    def __init__(self, stream=sys.stderr, width=30):
        self.stream, self.width, self.shown = stream, width, False

    def __call__(self, k: int, n: int) -> None:
        f = k / max(n, 1)
        fill = int(self.width * f)
        self.stream.write(f"\rreplay [{'#' * fill}{'.' * (self.width - fill)}] {100 * f:5.1f}%")
        self.stream.flush()
        self.shown = True

    def done(self):
        if self.shown:
            self.stream.write(f"\rreplay [{'#' * self.width}] 100.0%\n")
            self.stream.flush()


def check_units(log: BatteryLog) -> list[str]:
    """Time in ns, us or ms instead of s: converted (warnings returned); an implausible rate: refused."""
    f, warn, err = check_time_units(log.t_s)
    if err:
        raise UserError(f"{log.source}: {err}")
    if f != 1.0:  # divided by the integer 1000, 1e6, 1e9: the round trip from seconds is exact
        d = round(1.0 / f)
        log.t_s = log.t_s / d
        log.t0_s /= d
    return [warn] if warn else []


def check_plausible(log: BatteryLog, cfg: Config) -> list[str]:
    """The log against the configured pack's plausibility limits (core/robust.py): most samples
    outside them stop the command with a hint (wrong --cells? wrong units?), a few are warned of."""
    warns, err = check_log_plausibility(log.voltage_v, log.current_a, log.t_s, cfg.battery, cfg.estimator)
    if err:
        raise UserError(f"{log.source}: {err}")
    return warns


def run_notes(run) -> list[str]:
    """Warnings about what the estimator skipped or changed while running (the console's view)."""
    out = []
    gated = run.skipped.get("innovation_gate", 0)
    if gated:
        out.append(f"{gated} samples failed the innovation gate (estimator.gate_chi2) and were skipped")
    shown = 0
    for t, key, text in run.notices:
        if key == "filter_widened" and shown < 5:
            out.append(f"at {t:.1f} s: {text}")
            shown += 1
    if run.widened > shown:
        out.append(f"filter widened {run.widened} times in all")
    return out


def replay_log(log: BatteryLog, cfg: Config, initial_soc: float, progress=None, predictors=None,
               health_in: dict | None = None):
    """Run the pipeline over the log; returns (OfflineRun, summary dict).  ``health_in``: a health
    state file's object (ekf_health) to start from.  ``predictors`` default to every one replay
    reports: WLS orders 1 and 2 and the model-based predictor; the summary marks the default
    predictor's (``prognosis.default_predictor``) predictions ``"primary": true``."""
    if predictors is None:
        from ..core.predictor_base import build_predictors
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


def format_predictions(s: dict) -> str:
    """The default predictor's predictions (``--json`` has every predictor's)."""
    lines = [f"{'t [min]':>8} {'FE [s]':>9} {'RMT [s]':>9} {'SoC':>6}  note ({s.get('default_predictor', '')})"]
    for p in s["predictions"]:
        if not p.get("primary", True):
            continue
        if p["fe_s"] is None:
            lines.append(f"{p['t_s'] / 60:>8.1f} {'-':>9} {'-':>9} {p['soc']:>6.3f}  {p.get('reason', '')}")
        else:
            lines.append(f"{p['t_s'] / 60:>8.1f} {p['fe_s']:>9.1f} {p['rmt_s']:>9.1f} {p['soc']:>6.3f}  "
                         f"{'' if p.get('actionable') else '(before decision threshold)'}")
    return "\n".join(lines)


def read_health_state(path) -> dict:
    """A health state file (JSON, schema in the README) or a UserError saying why not."""
    from ..core.health import read_state_file
    try:
        return read_state_file(path)
    except ValueError as e:
        raise UserError(f"--health-in {e}") from None


def run(a) -> int:
    log = read_log(a.input, a.format, a.topic, a.instance, getattr(a, "columns", None), getattr(a, "battery", None))
    log.warnings.extend(check_units(log))
    cfg, soc0, notes, src = prepare(log, a)
    if (a.health_in or a.health_out) and cfg.estimator.kind != "ekf_health":
        cfg = cfg.with_overrides({"estimator": {"kind": "ekf_health"}})
        notes.append("--health-in/--health-out: estimator ekf_health (the health filter)")
    log.warnings.extend(notes)
    log.warnings.extend(check_plausible(log, cfg))
    for w in log.warnings:
        print(f"warning: {w}", file=sys.stderr)
    bar = ProgressBar() if (not a.no_progress and sys.stderr.isatty() and len(log) > 20000) else None
    if a.predictor:
        cfg = cfg.with_overrides({"prognosis": {"default_predictor": a.predictor}})
    predictors = None
    if a.power_profile:
        from ..core.power_profile import PowerProfile
        from ..core.predictor_base import build_predictors
        predictors = build_predictors(cfg, ["wls1", "wls2", "model", "model_profile"],
                                      power_profile=PowerProfile.from_csv(a.power_profile))
    from ..core.health import write_state_file
    health_in = read_health_state(a.health_in) if a.health_in else None
    runres, s = replay_log(log, cfg, soc0, bar, predictors, health_in)
    if bar:
        bar.done()
    for w in run_notes(runres):
        print(f"warning: {w}", file=sys.stderr)
        s["warnings"].append(w)
    s["sources"] = src
    if a.health_in or a.health_out:
        est = runres.estimator
        s["health_state_in"] = {"file": a.health_in, "soc_carried": est.carried_soc} if a.health_in else None
        if a.health_out:
            st = est.save_state(t_end_s=log.t0_s + log.duration_s, t_end_is_epoch=log.t0_is_epoch,
                                pack_id=log.info.get("pack_id"))
            write_state_file(a.health_out, st)
            s["health_state_out"] = st
    if a.out:
        write_report(a.out, replay_report(log, cfg, runres, s, mcap=not a.no_mcap, gauge_label=GAUGE_LABEL),
                     figures=not a.no_figures)
    if a.json:
        sys.stdout.write(dumps(s) + "\n")
    else:
        b = cfg.battery
        print(f"{log.format} {log.source}: {len(log)} samples over {log.duration_s:.1f} s; "
              f"{b.cells}S {b.capacity_ah:g} Ah, initial SoC {soc0:.3f} ({src['initial_soc']})")
        packs = log.info.get("packs") or log.info.get("instances")
        if packs and len(packs) > 1:
            print(f"packs found: {', '.join(map(str, packs))}; this is {log.info.get('pack', log.info.get('instance'))}")
        print(format_predictions(s))
        print(f"final SoC {s['final_soc']:.3f}" if s["final_soc"] is not None else "no estimate")
        g = s.get("gauge")
        if g and g["worst_abs_error"] is not None:
            print(f"against the log's gauge ({g['source']}, {100 * g['first']:.0f} -> {100 * g['last']:.0f} %) "
                  f"at its 5 % steps: worst {g['worst_abs_error']:.3f}, RMS {g['rms_error']:.3f}")
        for e in s["events"]:
            print(f"event at {e['t_s']:7.1f} s: {e['name']}")
        if a.out:
            print(f"report written to {a.out}")
    return 0
