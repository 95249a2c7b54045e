"""A fleet's flights as tables: one row per flight and pack, one row per pack (pure numpy + pandas).

``flight_row`` turns one replayed log into a flat dict (identity, time, pack, SoC, health
estimate, prediction accuracy against what the log itself shows, the autopilot's own
estimate error, warnings); ``pack_table`` groups those rows per pack in time order (the
capacity and resistance trend per equivalent full cycle with its sigma, the predicted
cycles to 80 % capacity, an ``attention`` flag with its reason); ``write_tables`` writes
``flights.parquet`` and ``packs.parquet``.

Prediction accuracy without a simulator's truth: what the log shows is the time it
actually reached its lowest SoC (``truth_source`` ``gauge``: the log's own battery gauge
where it has one, else ``estimate``: the estimator's own SoC at the end).  The WLS
prognosis is run again over the flight's estimated SoC with that SoC as the threshold,
and every accepted prediction made before that time is scored:
``fe_mean_abs_err_rel`` = mean |FE - t_truth| / t_truth, ``fe_err_mid_rel`` the signed
error of the last prediction made before half of t_truth.
"""
from __future__ import annotations

import datetime as dt
import fnmatch
import math
import pathlib

import numpy as np

#: a pack needs attention below this fraction of its configured capacity (the usual end of life)
EOL_CAPACITY_FRACTION = 0.8
#: ... or when its resistance has grown past this factor of the configured one
RESISTANCE_ALARM_FACTOR = 1.5
#: ... or when the capacity trend reaches 80 % within this many equivalent full cycles
CYCLES_WARN = 50.0
#: ... or when its endurance predictions were off by more than this (mean relative error)
FE_ERROR_WARN = 0.15
#: columns of flights.parquet, in order
FLIGHT_COLUMNS = (
    "path", "sha256", "format", "instance", "battery", "aircraft_id", "pack_id", "identity_source", "start_utc",
    "start_s", "duration_s", "samples", "cells", "capacity_ah", "used_ah", "soc_start", "soc_end",
    "estimator", "capacity_est_ah", "capacity_std_ah", "r_int_est_ohm", "r_int_std_ohm", "soh_est",
    "r_int_cfg_ohm", "capacity_nominal_ah", "cycle_count", "n_predictions", "n_accepted", "truth_source", "truth_soc", "truth_t_s", "fe_n_scored",
    "fe_mean_abs_err_rel", "fe_err_mid_rel", "gauge_rmse", "autopilot_n_scored", "autopilot_mean_abs_err_s",
    "capacity_prior_ah", "capacity_logbook_ah", "capacity_logbook_std_ah", "r_int_logbook_ohm",
    "r_int_logbook_std_ohm", "warnings")
NUMERIC_COLUMNS = (
    "start_s", "duration_s", "capacity_ah", "used_ah", "soc_start", "soc_end", "capacity_est_ah", "capacity_std_ah",
    "r_int_est_ohm", "r_int_std_ohm", "soh_est", "r_int_cfg_ohm", "capacity_nominal_ah", "cycle_count", "truth_soc", "truth_t_s",
    "fe_mean_abs_err_rel", "fe_err_mid_rel", "gauge_rmse", "autopilot_mean_abs_err_s",
    "capacity_prior_ah", "capacity_logbook_ah", "capacity_logbook_std_ah", "r_int_logbook_ohm",
    "r_int_logbook_std_ohm")
PACK_COLUMNS = (
    "pack_id", "aircraft_ids", "flights", "first_utc", "last_utc", "cycles", "cycle_count_log",
    "capacity_ah", "capacity_est_ah", "capacity_std_ah", "capacity_trend_ah_per_cycle",
    "capacity_trend_std_ah_per_cycle", "r_int_est_ohm", "r_int_std_ohm", "r_int_trend_ohm_per_cycle",
    "r_int_trend_std_ohm_per_cycle", "cycles_to_80pct", "fe_mean_abs_err_rel", "attention", "attention_reason")


# ------------------------------------------------------------------ identity

def load_mapping(path) -> list[tuple[str, dict]]:
    """The user's pack mapping file: YAML ``PATTERN: PACK`` or ``PATTERN: {pack: P, aircraft: A}``.

    PATTERN is a glob matched against the log's full path and its file name, or the first
    characters (8 or more) of its SHA-256.  First match wins.
    """
    if not path:
        return []
    import yaml
    try:
        data = yaml.safe_load(pathlib.Path(path).read_text())
    except (OSError, yaml.YAMLError) as e:
        raise ValueError(f"--packs {path}: {str(e).splitlines()[0]}") from None
    if not isinstance(data, dict):
        raise ValueError(f"--packs {path}: expected a mapping PATTERN: PACK or PATTERN: {{pack, aircraft}}")
    out = []
    for pat, v in data.items():
        if isinstance(v, dict):
            bad = set(v) - {"pack", "aircraft"}
            if bad:
                raise ValueError(f"--packs {path}: {pat}: unknown key(s) {', '.join(sorted(bad))}; allowed pack, aircraft")
            out.append((str(pat), {k: (str(x) if x is not None else None) for k, x in v.items()}))
        else:
            out.append((str(pat), {"pack": str(v)}))
    return out


def identity(log, path: str, sha256: str, mapping) -> tuple[str | None, str | None, str | None]:
    """(aircraft_id, pack_id, source): the log's own identity first, else the mapping file."""
    aircraft, pack = log.info.get("aircraft_id"), log.info.get("pack_id")
    src = "log" if pack else None
    p = pathlib.Path(path)
    for pat, v in mapping or ():
        hit = fnmatch.fnmatch(str(p), pat) or fnmatch.fnmatch(p.name, pat) or \
            (len(pat) >= 8 and sha256.startswith(pat.lower()))
        if hit:
            if not pack and v.get("pack"):
                pack, src = v["pack"], "mapping"
            if not aircraft and v.get("aircraft"):
                aircraft = v["aircraft"]
            break
    return aircraft, pack, src


# ------------------------------------------------------------------ one flight

def _integrate_ah(t, i) -> float:
    if len(t) < 2:
        return 0.0
    return float(np.sum(0.5 * (i[1:] + i[:-1]) * np.diff(t)) / 3600.0)


def truth_from_log(log, soc_est) -> tuple[str, float, float] | None:
    """(source, lowest SoC, first time reached) from the log's gauge, else from the estimate."""
    g = getattr(log, "gauge_soc", None)
    if g is not None and np.isfinite(g).sum() >= 2:
        ok = np.isfinite(g)
        gmin = float(np.min(g[ok]))
        if float(np.max(g[ok])) - gmin >= 0.05:  # the gauge moved: it shows a discharge
            k = int(np.argmax(ok & (g <= gmin + 1e-9)))
            return "gauge", gmin, float(log.t_s[k])
    ok = np.isfinite(soc_est)
    if ok.sum() < 2:
        return None
    smin = float(np.min(soc_est[ok]))
    k = int(np.argmax(ok & (soc_est <= smin + 1e-9)))
    return "estimate", smin, float(log.t_s[k])


def score_against_log(log, cfg, run) -> dict:
    """The WLS prognosis re-run with the log's lowest SoC as threshold, scored against when it got there."""
    from .core.battery import OCV
    from .core.prognosis import PrognosisEngine
    res = {"truth_source": None, "truth_soc": math.nan, "truth_t_s": math.nan, "fe_n_scored": 0,
           "fe_mean_abs_err_rel": math.nan, "fe_err_mid_rel": math.nan}
    tr = truth_from_log(log, run.soc)
    if tr is None:
        return res
    src, s_min, t_truth = tr
    res.update(truth_source=src, truth_soc=s_min, truth_t_s=t_truth)
    b = cfg.battery
    s_first = run.soc[np.isfinite(run.soc)][0]
    if not (0.0 < s_min < 0.99) or t_truth <= 0 or (src == "estimate" and s_first - s_min < 0.05):
        return res  # no discharge to score
    pr = cfg.prognosis.replace(svt_v_per_cell=OCV(b).voltage(s_min) / b.cells)
    ok = np.isfinite(run.t_s) & np.isfinite(run.soc)
    t, soc, var = run.t_s[ok], run.soc[ok], np.nan_to_num(run.soc_var[ok])
    eng = PrognosisEngine(b, pr)
    feed_engine(eng, t, soc, var)
    sc = [p for p in eng.predictions if p.accepted and p.fe_s is not None and p.t_s < t_truth]
    if sc:
        err = np.array([(p.fe_s - t_truth) / t_truth for p in sc])
        res["fe_n_scored"] = len(sc)
        res["fe_mean_abs_err_rel"] = float(np.mean(np.abs(err)))
        mid = [e for p, e in zip(sc, err) if p.t_s <= 0.5 * t_truth]
        if mid:
            res["fe_err_mid_rel"] = float(mid[-1])
    return res


def feed_engine(eng, t, soc, var) -> None:
    """Give a prognosis engine whole arrays, sample by sample (its WLS sums are folded lazily)."""
    add = eng.add
    for a, b, c in zip(t.tolist(), soc.tolist(), var.tolist()):
        add(a, b, c)


def autopilot_error(log, truth_t_s: float, truth_soc: float) -> tuple[int, float]:
    """(samples scored, mean |error| [s]) of the autopilot's own remaining-time estimate.

    PX4's ``time_remaining_s`` is the time to empty at the recent load; with the log's gauge
    ``g`` it implies reaching the log's lowest SoC at ``t + remaining * (g - s_min) / g``,
    which is compared with when the log got there.
    """
    rem = getattr(log, "remaining_time_s", None)
    g = getattr(log, "gauge_soc", None)
    if rem is None or g is None or not (math.isfinite(truth_t_s) and math.isfinite(truth_soc)):
        return 0, math.nan
    rem, g = np.asarray(rem, dtype=float), np.asarray(g, dtype=float)
    ok = np.isfinite(rem) & (rem > 0) & np.isfinite(g) & (g > truth_soc) & (log.t_s < truth_t_s)
    if not ok.any():
        return 0, math.nan
    pred = log.t_s[ok] + rem[ok] * (g[ok] - truth_soc) / g[ok]
    return int(ok.sum()), float(np.mean(np.abs(pred - truth_t_s)))


def start_utc(log) -> str | None:
    """ISO 8601 UTC start of the log when its clock is UNIX time, else None."""
    if getattr(log, "t0_is_epoch", False) and log.t0_s > 1e8:
        return dt.datetime.fromtimestamp(log.t0_s, tz=dt.timezone.utc).isoformat()
    return None


def flight_row(log, cfg, run, summary: dict, *, path: str, sha256: str, mapping=None, health=None,
               nominal=None, logbook: dict | None = None) -> dict:
    """One row of flights.parquet (see ``FLIGHT_COLUMNS``).

    ``cfg`` is the configuration the flight ran with (seeded from the logbook), ``nominal`` the
    one of the new pack as configured (default ``cfg``), ``logbook`` the pack's health state
    after this flight (:mod:`uav_prognosis.logbook`).
    """
    nominal = nominal or cfg
    aircraft, pack, id_src = identity(log, path, sha256, mapping)
    ok = np.isfinite(run.soc)
    soc_ok = run.soc[ok]
    g = getattr(log, "gauge_soc", None)
    gauge_rmse = math.nan
    if g is not None:
        m = ok & np.isfinite(g)
        if m.sum() >= 2:
            gauge_rmse = float(np.sqrt(np.mean((run.soc[m] - g[m]) ** 2)))
    acc = score_against_log(log, cfg, run)
    n_ap, e_ap = autopilot_error(log, acc["truth_t_s"], acc["truth_soc"])
    h = health
    lb = logbook or {}
    preds = summary.get("predictions", [])
    row = {
        "path": path, "sha256": sha256, "format": log.format, "instance": log.info.get("instance"),
        "battery": None if log.info.get("pack") is None else str(log.info.get("pack")),
        "aircraft_id": aircraft, "pack_id": pack, "identity_source": id_src, "start_utc": start_utc(log),
        "start_s": float(log.t0_s), "duration_s": log.duration_s, "samples": len(log), "cells": cfg.battery.cells,
        "capacity_ah": cfg.battery.capacity_ah, "used_ah": _integrate_ah(log.t_s, log.current_a),
        "soc_start": float(soc_ok[0]) if soc_ok.size else math.nan,
        "soc_end": float(soc_ok[-1]) if soc_ok.size else math.nan,
        "estimator": run.kind,
        "capacity_est_ah": h.capacity_ah if h else math.nan, "capacity_std_ah": h.capacity_std_ah if h else math.nan,
        "r_int_est_ohm": h.r_int_ohm if h else math.nan, "r_int_std_ohm": h.r_int_std_ohm if h else math.nan,
        "soh_est": h.capacity_ah / nominal.battery.capacity_total_ah if h else math.nan,
        "r_int_cfg_ohm": nominal.battery.r_int_ohm, "capacity_nominal_ah": nominal.battery.capacity_total_ah,
        "cycle_count": log.info.get("cycle_count"),
        "n_predictions": len(preds), "n_accepted": sum(1 for p in preds if p.get("accepted")),
        **acc, "gauge_rmse": gauge_rmse, "autopilot_n_scored": n_ap, "autopilot_mean_abs_err_s": e_ap,
        "capacity_logbook_ah": lb.get("capacity_ah", math.nan), "capacity_logbook_std_ah": lb.get("capacity_std_ah", math.nan),
        "r_int_logbook_ohm": lb.get("r_int_ohm", math.nan), "r_int_logbook_std_ohm": lb.get("r_int_std_ohm", math.nan),
        "warnings": "; ".join(log.warnings),
    }
    return row


# ------------------------------------------------------------------ per pack

def wls_slope(x, y, sigma) -> tuple[float, float]:
    """Slope and its sigma of y against x, weighted by 1/sigma^2 (NaN with fewer than 2 points)."""
    x, y, s = (np.asarray(a, dtype=float) for a in (x, y, sigma))
    ok = np.isfinite(x) & np.isfinite(y) & np.isfinite(s) & (s > 0)
    if ok.sum() < 2 or np.ptp(x[ok]) <= 0:
        return math.nan, math.nan
    w = 1.0 / s[ok] ** 2
    xm = np.sum(w * x[ok]) / np.sum(w)
    sxx = np.sum(w * (x[ok] - xm) ** 2)
    ym = np.sum(w * y[ok]) / np.sum(w)
    slope = float(np.sum(w * (x[ok] - xm) * (y[ok] - ym)) / sxx)
    return slope, float(1.0 / math.sqrt(sxx))


def pack_rows(flights) -> list[dict]:
    """One row per pack (flights without a pack identity are left out) from flight rows in any order."""
    import pandas as pd
    df = pd.DataFrame(list(flights)) if not isinstance(flights, pd.DataFrame) else flights
    out = []
    if df.empty or "pack_id" not in df:
        return out
    for pack, g in df[df["pack_id"].notna()].groupby("pack_id", sort=True):
        g = sort_in_time(g)
        c0 = float(g["capacity_nominal_ah"].iloc[-1])
        cn = g["capacity_nominal_ah"].to_numpy(dtype=float)
        cyc = np.cumsum(g["used_ah"].to_numpy(dtype=float) / np.where(cn > 0, cn, np.nan))
        cap, cap_s = g["capacity_est_ah"].to_numpy(dtype=float), g["capacity_std_ah"].to_numpy(dtype=float)
        r, r_s = g["r_int_est_ohm"].to_numpy(dtype=float), g["r_int_std_ohm"].to_numpy(dtype=float)
        slope, slope_s = wls_slope(cyc, cap, cap_s)
        rslope, rslope_s = wls_slope(cyc, r, r_s)
        # now: the logbook's last state where there is one, else the last flight's own estimate
        cap_now, cap_now_s = _last(g, "capacity_logbook_ah", "capacity_logbook_std_ah", cap, cap_s)
        r_now, r_now_s = _last(g, "r_int_logbook_ohm", "r_int_logbook_std_ohm", r, r_s)
        target = EOL_CAPACITY_FRACTION * c0
        if not math.isfinite(cap_now):
            to80 = math.nan
        elif cap_now <= target:
            to80 = 0.0
        elif math.isfinite(slope) and slope < 0 and abs(slope) > 2 * slope_s:
            to80 = (target - cap_now) / slope
        else:
            to80 = math.inf  # no significant fade seen yet
        fe_err = float(np.nanmean(g["fe_mean_abs_err_rel"])) if g["fe_mean_abs_err_rel"].notna().any() else math.nan
        reasons = []
        if math.isfinite(cap_now) and cap_now < target:
            reasons.append(f"capacity {cap_now:.2f} Ah below {100 * EOL_CAPACITY_FRACTION:.0f} % of {c0:g} Ah")
        elif math.isfinite(to80) and to80 < CYCLES_WARN:
            reasons.append(f"{to80:.0f} cycles to {100 * EOL_CAPACITY_FRACTION:.0f} % capacity at the present fade")
        r0 = _configured_r_int(g)
        if math.isfinite(r_now) and r0 and r_now > RESISTANCE_ALARM_FACTOR * r0:
            reasons.append(f"R_int {1000 * r_now:.0f} mOhm is {r_now / r0:.1f}x the configured {1000 * r0:.0f} mOhm")
        if math.isfinite(fe_err) and fe_err > FE_ERROR_WARN:
            reasons.append(f"endurance predictions off by {100 * fe_err:.0f} % on average")
        cc = g["cycle_count"].dropna() if "cycle_count" in g else []
        out.append({
            "pack_id": pack, "aircraft_ids": ",".join(sorted(set(g["aircraft_id"].dropna().astype(str)))),
            "flights": len(g), "first_utc": g["start_utc"].iloc[0], "last_utc": g["start_utc"].iloc[-1],
            "cycles": float(cyc[-1]) if len(cyc) else math.nan,
            "cycle_count_log": float(cc.iloc[-1]) if len(cc) else math.nan,
            "capacity_ah": c0, "capacity_est_ah": cap_now, "capacity_std_ah": cap_now_s,
            "capacity_trend_ah_per_cycle": slope, "capacity_trend_std_ah_per_cycle": slope_s,
            "r_int_est_ohm": r_now, "r_int_std_ohm": r_now_s,
            "r_int_trend_ohm_per_cycle": rslope, "r_int_trend_std_ohm_per_cycle": rslope_s,
            "cycles_to_80pct": to80, "fe_mean_abs_err_rel": fe_err,
            "attention": bool(reasons), "attention_reason": "; ".join(reasons),
        })
    return out


def _last(g, col, col_sd, fallback, fallback_sd) -> tuple[float, float]:
    if col in g:
        v, sd = g[col].to_numpy(dtype=float), g[col_sd].to_numpy(dtype=float)
        k = np.flatnonzero(np.isfinite(v))
        if k.size:
            return float(v[k[-1]]), float(sd[k[-1]])
    k = np.flatnonzero(np.isfinite(fallback))
    return (float(fallback[k[-1]]), float(fallback_sd[k[-1]])) if k.size else (math.nan, math.nan)


def _configured_r_int(g) -> float | None:
    v = g["r_int_cfg_ohm"].dropna() if "r_int_cfg_ohm" in g else []
    return float(v.iloc[-1]) if len(v) else None


def sort_in_time(g):
    """Flights in time order: UTC start where known, else the log's own clock, then the path."""
    import pandas as pd
    key = g["start_utc"].map(lambda x: x.timestamp() if isinstance(x, (dt.datetime, pd.Timestamp)) and not pd.isna(x)
                             else math.nan)
    return g.assign(_k=key.fillna(g["start_s"])).sort_values(["_k", "path"]).drop(columns="_k")


def write_tables(out, rows) -> tuple:
    """``flights.parquet`` and ``packs.parquet`` in ``out`` (written beside, then moved into place)."""
    import os

    import pandas as pd
    out = pathlib.Path(out)
    flights = pd.DataFrame(list(rows))
    for c in FLIGHT_COLUMNS:
        if c not in flights:
            flights[c] = None
    extra = [c for c in flights.columns if c not in FLIGHT_COLUMNS]
    flights = flights[list(FLIGHT_COLUMNS) + extra]
    for c in NUMERIC_COLUMNS:  # JSON null back to NaN
        flights[c] = pd.to_numeric(flights[c], errors="coerce").astype(float)
    for c in ("instance", "samples", "cells", "n_predictions", "n_accepted", "fe_n_scored", "autopilot_n_scored"):
        flights[c] = pd.to_numeric(flights[c], errors="coerce").astype("Int64")
    if len(flights):
        flights["start_utc"] = pd.to_datetime(flights["start_utc"], utc=True, format="ISO8601")
        flights = sort_in_time(flights).reset_index(drop=True)
    packs = pd.DataFrame(pack_rows(flights), columns=list(PACK_COLUMNS))
    for name, df in (("flights.parquet", flights), ("packs.parquet", packs)):
        tmp = out / f".{name}.tmp"
        df.to_parquet(tmp, index=False)
        os.replace(tmp, out / name)
    return flights, packs
