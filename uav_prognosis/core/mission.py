"""The paper's hexarotor mission (Sec. 5, Fig. 12-13): take-off to 20 m, then a circle.

The vehicle climbs vertically to ``altitude_m``, then flies a circle of radius
``radius_m`` (785,400 m^2 for 500 m) with the cruise speed stepping through
``speed_profile_mps`` every ``segment_s`` (ramped at ``accel_mps2``): these speed
changes are what make the current vary in the paper's Fig. 13a.  It flies until
the true SoC reaches the SoC of the SVT (or the EoD), plus ``extra_time_s``.

Truth-only options model a reality the estimator does not know: ``true_soh``,
``true_resistance_scale`` and ``true_initial_soc``.  Measurement noise is seeded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .battery import LiPoBattery
from .params import Config, TruthParams
from .prognosis import eod_soc, svt_soc
from .propulsion import Hexarotor

Truth = TruthParams  # what only the simulator knows (validated like every parameter section)


@dataclass
class MissionResult:
    t_s: np.ndarray
    current_a: np.ndarray  # measured, discharge-positive
    voltage_v: np.ndarray  # measured
    current_true_a: np.ndarray
    voltage_true_v: np.ndarray
    soc_true: np.ndarray
    pos_m: np.ndarray  # (n, 3)
    speed_mps: np.ndarray
    omega_rad_s: np.ndarray
    duty: np.ndarray
    true_fe_s: float | None  # truth reaches the SVT
    true_eod_s: float | None
    soc_svt: float
    soc_eod: float
    saturated_samples: int
    truth: Truth
    #: what else the truth model reports (e.g. the PyBaMM pack's temperature and parameter set)
    extra: dict = field(default_factory=dict)

    def __len__(self):
        return len(self.t_s)

    def sensor_temperature_c(self, t_s=None) -> np.ndarray | None:
        """The pack temperature a battery sensor reports [degC, 0.1 degC resolution] at ``t_s`` (default:
        every sample), from the truth's (the PyBaMM pack's lumped temperature); None: the truth has none
        (the built-in simulator's pack is isothermal)."""
        temp = self.extra.get("temperature_c") if self.extra else None
        if temp is None:
            return None
        temp = np.asarray(temp, dtype=float)
        n = min(len(temp), len(self.t_s))
        t = self.t_s if t_s is None else np.asarray(t_s, dtype=float)
        return np.round(np.interp(t, self.t_s[:n], temp[:n]), 1)


class Trajectory:
    """Kinematics of the mission: position, velocity and acceleration at time t."""

    def __init__(self, cfg: Config):
        m = cfg.mission
        self.m = m
        self.climb_s = m.altitude_m / m.climb_rate_mps
        self.hover_s = 5.0
        self.t_cruise = self.climb_s + self.hover_s
        self.speed = 0.0
        self.theta = 0.0
        self.t_prev = 0.0

    def target_speed(self, t: float) -> float:
        if t < self.t_cruise:
            return 0.0
        k = int((t - self.t_cruise) // self.m.segment_s)
        return self.m.speed_profile_mps[k % len(self.m.speed_profile_mps)]

    def step(self, t: float, dt: float):
        """Returns (pos, vel, acc, speed) at t, advancing the internal speed state by dt."""
        m = self.m
        r = m.radius_m
        # vertical: trapezoid-free smooth climb (cosine velocity profile)
        if t < self.climb_s:
            vz = m.climb_rate_mps * math.sin(math.pi * t / self.climb_s) ** 2 * 2.0
            az = m.climb_rate_mps * 2.0 * math.pi / self.climb_s * math.sin(2 * math.pi * t / self.climb_s)
            z = m.altitude_m * (t / self.climb_s - math.sin(2 * math.pi * t / self.climb_s) / (2 * math.pi))
        else:
            vz = az = 0.0
            z = m.altitude_m
        # tangential speed ramps toward the segment's target
        vt = self.target_speed(t)
        at = 0.0
        if dt > 0:
            dv = vt - self.speed
            step = m.accel_mps2 * dt
            if abs(dv) <= step:
                at = dv / dt
                self.speed = vt
            else:
                at = math.copysign(m.accel_mps2, dv)
                self.speed += math.copysign(step, dv)
            self.theta += self.speed * dt / r
        s = self.speed
        c, sn = math.cos(self.theta), math.sin(self.theta)
        pos = (r * c, r * sn, z)
        vel = (-s * sn, s * c, vz)
        ac = s * s / r  # centripetal, toward the centre
        acc = (-at * sn - ac * c, at * c - ac * sn, az)
        return pos, vel, acc, s


def simulate_mission(cfg: Config, truth: Truth | None = None, seed: int = 0,
                     noise: bool | None = None, disturbance_w=None) -> MissionResult:
    """Fly the mission.  ``disturbance_w``: optional callable t_s -> extra shaft power [W] of all
    rotors together (e.g. wind-like steps, as ``uav-prognosis evaluate``'s load_steps uses)."""
    truth = truth or Truth()
    bp = cfg.battery.replace(soh=truth.soh)
    battery = LiPoBattery(bp, soc0=truth.initial_soc, r_scale=truth.resistance_scale)
    vehicle = Hexarotor(cfg.vehicle)
    traj = Trajectory(cfg)
    m = cfg.mission
    dt = 1.0 / m.sample_rate_hz
    soc_svt = svt_soc(cfg.battery, cfg.prognosis)
    soc_eod = eod_soc(cfg.battery)
    stop_soc = soc_svt if m.stop == "svt" else soc_eod
    nmax = int(m.max_time_s * m.sample_rate_hz) + 1
    cap = min(nmax, int(3600 * m.sample_rate_hz))
    cols = {k: np.empty(cap) for k in ("t", "i", "v", "soc", "speed", "omega", "duty")}
    pos = np.empty((cap, 3))
    n = 0
    t = 0.0
    true_fe = true_eod = None
    t_end = None
    saturated = 0
    while n < nmax:
        if n >= cap:
            cap = min(nmax, cap * 2)
            for k in cols:
                cols[k] = np.resize(cols[k], cap)
            pos = np.resize(pos, (cap, 3))
        p, vel, acc, speed = traj.step(t, dt if n else 0.0)
        thrust = vehicle.thrust_needed(*acc, *vel)
        extra_w = vehicle.parasite_power(*vel)
        if disturbance_w is not None:
            extra_w += disturbance_w(t)
        st = vehicle.solve(battery, thrust, dt, extra_w)
        saturated += st.saturated
        cols["t"][n] = t
        cols["i"][n] = st.battery_current_a
        cols["v"][n] = st.battery_voltage_v
        cols["soc"][n] = battery.soc
        cols["speed"][n] = speed
        cols["omega"][n] = st.omega_rad_s
        cols["duty"][n] = st.duty
        pos[n] = p
        n += 1
        if true_fe is None and battery.soc <= soc_svt:
            true_fe = t
        if true_eod is None and battery.soc <= soc_eod:
            true_eod = t
        if t_end is None and battery.soc <= stop_soc:
            t_end = t + m.extra_time_s
        if t_end is not None and t >= t_end:
            break
        if battery.soc <= 0.0:
            break
        battery.step(st.battery_current_a, dt)
        t = n * dt
    for k in cols:
        cols[k] = cols[k][:n]
    pos = pos[:n]
    v_meas, i_meas = measure(cfg, cols["v"], cols["i"], seed, noise)
    return MissionResult(cols["t"], i_meas, v_meas, cols["i"], cols["v"], cols["soc"], pos,
                         cols["speed"], cols["omega"], cols["duty"], true_fe, true_eod,
                         soc_svt, soc_eod, saturated, truth)


def measure(cfg: Config, v_true, i_true, seed: int = 0, noise: bool | None = None):
    """The sensors' view of the true pack voltage and current: seeded white noise
    (``noise.voltage_std_v``, ``noise.current_std_a``) and the current bias.  Shared by every
    truth model (this simulator, the PyBaMM pack) so that one seed gives the same noise."""
    noise_on = cfg.noise.enabled if noise is None else noise
    n = len(v_true)
    rng = np.random.default_rng(seed)
    if noise_on:
        v_meas = v_true + rng.normal(0.0, cfg.noise.voltage_std_v, n)
        i_meas = i_true + cfg.noise.current_bias_a + rng.normal(0.0, cfg.noise.current_std_a, n)
    else:
        v_meas = np.array(v_true, dtype=float)
        i_meas = i_true + cfg.noise.current_bias_a
    return v_meas, i_meas


@dataclass
class PowerDemand:
    """What the propulsion model asks of the pack along the mission, whatever the pack is."""
    t_s: np.ndarray
    power_w: np.ndarray  # electrical power at the pack terminals (ESCs + avionics)
    motor_voltage_v: np.ndarray  # averaged winding voltage of one motor (duty = v / V_batt)
    pos_m: np.ndarray
    speed_mps: np.ndarray
    omega_rad_s: np.ndarray


def power_demand(cfg: Config, duration_s: float, disturbance_w=None) -> PowerDemand:
    """The mission's electrical power demand at the sample rate, up to ``duration_s``.

    The ESCs draw V * I = n v i / eta + avionics (eq. 6 with D = v / V_batt), so the power does not
    depend on the pack as long as the duty cycle is below 1: this is the load a pack model in
    power mode (e.g. PyBaMM) is driven with.  Same trajectory and motor chain as
    :func:`simulate_mission` (which solves the current against its own pack)."""
    vehicle = Hexarotor(cfg.vehicle)
    traj = Trajectory(cfg)
    p_v = cfg.vehicle
    dt = 1.0 / cfg.mission.sample_rate_hz
    n = int(duration_s * cfg.mission.sample_rate_hz) + 1
    t = np.arange(n) * dt
    pw, vm, sp, om = (np.empty(n) for _ in range(4))
    pos = np.empty((n, 3))
    for k in range(n):
        tk = float(t[k])
        p, vel, acc, speed = traj.step(tk, dt if k else 0.0)
        thrust = vehicle.thrust_needed(*acc, *vel)
        extra_w = vehicle.parasite_power(*vel)
        if disturbance_w is not None:
            extra_w += disturbance_w(tk)
        w, i_m, v_m = vehicle.motor_point(thrust, dt, extra_w)
        pw[k] = p_v.rotors * v_m * i_m / p_v.esc_efficiency + p_v.avionics_w
        vm[k], sp[k], om[k] = v_m, speed, w
        pos[k] = p
    return PowerDemand(t, pw, vm, pos, sp, om)
