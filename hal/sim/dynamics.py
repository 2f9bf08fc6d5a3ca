"""Vehicle dynamics: the paper's point-mass law, Eq. (1), behind the onboard attitude loop, Eq. (3).

State (inertial frame I, z down): position r_I, velocity v_I, roll and pitch with their rates
(second-order loops, w = 15.92 rad/s, d = 1.22), yaw (integrates the yaw-rate command,
Eq. 2). Thrust T = gain(V) * T*: the gain drifts with the battery voltage, which is what the
controller's integrator is for. Each fixed step integrates the linear attitude loop exactly
(zero-order-hold matrix exponential) and the translational states with classical RK4, whose
stages see the exact attitude at t, t + h/2 and t + h; scalar floats keep CPython fast.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from hal.sim.sensors import body_rates
from hal.simparams import PhysicsParams
from hal.vehicle import VehicleParams


def attitude_transition(omega: float, damping: float, h: float) -> tuple[float, ...]:
    """Exact step of x'' = w^2 (u - x) - 2 d w x' for constant u: (a00, a01, a10, a11, b0, b1)."""
    M = np.zeros((3, 3))
    M[0, 1] = 1.0
    M[1, 0] = -omega * omega
    M[1, 1] = -2.0 * damping * omega
    M[1, 2] = omega * omega
    E = expm(M * h)
    return (E[0, 0], E[0, 1], E[1, 0], E[1, 1], E[0, 2], E[1, 2])


class Battery:
    """LiPo pack: linear open-circuit voltage in state of charge, internal resistance sag."""

    def __init__(self, p: PhysicsParams) -> None:
        self.p = p
        self.soc = p.battery_soc_initial
        self.voltage_v = self.open_circuit_v()

    def open_circuit_v(self) -> float:
        return self.p.battery_cells * (3.5 + 0.7 * max(self.soc, 0.0))

    def step(self, thrust_n: float, dt_s: float) -> None:
        """Drain energy for the thrust produced over dt and update the loaded voltage."""
        power_w = self.p.power_per_thrust15_w * max(thrust_n, 0.0) ** 1.5
        ocv = self.open_circuit_v()
        current_a = power_w / ocv
        self.voltage_v = ocv - self.p.battery_internal_ohm * current_a
        self.soc -= power_w * dt_s / 3600.0 / self.p.battery_capacity_wh

    def thrust_gain(self) -> float:
        return (self.voltage_v / self.p.thrust_calibration_v) ** self.p.thrust_voltage_exponent


class PointMassVehicle:
    """Integrates Eqs. (1)-(3); contact and collisions are handled by the caller."""

    N = 11  # x y z vx vy vz roll roll_dot pitch pitch_dot yaw

    def __init__(self, vehicle: VehicleParams, physics: PhysicsParams, dt_s: float) -> None:
        self.vehicle = vehicle
        self.physics = physics
        self.dt_s = dt_s
        self.state = [0.0] * self.N
        self.state[2] = -physics.gear_height_m
        w, d = vehicle.attitude_omega_rad_s, vehicle.attitude_damping
        self._half = attitude_transition(w, d, 0.5 * dt_s)
        self._full = attitude_transition(w, d, dt_s)

    def derivative(self, s: list[float], roll_cmd: float, pitch_cmd: float, yaw_rate_cmd: float,
                   thrust_n: float, wind_x: float, wind_y: float, wind_z: float) -> list[float]:
        """ds/dt for constant commands (already including trim errors) and wind over the step."""
        v = self.vehicle
        w = v.attitude_omega_rad_s
        two_dw = 2.0 * v.attitude_damping * w
        w2 = w * w
        roll, pitch, yaw = s[6], s[8], s[10]
        cr, sr = math.cos(roll), math.sin(roll)
        cp, sp = math.cos(pitch), math.sin(pitch)
        cy, sy = math.cos(yaw), math.sin(yaw)
        t_over_m = thrust_n / v.mass_kg
        c_over_m = self.physics.drag_n_s_m / v.mass_kg
        ax = -t_over_m * (cy * sp * cr + sy * sr) - c_over_m * (s[3] - wind_x)
        ay = -t_over_m * (sy * sp * cr - cy * sr) - c_over_m * (s[4] - wind_y)
        az = -t_over_m * (cp * cr) + v.g_m_s2 - c_over_m * (s[5] - wind_z)
        return [s[3], s[4], s[5], ax, ay, az,
                s[7], w2 * (roll_cmd - roll) - two_dw * s[7],
                s[9], w2 * (pitch_cmd - pitch) - two_dw * s[9],
                yaw_rate_cmd]

    def motion(self, cmd, trim_rad, thrust_n: float, wind: tuple[float, float, float]
               ) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
        """(a_I, body rates) in flight under an attitude command (its trim error added): what an IMU feels."""
        s = self.state
        ds = self.derivative(s, cmd.roll_rad + trim_rad[0], cmd.pitch_rad + trim_rad[1], cmd.yaw_rate_rad_s,
                             thrust_n, *wind)
        return (ds[3], ds[4], ds[5]), body_rates(s[6], s[8], s[7], s[9], ds[10])

    def step(self, roll_cmd: float, pitch_cmd: float, yaw_rate_cmd: float, thrust_n: float,
             wind: tuple[float, float, float]) -> None:
        """Advance one fixed step dt with constant commands (trim included) and wind."""
        s, h = self.state, self.dt_s
        v = self.vehicle
        r0, rd0, p0, pd0, y0 = s[6], s[7], s[8], s[9], s[10]
        a00, a01, a10, a11, b0, b1 = self._half
        r_h, p_h = a00 * r0 + a01 * rd0 + b0 * roll_cmd, a00 * p0 + a01 * pd0 + b0 * pitch_cmd
        a00, a01, a10, a11, b0, b1 = self._full
        r_1, rd_1 = a00 * r0 + a01 * rd0 + b0 * roll_cmd, a10 * r0 + a11 * rd0 + b1 * roll_cmd
        p_1, pd_1 = a00 * p0 + a01 * pd0 + b0 * pitch_cmd, a10 * p0 + a11 * pd0 + b1 * pitch_cmd
        y_h, y_1 = y0 + 0.5 * h * yaw_rate_cmd, y0 + h * yaw_rate_cmd
        t_over_m, g = thrust_n / v.mass_kg, v.g_m_s2
        acc0 = _thrust_gravity(r0, p0, y0, t_over_m, g)
        acc_h = _thrust_gravity(r_h, p_h, y_h, t_over_m, g)
        acc1 = _thrust_gravity(r_1, p_1, y_1, t_over_m, g)
        k = self.physics.drag_n_s_m / v.mass_kg
        h2, h6 = 0.5 * h, h / 6.0
        for i in range(3):
            vel, wi = s[3 + i], wind[i]
            k1 = acc0[i] - k * (vel - wi)
            v2 = vel + h2 * k1
            k2 = acc_h[i] - k * (v2 - wi)
            v3 = vel + h2 * k2
            k3 = acc_h[i] - k * (v3 - wi)
            v4 = vel + h * k3
            k4 = acc1[i] - k * (v4 - wi)
            s[i] += h6 * (vel + 2.0 * (v2 + v3) + v4)
            s[3 + i] = vel + h6 * (k1 + 2.0 * (k2 + k3) + k4)
        s[6], s[7], s[8], s[9], s[10] = r_1, rd_1, p_1, pd_1, y_1

    def wreck(self, floor_m: float = 0.0) -> None:
        """A crash stops the vehicle where it is (attitude kept); it does not sink into the floor."""
        s = self.state
        for i in (3, 4, 5, 7, 9):
            s[i] = 0.0
        s[2] = max(s[2], -floor_m - self.physics.gear_height_m)

    def rest_on_ground(self, floor_m: float = 0.0) -> None:
        """Sitting on the gear on a floor floor_m up (the ground, or a box's top): level, at rest (yaw kept)."""
        s = self.state
        s[2] = -floor_m - self.physics.gear_height_m
        for i in (3, 4, 5, 6, 7, 8, 9):
            s[i] = 0.0


def ground_impact(state, phys: PhysicsParams) -> str | None:
    """Why meeting the ground in this state is a crash (too fast down, too fast overall, too tilted), or None."""
    tilt = math.acos(max(-1.0, min(1.0, math.cos(state[6]) * math.cos(state[8]))))
    speed = math.sqrt(state[3] ** 2 + state[4] ** 2 + state[5] ** 2)
    if state[5] > phys.crash_speed_m_s or speed > 1.5 * phys.crash_speed_m_s or tilt > phys.crash_tilt_rad:
        return f"crash: ground impact at {state[5]:.2f} m/s down, tilt {math.degrees(tilt):.0f} deg"
    return None


def _thrust_gravity(roll: float, pitch: float, yaw: float, t_over_m: float, g: float) -> tuple[float, float, float]:
    """Acceleration from thrust along -z_H plus gravity along +z_I, Eq. (1)."""
    cr, sr = math.cos(roll), math.sin(roll)
    cp, sp = math.cos(pitch), math.sin(pitch)
    cy, sy = math.cos(yaw), math.sin(yaw)
    return (-t_over_m * (cy * sp * cr + sy * sr), -t_over_m * (sy * sp * cr - cy * sr), g - t_over_m * cp * cr)
