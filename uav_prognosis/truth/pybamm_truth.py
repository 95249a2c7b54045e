"""A pack that is not our model: a PyBaMM electrochemical cell model flown on the mission.

``pip install 'uav_prognosis[pybamm]'`` (``make`` installs it); pybamm is imported lazily, so
nothing else in the package needs it.

The pack is ``cells`` (battery.cells) in series of ``parallel`` cells in parallel, all alike:
pack voltage = cells x cell voltage, pack current = parallel x cell current.  ``parallel``
defaults to round(battery.capacity_ah / the cell's nominal capacity), so the pack is as close
to the configured one as whole cells allow.  Each cell is a PyBaMM SPMe (or DFN) with a lumped
thermal model, in power operating mode: its ``Power function [W]`` is an Interpolant of time of
the propulsion model's demand (:func:`uav_prognosis.core.mission.power_demand`) divided by
the cell count -- the ESCs draw a power, so the current rises as the pack sags, which
PyBaMM solves with the cell voltage.

Variants (:class:`PybammPack`), all through the model's own parameters:

* parameter sets ``Ai2020`` (Enertech LCO/graphite pouch, the cell the default OCV is fitted to),
  ``Marquis2019`` (Kokam LCO pouch), ``Chen2020`` (LG M50 NMC811/graphite-SiOx cylinder);
* aged: ``capacity_scale`` multiplies both electrodes' active material volume fractions
  (the capacity falls by that factor), ``resistance_scale`` adds a contact resistance sized so
  that the cell's 30 s pulse resistance (at 50 % SoC, 2C, 25 degC) is that factor times the
  new cell's;
* ``ambient_c``: ambient temperature; ``initial_c`` the pack's at take-off (default: the ambient);
  the lumped thermal model cools with ``thermal_time_constant_s`` (default 30 min, a pack in its
  housing; the sets describe lone cells in free air, 25-170 s);
* ``initial_soc``: the pack's SoC at take-off (PyBaMM's initial stoichiometries).

Truth, per sample (``flight``): pack voltage and current, cell temperature, and the true SoC
= 1 - charge drawn / the variant's capacity (charge of a C/20 discharge from full to
battery.v_eod_per_cell at its ambient temperature).  The true FE is the first time the cell's
*bulk open-circuit voltage* (PyBaMM's equilibrium voltage at the electrodes' average
stoichiometries: the voltage the cell would rest at) reaches prognosis.svt_v_per_cell -- the
same criterion as the built-in simulator, whose FE is its OCV(SoC) reaching the SVT.  The
true EoD is the bulk OCV reaching battery.v_eod_per_cell or, if first, the cell voltage
reaching PyBaMM's lower cut-off (2.5 V: the pack can no longer deliver the power).

The estimator is configured as a user would after characterising a new pack
(:func:`estimator_battery`): a pulse test of the new cell (pulses at the mission's mean
current, 5 % of the capacity each, 10 min rests, to battery.v_eod_per_cell) fitted by
``core/fitting.py`` (``uav-prognosis fit``), scaled to the pack.

The characterisation, capacity and pulse-resistance tests are of a lone cell in a climate chamber
(the set's own thermal parameters); in flight a cell is inside the pack, whose heat leaves with
``thermal_time_constant_s``.

Solved flights, characterisations and capacities are cached on disk (``$UAV_PROGNOSIS_CACHE``,
default ``~/.cache/uav_prognosis``, under ``pybamm/``), keyed by a hash of every input
(PyBaMM version, parameter set and variant, model, the power demand, the sample rate, the pack).
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import os
import pathlib
from dataclasses import dataclass

import numpy as np

from ..core.mission import MissionResult, Truth, measure, power_demand
from ..core.params import BatteryParams, Config, ParameterError

PARAMETER_SETS = ("Ai2020", "Marquis2019", "Chen2020")
#: sets whose cells characterise but whose flight does not solve here (on the default mission PyBaMM's power
#: mode gives up about 70 s in: the flight would look like a pack that collapsed while nearly full)
FLIGHT_UNSOLVABLE = {"Chen2020": "PyBaMM's power-mode solve of the flight fails for it here (about 70 s into "
                                 "the default mission)"}
MODELS = ("SPMe", "DFN")
CACHE_VERSION = 4
CUTOFF_V = 2.5  # PyBaMM's lower cut-off for the flights (below every set's own end of discharge)
_T0 = 273.15


@dataclass(frozen=True)
class PybammPack:
    parameter_set: str = "Ai2020"
    model: str = "SPMe"
    ambient_c: float = 25.0
    initial_c: float | None = None  # pack temperature at take-off; None: the ambient
    initial_soc: float = 1.0
    capacity_scale: float = 1.0
    resistance_scale: float = 1.0
    parallel: int | None = None  # None: from battery.capacity_ah
    thermal_time_constant_s: float = 1800.0  # the pack's, in its housing (the sets' single cells: 25-170 s)

    def __post_init__(self):
        if self.parameter_set not in PARAMETER_SETS:
            raise ParameterError(f"pybamm parameter set {self.parameter_set!r}: allowed {', '.join(PARAMETER_SETS)}")
        if self.model not in MODELS:
            raise ParameterError(f"pybamm model {self.model!r}: allowed {', '.join(MODELS)}")
        if not -30.0 <= self.ambient_c <= 60.0:
            raise ParameterError(f"pybamm ambient temperature {self.ambient_c!r} degC: allowed [-30, 60]")
        if not 0.5 <= self.capacity_scale <= 1.0:
            raise ParameterError(f"pybamm capacity scale {self.capacity_scale!r}: allowed [0.5, 1]")
        if not 1.0 <= self.resistance_scale <= 5.0:
            raise ParameterError(f"pybamm resistance scale {self.resistance_scale!r}: allowed [1, 5]")
        if self.initial_c is not None and not -30.0 <= self.initial_c <= 60.0:
            raise ParameterError(f"pybamm initial pack temperature {self.initial_c!r} degC: allowed [-30, 60]")
        if not 0.05 <= self.initial_soc <= 1.0:
            raise ParameterError(f"pybamm initial SoC {self.initial_soc!r}: allowed [0.05, 1]")
        if not 60.0 <= self.thermal_time_constant_s <= 36000.0:
            raise ParameterError(f"pybamm thermal time constant {self.thermal_time_constant_s!r} s: allowed [60, 36000]")
        if self.parallel is not None and not 1 <= self.parallel <= 200:
            raise ParameterError(f"pybamm parallel count {self.parallel!r}: allowed 1..200")

    @property
    def nominal(self) -> "PybammPack":
        """The new cell at 25 degC (what the estimator is characterised on)."""
        return dataclasses.replace(self, ambient_c=25.0, initial_c=None, initial_soc=1.0, capacity_scale=1.0,
                                   resistance_scale=1.0)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def _pybamm():
    try:
        import pybamm
    except ImportError as e:  # pragma: no cover - depends on the install
        raise ParameterError("--truth pybamm needs PyBaMM: pip install 'uav_prognosis[pybamm]' "
                             "(or pip install pybamm)") from e
    pybamm.set_logging_level("ERROR")
    return pybamm


# -- cache -------------------------------------------------------------------------------------
def cache_dir() -> pathlib.Path:
    root = os.environ.get("UAV_PROGNOSIS_CACHE") or os.path.join(os.path.expanduser("~"), ".cache", "uav_prognosis")
    return pathlib.Path(root) / "pybamm"


def _key(kind: str, inputs: dict) -> str:
    pb = _pybamm()
    blob = json.dumps({"kind": kind, "v": CACHE_VERSION, "pybamm": pb.__version__, **inputs},
                      sort_keys=True, default=str)
    return hashlib.sha256(blob.encode()).hexdigest()[:24]


def _cached(kind: str, inputs: dict, compute):
    """compute() -> dict of arrays/floats, stored as .npz under the key of ``inputs``."""
    path = cache_dir() / f"{kind}-{_key(kind, inputs)}.npz"
    if path.exists():
        try:
            with np.load(path) as z:
                return {k: (z[k] if z[k].ndim else z[k].item()) for k in z.files}, True
        except (OSError, ValueError):  # a damaged entry is recomputed
            pass
    out = compute()
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp.npz")
    np.savez(tmp, **out)
    os.replace(tmp, path)  # atomic: concurrent workers never read half a file
    return out, False


# -- PyBaMM set-up -----------------------------------------------------------------------------
def _model(pack: PybammPack, power: bool):
    pb = _pybamm()
    opts = {"thermal": "lumped", "contact resistance": "true"}
    if power:
        opts["operating mode"] = "power"
    return getattr(pb.lithium_ion, pack.model)(opts)


def cell_thermal_time_constant_s(parameter_set: str) -> float:
    """The set's own cell cooling to the ambient at rest (lumped model): 1/e time of a 10 K step."""
    def compute():
        pb = _pybamm()
        pv = pb.ParameterValues(parameter_set)
        pv.update({"Ambient temperature [K]": 288.15, "Initial temperature [K]": 298.15, "Current function [A]": 0.0,
                   "Upper voltage cut-off [V]": pv["Upper voltage cut-off [V]"] + 0.2})
        sim = pb.Simulation(pb.lithium_ion.SPMe({"thermal": "lumped"}), parameter_values=pv, solver=_solver())
        t = np.linspace(0.0, 600.0, 601)
        sol = sim.solve(t_eval=[0.0, 600.0], t_interp=t, initial_soc=0.5)
        dt_k = sol["Volume-averaged cell temperature [K]"].entries - 288.15
        return {"tau_s": float(t[np.argmax(dt_k <= 10.0 / np.e)])}
    return float(_cached("thermal", {"set": parameter_set}, compute)[0]["tau_s"])


def _parameters(pack: PybammPack, contact_ohm: float = 0.0, chamber: bool = False):
    """PyBaMM parameters of the variant; ``chamber``: a lone cell in a climate chamber (the set's own
    cooling: the characterisation tests), else a cell inside the pack."""
    pb = _pybamm()
    pv = pb.ParameterValues(pack.parameter_set)
    if not chamber:
        # a pack, not a lone cell in free air: the heat leaves through the pack's housing, with the time
        # constant of the pack (the sets' heat transfer coefficient scaled to it)
        h = "Total heat transfer coefficient [W.m-2.K-1]"
        pv[h] = pv[h] * cell_thermal_time_constant_s(pack.parameter_set) / pack.thermal_time_constant_s
    for el in ("Negative", "Positive"):
        k = f"{el} electrode active material volume fraction"
        pv[k] = pv[k] * pack.capacity_scale
    t_init = pack.ambient_c if pack.initial_c is None else pack.initial_c
    pv.update({"Ambient temperature [K]": _T0 + pack.ambient_c, "Initial temperature [K]": _T0 + t_init,
               "Lower voltage cut-off [V]": CUTOFF_V, "Contact resistance [Ohm]": float(contact_ohm),
               # a rest at full charge sits on the set's own upper cut-off: keep it an event of no concern
               "Upper voltage cut-off [V]": pv["Upper voltage cut-off [V]"] + 0.2},
              check_already_exists=False)
    return pv


def _solver():
    return _pybamm().IDAKLUSolver()


def cell_capacity_nominal_ah(parameter_set: str) -> float:
    return float(_pybamm().ParameterValues(parameter_set)["Nominal cell capacity [A.h]"])


def parallel_count(cfg: Config, pack: PybammPack) -> int:
    if pack.parallel is not None:
        return pack.parallel
    return max(1, int(round(cfg.battery.capacity_ah / cell_capacity_nominal_ah(pack.parameter_set))))


def _current_solve(pack: PybammPack, contact_ohm: float, t_knots, i_knots, t_end: float, dt: float,
                   initial_soc: float = 1.0):
    pb = _pybamm()
    pv = _parameters(pack, contact_ohm, chamber=True)
    pv.update({"Current function [A]": pb.Interpolant(np.asarray(t_knots), np.asarray(i_knots), pb.t)})
    sim = pb.Simulation(_model(pack, power=False), parameter_values=pv, solver=_solver())
    edges = np.unique(np.clip(np.concatenate((t_knots, [0.0, t_end])), 0.0, t_end))
    sol = sim.solve(t_eval=edges, t_interp=np.arange(0.0, t_end, dt), initial_soc=initial_soc)
    return sol


def cell_capacity_ah(pack: PybammPack, v_eod: float) -> float:
    """The variant's capacity: charge of a C/20 discharge from full to v_eod at its ambient."""
    def compute():
        pb = _pybamm()
        pv = _parameters(pack, 0.0, chamber=True)
        i = cell_capacity_nominal_ah(pack.parameter_set) / 20.0
        pv.update({"Current function [A]": i, "Lower voltage cut-off [V]": v_eod})
        sim = pb.Simulation(_model(pack, power=False), parameter_values=pv, solver=_solver())
        sol = sim.solve(t_eval=[0.0, 30.0 * 3600.0], initial_soc=1.0)
        return {"capacity_ah": float(sol["Discharge capacity [A.h]"].entries[-1])}
    pack = dataclasses.replace(pack, resistance_scale=1.0, parallel=None, initial_c=None, initial_soc=1.0)
    inputs = {"pack": pack.to_dict(), "v_eod": v_eod}
    return float(_cached("capacity", inputs, compute)[0]["capacity_ah"])


def pulse_resistance_ohm(pack: PybammPack, contact_ohm: float, i_cell: float) -> float:
    """Cell resistance seen by a 30 s pulse of i_cell from rest at 50 % SoC: (V_rest - V_30s) / I."""
    t = [0.0, 10.0, 10.5, 60.0]
    i = [0.0, 0.0, i_cell, i_cell]
    sol = _current_solve(pack, contact_ohm, t, i, 40.5, 0.5, initial_soc=0.5)
    tt, v = sol["Time [s]"].entries, sol["Voltage [V]"].entries
    return float((np.interp(10.0, tt, v) - np.interp(40.5, tt, v)) / i_cell)


def contact_resistance_ohm(pack: PybammPack, i_cell: float) -> dict:
    """The contact resistance that makes the variant's pulse resistance resistance_scale x the new cell's."""
    def compute():
        r_new = pulse_resistance_ohm(pack.nominal, 0.0, i_cell)
        if pack.resistance_scale == 1.0:
            return {"contact_ohm": 0.0, "r_new_ohm": r_new, "r_variant_ohm": r_new}
        at25 = dataclasses.replace(pack.nominal, capacity_scale=pack.capacity_scale)
        r0 = pulse_resistance_ohm(at25, 0.0, i_cell)
        rc = max(0.0, pack.resistance_scale * r_new - r0)
        r1 = pulse_resistance_ohm(at25, rc, i_cell)
        return {"contact_ohm": rc, "r_new_ohm": r_new, "r_variant_ohm": r1}
    key = dataclasses.replace(pack.nominal, capacity_scale=pack.capacity_scale, resistance_scale=pack.resistance_scale)
    inputs = {"pack": key.to_dict(), "i_cell": round(i_cell, 6)}
    return _cached("contact", inputs, compute)[0]


# -- the estimator's model of the pack ---------------------------------------------------------
def characterise(pack: PybammPack, i_cell: float, v_eod: float) -> dict:
    """Pulse test of the new cell at 25 degC (pulses of i_cell taking 5 % of the nominal capacity,
    10 min rests, down to v_eod), fitted by core/fitting.py: the cell's R_int, R_d, C_d, OCV, capacity."""
    from ..core.fitting import fit_ecm
    new = pack.nominal

    def compute():
        q = cell_capacity_nominal_ah(new.parameter_set)
        pulse = 0.05 * q * 3600.0 / i_cell
        t, i = [0.0], [0.0]
        tk = 60.0
        while tk < 40 * 3600.0:
            t += [tk, tk + 0.5, tk + pulse, tk + pulse + 0.5]
            i += [0.0, i_cell, i_cell, 0.0]
            tk += pulse + 600.0
        t.append(tk)
        i.append(0.0)
        pb = _pybamm()
        pv = _parameters(new, 0.0, chamber=True)
        pv.update({"Current function [A]": pb.Interpolant(np.array(t), np.array(i), pb.t),
                   "Lower voltage cut-off [V]": v_eod})
        sim = pb.Simulation(_model(new, power=False), parameter_values=pv, solver=_solver())
        # every edge of the pulses a stop of the solver (it would step over a pulse otherwise)
        sol = sim.solve(t_eval=np.unique(np.array(t)), t_interp=np.arange(0.0, tk, 1.0), initial_soc=1.0)
        tt = sol["Time [s]"].entries
        vv = sol["Voltage [V]"].entries
        ii = sol["Current [A]"].entries
        for order in (6, 5, 4, 3):  # the highest order whose OCV is monotone (it must be inverted)
            fit = fit_ecm(tt, vv, ii, order=order, v_eod_per_cell=float(vv[-1]))
            if fit.monotone:
                break
        return {"capacity_ah": fit.capacity_ah, "r_int_ohm": fit.r_int_ohm, "r_d_ohm": fit.r_d_ohm,
                "c_d_f": fit.c_d_f, "lambdas": np.array(fit.lambdas), "lambda_ln": fit.lambda_ln,
                "rmse_v": fit.rmse_v, "v_full_per_cell": fit.v_full_per_cell}
    inputs = {"pack": dataclasses.replace(new, parallel=None).to_dict(), "i_cell": round(i_cell, 6), "v_eod": v_eod}
    return _cached("characterise", inputs, compute)[0]


#: the chamber temperatures of the two pulse tests that give the resistance's temperature coefficient [degC]
COEFF_TEMPS_C = (10.0, 40.0)


def resistance_temperature_coeff_k(pack: PybammPack, i_cell: float) -> float:
    """The new cell's Arrhenius coefficient E_a/R [K] of its 30 s pulse resistance, from pulse tests
    in a climate chamber at :data:`COEFF_TEMPS_C` (as ``battery.r_temp_coeff_k`` is fitted on the DJI
    flights): k = ln(R(T1) / R(T2)) / (1/T1 - 1/T2), bounded to [0, 20000] K."""
    def compute():
        lo, hi = (dataclasses.replace(pack.nominal, ambient_c=c, initial_c=None) for c in COEFF_TEMPS_C)
        r_lo, r_hi = pulse_resistance_ohm(lo, 0.0, i_cell), pulse_resistance_ohm(hi, 0.0, i_cell)
        t_lo, t_hi = (_T0 + c for c in COEFF_TEMPS_C)
        k = float(np.log(r_lo / r_hi) / (1.0 / t_lo - 1.0 / t_hi)) if r_lo > 0 and r_hi > 0 else 0.0
        return {"k": min(max(k, 0.0), 20000.0), "r_lo_ohm": r_lo, "r_hi_ohm": r_hi}
    key = dataclasses.replace(pack.nominal, parallel=None)
    return float(_cached("tempcoeff", {"pack": key.to_dict(), "i_cell": round(i_cell, 6),
                                       "temps": list(COEFF_TEMPS_C)}, compute)[0]["k"])


def mean_cell_current(cfg: Config, pack: PybammPack) -> float:
    """The mission's mean current per cell at the configured OCV midpoint (for the tests' rates)."""
    d = power_demand(cfg, 600.0)
    n_p = parallel_count(cfg, pack)
    return float(np.mean(d.power_w)) / (cfg.battery.cells * n_p) / 3.8


def estimator_battery(cfg: Config, pack: PybammPack) -> BatteryParams:
    """battery.* for the estimator: the characterised new cell, scaled to the pack (its resistances' temperature
    coefficient from two chamber pulse tests, :func:`resistance_temperature_coeff_k`)."""
    b = cfg.battery
    n_s, n_p = b.cells, parallel_count(cfg, pack)
    i_cell = mean_cell_current(cfg, pack)
    ch = characterise(pack, i_cell, b.v_eod_per_cell)
    return b.replace(capacity_ah=float(ch["capacity_ah"]) * n_p, soh=1.0,
                     r_temp_coeff_k=resistance_temperature_coeff_k(pack, i_cell),
                     r_int_ohm=float(ch["r_int_ohm"]) * n_s / n_p, r_d_ohm=float(ch["r_d_ohm"]) * n_s / n_p,
                     c_d_f=float(ch["c_d_f"]) * n_p / n_s, ocv_lambdas=tuple(float(x) for x in ch["lambdas"]),
                     ocv_lambda_ln=float(ch["lambda_ln"]),
                     v_full_per_cell=min(float(ch["v_full_per_cell"]), 5.0))


def estimator_config(cfg: Config, pack: PybammPack) -> Config:
    """cfg with battery.* replaced by the characterised new pack (what the estimator believes)."""
    return dataclasses.replace(cfg, battery=estimator_battery(cfg, pack))


# -- the flight --------------------------------------------------------------------------------
def _truth_flight(cfg: Config, pack: PybammPack, demand_t, demand_p, dt: float) -> dict:
    stop_ocv_v = cfg.prognosis.svt_v_per_cell if cfg.mission.stop == "svt" else cfg.battery.v_eod_per_cell
    n_s, n_p = cfg.battery.cells, parallel_count(cfg, pack)
    contact = contact_resistance_ohm(pack, 2.0 * cell_capacity_nominal_ah(pack.parameter_set))["contact_ohm"]

    def compute():
        pb = _pybamm()
        pv = _parameters(pack, contact)
        # the interpolant at 10 Hz (the speed changes are ramps of seconds): 0.1 s block means at the
        # blocks' centres, so short spikes (rotor inertia at a ramp's start) keep their energy
        step = max(1, int(round(0.1 / dt)))
        nb = len(demand_p) // step
        pk = np.asarray(demand_p[:nb * step]).reshape(nb, step).mean(axis=1) / (n_s * n_p)
        tk = np.asarray(demand_t[:nb * step]).reshape(nb, step).mean(axis=1)
        tk[0] = 0.0
        pv.update({"Power function [W]": pb.Interpolant(np.asarray(tk), np.asarray(pk), pb.t)},
                  check_already_exists=False)
        model = _model(pack, power=True)
        # the flight ends after the SVT (or the EoD): stop the solve once the bulk OCV is 0.1 V past the
        # stop level (well after stop + extra_time), before the power-mode collapse at the cut-off
        model.events.append(pb.Event("past the stop level", model.variables["Bulk open-circuit voltage [V]"]
                                     - (stop_ocv_v - 0.1)))
        t_end = float(demand_t[-1])
        collapsed = 0.0
        for _ in range(8):
            sim = pb.Simulation(model, parameter_values=pv, solver=_solver())
            try:
                sol = sim.solve(t_eval=[0.0, t_end], t_interp=np.arange(0.0, t_end, dt),
                                initial_soc=pack.initial_soc)
                break
            except pb.SolverError:
                # the solver gives up where the pack can no longer deliver the power (it collapses
                # towards the cut-off, e.g. a cold pack): solve a shorter flight, the end marked collapsed
                t_end *= 0.6
                collapsed = 1.0
        else:
            raise ParameterError(f"PyBaMM could not solve the flight of {pack}")
        return {"collapsed": collapsed, "t_s": sol["Time [s]"].entries, "v_cell": sol["Voltage [V]"].entries,
                "i_cell": sol["Current [A]"].entries, "ocv_cell": sol["Bulk open-circuit voltage [V]"].entries,
                "temp_c": sol["Volume-averaged cell temperature [K]"].entries - _T0,
                "q_ah": sol["Discharge capacity [A.h]"].entries}
    h = hashlib.sha256(np.ascontiguousarray(demand_p).tobytes()).hexdigest()[:16]
    inputs = {"pack": {**pack.to_dict(), "parallel": n_p}, "cells": n_s, "dt": dt, "contact": contact,
              "stop_ocv_v": stop_ocv_v,
              "demand": h, "demand_n": len(demand_p), "demand_dt": float(demand_t[1] - demand_t[0])}
    out, hit = _cached("flight", inputs, compute)
    out["cache_hit"] = hit
    out["contact_ohm"] = contact
    return out


def flight(cfg: Config, pack: PybammPack, seed: int = 0, noise: bool | None = None,
           disturbance_w=None) -> MissionResult:
    """The mission flown on the PyBaMM pack, measured by the same sensors as the built-in simulator."""
    if pack.parameter_set in FLIGHT_UNSOLVABLE:
        raise ParameterError(f"pybamm parameter set {pack.parameter_set!r}: {FLIGHT_UNSOLVABLE[pack.parameter_set]}; "
                             f"fly {' or '.join(s for s in PARAMETER_SETS if s not in FLIGHT_UNSOLVABLE)}")
    b, m = cfg.battery, cfg.mission
    n_s, n_p = b.cells, parallel_count(cfg, pack)
    q_var = cell_capacity_ah(pack, b.v_eod_per_cell)
    # long enough for any variant: the cell's energy at the slowest plausible mean power
    d0 = power_demand(cfg, 120.0, disturbance_w)
    e_wh = q_var * n_s * n_p * 3.9
    horizon = min(m.max_time_s, 1.6 * 3600.0 * e_wh / max(1.0, float(np.mean(d0.power_w[-3000:]))) + 300.0)
    d = power_demand(cfg, horizon, disturbance_w)
    dt = 1.0 / m.sample_rate_hz
    r = _truth_flight(cfg, pack, d.t_s, d.power_w, dt)
    t = np.asarray(r["t_s"], dtype=float)
    ocv = np.asarray(r["ocv_cell"])
    svt = cfg.prognosis.svt_v_per_cell
    k_fe = np.flatnonzero(ocv <= svt)
    true_fe = float(t[k_fe[0]]) if len(k_fe) else None
    k_eod = np.flatnonzero(ocv <= b.v_eod_per_cell)
    # the pack could not deliver the power: at the cut-off, or the solver gave up on the collapse
    hit_cutoff = float(r["v_cell"][-1]) <= CUTOFF_V + 1e-3 or bool(r.get("collapsed", 0.0))
    true_eod = float(t[k_eod[0]]) if len(k_eod) else (float(t[-1]) if hit_cutoff else None)
    stop = true_fe if m.stop == "svt" else true_eod
    n = len(t) if stop is None else min(len(t), int(round((stop + m.extra_time_s) / dt)) + 1)
    t = t[:n]
    v_true = np.asarray(r["v_cell"][:n]) * n_s
    i_true = np.asarray(r["i_cell"][:n]) * n_p
    soc = pack.initial_soc - np.asarray(r["q_ah"][:n]) / q_var
    v_meas, i_meas = measure(cfg, v_true, i_true, seed, noise)
    vm = d.motor_voltage_v[:n]
    duty = vm / np.maximum(v_true, 1e-9)
    sat = int(np.sum(duty > 1.0))
    truth = Truth(soh=pack.capacity_scale, resistance_scale=pack.resistance_scale, initial_soc=pack.initial_soc)
    extra = {"truth_model": "pybamm", "pybamm": {**pack.to_dict(), "parallel": n_p, "cells": n_s,
                                                 "cell_capacity_ah": q_var, "contact_ohm": r["contact_ohm"],
                                                 "cache_hit": bool(r["cache_hit"]),
                                                 "hit_cutoff": bool(hit_cutoff and n == len(r["t_s"]))},
             "temperature_c": np.asarray(r["temp_c"][:n]), "ocv_cell_v": ocv[:n]}
    return MissionResult(t, i_meas, v_meas, i_true, v_true, soc, d.pos_m[:n], d.speed_mps[:n],
                         d.omega_rad_s[:n], np.minimum(duty, 1.0), true_fe, true_eod,
                         _soc_at(soc, t, true_fe), _soc_at(soc, t, true_eod), sat, truth, extra)


def _soc_at(soc, t, t_event) -> float:
    """True SoC at an event (the last sample's if the flight ends first)."""
    if t_event is None or len(t) == 0:
        return float(soc[-1]) if len(soc) else 1.0
    return float(soc[min(len(t) - 1, int(np.searchsorted(t, t_event)))])
