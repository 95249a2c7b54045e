"""The evaluation scenarios: which pack is flown, what the sensors do, what the estimator believes.

Every scenario runs on the built-in simulator (``truth="ecm"``) and on a PyBaMM pack
(``truth="pybamm"``, one parameter set per run; the estimator then believes the characterised
new pack, uav_prognosis.truth.pybamm_truth.estimator_config).  The estimator never knows the
scenario's truth (age, payload, wind, sensor errors, temperature).

The pack and the load:

* ``nominal``            -- the paper's mission, as configured;
* ``aged``               -- capacity x0.85, resistances x1.3 (ecm: SoH, R scale; pybamm: active material
  fractions and a contact resistance);
* ``wrong_initial_soc``  -- the pack starts at SoC 0.7, the estimator believes 1.0;
* ``heavy_payload``      -- 1 kg payload the plan does not include;
* ``load_steps``         -- wind-like steps of extra rotor power (0-80 W, every 30-90 s, seeded);
* ``high_resistance``    -- a pack of half the configured capacity (the mission at about 5C), truly x3
  the resistance it is configured with (ecm: configured at the default's /1.5, i.e. x2 the default
  truly; x3 the default collapses below 1.6 V/cell): it sags to about 2.95 V/cell while half full;
  pybamm: half the cells in parallel (rounded up: about 4.5C), contact resistance for x2 the new cell's
  pulse resistance (x3 cannot take off: the cell collapses at once), thermal time constant 10 min (in
  the rotors' downwash; with the default 30 min such a pack passes 100 degC), about 2.9 V/cell half full;
* ``cold`` / ``hot``     -- pybamm only: ambient 0 degC with the pack warmed to 10 degC before take-off
  (flight manuals ask for it; a pack soaked at 0 degC collapses under this load within 2-4 min in
  both parameter sets: ``cold_soak``), ambient and pack at 40 degC.

The sensors (core/sensors.py), on the scenario's pack as in ``nominal``:

* ``low_rate``           -- 1 Hz input with +-20 ms stamp jitter (as MAVROS delivers);
* ``telemetry_1hz``      -- 1 Hz rows, 10 mV voltage steps (a MAVLink BATTERY_STATUS stream);
* ``current_offset`` / ``current_offset_neg`` -- current sensor +0.3 A / -0.3 A;
* ``current_gain`` / ``current_gain_neg``     -- current sensor +3 % / -3 %;
* ``held_fields``        -- rows at 10 Hz, the battery fields refreshed at 0.7-1 Hz and held (DJI logs);
* ``quantised``          -- voltage in 10 mV steps;
* ``real_sensors``       -- all of a DJI-like log at once: +0.3 A, +3 %, held at 0.7-1 Hz in 10 Hz rows, 10 mV.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

import numpy as np

from ..core.mission import MissionResult, Truth
from ..core.params import Config
from ..core.sensors import SensorFaults, apply_sensor_faults
from . import TruthSpec, estimator_config, fly

BASE = ("nominal", "aged", "wrong_initial_soc", "heavy_payload", "load_steps", "low_rate")
SENSOR = ("telemetry_1hz", "current_offset", "current_offset_neg", "current_gain", "current_gain_neg",
          "held_fields", "quantised", "real_sensors")
ECM_SCENARIOS = BASE + SENSOR + ("high_resistance",)
PYBAMM_ONLY = ("cold", "hot", "cold_soak")
PYBAMM_SCENARIOS = ECM_SCENARIOS + PYBAMM_ONLY

_FAULTS = {
    "telemetry_1hz": SensorFaults(row_rate_hz=1.0, voltage_quantum_v=0.01),
    "current_offset": SensorFaults(current_offset_a=0.3),
    "current_offset_neg": SensorFaults(current_offset_a=-0.3),
    "current_gain": SensorFaults(current_gain=1.03),
    "current_gain_neg": SensorFaults(current_gain=0.97),
    "held_fields": SensorFaults(row_rate_hz=10.0, hold_rate_hz=(0.7, 1.0)),
    "quantised": SensorFaults(voltage_quantum_v=0.01),
    "real_sensors": SensorFaults(current_offset_a=0.3, current_gain=1.03, row_rate_hz=10.0,
                                 hold_rate_hz=(0.7, 1.0), voltage_quantum_v=0.01),
}


def scenario_names(truth: str = "ecm") -> tuple:
    return PYBAMM_SCENARIOS if truth == "pybamm" else ECM_SCENARIOS


@dataclass
class ScenarioFlight:
    mission: MissionResult
    cfg: Config  # what the estimator and the predictors believe
    t_s: np.ndarray  # what the estimator receives
    voltage_v: np.ndarray
    current_a: np.ndarray
    faults: SensorFaults
    #: the battery temperature a pack sensor reports at each row [degC] (the PyBaMM pack's lumped
    #: temperature to 0.1 degC; None: the truth has none, the built-in simulator's pack is isothermal)
    temperature_c: np.ndarray | None = None


def wind_steps(seed: int, max_w: float = 80.0, t_end: float = 7200.0):
    """Piecewise-constant extra rotor power: a new level in [0, max_w] W every 30-90 s."""
    rng = np.random.default_rng(10_000 + seed)
    edges = [0.0]
    while edges[-1] < t_end:
        edges.append(edges[-1] + rng.uniform(30.0, 90.0))
    edges = np.array(edges)
    levels = rng.uniform(0.0, max_w, len(edges))

    def power(t: float) -> float:
        return float(levels[np.searchsorted(edges, t, side="right") - 1])
    return power


def decimate(t, v, i, rate_hz: float, seed: int):
    """Every (f_sim / rate)-th sample, stamps jittered by +-20 ms."""
    step = max(1, int(round(1.0 / (rate_hz * (t[1] - t[0])))))
    idx = np.arange(0, len(t), step)
    rng = np.random.default_rng(20_000 + seed)
    tj = t[idx] + rng.uniform(-0.02, 0.02, len(idx))
    tj[0] = t[0]
    return tj, v[idx], i[idx]


def scenario_setup(name: str, cfg: Config, seed: int, truth: str = "ecm", pybamm_set: str = "Ai2020",
                   pybamm_model: str = "SPMe"):
    """(truth-side config, estimator-side config before characterisation, TruthSpec, disturbance,
    sensor faults, input rate [Hz] or None) of a scenario."""
    names = scenario_names(truth)
    if name not in names:
        raise ValueError(f"scenario {name!r}: allowed {', '.join(names)}" +
                         ("" if truth == "pybamm" else f" (with --truth pybamm also {', '.join(PYBAMM_ONLY)})"))
    tr, dist, rate = Truth(), None, None
    cfg_est = cfg
    pack = {}
    if name == "aged":
        tr = Truth(soh=0.85, resistance_scale=1.3)
    elif name == "wrong_initial_soc":
        tr = Truth(initial_soc=0.7)
    elif name == "heavy_payload":
        cfg = cfg.with_overrides({"vehicle": {"payload_kg": cfg.vehicle.payload_kg + 1.0}})
    elif name == "load_steps":
        dist = wind_steps(seed)
    elif name == "low_rate":
        rate = 1.0
    elif name == "high_resistance":
        tr = Truth(resistance_scale=3.0)
        if truth != "pybamm":
            b = cfg.battery
            cfg = cfg_est = cfg.with_overrides({"battery": {
                "capacity_ah": b.capacity_ah / 2.0, "r_int_ohm": b.r_int_ohm / 1.5, "r_d_ohm": b.r_d_ohm / 1.5}})
    elif name == "cold":
        pack = {"ambient_c": 0.0, "initial_c": 10.0}
    elif name == "cold_soak":
        pack = {"ambient_c": 0.0}
    elif name == "hot":
        pack = {"ambient_c": 40.0}
    faults = _FAULTS.get(name, SensorFaults())
    if truth == "pybamm":
        from .pybamm_truth import PybammPack, parallel_count
        p = PybammPack(parameter_set=pybamm_set, model=pybamm_model, initial_soc=tr.initial_soc,
                       capacity_scale=tr.soh, resistance_scale=tr.resistance_scale, **pack)
        if name == "high_resistance":  # half the configured pack's cells in parallel, R x1.5, cooled by the props
            p = dataclasses.replace(p, parallel=max(1, -(-parallel_count(cfg, p) // 2)), resistance_scale=1.5,
                                    thermal_time_constant_s=600.0)
        spec = TruthSpec("pybamm", tr, p)
    else:
        spec = TruthSpec("ecm", tr)
    return cfg, cfg_est, spec, dist, faults, rate


def scenario_flight(name: str, cfg: Config, seed: int, truth: str = "ecm", pybamm_set: str = "Ai2020",
                    pybamm_model: str = "SPMe") -> ScenarioFlight:
    """Fly a scenario: the truth, the sensors' rows, and the configuration the estimator runs with."""
    cfg_s, cfg_e, spec, dist, faults, rate = scenario_setup(name, cfg, seed, truth, pybamm_set, pybamm_model)
    m = fly(cfg_s, spec, seed=seed, noise=True, disturbance_w=dist)
    if spec.model == "pybamm":
        if name == "high_resistance":
            cfg_e = _pack_config(cfg_e, spec)
        else:
            cfg_e = estimator_config(cfg_e, spec)
    t, v, i = m.t_s, m.voltage_v, m.current_a
    if not faults.is_ideal:
        t, v, i = apply_sensor_faults(t, v, i, faults, seed)
    if rate is not None:
        t, v, i = decimate(t, v, i, rate, seed)
    return ScenarioFlight(m, cfg_e, t, v, i, faults, m.sensor_temperature_c(t))


def _pack_config(cfg: Config, spec: TruthSpec) -> Config:
    """The characterised pack with the scenario's parallel count (high_resistance on PyBaMM)."""
    from .pybamm_truth import parallel_count
    new = dataclasses.replace(spec.pack, parallel=None)
    full = estimator_config(cfg, dataclasses.replace(spec, pack=new))
    k = spec.pack.parallel / parallel_count(cfg, new)
    b = full.battery
    # the same new cells, fewer in parallel: capacity x k, resistances / k, C_d x k
    return full.with_overrides({"battery": {"capacity_ah": b.capacity_ah * k, "r_int_ohm": b.r_int_ohm / k,
                                            "r_d_ohm": b.r_d_ohm / k, "c_d_f": b.c_d_f * k}})
