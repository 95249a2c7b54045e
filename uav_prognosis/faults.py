"""Fault injection for the reliability suite: one glitch, a burst, a stamp fault or a unit mistake in a flight.

Used by ``test/test_reliability.py`` (hypothesis) and ``bench/bench_glitch.py`` (>= 1,000 random
single glitches).  A flight is raw arrays as a log file holds them (time in the log's own clock,
pack voltage, discharge-positive current); a fault changes them, and :func:`answer` runs them the
way ``uav-prognosis replay`` does: :func:`uav_prognosis.logs.base.finalize` (the readers' cleaning
and time base), the time-unit and pack plausibility checks, then the pipeline.  The answer is the
FE of the default predictor (``prognosis.default_predictor``, what replay prints and the prognosis
node publishes; the paper's WLS beside it) at the evaluation time (the accepted prediction nearest
minute 8, or nearest 2/3 of a flight shorter than 8 min 20 s) and the events; a refusal (the checks'
error) is an answer too.

Pure numpy, no rclpy.
"""
from __future__ import annotations

import glob
import math
import pathlib
from dataclasses import dataclass, field

import numpy as np

from .core.params import BatteryParams, Config, MissionParams
from .core.pipeline import run_offline
from .core.robust import check_log_plausibility, check_time_units

EVAL_T_S = 480.0  # minute 8
#: a flight shorter than EVAL_T_S + EVAL_MARGIN_S is evaluated at EVAL_SHORT_FRACTION of its duration
EVAL_MARGIN_S = 20.0
EVAL_SHORT_FRACTION = 2.0 / 3.0
#: faults go anywhere from the second sample on (the first minute included: the SoC still converging);
#: the first sample is the flight's start (its time is the time base's origin)
SETTLE_S = 0.0
FLIGHTS_DIR = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "data" / "flights"


@dataclass
class Flight:
    name: str
    cfg: Config
    initial_soc: float | None  # None: from the first samples, as replay does
    t: np.ndarray  # the log's own clock [s]
    v: np.ndarray
    i: np.ndarray  # discharge positive


@dataclass
class Answer:
    refused: str | None = None  # the error a command would print
    fe_s: float | None = None  # the default predictor's FE at the evaluation time (None: no accepted FE there)
    t_eval_s: float | None = None
    events: list = field(default_factory=list)  # (t_s, name)
    skipped: int = 0
    warnings: list = field(default_factory=list)
    fe_wls_s: float | None = None  # the WLS (prognosis.polynomial_order, the paper's) FE at the same time


# --------------------------------------------------------------------------- flights
def simulated_flight(rate_hz: float = 100.0, until_s: float | None = EVAL_T_S + 30.0, seed: int = 0) -> Flight:
    """The nominal simulated mission (README: 21.3 min to the SVT), cut after minute 8 by default."""
    from .core.mission import simulate_mission
    cfg = Config(mission=MissionParams(sample_rate_hz=rate_hz, **({"max_time_s": until_s} if until_s else {})))
    m = simulate_mission(cfg, seed=seed)
    return Flight(f"simulated ({rate_hz:g} Hz)", cfg, cfg.estimator.initial_soc, m.t_s, m.voltage_v, m.current_a)


def _from_log(name: str, log, capacity_ah=None, cells=None, chemistry=None) -> Flight:
    import argparse

    from .log_replay import prepare
    a = argparse.Namespace(config=None, capacity_ah=capacity_ah, cells=cells, chemistry=chemistry, initial_soc=None,
                           svt_v_per_cell=None, threshold_soc=None)
    cfg, _soc0, _notes, _src = prepare(log, a)
    return Flight(name, cfg, None, log.t0_s + log.t_s, log.voltage_v, log.current_a)


def dji_flights(directory: str | pathlib.Path = FLIGHTS_DIR) -> list[Flight]:
    """Every flight of ``../shared/data/flights`` read as replay reads it with its default options
    (``read_log``: format detected; the pack from the log, the Mini 2's from its ``truth.json`` with
    ``--chemistry lihv``, as bench/bench_flights.py): the Mini 2 (2S 2.25 Ah), the eight Phantom 3
    records and the Phantom 4 Pro.  Missing files are left out."""
    import json

    from .logs import read_log
    d = pathlib.Path(directory)
    out = []
    mini = d / "dji_mini2" / "flight.csv"
    if mini.exists():
        tj = json.loads((d / "dji_mini2" / "truth.json").read_text())
        out.append(_from_log("dji_mini2", read_log(str(mini)), tj.get("capacity_ah_spec"), tj.get("cells"), "lihv"))
    for f in sorted(glob.glob(str(d / "dji_phantom3" / "phantom3_*.csv"))):
        out.append(_from_log(pathlib.Path(f).stem, read_log(f)))
    p4 = d / "dji_phantom4pro" / "flight.csv"
    if p4.exists():
        out.append(_from_log("dji_phantom4pro", read_log(str(p4))))
    return out


# --------------------------------------------------------------------------- running
#: the clean flight's evaluation prediction is the accepted one nearest the evaluation time, at least this late
MIN_EVAL_T_S = 30.0
CLEAN = object()


def eval_target_s(duration_s: float) -> float:
    """Minute 8, or EVAL_SHORT_FRACTION (2/3) of a flight too short for it."""
    return EVAL_T_S if duration_s >= EVAL_T_S + EVAL_MARGIN_S else EVAL_SHORT_FRACTION * duration_s


def answer(fl: Flight, t, v, i, t_eval_s=CLEAN, estimator_kind: str | None = None) -> Answer:
    """What replay makes of these arrays: refusal, or the FE at ``t_eval_s`` and the events.

    The FE is that of the predictor replay and the prognosis node answer with
    (``prognosis.default_predictor``); the WLS order of ``prognosis.polynomial_order`` (the paper's)
    is kept beside it (``fe_wls_s``).  ``t_eval_s`` CLEAN (the clean flight): the accepted prediction
    nearest :func:`eval_target_s` (minute 8, or 2/3 of a shorter flight); None when there is none."""
    from .core.predictor_base import build_predictors
    from .logs.base import LogError, finalize
    try:
        log = finalize(t, v, i, fmt="csv", source=fl.name)
    except LogError as e:
        return Answer(refused=str(e))
    f, warn, err = check_time_units(log.t_s, t0=log.t0_s)
    if err:
        return Answer(refused=err)
    warns = list(log.warnings) + ([warn] if warn else [])
    tt = log.t_s / round(1.0 / f)  # as replay converts
    w2, err = check_log_plausibility(log.voltage_v, log.current_a, tt, fl.cfg.battery, fl.cfg.estimator)
    if err:
        return Answer(refused=err)
    cfg = fl.cfg
    soc0 = fl.initial_soc if fl.initial_soc is not None else _initial_soc(cfg, log)
    pr = cfg.prognosis
    labels = list(dict.fromkeys([pr.default_predictor, f"wls{pr.polynomial_order}"]))
    run = run_offline(cfg, tt, log.voltage_v, log.current_a, estimator_kind=estimator_kind, initial_soc=soc0,
                      predictors=build_predictors(cfg, labels))
    by = {lab: [p for p in run.predictions if p.extra.get("predictor", _label(p)) == lab] for lab in labels}
    prim = by[labels[0]]
    if t_eval_s is CLEAN:  # the clean flight: the accepted prediction nearest the evaluation time
        target = eval_target_s(float(tt[-1] - tt[0]) if len(tt) else 0.0)
        acc = [p for p in prim if p.accepted and p.t_s >= MIN_EVAL_T_S]
        t_eval_s = min(acc, key=lambda p: abs(p.t_s - target)).t_s if acc else None

    def fe_at(ps):
        if t_eval_s is None or not ps:
            return None
        p = min(ps, key=lambda p: abs(p.t_s - t_eval_s))
        return p.fe_s if p.accepted and abs(p.t_s - t_eval_s) < 0.5 * pr.update_period_s else None
    return Answer(None, fe_at(prim), t_eval_s, [(e.t_s, e.name) for e in run.events], sum(run.skipped.values()),
                  warns + w2, fe_at(by[labels[-1]]) if len(labels) > 1 else fe_at(prim))


def _label(p) -> str:
    return p.method + (str(p.order) if p.method == "wls" else "")


def _initial_soc(cfg: Config, log) -> float:
    """replay's rule (log_replay.prepare) on these samples: the first resting voltage (the median of
    the first resting stretch) + R_int I, or, not at rest, the first sample agreeing with the median of
    the first five + (R_int + R_d) I, through the OCV."""
    from .core.battery import OCV
    from .log_replay import _resting_voltage
    b = cfg.battery
    v, i, at_rest = _resting_voltage(log, b.capacity_ah)
    return OCV(b).soc_from_voltage(v + (b.r_int_ohm if at_rest else b.r_int_ohm + b.r_d_ohm) * i)


def drop_samples(t, v, i, k: int, n: int = 1):
    """The flight with samples k..k+n-1 simply absent (what a perfectly rejected fault leaves)."""
    idx = np.arange(k, min(k + n, len(t)))
    return np.delete(t, idx), np.delete(v, idx), np.delete(i, idx)


def fe_move(ref: Answer, got: Answer, key: str = "fe_s") -> float:
    """Relative FE change at the evaluation time (0 if both have none, inf if only one has one);
    ``key`` "fe_wls_s": that of the WLS predictor."""
    a, b = getattr(ref, key), getattr(got, key)
    if a is None and b is None:
        return 0.0
    if a is None or b is None:
        return math.inf
    return abs(b - a) / a


def early_events(ref: Answer, got: Answer, tol_s: float = 1.0) -> list:
    """Events of ``got`` the clean flight does not have, or has later (by more than ``tol_s``)."""
    first = {}
    for t, name in ref.events:
        first.setdefault(name, t)
    out = []
    seen: dict = {}
    for t, name in got.events:
        seen[name] = seen.get(name, 0) + 1
        n_ref = sum(1 for _, nm in ref.events if nm == name)
        if name not in first or t < first[name] - tol_s or seen[name] > n_ref:
            out.append((t, name))
    return out


# --------------------------------------------------------------------------- faults
#: finite and non-finite values a sensor or driver puts in one sample
VOLTAGE_GLITCHES = (3.4e38, -3.4e38, 1e6, 65.535, 1000.0, 0.01, 0.001, 0.0, -1.0, math.nan, math.inf, -math.inf)
CURRENT_GLITCHES = (1e6, -1e6, 3000.0, -3000.0, 3.4e38, 655.35, 0.0, math.nan, math.inf, -math.inf)


def _copy(t, v, i):
    return np.array(t, dtype=float), np.array(v, dtype=float), np.array(i, dtype=float)


def glitch_value(t, v, i, k: int, which: str, value: float):
    t, v, i = _copy(t, v, i)
    (v if which == "v" else i)[k] = value
    return t, v, i


def glitch_scaled(t, v, i, k: int, which: str, factor: float):
    t, v, i = _copy(t, v, i)
    (v if which == "v" else i)[k] *= factor
    return t, v, i


def stamp_fault(t, v, i, k: int, kind: str):
    """One sample's time wrong: unset (0), negative, 'sec = 1', a second back, a duplicate,
    far ahead (1e6 s, a year), in ns once, non-finite."""
    t, v, i = _copy(t, v, i)
    t0 = t[0]
    x = {"zero": 0.0, "negative": -1.0, "sec_1": t0 + 1.0 if t0 > 10 else 1.0, "back_2s": t[k] - 2.0,
         "duplicate": t[k - 1] if k else t[k], "ahead_1e6": t[k] + 1e6, "ahead_year": t[k] + 3.156e7,
         "ns_once": t[k] * 1e9 + 1.7e18, "nan": math.nan, "inf": math.inf}[kind]
    t[k] = x
    return t, v, i


STAMP_FAULTS = ("zero", "negative", "sec_1", "back_2s", "duplicate", "ahead_1e6", "ahead_year", "ns_once", "nan",
                "inf")


def burst(t, v, i, k: int, n: int, which: str, value: float):
    t, v, i = _copy(t, v, i)
    (v if which == "v" else i)[k:k + n] = value
    return t, v, i


def unit_mistake(t, v, i, kind: str):
    """The whole column in another unit: time in ms/us/ns, current in mA, voltage in mV."""
    t, v, i = _copy(t, v, i)
    if kind in ("ms", "us", "ns"):
        t = (t - t[0]) * {"ms": 1e3, "us": 1e6, "ns": 1e9}[kind]
    elif kind == "mA":
        i = i * 1e3
    elif kind == "mV":
        v = v * 1e3
    return t, v, i


UNIT_MISTAKES = ("ms", "us", "ns", "mA", "mV")


def first_index(fl: Flight) -> int:
    """The first sample index a fault goes into (SETTLE_S into the flight, the second sample at the earliest)."""
    return max(1, int(np.searchsorted(fl.t - fl.t[0], SETTLE_S)))


def random_single_glitch(rng: np.random.Generator, k_min: int, k_max: int):
    """(description, function of (t, v, i)) for one random single-sample fault in [k_min, k_max)."""
    k = int(rng.integers(k_min, max(k_min + 1, k_max)))
    kind = rng.choice(["v", "i", "v_scaled", "i_scaled", "stamp"], p=[0.3, 0.25, 0.1, 0.1, 0.25])
    if kind == "v":
        val = float(rng.choice(VOLTAGE_GLITCHES))
        return f"V[{k}] = {val:g}", lambda t, v, i: glitch_value(t, v, i, k, "v", val)
    if kind == "i":
        val = float(rng.choice(CURRENT_GLITCHES))
        return f"I[{k}] = {val:g}", lambda t, v, i: glitch_value(t, v, i, k, "i", val)
    if kind in ("v_scaled", "i_scaled"):
        f = float(rng.choice([0.5, 0.8, 1.2, 2.0, 10.0, -1.0]))
        w = kind[0]
        return f"{w.upper()}[{k}] x {f:g}", lambda t, v, i: glitch_scaled(t, v, i, k, w, f)
    sk = str(rng.choice(STAMP_FAULTS))
    return f"t[{k}] {sk}", lambda t, v, i: stamp_fault(t, v, i, k, sk)


def pack(b: BatteryParams) -> str:
    return f"{b.cells}S {b.capacity_ah:g} Ah"
