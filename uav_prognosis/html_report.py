"""Post-flight HTML reports: one page per flight, one fleet page; interactive (plotly.js), no network.

``flight_page(...)`` returns a whole HTML document: a header table (log, pack, sources,
warnings) and four interactive plots -- the SoC estimate with its 2-sigma band beside the
log's own gauge, the threshold SoC and the threshold events as markers; the measured and the
modelled voltage; the FE predictions with their 5-95 % bounds against the time the log
reached the threshold (and the autopilot's own time-to-empty where the log has one); the
RMT predictions the same way.  ``fleet_page(flights, packs)`` shows the prediction accuracy
per aircraft, the packs' capacity and resistance over their flights, and the packs that
need attention, with links to every flight's page.

The figures are written as plotly.js JSON by hand (no plotly Python objects: a page costs
milliseconds) and the plotly.js bundle comes from the installed ``plotly`` package: embedded
in the page (``js="inline"``, one self-contained file of about 4.8 MB), or referenced as a
file next to it (``js="plotly.min.js"`` or a relative path; :func:`write_plotly_js` writes it),
which ``batch`` uses so that a thousand pages share one copy.  Every page sets
``data-plots`` on ``<body>`` to the number of plots drawn and ``data-errors`` to the script
errors seen (the headless-browser test reads both).
"""
from __future__ import annotations

import html
import json
import math
import pathlib

import numpy as np

#: at most this many points per trace (a 20-minute 100 Hz log has 120,000)
MAX_POINTS = 2000
PLOTLY_JS_NAME = "plotly.min.js"
COLORS = {"est": "#1f77b4", "gauge": "#ff7f0e", "meas": "#7f7f7f", "model": "#d62728", "truth": "#2ca02c",
          "autopilot": "#9467bd"}
EVENT_SYMBOLS = {"decision_threshold_crossed": "diamond", "svt_reached": "x", "end_of_discharge_reached": "star",
                 "r2_gate_failed": "circle-open"}


def have_plotly() -> bool:
    """Whether the plotly package (the ``fleet`` extra, which carries plotly.js) is installed."""
    import importlib.util
    return importlib.util.find_spec("plotly") is not None


def plotly_js() -> str:
    from plotly.offline import get_plotlyjs
    return get_plotlyjs()


def write_plotly_js(directory) -> pathlib.Path:
    """``plotly.min.js`` in ``directory`` (written once; pages refer to it by a relative path)."""
    p = pathlib.Path(directory) / PLOTLY_JS_NAME
    if not p.exists() or p.stat().st_size < 1000:
        tmp = p.with_name(f".{p.name}.tmp")
        tmp.write_text(plotly_js(), encoding="utf-8")
        tmp.replace(p)
    return p


def _num(a) -> list:
    """JSON-safe list (NaN/inf -> null: a gap in the trace)."""
    a = np.asarray(a, dtype=float)
    return [None if not math.isfinite(x) else round(x, 6) for x in a.tolist()]


def _pick(n: int, max_points: int = MAX_POINTS) -> np.ndarray:
    if n <= max_points:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, max_points).round().astype(int))


#: rows scanned at a time by the searches below (no whole-log temporaries on logs of millions of rows)
_SCAN = 1 << 16


def _first_crossing(t, y, level) -> float | None:
    """Time of the first finite ``y <= level``, or None."""
    for k0 in range(0, len(y), _SCAN):
        yy = np.asarray(y[k0:k0 + _SCAN], dtype=float)
        k = np.flatnonzero(np.isfinite(yy) & (yy <= level))
        if k.size:
            return float(t[k0 + k[0]])
    return None


def _finite_near(y, j: int, step: int) -> int | None:
    """The first index from ``j`` on (step 1) or before ``j`` (step -1) where ``y`` is finite."""
    n = len(y)
    while 0 <= j < n:
        lo, hi = (j, min(n, j + _SCAN)) if step > 0 else (max(0, j - _SCAN + 1), j + 1)
        k = np.flatnonzero(np.isfinite(y[lo:hi]))
        if k.size:
            return lo + int(k[0] if step > 0 else k[-1])
        j = hi if step > 0 else lo - 1
    return None


def _interp_finite(t, y, x: float) -> float | None:
    """``numpy.interp(x, t[finite], y[finite])`` of increasing ``t``, from the two finite
    neighbours of ``x`` only (the same arithmetic, without copying the finite rows)."""
    j = int(np.searchsorted(t, x, side="right"))
    idx = [k for k in (_finite_near(y, j - 1, -1), _finite_near(y, j, 1)) if k is not None]
    if not idx:
        return None
    # (the two rows only: np.asarray(y, dtype=float) of a float32 column copied the whole log)
    return float(np.interp(x, np.asarray(t[idx], dtype=float), np.asarray(y[idx], dtype=float)))


def _page(title: str, body: str, plots: list[tuple[str, dict, dict]], js: str) -> str:
    if js == "inline":
        js_tag = f"<script>{plotly_js()}</script>"
    else:
        js_tag = f'<script src="{html.escape(js)}"></script>'
    specs = json.dumps([{"id": i, "data": d, "layout": lay} for i, d, lay in plots], allow_nan=False)
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>{html.escape(title)}</title>
<meta name="viewport" content="width=device-width, initial-scale=1">
<script>window.__errors = []; window.addEventListener("error", function (e) {{ window.__errors.push(String(e.message)); }});</script>
{js_tag}
<style>
body {{ font-family: system-ui, sans-serif; margin: 1.5em; color: #222; }}
table {{ border-collapse: collapse; font-size: 0.9em; }} td, th {{ border: 1px solid #ccc; padding: 2px 8px; text-align: left; }}
.plot {{ width: 100%; height: 420px; }} .warn {{ color: #a40; }} .attention {{ background: #fee; }}
</style></head>
<body data-plots="0" data-errors="">
{body}
<script>
(function () {{
  var specs = {specs}, drawn = 0;
  specs.forEach(function (s) {{
    try {{ Plotly.newPlot(s.id, s.data, s.layout, {{responsive: true, displaylogo: false}}); drawn += 1; }}
    catch (e) {{ window.__errors.push(String(e)); }}
  }});
  document.body.setAttribute("data-plots", String(drawn));
  document.body.setAttribute("data-errors", window.__errors.join(" | "));
}})();
</script>
</body></html>
"""


def _table(rows: list[tuple[str, object]]) -> str:
    return "<table>" + "".join(f"<tr><th>{html.escape(k)}</th><td>{html.escape(str(v))}</td></tr>"
                               for k, v in rows if v is not None and v != "") + "</table>"


def _layout(title: str, xt: str, yt: str, **kw) -> dict:
    lay = {"title": {"text": title}, "xaxis": {"title": {"text": xt}}, "yaxis": {"title": {"text": yt}},
           "hovermode": "x unified", "legend": {"orientation": "h", "y": -0.2}, "margin": {"t": 50},
           "showlegend": True}
    lay.update(kw)
    return lay


def flight_page(log, cfg, run, summary: dict, js: str = "inline", title: str | None = None) -> str:
    """The post-flight page of one replayed log (see the module docstring)."""
    t = np.asarray(log.t_s, dtype=float)
    k = _pick(len(t))
    tm = t[k] / 60.0
    # the plotted points only (k): a log of millions of rows must not be copied whole several times
    soc_k = np.asarray(run.soc[k], dtype=float)
    sd_k = np.sqrt(np.maximum(np.nan_to_num(np.asarray(run.soc_var[k], dtype=float), nan=0.0), 0.0))
    soc_svt = summary.get("soc_svt")
    label = getattr(run, "kind", "estimate")
    # --- SoC
    d_soc = [
        {"x": tm.tolist(), "y": _num(soc_k + 2 * sd_k), "mode": "lines", "line": {"width": 0}, "showlegend": False,
         "hoverinfo": "skip", "name": "+2 sigma"},
        {"x": tm.tolist(), "y": _num(soc_k - 2 * sd_k), "mode": "lines", "line": {"width": 0}, "fill": "tonexty",
         "fillcolor": "rgba(31,119,180,0.2)", "name": "2-sigma band", "hoverinfo": "skip"},
        {"x": tm.tolist(), "y": _num(soc_k), "mode": "lines", "name": f"SoC estimate ({label})",
         "line": {"color": COLORS["est"]}},
    ]
    g = getattr(log, "gauge_soc", None)
    if g is not None:
        d_soc.append({"x": tm.tolist(), "y": _num(np.asarray(g)[k]), "mode": "lines",
                      "name": f"log's gauge ({getattr(log, 'gauge_source', None) or 'gauge'})",
                      "line": {"color": COLORS["gauge"], "dash": "dot"}})
    shapes, notes = [], []
    if soc_svt is not None:
        shapes.append({"type": "line", "xref": "paper", "x0": 0, "x1": 1, "y0": soc_svt, "y1": soc_svt,
                       "line": {"color": "#999", "dash": "dash", "width": 1}})
        notes.append({"xref": "paper", "x": 0.01, "y": soc_svt, "yanchor": "bottom", "showarrow": False,
                      "text": f"threshold SoC {soc_svt:.3f}", "font": {"color": "#777", "size": 11}})
    evs = summary.get("events", [])
    if evs:
        ex = [e["t_s"] / 60.0 for e in evs]
        ey = [_interp_finite(t, run.soc, e["t_s"]) for e in evs]
        d_soc.append({"x": ex, "y": ey, "mode": "markers+text", "name": "threshold events",
                      "text": [e["name"].replace("_", " ") for e in evs], "textposition": "top right",
                      "marker": {"size": 11, "color": "#000",
                                 "symbol": [EVENT_SYMBOLS.get(e["name"], "circle") for e in evs]}})
    plots = [("plot-soc", d_soc, _layout("State of charge", "time [min]", "SoC [1]", shapes=shapes, annotations=notes,
                                         yaxis={"title": {"text": "SoC [1]"}, "range": [-0.02, 1.05]}))]
    # --- voltage
    d_v = [{"x": tm.tolist(), "y": _num(np.asarray(log.voltage_v)[k]), "mode": "lines", "name": "measured",
            "line": {"color": COLORS["meas"]}},
           {"x": tm.tolist(), "y": _num(np.asarray(run.v_est)[k]), "mode": "lines", "name": "model (eq. 2)",
            "line": {"color": COLORS["model"]}},
           {"x": tm.tolist(), "y": _num(np.asarray(log.current_a)[k]), "mode": "lines", "name": "current [A]",
            "yaxis": "y2", "line": {"color": "#bbb", "width": 1}}]
    plots.append(("plot-voltage", d_v, _layout("Pack voltage, measured and modelled", "time [min]", "voltage [V]",
                                               yaxis2={"title": {"text": "current [A]"}, "overlaying": "y",
                                                       "side": "right", "showgrid": False})))
    # --- FE and RMT
    truth_t, truth_src = None, None
    if soc_svt is not None:
        if g is not None:
            truth_t, truth_src = _first_crossing(t, np.asarray(g, dtype=float), soc_svt), "gauge"
        if truth_t is None:
            truth_t, truth_src = _first_crossing(t, run.soc, soc_svt), "estimate"
    d_fe, d_rmt = [], []
    groups: dict[str, list] = {}
    for p in summary.get("predictions", []):
        if p.get("fe_s") is None:
            continue
        name = p.get("predictor") or f"{p.get('method', 'wls')}{p.get('order') or ''}"
        groups.setdefault(name, []).append(p)
    for name, ps in groups.items():
        x = [p["t_s"] / 60.0 for p in ps]
        fe = [p["fe_s"] / 60.0 for p in ps]
        lo = [(p["fe_s"] - p["fe_lo_s"]) / 60.0 if p.get("fe_lo_s") is not None else 0.0 for p in ps]
        hi = [(p["fe_hi_s"] - p["fe_s"]) / 60.0 if p.get("fe_hi_s") is not None else 0.0 for p in ps]
        err = {"type": "data", "symmetric": False, "array": hi, "arrayminus": lo, "thickness": 1}
        d_fe.append({"x": x, "y": fe, "mode": "markers+lines", "name": f"FE {name} (5-95 %)", "error_y": err})
        d_rmt.append({"x": x, "y": [f - a for f, a in zip(fe, x)], "mode": "markers+lines",
                      "name": f"RMT {name} (5-95 %)", "error_y": err})
    t_end = float(t[-1]) / 60.0 if len(t) else 0.0
    if truth_t is not None:
        d_fe.append({"x": [0, t_end], "y": [truth_t / 60.0] * 2, "mode": "lines", "name": f"threshold reached ({truth_src})",
                     "line": {"color": COLORS["truth"], "dash": "dash"}})
        d_rmt.append({"x": [0, truth_t / 60.0], "y": [truth_t / 60.0, 0.0], "mode": "lines",
                      "name": f"true RMT ({truth_src})", "line": {"color": COLORS["truth"], "dash": "dash"}})
    else:  # the flight ended first: the true FE is later than the end of the log
        d_fe.append({"x": [0, t_end], "y": [t_end] * 2, "mode": "lines", "name": "end of log (the true FE is later)",
                     "line": {"color": COLORS["truth"], "dash": "dot"}})
        d_rmt.append({"x": [0, t_end], "y": [t_end, 0.0], "mode": "lines",
                      "name": "time to the end of log (the true RMT is longer)",
                      "line": {"color": COLORS["truth"], "dash": "dot"}})
    rem = getattr(log, "remaining_time_s", None)
    if rem is not None:
        rk = np.asarray(rem, dtype=float)[k]
        d_fe.append({"x": tm.tolist(), "y": _num(tm + rk / 60.0), "mode": "lines", "name": "autopilot: t + time remaining",
                     "line": {"color": COLORS["autopilot"]}})
        d_rmt.append({"x": tm.tolist(), "y": _num(rk / 60.0), "mode": "lines", "name": "autopilot: time remaining",
                      "line": {"color": COLORS["autopilot"]}})
    note = "" if truth_t is not None else " (the log did not reach the threshold)"
    plots.append(("plot-fe", d_fe, _layout("Flight endurance predictions" + note, "prediction time [min]", "FE [min]")))
    plots.append(("plot-rmt", d_rmt, _layout("Remaining mission time predictions" + note, "prediction time [min]",
                                             "RMT [min]")))
    # --- header
    b = cfg.battery
    lb = summary.get("logbook") or {}
    head = [("log", log.source), ("format", log.format), ("samples", len(log)),
            ("duration", f"{log.duration_s / 60:.1f} min"), ("pack", lb.get("pack_id")),
            ("battery", f"{b.cells}S {b.capacity_total_ah:.3f} Ah"), ("estimator", label),
            ("initial SoC", f"{summary.get('initial_soc', float('nan')):.3f}"),
            ("final SoC", None if summary.get("final_soc") is None else f"{summary['final_soc']:.3f}"),
            ("threshold SoC", None if soc_svt is None else f"{soc_svt:.3f}"),
            ("events", ", ".join(f"{e['name']} at {e['t_s'] / 60:.1f} min" for e in evs) or "none"),
            ("plotted", "every sample" if len(k) == len(t) else
             f"{len(k):,} of {len(t):,} samples, evenly spaced, for display (timeseries.csv and results/ hold "
             f"every sample)")]
    hs = run.health if getattr(run, "health", None) is not None else None
    if hs is not None:
        head.append(("health estimate", f"capacity {hs.capacity_ah:.3f} +- {hs.capacity_std_ah:.3f} Ah, "
                                        f"R_int {1000 * hs.r_int_ohm:.1f} +- {1000 * hs.r_int_std_ohm:.1f} mOhm"))
    warns = "".join(f"<li class='warn'>{html.escape(w)}</li>" for w in log.warnings)
    body = (f"<h1>{html.escape(title or pathlib.Path(str(log.source)).name)}</h1>{_table(head)}"
            + (f"<h3>Warnings</h3><ul>{warns}</ul>" if warns else "")
            + "".join(f'<div id="{i}" class="plot"></div>' for i, _, _ in plots))
    return _page(title or f"flight report: {log.source}", body, plots, js)


def fleet_page(flights, packs, js: str = "inline", links: dict | None = None) -> str:
    """The fleet page: accuracy per aircraft, pack health over the flights, packs that need attention.

    ``flights``/``packs`` are the tables of :mod:`uav_prognosis.fleet` (pandas DataFrames);
    ``links`` maps a flight's sha256 to the relative URL of its page.
    """
    import pandas as pd
    links = links or {}
    f = flights.copy()
    f["aircraft"] = f["aircraft_id"].fillna("(unknown aircraft)")
    plots = []
    # accuracy per aircraft: every flight's mean relative FE error, one box per aircraft
    d_acc = []
    for ac, g in f.groupby("aircraft", sort=True):
        y = g["fe_mean_abs_err_rel"].to_numpy(dtype=float) * 100.0
        d_acc.append({"type": "box", "y": _num(y), "name": str(ac), "boxpoints": "all", "jitter": 0.3,
                      "text": [pathlib.Path(p).name for p in g["path"]]})
    plots.append(("plot-accuracy", d_acc, _layout("Endurance prediction error per aircraft (mean |FE error| of a flight)",
                                                  "aircraft", "error [%]", hovermode="closest")))
    # pack health over the flights
    d_cap, d_r = [], []
    fp = f[f["pack_id"].notna()]
    for pack, g in fp.groupby("pack_id", sort=True):
        x = list(range(1, len(g) + 1))
        cap = g["capacity_logbook_ah"].where(g["capacity_logbook_ah"].notna(), g["capacity_est_ah"])
        cap_sd = g["capacity_logbook_std_ah"].where(g["capacity_logbook_ah"].notna(), g["capacity_std_ah"])
        r = g["r_int_logbook_ohm"].where(g["r_int_logbook_ohm"].notna(), g["r_int_est_ohm"]) * 1000.0
        r_sd = g["r_int_logbook_std_ohm"].where(g["r_int_logbook_ohm"].notna(), g["r_int_std_ohm"]) * 1000.0
        txt = [pathlib.Path(p).name for p in g["path"]]
        nom = g["capacity_nominal_ah"].to_numpy(dtype=float) / 100.0  # in % of the configured capacity
        d_cap.append({"x": x, "y": _num(cap / nom), "mode": "markers+lines", "name": str(pack), "text": txt,
                      "error_y": {"type": "data", "array": _num(cap_sd / nom), "thickness": 1}})
        d_r.append({"x": x, "y": _num(r), "mode": "markers+lines", "name": str(pack), "text": txt,
                    "error_y": {"type": "data", "array": _num(r_sd), "thickness": 1}})
    plots.append(("plot-capacity", d_cap, _layout("Pack capacity over its flights (1 sigma)", "flight of the pack",
                                                  "capacity [% of configured]", hovermode="closest",
                                                  shapes=[{"type": "line", "xref": "paper", "x0": 0, "x1": 1, "y0": 80,
                                                           "y1": 80, "line": {"color": "#c00", "dash": "dash"}}])))
    plots.append(("plot-resistance", d_r, _layout("Pack R_int over its flights (1 sigma)", "flight of the pack",
                                                  "R_int [mOhm]", hovermode="closest")))
    # tables
    att = packs[packs["attention"]] if len(packs) else packs
    rows = "".join(
        f"<tr class='attention'><td>{html.escape(str(p.pack_id))}</td><td>{p.flights}</td>"
        f"<td>{p.capacity_est_ah:.3f}</td><td>{html.escape(p.attention_reason)}</td></tr>" for p in att.itertuples())
    att_html = ("<table><tr><th>pack</th><th>flights</th><th>capacity [Ah]</th><th>reason</th></tr>" + rows + "</table>"
                if rows else "<p>No pack needs attention.</p>")
    all_rows = "".join(
        f"<tr><td>{html.escape(str(p.pack_id))}</td><td>{p.flights}</td><td>{p.cycles:.1f}</td>"
        f"<td>{p.capacity_est_ah:.3f} +- {p.capacity_std_ah:.3f}</td><td>{1000 * p.r_int_est_ohm:.1f}</td>"
        f"<td>{'no fade seen' if p.cycles_to_80pct == math.inf else f'{p.cycles_to_80pct:.0f}'}</td></tr>"
        for p in packs.itertuples())
    fl_rows = []
    for r in f.itertuples():
        name = html.escape(pathlib.Path(r.path).name)
        url = links.get(r.sha256)
        cell = f'<a href="{html.escape(url)}">{name}</a>' if url else name
        err = "" if pd.isna(r.fe_mean_abs_err_rel) else f"{100 * r.fe_mean_abs_err_rel:.1f} %"
        start = "" if pd.isna(r.start_utc) else str(r.start_utc)[:19]
        fl_rows.append(f"<tr><td>{cell}</td><td>{html.escape(str(r.aircraft))}</td>"
                       f"<td>{'' if pd.isna(r.pack_id) else html.escape(str(r.pack_id))}</td><td>{start}</td>"
                       f"<td>{r.duration_s / 60:.1f}</td><td>{err}</td></tr>")
    body = (f"<h1>Fleet: {len(f)} flights, {len(packs)} packs</h1>"
            f"<h2>Packs that need attention</h2>{att_html}"
            + "".join(f'<div id="{i}" class="plot"></div>' for i, _, _ in plots)
            + "<h2>Packs</h2><table><tr><th>pack</th><th>flights</th><th>cycles</th><th>capacity [Ah]</th>"
              "<th>R_int [mOhm]</th><th>cycles to 80 %</th></tr>" + all_rows + "</table>"
            + "<h2>Flights</h2><table><tr><th>flight</th><th>aircraft</th><th>pack</th><th>start (UTC)</th>"
              "<th>duration [min]</th><th>FE error</th></tr>" + "".join(fl_rows) + "</table>")
    return _page("fleet report", body, plots, js)
