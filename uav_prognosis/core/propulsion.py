"""Hexarotor propulsion: BLDC motors (eq. 5) behind ESCs (eq. 6) on one Li-Po pack.

Chain per sample: thrust the trajectory needs -> rotor speed w (T = k_T w^2) ->
motor torque (drag d w^2 + damping D_f w + friction T_fric + inertia J dw/dt) ->
averaged motor current i = torque / K_E -> averaged motor voltage
v = R i + K_E w (eq. 5) -> duty cycle D = v / V_batt and battery-side current
I = i * D (eq. 6).  Since V_batt sags with the charge and with the current
itself (R_int), D and I are solved together with the pack voltage: as the
pack discharges, D rises and so does the current, as in a real flight.

The paper writes the damping term of eq. 5 as ``+ D_f w / J``; a viscous term
opposes the motion, so it enters here as a load torque.  The ESC's switching
dynamics are neglected, as in the paper; its losses are an efficiency.
The electrical (L/R ~ 0.1 ms) and rotor (~20 ms) time constants are shorter
than the 10 ms sample and the trajectory's own changes, so eq. 5 is evaluated
in its quasi-steady form with the inertia torque from the commanded dw/dt.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .battery import LiPoBattery
from .params import VehicleParams

G = 9.80665


@dataclass
class PropulsionState:
    omega_rad_s: float
    motor_current_a: float  # averaged winding current i of one motor
    motor_voltage_v: float  # averaged winding voltage v of one motor
    duty: float
    battery_current_a: float  # total discharge current incl. avionics
    battery_voltage_v: float
    saturated: bool


class Hexarotor:
    """n identical rotors sharing the thrust equally (attitude moments are not modelled)."""

    def __init__(self, p: VehicleParams):
        self.p = p
        self.mass = p.mass_kg + p.payload_kg
        self.ke = p.motor_ke
        self.omega_prev: float | None = None

    def thrust_needed(self, ax: float, ay: float, az: float, vx: float, vy: float, vz: float) -> float:
        """Total thrust [N] for the acceleration (m/s^2) at the velocity (m/s), incl. air drag."""
        p = self.p
        v = math.sqrt(vx * vx + vy * vy + vz * vz)
        kd = 0.5 * p.air_density_kgm3 * p.drag_area_m2 * v  # drag force = kd * velocity vector
        fx = self.mass * ax + kd * vx
        fy = self.mass * ay + kd * vy
        fz = self.mass * (az + G) + kd * vz
        return math.sqrt(fx * fx + fy * fy + fz * fz)

    def parasite_power(self, vx: float, vy: float, vz: float) -> float:
        """Power [W] the rotors spend against airframe drag, F_drag . v."""
        p = self.p
        v2 = vx * vx + vy * vy + vz * vz
        return 0.5 * p.air_density_kgm3 * p.drag_area_m2 * v2 * math.sqrt(v2)

    def motor_point(self, thrust_total_n: float, dt_s: float, extra_power_w: float = 0.0
                    ) -> tuple[float, float, float]:
        """Rotor speed, motor current and motor voltage of one motor (eq. 5, quasi-steady).

        ``extra_power_w`` (all rotors together) is shaft power beyond the hover-type
        drag torque d w^2, e.g. the parasite power of forward flight.
        """
        p = self.p
        w = math.sqrt(max(thrust_total_n, 0.0) / (p.rotors * p.k_thrust))
        dw = 0.0 if self.omega_prev is None or dt_s <= 0 else (w - self.omega_prev) / dt_s
        self.omega_prev = w
        torque = p.k_drag_torque * w * w + p.motor_damping_nms * w + p.motor_friction_nm + p.motor_j_kgm2 * dw
        if w > 0.0:
            torque += extra_power_w / (p.rotors * w)
        i_m = max(torque, 0.0) / self.ke
        v_m = p.motor_r_ohm * i_m + self.ke * w
        return w, i_m, v_m

    def solve(self, battery: LiPoBattery, thrust_total_n: float, dt_s: float,
              extra_power_w: float = 0.0) -> PropulsionState:
        """Battery current and voltage for the thrust, coupling D = v / V_batt (eq. 6) to the pack."""
        p = self.p
        w, i_m, v_m = self.motor_point(thrust_total_n, dt_s, extra_power_w)
        # electrical power drawn from the pack by the ESCs: I_batt = sum(i D)/eta with D = v/V,
        # i.e. V * I_motors = n v i / eta; plus the avionics power.
        p_motors = p.rotors * v_m * i_m / p.esc_efficiency
        i_total = battery.current_for_power(p_motors + p.avionics_w)
        v_batt = battery.terminal_voltage(i_total)
        duty = v_m / v_batt if v_batt > 0 else 1.0
        saturated = duty > 1.0
        if saturated:
            duty = 1.0
        return PropulsionState(w, i_m, v_m, duty, i_total, v_batt, saturated)
