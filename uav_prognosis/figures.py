"""PNG figures in the manner of the paper (Fig. 8, 11-18), from a run's arrays and summary.

Each function takes plain arrays / prediction dicts and writes one PNG; callers
decide which apply (a replayed log has no true SoC, so no Fig. 8 truth curve).
"""
from __future__ import annotations

import pathlib

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .core.prognosis import WlsPolynomial  # noqa: E402

#: points per curve (report.FIGURE_POINTS: report.thin_figures thins alike; test_report_memory checks it)
MAX_POINTS = 4000


def _dec(*arrays):
    n = len(arrays[0])
    step = max(1, n // MAX_POINTS)
    return [np.asarray(a)[::step] for a in arrays]


def _save(fig, path):
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def fig08_voltage_vs_soc(path, ocv, soc, voltage_v, soc_label="SoC"):
    g = np.linspace(0, 1, 400)
    fig, ax = plt.subplots(figsize=(6, 4))
    s, v = _dec(soc, voltage_v)
    ax.plot(s, v, ".", ms=1.5, alpha=0.4, label="measured V_batt")
    ax.plot(g, ocv.voltage_array(g), "k-", lw=1.5, label="V_OCV(SoC), eq. 3")
    ax.set_xlabel(soc_label)
    ax.set_ylabel("voltage [V]")
    ax.set_xlim(1.0, 0.0)
    ax.set_title("Fig. 8: battery voltage vs SoC")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def fig11_svt(path, ocv, soc_svt, svt_v, eod_v):
    g = np.linspace(0, 1, 400)
    fig, ax = plt.subplots(figsize=(6, 4))
    ax.plot(g, ocv.voltage_array(g), "k-", label="V_OCV(SoC)")
    ax.axhline(svt_v, color="tab:orange", ls="--", label=f"SVT {svt_v:.2f} V")
    ax.axhline(eod_v, color="tab:red", ls=":", label=f"EoD {eod_v:.2f} V")
    ax.axvline(soc_svt, color="tab:orange", lw=0.8)
    ax.annotate(f"SoC(SVT) = {soc_svt:.3f}", (soc_svt, svt_v), xytext=(0.35, svt_v - 0.6),
                arrowprops={"arrowstyle": "->"})
    ax.set_xlim(1.0, 0.0)
    ax.set_xlabel("SoC")
    ax.set_ylabel("voltage [V]")
    ax.set_title("Fig. 11: safety voltage threshold")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def fig12_path(path, pos_m):
    from mpl_toolkits.mplot3d import Axes3D  # noqa: F401
    (p,) = _dec(pos_m)
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot(p[:, 0], p[:, 1], p[:, 2])
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("Fig. 12: 3-D path of the hexarotor")
    _save(fig, path)


def fig13_current_voltage(path, t_s, current_a, voltage_v, voltage_est_v):
    t, i, v, ve = _dec(t_s, current_a, voltage_v, voltage_est_v)  # thinned first, then scaled
    t = t / 60.0
    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    a1.plot(t, i, lw=0.6)
    a1.set_ylabel("I_batt [A]")
    a1.set_title("Fig. 13: (a) demanded current, (b) measured and estimated voltage")
    a1.grid(alpha=0.3)
    a2.plot(t, v, lw=0.5, alpha=0.6, label="V_batt measured")
    a2.plot(t, ve, lw=1.0, label="V_batt estimated (EKF)")
    a2.set_ylabel("voltage [V]")
    a2.set_xlabel("time [min]")
    a2.grid(alpha=0.3)
    a2.legend()
    _save(fig, path)


def fig14_soc(path, t_s, curves: dict[str, np.ndarray], truth_key="true SoC"):
    """SoC curves; with a truth curve, a second panel shows each estimate's error."""
    truth = curves.get(truth_key)
    if truth is None:
        fig, ax = plt.subplots(figsize=(7, 4))
        ax2 = None
    else:
        fig, (ax, ax2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True, height_ratios=(2, 1))
    for name, y in curves.items():
        t, yy = _dec(t_s, y)
        t = t / 60.0
        (line,) = ax.plot(t, yy, lw=1.0, label=name)
        if ax2 is not None and name != truth_key:
            _, yk, tk = _dec(t_s, y, truth)
            e = yk - tk
            ax2.plot(t, e, lw=0.8, color=line.get_color(), label=f"{name} - {truth_key}")
    ax.set_ylabel("SoC")
    names = [k for k in curves if k != truth_key]
    ax.set_title("Fig. 14: SoC, " + " vs ".join(names) if len(names) > 1 else "Fig. 14: estimated SoC")
    ax.grid(alpha=0.3)
    ax.legend()
    if ax2 is not None:
        ax2.set_ylabel("SoC error" if truth_key == "true SoC" else f"SoC - {truth_key}")
        ax2.grid(alpha=0.3)
        ax2.legend()
    (ax2 or ax).set_xlabel("time [min]")
    _save(fig, path)


def fig15_fe(path, predictions: list[dict], true_fe_s=None, title="Fig. 15: flight endurance predictions"):
    fig, ax = plt.subplots(figsize=(7, 4))
    groups: dict[str, list] = {}
    for p in predictions:
        if p.get("fe_s") is None:
            continue
        key = f"{p['method']}{p.get('order', '')}" if p["method"] == "wls" else p["method"]
        groups.setdefault(key, []).append(p)
    for key, ps in sorted(groups.items()):
        t = np.array([p["t_s"] for p in ps]) / 60
        fe = np.array([p["fe_s"] for p in ps]) / 60
        ax.plot(t, fe, "o", ms=4, label=f"{key} FE")
        if ps and "fe_lo_s" in ps[0] and ps[0]["fe_lo_s"] is not None:
            lo = np.array([p["fe_lo_s"] for p in ps]) / 60
            hi = np.array([p["fe_hi_s"] for p in ps]) / 60
            ax.fill_between(t, lo, hi, alpha=0.15)
    if true_fe_s is not None:
        ax.axhline(true_fe_s / 60, color="k", ls="--", label=f"true FE {true_fe_s / 60:.2f} min")
    ax.set_xlabel("prediction time t_a [min]")
    ax.set_ylabel("FE [min]")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def fig16_17_curves(path, t_s, soc_est, predictions: list[dict], order: int, at_min=(1, 6, 8),
                    soc_svt=None, fig_no=16, t_max_s=None):
    """Prediction curves eta(t) made at the given minutes, over the estimated SoC."""
    fig, ax = plt.subplots(figsize=(7, 4))
    t, y = _dec(t_s, soc_est)
    t = t / 60.0
    ax.plot(t, y, "k-", lw=1.2, label="estimated SoC")
    for m in at_min:
        cands = [p for p in predictions if p.get("order") == order and p.get("_alpha") is not None]
        if not cands:
            continue
        p = min(cands, key=lambda q: abs(q["t_s"] - 60 * m))
        tend = p["fe_s"] if p.get("fe_s") else (t_max_s if t_max_s is not None else float(np.nanmax(t_s)))
        tt = np.linspace(0, max(tend, p["t_s"]) * 1.05, 300)
        ax.plot(tt / 60, WlsPolynomial.evaluate(np.asarray(p["_alpha"]), tt), "--",
                label=f"prediction at {p['t_s'] / 60:.0f} min")
    if soc_svt is not None:
        ax.axhline(soc_svt, color="tab:orange", ls=":", label="SoC(SVT)")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("time [min]")
    ax.set_ylabel("SoC")
    ax.set_title(f"Fig. {fig_no}: FE prediction, order {order} polynomial")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def fig18_rmt(path, predictions: list[dict], true_fe_s=None, decision_t_s=None):
    fig, ax = plt.subplots(figsize=(7, 4))
    groups: dict[str, list] = {}
    for p in predictions:
        if p.get("rmt_s") is None:
            continue
        key = f"{p['method']}{p.get('order', '')}" if p["method"] == "wls" else p["method"]
        groups.setdefault(key, []).append(p)
    for key, ps in sorted(groups.items()):
        ax.plot([p["t_s"] / 60 for p in ps], [p["rmt_s"] / 60 for p in ps], "o-", ms=3, label=f"{key} RMT")
    if true_fe_s is not None:
        tt = np.linspace(0, true_fe_s, 50)
        ax.plot(tt / 60, (true_fe_s - tt) / 60, "k--", label="true RMT")
    if decision_t_s is not None:
        ax.axvline(decision_t_s / 60, color="tab:red", ls=":", label="decision threshold")
    ax.set_xlabel("time [min]")
    ax.set_ylabel("RMT [min]")
    ax.set_title("Fig. 18: remaining mission time")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def write_all(out: pathlib.Path, *, ocv, soc_svt, svt_v, eod_v, t_s, current_a, voltage_v, voltage_est_v,
              soc_curves: dict, soc_for_fig8, predictions: list[dict], soc_est_primary, true_fe_s=None,
              pos_m=None, decision_t_s=None, soc_truth_key: str = "true SoC", t_max_s=None) -> list[str]:
    """The paper's figure set; returns the file names written.  ``soc_truth_key`` names the
    reference curve of Fig. 14 (the simulator's truth, or a log's own gauge); ``t_max_s`` the last
    time when ``t_s`` is thinned (:func:`uav_prognosis.report.thin_figures`)."""
    out = pathlib.Path(out)
    names = []

    def n(x):
        names.append(x)
        return out / x

    fig08_voltage_vs_soc(n("fig08_voltage_vs_soc.png"), ocv, soc_for_fig8, voltage_v)
    fig11_svt(n("fig11_svt.png"), ocv, soc_svt, svt_v, eod_v)
    if pos_m is not None:
        fig12_path(n("fig12_path.png"), pos_m)
    fig13_current_voltage(n("fig13_current_voltage.png"), t_s, current_a, voltage_v, voltage_est_v)
    fig14_soc(n("fig14_soc.png"), t_s, soc_curves, truth_key=soc_truth_key)
    fig15_fe(n("fig15_fe_predictions.png"), predictions, true_fe_s)
    fig16_17_curves(n("fig16_prediction_order1.png"), t_s, soc_est_primary, predictions, 1, soc_svt=soc_svt,
                    fig_no=16, t_max_s=t_max_s)
    fig16_17_curves(n("fig17_prediction_order2.png"), t_s, soc_est_primary, predictions, 2, soc_svt=soc_svt,
                    fig_no=17, t_max_s=t_max_s)
    fig18_rmt(n("fig18_rmt.png"), predictions, true_fe_s, decision_t_s)
    return names
