"""The run reports of simulate, replay and stack, built as one :class:`~uav_prognosis.report.RunReport` each.

Each builder returns the report (summary with the common :data:`~uav_prognosis.report.SUMMARY_KEYS`,
the ``timeseries.csv`` columns, the figure arguments); :func:`uav_prognosis.report.write_report`
writes any of them.  SoC columns and figure labels of the estimator come from the estimator
registry (``core/estimator_base.py``), so every estimator kind has them.
"""
from __future__ import annotations

import numpy as np

from .core.battery import OCV
from .core.estimator_base import estimator_column, estimator_label
from .core.prognosis import EV_DECISION
from .report import BlockColumn, RunReport


def _figures(cfg, summary: dict, predictions: list[dict], **kw) -> dict:
    bp = cfg.battery
    dec = next((e["t_s"] for e in summary["events"] if e["name"] == EV_DECISION), None)
    return dict(ocv=OCV(bp), soc_svt=summary["soc_svt"], svt_v=cfg.prognosis.svt_v_per_cell * bp.cells,
                eod_v=bp.v_eod_per_cell * bp.cells, predictions=predictions, decision_t_s=dec, **kw)


def experiment_report(res) -> RunReport:
    """``simulate``: the mission and each estimator's run (core/experiment.py ExperimentResult)."""
    s = res.summary()
    m = res.mission
    cols = {"t_s": m.t_s, "current_a": m.current_a, "voltage_v": m.voltage_v,
            "voltage_est_v": res.primary.v_est, "soc_true": m.soc_true}
    for kind, run in res.runs.items():
        cols[estimator_column(kind)] = run.soc
    ekf = res.runs.get("ekf", res.primary)
    cols["soc_ekf_std"] = np.sqrt(ekf.soc_var)
    cols.update({"current_true_a": m.current_true_a, "voltage_true_v": m.voltage_true_v,
                 "speed_mps": m.speed_mps, "duty": m.duty})
    if "temperature_c" in m.extra:
        cols["temperature_c"] = m.extra["temperature_c"]
    preds = [p.to_dict() | {"_alpha": p.extra.get("_alpha")} for p in res.primary.predictions]
    curves = {"true SoC": m.soc_true, **{estimator_label(k): r.soc for k, r in res.runs.items()}}
    fig = _figures(res.cfg, s, preds, t_s=m.t_s, current_a=m.current_a, voltage_v=m.voltage_v,
                   voltage_est_v=res.primary.v_est, soc_curves=curves, soc_for_fig8=m.soc_true,
                   soc_est_primary=res.primary.soc, true_fe_s=m.true_fe_s, pos_m=m.pos_m)
    return RunReport(s, cols, fig)


def replay_report(log, cfg, run, s: dict, mcap: bool = True, gauge_label: str = "gauge") -> RunReport:
    """``replay``: a log through the pipeline (commands/replay.py replay_log)."""
    cols = {"t_s": log.t_s, "current_a": log.current_a, "voltage_v": log.voltage_v,
            "voltage_est_v": run.v_est, "soc_est": run.soc, "soc_est_std": BlockColumn(np.sqrt, run.soc_var)}
    if log.gauge_soc is not None:
        cols["soc_gauge"] = log.gauge_soc  # the log's own battery gauge (reference)
    if log.temperature_c is not None:
        cols["temperature_c"] = log.temperature_c
    extras = []

    def html(d):
        from .html_report import flight_page, have_plotly
        if have_plotly():  # the interactive post-flight page, self-contained (plotly.js inside)
            (d / "report.html").write_text(flight_page(log, cfg, run, s), encoding="utf-8")
    extras.append(html)
    if mcap:
        def results(d):  # input and results, ROS 2 typed, for Foxglove / ros2 bag play
            from .results_mcap import write_results_bag
            write_results_bag(d / "results", log, cfg, run, s)
        extras.append(results)
    preds = [p.to_dict() | {"_alpha": p.extra.get("_alpha")} for p in run.predictions]
    curves = {f"{estimator_label(run.kind)} estimate": run.soc}
    if log.gauge_soc is not None:
        curves[gauge_label] = log.gauge_soc
    fig = _figures(cfg, s, preds, t_s=log.t_s, current_a=log.current_a, voltage_v=log.voltage_v,
                   voltage_est_v=run.v_est, soc_curves=curves, soc_for_fig8=run.soc, soc_truth_key=gauge_label,
                   soc_est_primary=run.soc)
    return RunReport(s, cols, fig, extras)


def stack_report(res, s: dict, cfg) -> RunReport:
    """``stack``: what the graph published (nodes/graph.py StackRun and its summary)."""
    r = res.record
    n = len(r.t_stamp_ns)
    if n == 0:
        raise ValueError("stack: no battery_estimate received, nothing to report")
    t0 = r.t_stamp_ns[0]
    t = np.array([(x - t0) / 1e9 for x in r.t_stamp_ns])

    def col(xs):
        a = np.full(n, np.nan)
        m = min(n, len(xs))
        a[:m] = xs[:m]
        return a
    soc_true, soc_est, v_model = col(r.soc_true), col(r.soc_est), col(r.voltage_model_v)
    kind = cfg.estimator.kind
    cols = {"t_s": t, "current_a": np.array(r.current_a), "voltage_v": np.array(r.voltage_v),
            "voltage_est_v": v_model, "soc_true": soc_true, estimator_column(kind): soc_est}
    preds = [p | {"_alpha": p.get("alpha")} for p in r.predictions]
    fig = _figures(cfg, s, preds, t_s=t, current_a=np.array(r.current_a), voltage_v=np.array(r.voltage_v),
                   voltage_est_v=v_model,
                   soc_curves={"true SoC": soc_true, f"{estimator_label(kind)} (battery_estimate)": soc_est},
                   soc_for_fig8=soc_true, soc_est_primary=soc_est, true_fe_s=s["true_fe_s"], pos_m=None)
    return RunReport(s, cols, fig)
