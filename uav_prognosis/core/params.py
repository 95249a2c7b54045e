"""Parameters of the models, estimators and prognosis, with units, sources and validation.

Every parameter is a dataclass field whose metadata gives its unit, allowed range
and source.  Construction validates every field and raises :class:`ParameterError`
naming the parameter and the allowed range, so nonsense (a capacity <= 0, an SoH
outside (0, 1], a negative resistance, ...) never reaches the models.

A configuration file (YAML) has one section per dataclass::

    battery:    {capacity_ah: 8.0, cells: 4, ...}
    vehicle:    {...}
    mission:    {...}
    noise:      {...}
    estimator:  {...}
    prognosis:  {...}

Unknown sections or keys are refused too, so a typo is not silently ignored.
"""
from __future__ import annotations

import dataclasses
import json
import math
import pathlib
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from .estimator_registry import estimator_kinds

_OCV_GRID = np.linspace(0.0, 1.0, 4001)  # the grid core/battery.py's OCV inverts on
_OCV_DEFAULT = json.loads((pathlib.Path(__file__).with_name("ocv_default.json")).read_text())


class ParameterError(ValueError):
    """A parameter or configuration value is invalid; the message names it."""


def _p(default, unit: str, lo=None, hi=None, *, lo_open=False, hi_open=False, doc: str = "",
       choices=None, factory=None, min_len=None):
    md = {"unit": unit, "lo": lo, "hi": hi, "lo_open": lo_open, "hi_open": hi_open,
          "doc": doc, "choices": choices, "min_len": min_len}
    if factory is not None:
        return field(default_factory=factory, metadata=md)
    return field(default=default, metadata=md)


def describe_range(md: Mapping[str, Any]) -> str:
    if md.get("choices"):
        return "one of " + ", ".join(repr(c) for c in md["choices"])
    lo, hi = md.get("lo"), md.get("hi")
    left = "(" if md.get("lo_open") else "["
    right = ")" if md.get("hi_open") else "]"
    return f"{left}{'-inf' if lo is None else lo}, {'inf' if hi is None else hi}{right}"


#: value kinds (the ROS parameter types): every field and node parameter has one
KINDS = ("double", "integer", "bool", "string", "double_array", "integer_array")


def field_kind(f: dataclasses.Field) -> str:
    """The kind of a dataclass field, from its annotation."""
    return {"int": "integer", "bool": "bool", "str": "string", "tuple": "double_array"}.get(str(f.type), "double")


def _number(value):
    if isinstance(value, str):
        # PyYAML reads exponents without a dot ("1e-9") as strings
        try:
            return float(value)
        except ValueError:
            return value
    return value


def _in_range(v: float, md: Mapping[str, Any]) -> bool:
    lo, hi = md.get("lo"), md.get("hi")
    if not math.isfinite(v):
        return False
    if lo is not None and (v < lo or (md.get("lo_open") and v == lo)):
        return False
    if hi is not None and (v > hi or (md.get("hi_open") and v == hi)):
        return False
    return True


def _unit(md) -> str:
    return f" {md['unit']}" if md.get("unit") and md["unit"] not in ("1", "") else ""


def validate_value(name: str, value, md: Mapping[str, Any], kind: str):
    """The one range validator: ``value`` of parameter ``name`` against its metadata
    (``lo``/``hi``/``lo_open``/``hi_open``/``choices``/``min_len``) and kind (:data:`KINDS`).

    Every entry point (config files, CLI flags, node start-up and SetParameters) goes through
    it, so the same value gets the same answer and message everywhere.  Returns the value
    normalised (int, float, bool, str or tuple of floats/ints); raises ParameterError.
    """
    if md.get("choices"):
        if isinstance(value, bool) or value not in md["choices"]:
            raise ParameterError(f"{name} = {value!r} is not allowed: {describe_range(md)}")
        return value
    if kind == "bool":
        if not isinstance(value, bool):
            raise ParameterError(f"{name}: expected true or false, got {value!r}")
        return value
    if kind == "string":
        if value is None:  # YAML: an empty value
            return ""
        if not isinstance(value, str):
            raise ParameterError(f"{name}: expected a string, got {value!r}")
        return value
    if kind in ("double_array", "integer_array"):
        elem = "integer" if kind == "integer_array" else "double"
        n = md.get("min_len") or 0
        rng = (f" each in {describe_range(md)}{_unit(md)}" if md.get("lo") is not None or md.get("hi") is not None
               else "")
        what = f"a list of {'at least ' + str(n) + ' ' if n > 1 else ''}{'integers' if elem == 'integer' else 'numbers'}"
        if isinstance(value, (str, bytes)) or not hasattr(value, "__len__") or len(value) < max(n, 1 if n else 0):
            raise ParameterError(f"{name}: expected {what}{rng}, got {value!r}")
        out = []
        for x in value:
            x = _number(x)
            ok = not isinstance(x, bool) and isinstance(x, (int, float)) and (
                elem == "double" or float(x).is_integer()) and _in_range(float(x), md)
            if not ok:
                raise ParameterError(f"{name}: expected {what}{rng}, got {value!r}")
            out.append(int(x) if elem == "integer" else float(x))
        return tuple(out)
    value = _number(value)
    if kind == "integer":
        if isinstance(value, bool) or not (isinstance(value, int) or (
                isinstance(value, float) and value.is_integer())):
            raise ParameterError(f"{name}: expected an integer in {describe_range(md)}, got {value!r}")
        if not _in_range(float(value), md):
            raise ParameterError(f"{name} = {int(value)!r}{_unit(md)} is out of range: allowed {describe_range(md)}")
        return int(value)
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ParameterError(f"{name}: expected a number in {describe_range(md)}, got {value!r}")
    if not _in_range(float(value), md):
        raise ParameterError(f"{name} = {value!r}{_unit(md)} is out of range: allowed {describe_range(md)}")
    return float(value)


class _Validated:
    """Mixin: validate every field from its metadata after construction."""

    _section = ""

    def __post_init__(self):
        for f in dataclasses.fields(self):
            name = f"{self._section}.{f.name}" if self._section else f.name
            object.__setattr__(self, f.name, validate_value(name, getattr(self, f.name), f.metadata, field_kind(f)))
        self._check()

    def _check(self):  # cross-field checks in subclasses
        pass

    def replace(self, **changes):
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        return {f.name: (list(v) if isinstance(v := getattr(self, f.name), tuple) else v)
                for f in dataclasses.fields(self)}

    @classmethod
    def doc_table(cls) -> list[tuple[str, str, str, Any, str]]:
        """(name, unit, range, default, doc) for every field, for documentation."""
        rows = []
        for f in dataclasses.fields(cls):
            d = f.default if f.default is not dataclasses.MISSING else f.default_factory()
            rows.append((f.name, f.metadata.get("unit", ""), describe_range(f.metadata), d,
                         f.metadata.get("doc", "")))
        return rows


#: ``battery.capacity_rel_std`` of a capacity that is only the label (the default; :func:`capacity_layer`)
CAPACITY_REL_STD_LABEL = 0.12
#: the battery keys of the usable capacity C_T = capacity_ah * soh, whose std capacity_rel_std is
CAPACITY_KEYS = ("capacity_ah", "soh")


@dataclass(frozen=True)
class BatteryParams(_Validated):
    """Li-Po pack of ``cells`` identical cells in series (eqs. 1-4).

    Defaults: OCV polynomial fitted per cell to the Enertech 0.1C curve by
    ``scripts/fit_ocv.py``; resistances from the Enertech 0.1C vs 2C effective
    resistance (~70 mOhm at 2.28 Ah, i.e. ~0.16 Ohm.Ah per cell) scaled to a
    11 Ah hobby pack cell (~14 mOhm), split into ohmic (8) and RC (5) parts; RC time
    constant 30 s, typical of Li-Po relaxation after a pulse (paper Fig. 5).
    """
    _section = "battery"
    cells: int = _p(4, "1", 1, 24, doc="cells in series (paper: 4S)")
    capacity_ah: float = _p(11.0, "Ah", 0, 1000, lo_open=True, doc="C_0, capacity of the new pack")
    soh: float = _p(1.0, "1", 0, 1, lo_open=True, doc="state of health, C_T = C_0 * SoH (eq. 4)")
    r_int_ohm: float = _p(0.032, "ohm", 0, 10, doc="pack ohmic resistance R_int (4 x 8 mOhm)")
    r_d_ohm: float = _p(0.020, "ohm", 0, 10, lo_open=True, doc="pack RC-pair resistance R_d (4 x 5 mOhm)")
    c_d_f: float = _p(1500.0, "F", 0, 1e7, lo_open=True, doc="pack RC-pair capacitance C_d (tau = R_d C_d = 30 s)")
    ocv_lambdas: tuple = _p(None, "V", doc="per-cell OCV polynomial lambda_0..lambda_n (eq. 3)", min_len=2,
                            factory=lambda: tuple(_OCV_DEFAULT["lambdas"]))
    ocv_lambda_ln: float = _p(_OCV_DEFAULT["lambda_ln"], "V", -1e3, 1e3,
                              doc="per-cell coefficient of SoC*ln(SoC) (eq. 3 has 1.0)")
    ocv_error_v: float = _p(0.01, "V", 0, 1,
                            doc="how far a real pack's OCV may be from this curve, per cell (chemistry presets: "
                                "lipo/liion fitted 0.01, lihv not fitted 0.04); ekf_health adapts the capacity "
                                "only once the charge counted carries an OCV change well above it")
    capacity_rel_std: float = _p(CAPACITY_REL_STD_LABEL, "1", 0.0, 0.5,
                                 doc="prior relative standard deviation of the usable capacity C_T = capacity_ah * "
                                     "soh below it (above it: capacity_rel_std_above): how far the real pack may "
                                     "be from it. 0.12 for a capacity that is only "
                                     "the label: packs flown until 80 % of it hold 80-100 % (RMS about the label "
                                     "0.116); the Mini 2's gauge counts -12 %. `fit` writes 0.03 with the capacity it "
                                     "measures; a capacity_ah or soh given again later without it (replay "
                                     "--capacity-ah, -p, ros2 param set) is a label again: 0.12. The estimators that do not "
                                     "learn the capacity (ekf, coulomb) carry "
                                     "it as a considered parameter: their SoC's sensitivity to it and the model "
                                     "predictor's FE bounds, never their gain or SoC; ekf_health uses its own "
                                     "capacity posterior instead (prior: estimator.health_initial_capacity_std)")
    capacity_rel_std_above: float = _p(0.04, "1", 0.0, 0.5,
                                       doc="the same prior's relative standard deviation on the side above C_T "
                                           "(capacity_rel_std is then the side below: a split normal with its mode "
                                           "at C_T): packs fade, few hold more than their label (a new cell's "
                                           "tolerance, a few per cent at a UAV's 1-3 C), so the FE bounds' upper "
                                           "side narrows and the lower one stays. At most capacity_rel_std (a "
                                           "measured capacity, 0.03, stays symmetric). In the graph it acts in the "
                                           "prognosis node (its model predictor's upper side; the std below comes "
                                           "with battery_model_state) and, with estimator.capacity_evidence, in "
                                           "battery_estimator")
    v_full_per_cell: float = _p(4.2, "V", 2.0, 5.0, doc="full-charge voltage per cell (Li-Po 4.20 V)")
    v_eod_per_cell: float = _p(3.0, "V", 1.5, 4.5, doc="end of discharge per cell (paper: 12 V for 4S)")
    r_temp_coeff_k: float = _p(2350.0, "K", 0, 20000,
                               doc="Arrhenius temperature coefficient E_a/R of R_int and R_d: "
                                   "R(T) = R * exp(k (1/T - 1/T_ref)); 0 = no temperature dependence "
                                   "(fitted on the DJI flights: 2307 K, leave-one-flight-out 2151-2807 K; "
                                   "bench/fit_resistance_temperature.py)")
    r_ref_temp_c: float = _p(25.0, "degC", -40, 80, doc="temperature at which r_int_ohm and r_d_ohm hold")

    def _check(self):
        if self.v_eod_per_cell >= self.v_full_per_cell:
            raise ParameterError(f"battery.v_eod_per_cell = {self.v_eod_per_cell!r} V must be below "
                                 f"battery.v_full_per_cell = {self.v_full_per_cell!r} V")
        # the OCV must rise with the SoC to be inverted (voltage -> SoC: SVT, EoD, initial SoC)
        s = _OCV_GRID
        v = np.polyval(self.ocv_lambdas[::-1], s) + self.ocv_lambda_ln * s * np.log(np.maximum(s, 1e-4))
        bad = np.flatnonzero(~(np.diff(v) > 0.0))
        if len(bad):
            raise ParameterError(
                f"battery.ocv_lambdas: the OCV is not strictly increasing in SoC (flat or falling from SoC "
                f"{s[bad[0]]:.3f} to {s[bad[-1] + 1]:.3f}); it must rise monotonically on [0, 1]")

    @property
    def capacity_total_ah(self) -> float:
        """C_T = C_0 * SoH (eq. 4)."""
        return self.capacity_ah * self.soh


@dataclass(frozen=True)
class VehicleParams(_Validated):
    """Hexarotor airframe, rotors, BLDC motors (eq. 5) and ESCs (eq. 6).

    Reference vehicle: a 3.0 kg hexarotor of the F550/S550 class with 12x4.5"
    propellers (thrust/drag coefficients from published static-thrust data of
    such props: k_T ~ 1.2e-5 N s^2, k_Q ~ 1.8e-7 N m s^2) and 700 KV motors
    (K_E = 60 / (2 pi KV)), chosen so that the nominal mission on the default
    11 Ah 4S pack reaches the SVT a little after 20 min, as in the paper.
    """
    _section = "vehicle"
    mass_kg: float = _p(3.0, "kg", 0, 100, lo_open=True, doc="take-off mass incl. battery and payload")
    payload_kg: float = _p(0.0, "kg", 0, 100, doc="extra payload added to mass_kg")
    rotors: int = _p(6, "1", 1, 16, doc="number of rotors (hexarotor: 6)")
    k_thrust: float = _p(1.2e-5, "N s^2/rad^2", 0, 1, lo_open=True, doc="rotor thrust T = k_thrust w^2")
    k_drag_torque: float = _p(1.8e-7, "N m s^2/rad^2", 0, 1, lo_open=True,
                              doc="rotor drag torque d w^2 (the paper's d)")
    motor_kv_rpm_per_v: float = _p(700.0, "rpm/V", 0, 1e5, lo_open=True, doc="motor velocity constant")
    motor_r_ohm: float = _p(0.12, "ohm", 0, 10, doc="equivalent winding resistance R (eq. 5)")
    motor_j_kgm2: float = _p(6.0e-5, "kg m^2", 0, 1, lo_open=True, doc="rotor + propeller inertia J_TP")
    motor_damping_nms: float = _p(2.0e-6, "N m s/rad", 0, 1, doc="viscous damping D_f")
    motor_friction_nm: float = _p(0.004, "N m", 0, 10, doc="friction torque T_fric")
    esc_efficiency: float = _p(0.95, "1", 0, 1, lo_open=True, doc="ESC power efficiency")
    drag_area_m2: float = _p(0.05, "m^2", 0, 100, doc="C_d * frontal area of the airframe")
    air_density_kgm3: float = _p(1.225, "kg/m^3", 0.5, 1.5, doc="air density")
    avionics_w: float = _p(10.0, "W", 0, 5000, doc="constant avionics/payload electrical power")

    @property
    def motor_ke(self) -> float:
        return 60.0 / (2.0 * math.pi * self.motor_kv_rpm_per_v)


@dataclass(frozen=True)
class MissionParams(_Validated):
    """The paper's mission (Fig. 12): take-off to 20 m, then a circle of 785,400 m^2."""
    _section = "mission"
    altitude_m: float = _p(20.0, "m", 0, 1000, lo_open=True, doc="cruise altitude")
    climb_rate_mps: float = _p(2.0, "m/s", 0, 20, lo_open=True, doc="take-off climb rate")
    radius_m: float = _p(500.0, "m", 1, 10000, doc="circle radius (pi r^2 = 785,400 m^2)")
    speed_profile_mps: tuple = _p(None, "m/s", 0, 60, doc="cyclic cruise speeds, one per segment", min_len=1,
                                  factory=lambda: (8.0, 11.0, 6.0, 10.0, 12.0, 7.0))
    segment_s: float = _p(60.0, "s", 1, 3600, doc="duration of each speed segment")
    accel_mps2: float = _p(0.8, "m/s^2", 0, 10, lo_open=True, doc="tangential acceleration between speeds")
    sample_rate_hz: float = _p(100.0, "Hz", 0, 1000, lo_open=True, doc="sensor rate (paper: Ts = 10 ms)")
    stop: str = _p("svt", "", choices=("svt", "eod"), doc="end the flight when the truth reaches the SVT or EoD")
    extra_time_s: float = _p(20.0, "s", 0, 3600, doc="flight continues this long past the stop condition")
    max_time_s: float = _p(7200.0, "s", 10, 86400, doc="hard limit on the flight duration")

    def _check(self):
        if 1.0 / self.sample_rate_hz > self.segment_s:
            raise ParameterError(
                f"mission.sample_rate_hz = {self.sample_rate_hz!r} Hz is too low: a sample every "
                f"{1.0 / self.sample_rate_hz:g} s is longer than a speed segment (mission.segment_s = "
                f"{self.segment_s:g} s); allowed >= {1.0 / self.segment_s:.6g} Hz")


@dataclass(frozen=True)
class NoiseParams(_Validated):
    """Measurement noise of the simulated sensors (seeded)."""
    _section = "noise"
    enabled: bool = _p(True, "", doc="add noise to the measured voltage and current")
    voltage_std_v: float = _p(0.05, "V", 0, 10, doc="pack voltage noise (white, Gaussian)")
    current_std_a: float = _p(0.3, "A", 0, 100, doc="current noise (white, Gaussian)")
    current_bias_a: float = _p(0.0, "A", -100, 100, doc="constant current-sensor bias")


@dataclass(frozen=True)
class EstimatorParams(_Validated):
    """SoC estimator (Coulomb counting, eq. 1; EKF, eq. 14 / Algorithm 1).

    Profiles: ``paper`` uses Q = diag(1e-2, 1e-2), R = 0.1 per Ts = 10 ms step (eq. 15);
    ``default`` uses noise densities that match the simulated sensors (see README).
    Process noise is given per ``q_ref_dt_s`` and scaled with the actual sample time,
    so irregular and low-rate input sees the same continuous-time noise.
    """
    _section = "estimator"
    kind: str = _p("ekf", "", choices=estimator_kinds(),
                   doc="estimator used downstream (ekf_health: EKF that also estimates R_int and capacity)")
    profile: str = _p("default", "", choices=("default", "paper", "custom"),
                      doc="covariance profile; custom uses the q_/r_ values below")
    initial_soc: float = _p(1.0, "1", 0, 1, doc="SoC the estimator believes at the first sample")
    initial_soc_std: float = _p(0.3, "1", 0, 1, lo_open=True, doc="EKF initial SoC standard deviation")
    initial_vd_std_v: float = _p(0.05, "V", 0, 10, lo_open=True, doc="EKF initial V_d standard deviation")
    unrested_start: bool = _p(True, "", doc="EKF: a start that may not be at rest (a pack loaded moments ago): "
                              "the light-load samples from the first (light_load_c, for at least "
                              "unrested_rest_s) are fitted with the RC pair's own relaxation; a polarisation "
                              "decaying there (3 standard deviations) sets the SoC from the relaxed voltage "
                              "at the first load; a rested pack, or a shorter idle, changes nothing")
    unrested_rest_s: float = _p(10.0, "s", 0, 3600, lo_open=True,
                                doc="EKF: how long the input must stay at light load from its first sample for "
                                    "the unrested start (unrested_start) to be read from it (at least 5 distinct "
                                    "readings)")
    light_load_c: float = _p(0.25, "1/h", 0, 10,
                             doc="EKF: a current of at most this C-rate (either sign) is light load (ground idle)")
    q_soc: float = _p(1e-9, "1^2 per q_ref_dt_s", 0, 1, doc="process noise variance of SoC")
    q_vd: float = _p(1e-6, "V^2 per q_ref_dt_s", 0, 1, doc="process noise variance of V_d")
    r_v2: float = _p(0.01, "V^2", 0, 100, lo_open=True, doc="measurement noise variance of V_batt")
    q_ref_dt_s: float = _p(0.01, "s", 0, 10, lo_open=True, doc="sample time Q is specified for")
    max_dt_s: float = _p(5.0, "s", 0, 3600, lo_open=True,
                         doc="a gap longer than this is integrated but flagged (counted)")
    # tuning of the health filter (kind ekf_health, core/health.py); unused by ekf and coulomb
    health_q_vd: float = _p(1e-9, "V^2 per q_ref_dt_s", 0, 1,
                            doc="ekf_health: process noise of V_d once the capacity gate is open (low, so V_d "
                                "cannot soak up the slow OCV mismatch that tells the capacity)")
    health_q_r_scale: float = _p(1e-8, "1/s", 0, 1,
                                 doc="ekf_health: random walk of the resistance scale rho once the capacity gate "
                                     "is open (before it: r_scale_q, as the default ekf)")
    health_q_capacity: float = _p(1e-9, "1/s", 0, 1,
                                  doc="ekf_health: random walk of kappa = C_T0 / C_T (inverse relative capacity)")
    health_initial_capacity_std: float = _p(0.1, "1", 0, 2, lo_open=True,
                                            doc="ekf_health: prior std of kappa (capacity within about +-10 %)")
    adapt_resistance: bool = _p(True, "", doc="ekf: learn the pack resistance in flight (a third state, "
                                              "the scale rho of R_int and R_d; core/ekf_adaptive.py)")
    initial_r_scale_std: float = _p(1.0, "1", 0, 10, lo_open=True,
                                    doc="ekf with adapt_resistance: prior std of the resistance scale rho")
    r_scale_q: float = _p(1e-6, "1/s", 0, 1, doc="ekf with adapt_resistance: random walk of rho")
    r_scale_min: float = _p(0.2, "1", 0, 1, lo_open=True, doc="ekf with adapt_resistance: lower bound of rho")
    r_scale_max: float = _p(5.0, "1", 1, 100, doc="ekf with adapt_resistance: upper bound of rho")
    adapt_soc_std_gate: float = _p(0.1, "1", 0, 1, lo_open=True,
                                   doc="ekf with adapt_resistance: rho is held while the SoC standard deviation "
                                       "is above this (the SoC is found first)")
    transient_noise: float = _p(0.0, "1", 0, 100,
                                doc="ekf with adapt_resistance: the RC model's error after a current change, as a "
                                    "multiple of the modelled sag of that change (rho (R_int + R_d) times the block "
                                    "current minus its mean over R_d C_d), added to the measurement std while the "
                                    "change settles: a take-off's sag teaches rho and V_d, not the SoC (0: off, the "
                                    "default; 1.5 helps the real DJI flights and hurts the PyBaMM high-resistance pack, "
                                    "see README)")
    adapt_step_sigmas: float = _p(4.0, "1", 0, 100,
                                  doc="ekf with adapt_resistance: at a current step between blocks the SoC learns as "
                                      "if the block's voltage were uncertain by this many times the shift one reading "
                                      "of V/I skew makes (rho (R_int + R_d) times the step over the block's samples); "
                                      "rho and V_d as if by that shift once (0: off)")
    capacity_evidence: bool = _p(False, "", doc="ekf with adapt_resistance: measure the capacity in flight from the "
                                                "OCV-derived SoC drop against the charge counted between two windows at "
                                                "comparable load (core/capacity_evidence.py), for the model predictor's "
                                                "capacity and bounds only, where its std is below capacity_rel_std "
                                                "(off: it does not bring the aged PyBaMM packs within 3 % by the "
                                                "flight's midpoint, see README)")
    adapt_unknown_r_sigmas: float = _p(1.0, "1", 0, 100,
                                       doc="ekf with adapt_resistance, an initial SoC that came measured (its std at "
                                           "most adapt_soc_std_gate): the SoC learns from a block as if its voltage "
                                           "were uncertain by this many times what the resistance's own uncertainty "
                                           "can do (rho's std times (R_int + R_d) times the block's or the next "
                                           "reading's current): while rho is unknown (the take-off) the sag teaches rho "
                                           "and V_d, not the SoC; once it is learnt the term vanishes; and the ground "
                                           "idle before the first load, whose voltage that SoC was read off, does not "
                                           "correct the SoC (0: both off)")
    adapt_block_s: float = _p(1.0, "s", 0, 60,
                              doc="ekf with adapt_resistance: the correction runs on block means of V and I "
                                  "over this long (0: every sample)")
    min_v_per_cell: float = _p(2.0, "V", 0.5, 4.5,
                               doc="a pack voltage below this per cell is not a measurement (dropout, wrong cell "
                                   "count): skipped and counted")
    max_v_above_full_per_cell: float = _p(0.3, "V", 0.0, 2.0,
                                          doc="a pack voltage more than this per cell above full charge is not a "
                                              "measurement (3.4e38 sentinel, 65.535 V): skipped and counted")
    max_c_rate: float = _p(50.0, "1/h", 1.0, 1000.0,
                           doc="a current above this many times capacity_ah (either sign) is not a measurement "
                               "(1e6 A, wrong units): skipped and counted")
    gate_chi2: float = _p(50.0, "1", 1.0, 1e12,
                          doc="innovation gate: a sample whose normalised squared innovation y^2/S exceeds this "
                              "is skipped and counted (50: 7 sigma; the model's own mismatch reaches about 6)")
    gate_reset_s: float = _p(2.0, "s", 0.0, 3600.0,
                             doc="samples failing the gate for this long (at least 3) mean the model, not the "
                                 "sample, is wrong (pack swap, sustained sag): the filter is widened and said so")
    spike_hold: bool = _p(True, "", doc="a current that jumps (by 15 % and 3 typical steps) while the voltage does "
                                        "not follow, and reverts at the next sample, is undone and counted "
                                        "(current_spike): a one-sample dropout at 1 Hz passes the innovation gate")

    health_state_file: str = _p("", "", doc="ekf_health: health state file (JSON: capacity, resistance, SoC and "
                                            "their std at its stamp) read at start and written as the flight goes "
                                            "(battery_estimator node; replay: --health-in/--health-out); empty: none")
    health_rest_c: float = _p(0.05, "1/h", 0, 10,
                              doc="ekf_health: below this C-rate the pack is at rest (the carried SoC's check)")

    PROFILES = {
        "paper": {"q_soc": 1e-2, "q_vd": 1e-2, "r_v2": 0.1},
        "default": {"q_soc": 1e-9, "q_vd": 1e-6, "r_v2": 0.01},
    }

    def _check(self):
        if self.health_state_file is None:  # YAML: an empty value
            object.__setattr__(self, "health_state_file", "")
        if not isinstance(self.health_state_file, str):
            raise ParameterError(f"estimator.health_state_file: expected a path (string), got {self.health_state_file!r}")

    def effective_covariances(self) -> tuple[float, float, float]:
        if self.profile == "custom":
            return self.q_soc, self.q_vd, self.r_v2
        p = self.PROFILES[self.profile]
        return p["q_soc"], p["q_vd"], p["r_v2"]


@dataclass(frozen=True)
class PrognosisParams(_Validated):
    """WLS polynomial prognosis (eqs. 12-13, Algorithm 2) and thresholds."""
    _section = "prognosis"
    polynomial_order: int = _p(2, "1", 1, 4, doc="order m of the prediction polynomial (eq. 12)")
    default_predictor: str = _p("model", "", choices=("model", "wls1", "wls2"),
                                doc="the predictor whose FE is the answer (flight_endurance, \"primary\": true): "
                                    "the model-based one measured best on the real flights; the WLS orders stay "
                                    "computed and reported")
    initial_delay_s: float = _p(30.0, "s", 0, 3600, doc="t_p: samples before it are not fitted")
    update_period_s: float = _p(60.0, "s", 0.1, 3600, doc="time between predictions (paper: 60 s)")
    r2_min: float = _p(0.9, "1", 0, 1, doc="lower end of the R^2 gate [r2_min, 1]")
    svt_v_per_cell: float = _p(3.65, "V", 1.5, 4.5, doc="safety voltage threshold per cell (OCV)")
    decision_threshold_soc: float = _p(0.6, "1", 0, 1, doc="estimated SoC at which predictions become actionable")
    horizon_s: float = _p(7200.0, "s", 1, 86400, doc="no crossing within this horizon: no FE")
    weighting: str = _p("uniform", "", choices=("uniform", "variance"),
                        doc="WLS weights R^-1: uniform, or 1/Var(SoC) from the EKF")
    event_hold_s: float = _p(2.0, "s", 0.0, 600.0,
                             doc="an event fires only when its condition has held this long (debounce); a single "
                                 "glitch never raises or clears it")
    event_min_samples: int = _p(3, "samples", 1, 100000,
                                doc="... and for at least this many samples")
    model_rel_std: float = _p(0.04, "1", 0.0, 0.5,
                              doc="model predictor: relative standard deviation of the remaining time that the "
                                  "battery model itself adds to the bounds (a real pack's OCV, resistance and "
                                  "heating against the model's; 0.04: the 90 % bound holds the worst FE error "
                                  "from the midpoint on the PyBaMM packs, 6.1 %)")


@dataclass(frozen=True)
class TruthParams(_Validated):
    """What only the simulator knows (the estimator is not told): the simulated pack's truth."""
    _section = "truth"
    soh: float = _p(1.0, "1", 0, 1, lo_open=True,
                    doc="true state of health of the simulated pack (the estimator does not know it)")
    resistance_scale: float = _p(1.0, "1", 0, 10, lo_open=True,
                                 doc="true factor on the pack resistances (the estimator does not know it)")
    initial_soc: float = _p(1.0, "1", 0, 1, lo_open=True,
                            doc="SoC the simulated pack starts at (the estimator still believes "
                                "estimator.initial_soc)")


SECTIONS = {
    "battery": BatteryParams,
    "vehicle": VehicleParams,
    "mission": MissionParams,
    "noise": NoiseParams,
    "estimator": EstimatorParams,
    "prognosis": PrognosisParams,
}


@dataclass(frozen=True)
class Config:
    battery: BatteryParams = field(default_factory=BatteryParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    mission: MissionParams = field(default_factory=MissionParams)
    noise: NoiseParams = field(default_factory=NoiseParams)
    estimator: EstimatorParams = field(default_factory=EstimatorParams)
    prognosis: PrognosisParams = field(default_factory=PrognosisParams)

    def __post_init__(self):
        check_config(self)

    def to_dict(self) -> dict:
        return {k: getattr(self, k).to_dict() for k in SECTIONS}

    def with_overrides(self, overrides: Mapping[str, Mapping[str, Any]]) -> "Config":
        return config_from_dict(overrides, base=self)


def check_config(cfg: "Config") -> None:
    """Checks across sections (each section checks its own fields when it is built)."""
    b, p = cfg.battery, cfg.prognosis
    if not (b.v_eod_per_cell < p.svt_v_per_cell < b.v_full_per_cell):
        raise ParameterError(
            f"prognosis.svt_v_per_cell = {p.svt_v_per_cell!r} V is out of range: allowed "
            f"({b.v_eod_per_cell:g}, {b.v_full_per_cell:g}), between battery.v_eod_per_cell and "
            f"battery.v_full_per_cell")


def capacity_layer(changes: Mapping[str, Any], current: Mapping[str, Any]) -> dict[str, Any]:
    """The one rule for ``battery.capacity_rel_std`` when settings come in layers, each over the last (a
    ``--config`` file, then the command-line flags; a node's parameter files and ``-p`` in their order,
    then each SetParameters request): the std describes the usable capacity C_T = ``capacity_ah`` x
    ``soh`` it was given with, so a layer that gives either a new value without stating
    ``capacity_rel_std`` hands it the label-only default again (``fit``'s 0.03 is for the capacity it
    measured, not for one typed in by hand).

    ``changes`` are the layer's battery keys (``capacity_ah``, ``soh``, ...); ``current`` the values it
    lands on (``capacity_ah``, ``soh``, ``capacity_rel_std``).  Returns the extra change:
    ``{"capacity_rel_std": default}``, or ``{}`` when nothing is to be reset."""
    default = CAPACITY_REL_STD_LABEL
    if "capacity_rel_std" in changes or current.get("capacity_rel_std") == default:
        return {}
    if any(k in changes and changes[k] != current.get(k) for k in CAPACITY_KEYS):
        return {"capacity_rel_std": default}
    return {}


def _section_from_dict(name: str, cls, values: Mapping[str, Any], base=None):
    if not isinstance(values, Mapping):
        raise ParameterError(f"{name}: expected a mapping of keys, got {type(values).__name__}")
    known = {f.name for f in dataclasses.fields(cls)}
    for k in values:
        if k not in known:
            raise ParameterError(f"{name}.{k}: unknown key (known: {', '.join(sorted(known))})")
    base = base if base is not None else cls()
    values = dict(values)
    if cls is BatteryParams:
        values.update(capacity_layer(values, {k: getattr(base, k) for k in (*CAPACITY_KEYS, "capacity_rel_std")}))
    return dataclasses.replace(base, **values)


def config_from_dict(data: Mapping[str, Any] | None, base: Config | None = None) -> Config:
    base = base or Config()
    if data is None:
        return base
    if not isinstance(data, Mapping):
        raise ParameterError("configuration: expected a mapping with sections " + ", ".join(SECTIONS))
    for k in data:
        if k not in SECTIONS:
            raise ParameterError(f"{k}: unknown section (known: {', '.join(SECTIONS)})")
    parts = {k: _section_from_dict(k, SECTIONS[k], data[k] or {}, getattr(base, k)) for k in data}
    return dataclasses.replace(base, **parts)


def load_config(path: str | pathlib.Path | None, base: Config | None = None) -> Config:
    """Load a YAML (or JSON) configuration file; raises ParameterError with a clear message."""
    if path is None:
        return base or Config()
    p = pathlib.Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as e:
        raise ParameterError(f"config file {p}: {e.strerror or e}") from None
    except UnicodeDecodeError:
        raise ParameterError(f"config file {p}: not a text (UTF-8) file") from None
    try:
        import yaml
        data = yaml.safe_load(text)
    except Exception as e:  # yaml.YAMLError and friends
        raise ParameterError(f"config file {p}: not valid YAML: {str(e).splitlines()[0]}") from None
    return config_from_dict(data if data is not None else {}, base)
