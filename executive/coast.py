"""Short-term inertial coasting after a pose loss: brake the velocity known at the loss, then hold the trim.

Level attitude blind drifts off at the onboard trim error (paper Eq. 7 keeps only the thrust). At the loss
the velocity is known from the last poses; the brake commands the deceleration that takes it to zero with
a time constant, propagating the velocity on the commanded accelerations (a model, not an integral of the
accelerometer), over the attitude that held the last hover (trim and wind). Poses that still arrive but
too late for the controller (a delay spike) hold the place of the loss with a PD loop instead, on the late
pose carried forward to now by the accelerations commanded since its capture (a Smith predictor: the
delay leaves the loop, only the model's error stays in it), at the nearest place clear of the walls (a hold in
a window's frame drifted into its rim).
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable

import numpy as np

from executive.input_transform import forces_to_attitude
from executive.ins import HorizontalIns
from hal.types import AttitudeCommand
from hal.vehicle import VehicleParams


BLIND_MARGIN_M = 0.3  # more room to the walls for a hold on dead reckoning: its drift is 0.1-0.2 m in 5 s (case 1012)


class InertialCoast:
    """Brake a horizontal velocity v_I (m/s) over the hover trim (roll, pitch), at the yaw of the last pose."""

    def __init__(self, v_I: np.ndarray, trim_rad: tuple[float, float], yaw_rad: float, vehicle: VehicleParams,
                 time_constant_s: float, max_tilt_rad: float,
                 safe_place_xy: Callable[..., tuple[float, float]] | None = None,
                 ins: HorizontalIns | None = None) -> None:
        self.ins = ins  # dead reckoning on the accelerometer, when it has learnt enough while tracked
        self.v_xy = np.array([float(v_I[0]), float(v_I[1])])
        self.trim_rad = trim_rad
        self.yaw_rad = yaw_rad
        self.vehicle = vehicle
        self.time_constant_s = time_constant_s
        self.max_accel_m_s2 = vehicle.g_m_s2 * math.tan(max_tilt_rad)
        self._last_t: float | None = None
        self.hold_r_I: np.ndarray | None = None  # where the late poses are held to (the first one's place)
        self.safe_place_xy = safe_place_xy  # (x, y) -> the nearest place inside the fence and clear of the walls
        self._commanded: deque[tuple[float, np.ndarray]] = deque(maxlen=64)  # (t, horizontal accel) sent

    HOLD_KP_PER_S2 = 1.0  # the hold on late poses: natural frequency 1 rad/s...
    HOLD_KV_PER_S = 2.0  # ...damping 1

    @property
    def braking(self) -> bool:
        return float(np.linalg.norm(self.v_xy)) > 0.02

    def command(self, now_s: float, thrust_n: float,
                late_pose: tuple[np.ndarray, np.ndarray, float] | None = None) -> AttitudeCommand:
        """The attitude command for a vertical thrust `thrust_n` (the tilt is compensated); `late_pose`, the
        (position, velocity, capture time) of poses too late for the controller, holds the vehicle to where
        they began."""
        dt = 0.0 if self._last_t is None else max(0.0, now_s - self._last_t)
        self._last_t = now_s
        accel = np.zeros(2)
        if late_pose is not None:
            r_xy, v_xy = self._carried_forward(late_pose, now_s)
            if self.hold_r_I is None:
                x, y = float(late_pose[0][0]), float(late_pose[0][1])
                self.hold_r_I = np.array(self.safe_place_xy(x, y) if self.safe_place_xy else (x, y))
            accel = -self.HOLD_KP_PER_S2 * (r_xy - self.hold_r_I) - self.HOLD_KV_PER_S * v_xy
            self.v_xy = v_xy  # the poses know the speed better than the model
            norm = float(np.linalg.norm(accel))
            if norm > self.max_accel_m_s2:
                accel *= self.max_accel_m_s2 / norm
        elif self.ins is not None and self.ins.dead_reckoning:
            accel = self._hold_on_ins()
        elif self.braking:
            accel = -self.v_xy / self.time_constant_s
            norm = float(np.linalg.norm(accel))
            if norm > self.max_accel_m_s2:
                accel *= self.max_accel_m_s2 / norm
            self.v_xy = self.v_xy + accel * dt
        self._commanded.append((now_s, accel.copy()))
        m, g = self.vehicle.mass_kg, self.vehicle.g_m_s2
        force = np.array([m * accel[0], m * accel[1], m * g - thrust_n])
        roll, pitch, thrust = forces_to_attitude(force, self.yaw_rad, self.vehicle, limit=False)
        trim = self.trim_rad
        if late_pose is None and self.ins is not None and self.ins.dead_reckoning:
            # Level in truth is known here (the onboard attitude's offset); the wind is what the loop holds against.
            trim = (-float(self.ins.offset_rad[0]), -float(self.ins.offset_rad[1]))
        return AttitudeCommand(trim[0] + roll, trim[1] + pitch, 0.0, thrust)

    def _hold_on_ins(self) -> np.ndarray:
        """Brake and hold on the dead-reckoned state, with the late-pose hold's loop, at the place of the loss
        moved clear of the walls by `BLIND_MARGIN_M` more (campaign case 1126: braked 1 cm short of the window's
        wall and held there softly, the blind landing then came down beside the wall below the window). How far
        the dead reckoning is off does not depend on the stiffness: the drift is its error, held or not. The
        trim is level in truth (the onboard attitude's learnt offset); the wind is what the loop holds against."""
        r_xy, v_xy = self.ins.r_xy, self.ins.v_xy
        if self.hold_r_I is None:
            x, y = float(r_xy[0]), float(r_xy[1])
            self.hold_r_I = np.array(self.safe_place_xy(x, y, BLIND_MARGIN_M) if self.safe_place_xy else (x, y))
        accel = -self.HOLD_KP_PER_S2 * (r_xy - self.hold_r_I) - self.HOLD_KV_PER_S * v_xy
        self.v_xy = v_xy.copy()
        norm = float(np.linalg.norm(accel))
        if norm > self.max_accel_m_s2:
            accel *= self.max_accel_m_s2 / norm
        return accel

    def _carried_forward(self, late_pose: tuple[np.ndarray, np.ndarray, float], now_s: float
                         ) -> tuple[np.ndarray, np.ndarray]:
        """Horizontal (position, velocity) of a late pose, integrated from its capture to now over the
        accelerations commanded since (each held until the next)."""
        r_I, v_I, t_capture = late_pose
        r, v = np.array(r_I[:2], float), np.array(v_I[:2], float)
        t, a = t_capture, np.zeros(2)
        for t_sent, accel in self._commanded:
            if t_sent > t:
                step = t_sent - t
                r, v, t = r + v * step + 0.5 * a * step * step, v + a * step, t_sent
            if t_sent >= t_capture:
                a = accel
        step = max(0.0, now_s - t)
        return r + v * step + 0.5 * a * step * step, v + a * step
