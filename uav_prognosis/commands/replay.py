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
             there is no silent default: without one the command stops.  Its relative
             std (``battery.capacity_rel_std``): ``--capacity-rel-std``, else the config's
             unless ``--capacity-ah`` replaces the config's capacity, else 0.12 (a label).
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

import sys

from .. import argtypes
from ..cli import UserError
from ..core import chemistry
from ..core.params import Config
from ..core.robust import check_log_plausibility, check_time_units
from ..log_replay import (  # noqa: F401
    GAUGE_LABEL,
    PackSetupError,
    default_predictor,
    explicit_keys,
    gauge_summary,
    infer_cells,
    prepare,
    replay_log,
    scale_default_resistances,
)
from ..logs import FORMATS, BatteryLog, read_log  # noqa: F401
from ..memory import trim
from ..report import dumps, write_report
from ..run_report import replay_report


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
    p.add_argument("--capacity-rel-std", type=argtypes.field("battery.capacity_rel_std"), metavar="X",
                   help="relative std of the usable capacity (default: 0.12, a capacity that is only the label; "
                        "a --config's own value unless --capacity-ah replaces its capacity)")
    p.add_argument("--cells", type=argtypes.field("battery.cells"), metavar="N",
                   help="cells in series (default: from the log)")
    p.add_argument("--chemistry", choices=chemistry.CHEMISTRIES,
                   help="OCV preset: lipo (4.20 V full), lihv (4.35 V full), liion (default: the log's, e.g. lihv "
                        "for DJI records, else lipo)")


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
    f, warn, err = check_time_units(log.t_s, t0=log.t0_s)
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
        elif key == "unrested_start":
            out.append(f"at {t:.1f} s: {text}")
    if run.widened > shown:
        out.append(f"filter widened {run.widened} times in all")
    return out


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
    trim()  # the reader's freed blocks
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
    trim()  # the pipeline's freed blocks back to the system before the report (memory.py)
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
    b = cfg.battery
    head = (f"{log.format} {log.source}: {len(log)} samples over {log.duration_s:.1f} s; "
            f"{b.cells}S {b.capacity_ah:g} Ah, initial SoC {soc0:.3f} ({src['initial_soc']})")
    info = log.info
    if a.out:
        report = replay_report(log, cfg, runres, s, mcap=not a.no_mcap, gauge_label=GAUGE_LABEL)
        # the report holds the only references to the log's and the run's arrays from here on:
        # write_report releases them before the figures (10 million rows: 370 MB)
        del log, runres
        write_report(a.out, report, figures=not a.no_figures)
    if a.json:
        sys.stdout.write(dumps(s) + "\n")
    else:
        print(head)
        packs = info.get("packs") or info.get("instances")
        if packs and len(packs) > 1:
            print(f"packs found: {', '.join(map(str, packs))}; this is {info.get('pack', info.get('instance'))}")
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
