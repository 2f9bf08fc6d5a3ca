"""A PX4 or ArduPilot autopilot behind the HAL: offboard attitude control over MAVLink 2 (pymavlink codecs).

SI units stop here: an AttitudeCommand becomes SET_ATTITUDE_TARGET (quaternion from roll*, pitch*
and the integrated yaw, yaw rate as a feed-forward where the autopilot allows it, thrust normalised
0..1 through the hover thrust, without our tilt compensation towards an ArduPilot whose
ATC_ANGLE_BOOST does it again); ATTITUDE, HIGHRES_IMU / SCALED_IMU, HIGHRES_IMU.pressure_alt /
SCALED_PRESSURE, SYS_STATUS / BATTERY_STATUS and HEARTBEAT become AttitudeEstimate, ImuSample,
BaroSample, volts and the armed flag. The per-autopilot rules (modes, masks, arming order, the
sources of each) are in hal.mavlink.autopilot; frames in hal.mavlink.convert; decoding in
hal.mavlink.telemetry; the command and parameter exchanges in hal.mavlink.commands; the hover thrust
(the vehicle's MPC_THR_HOVER / MOT_THST_HOVER, corrected online within a bound) in hal.mavlink.hover;
the link's lockstep and wall-clock plumbing in hal.linkbackend.

Disarm: `disarm()` goes through the autopilot's landed check (param2 0, retried while the land
detector lags); only `emergency_disarm()`, the emergency path, forces it (21196), logged as such.

Two ways to run:

* ``url: sim`` starts the emulated vehicle (hal.mavlink.vehicle_sim, imported only then) in-process
  on UDP 127.0.0.1 and runs it in lockstep (`LockstepClock`): each step the vehicle first reads every byte the backend
  has sent, handles it, integrates the physics and sends its telemetry, then the backend reads
  every byte the vehicle sent, decodes it and sends what is due (heartbeat, setpoint keep-alive).
  The byte counters make this deterministic, so a seed repeats a flight, faster than real time.
  MAVLink carries no camera: frames, calibration and ground truth come from the emulated world
  through a side channel, as for the AscTec emulator.
* any other URL (``udpin:127.0.0.1:14540``, ``udpout:HOST:PORT``, ``tcp:HOST:PORT``, ``/dev/ttyACM0,921600``)
  uses the wall clock and a background thread that receives and streams at the configured rates;
  no camera, no ground truth, no fault injection.

Link: connected while a valid message from the autopilot arrived within `link_timeout_s` and a
HEARTBEAT within `heartbeat_timeout_s`; corrupted frames and unknown message ids count in
LinkHealth.rx_errors; read() never raises for link trouble. Commands (COMMAND_LONG) wait
`ack_timeout_s` for their COMMAND_ACK and are resent up to `command_retries` times with the
confirmation field counting up.
"""
from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

import numpy as np
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from hal.backend import HalError
from hal.frames import wrap_angle
from hal.linkbackend import LinkBackend
from hal.mavlink import autopilot as ap
from hal.mavlink.autopilot import AutopilotRules, rules_for
from hal.mavlink.commands import RESULT_NAMES, AutopilotCommands, AutopilotParameters
from hal.frames import euler_from_matrix
from hal.mavlink.convert import thrust_to_normalised
from hal.mavlink.hover import HoverThrustEstimate
from hal.mavlink.params import MavlinkParams
from hal.mavlink.telemetry import MavlinkLinkStats, Telemetry
from hal.types import AttitudeCommand, AttitudeEstimate, BaroSample, CommandLimits, ImuSample
from hal.vehicle import VehicleParams
from hal.wire.mavlink_reader import MavlinkReader
from hal.wire.mavlink_transport import LOOPBACK, UdpTransport, open_transport
from hal.wire.transport import Transport
from hal.world import World

if TYPE_CHECKING:
    from hal.mavlink.vehicle_sim import VehiclePeer

log = logging.getLogger("hal.mavlink")

MAV_TYPE_ONBOARD_CONTROLLER = 18
MAV_AUTOPILOT_INVALID = 8
MAV_STATE_ACTIVE = 4


class _Writer:
    """The file object pymavlink writes packed frames to."""

    def __init__(self, transport: Transport) -> None:
        self._transport = transport

    def write(self, frame: bytes) -> None:
        self._transport.write(frame)


class MavlinkBackend(AutopilotParameters, AutopilotCommands, LinkBackend):
    """PX4 (OFFBOARD) or ArduPilot (GUIDED_NOGPS) attitude control over MAVLink 2, real link or emulator."""

    description = "PX4 / ArduPilot over MAVLink 2: SET_ATTITUDE_TARGET offboard control (real link or emulator)"
    Params = MavlinkParams
    display_name = "MAVLink"
    real_link = "a real link"
    kill_fault = "peer_kill"
    stale_stream_text = "setpoint stream stopped, the autopilot's failsafe takes over"
    log = log

    def __init__(self, params: MavlinkParams | None = None, vehicle: VehicleParams | None = None,
                 world: World | None = None, seed: int = 0) -> None:
        params = params or MavlinkParams()
        self._init_link(params, vehicle, params.service_rate_hz)
        vehicle = self.vehicle
        self.rules: AutopilotRules = rules_for(params.autopilot)
        self.hover = self._hover_estimate(params.hover_thrust_ratio or vehicle.hover_thrust_n / vehicle.max_thrust_n)
        self.autopilot_boosts: bool | None = None  # ATC_ANGLE_BOOST as read before arming (PX4: False)
        self.stats = MavlinkLinkStats()
        self.telemetry = Telemetry(params, self.rules, self.stats)  # what the autopilot told us
        self.telemetry.on_imu = self._update_hover
        self._yaw_sp: float | None = None
        self._last_setpoint_tx_s = -math.inf
        self._next_heartbeat_s = -math.inf
        self._sequencing = False  # arming or mode change in progress: stream regardless of command_hold_s
        self._vision_resets = 0
        self._open(params.url == "sim", world, seed, "mavlink-io")

    @property
    def peer(self) -> VehiclePeer | None:
        """The in-process emulated vehicle (None on a real link)."""
        return self._emulator

    @property
    def custom_mode(self) -> int | None:
        """The autopilot's mode as its newest HEARTBEAT reports it."""
        return self.telemetry.custom_mode

    @property
    def hover_ratio(self) -> float:
        """The normalised thrust at hover that newtons are mapped through now."""
        return self.hover.ratio

    # -- the link, for LinkBackend ------------------------------------------------------------------------
    @property
    def last_rx_s(self) -> float | None:
        return self.telemetry.last_rx_s

    def _start_emulator(self, world: World | None, seed: int) -> VehiclePeer:
        from hal.mavlink.vehicle_sim import VehiclePeer

        return VehiclePeer(self.params.autopilot, self.params.emulator, self.vehicle, world, seed)

    def _emulator_transport(self, peer: VehiclePeer) -> Transport:
        return UdpTransport(f"udpout:{LOOPBACK}:{peer.port}", LOOPBACK, peer.port, listen=False)

    def _open_real_link(self) -> Transport:
        return open_transport(self.params.url)

    def _start_protocol(self) -> None:
        self.mav = mavlink.MAVLink(_Writer(self.transport), self.params.system_id, self.params.component_id)
        self.reader = MavlinkReader(self.transport.datagrams)  # a UDP datagram is parsed on its own

    def _take_samples(self, t_s: float) -> tuple[tuple[ImuSample, ...], AttitudeEstimate | None]:
        return self.telemetry.take(t_s)

    def _take_baro(self) -> tuple[BaroSample, ...]:
        return self.telemetry.take_baro()

    def _battery_and_armed(self) -> tuple[float | None, bool]:
        return self.telemetry.battery_v, bool(self.telemetry.armed)

    def _on_bytes(self, data: bytes, t_s: float) -> None:
        for msg in self.reader.messages(data):
            self.telemetry.handle(msg, t_s)

    def _send_due(self, t_s: float) -> None:
        if t_s >= self._next_heartbeat_s - 1e-9:
            self._next_heartbeat_s = t_s + 1.0 / self.params.heartbeat_rate_hz
            self.mav.heartbeat_send(MAV_TYPE_ONBOARD_CONTROLLER, MAV_AUTOPILOT_INVALID, 0, 0, MAV_STATE_ACTIVE)
        if t_s - self._last_setpoint_tx_s >= 1.0 / self.params.setpoint_rate_hz - 1e-9:
            self._keepalive(t_s)

    def _accept_command(self, cmd: AttitudeCommand, t_s: float) -> None:
        dt = min(max(0.0, t_s - self._last_write_s), 1.0 / self.params.setpoint_rate_hz * 4.0)
        self._integrate_yaw(cmd.yaw_rate_rad_s, dt)

    def _send_command(self, t_s: float) -> None:
        """SET_ATTITUDE_TARGET of the newest command (quaternion with the integrated yaw)."""
        if self._yaw_sp is None:
            self._integrate_yaw(0.0, 0.0)
        c = self._command
        sp = self.rules.setpoint(c.roll_rad, c.pitch_rad, self._yaw_sp, c.yaw_rate_rad_s, c.thrust_n,
                                 self.vehicle.hover_thrust_n, self.hover_ratio, bool(self.autopilot_boosts))
        self.mav.set_attitude_target_send(int(t_s * 1000.0) & 0xFFFFFFFF, self.params.target_system,
                                          self.params.target_component, sp.type_mask, sp.q, 0.0, 0.0,
                                          sp.body_yaw_rate, sp.thrust)
        self.stats.setpoints_sent += 1
        self._last_setpoint_tx_s = t_s

    def _stream_watched(self) -> bool:
        return bool(self.telemetry.armed) and not self._sequencing

    def _heard_from(self, t_s: float) -> bool:
        heartbeat = self.telemetry.last_heartbeat_s
        return heartbeat is not None and t_s - heartbeat <= self.params.heartbeat_timeout_s + 1e-9

    def _link_up_text(self) -> str:
        return f"MAVLink link up on {self._link_name()} ({self.rules.name})"

    def _link_lost_text(self, t_s: float) -> str:
        return f"MAVLink link lost on {self._link_name()}: {self._loss_reason(t_s)}"

    def _loss_reason(self, t_s: float) -> str:
        last_rx = self.telemetry.last_rx_s
        if self.transport.error:
            return self.transport.error
        if last_rx is None:
            return "nothing received yet"
        if t_s - last_rx > self.params.link_timeout_s:
            return f"no message for {t_s - last_rx:.2f} s"
        return f"no heartbeat for {t_s - (self.telemetry.last_heartbeat_s or 0.0):.2f} s"

    # -- HAL contract -------------------------------------------------------------------------------------
    def arm(self) -> None:
        tm = self.telemetry
        with self._lock:
            self._check_open()
            if not self.link_health(self._clock.now()).connected:
                raise HalError("cannot arm: no link to the autopilot")
            if tm.armed and self.rules.in_control(tm.custom_mode):
                return
            self._begin_sequence()
        try:
            if self.rules.thrust_option is not None:
                self._ensure_thrust_option()
            self._ensure_angle_boost()
            if self.rules.stream_before_mode and not self.rules.in_control(tm.custom_mode):
                self._wait_until(lambda: False, self.params.offboard_warmup_s)  # the stream runs meanwhile
            if not self.rules.in_control(tm.custom_mode):
                self._change(ap.MAV_CMD_DO_SET_MODE, self.rules.mode_command(),
                             lambda: self.rules.in_control(tm.custom_mode),
                             f"switch to {self.rules.mode_name(self.rules.control_mode)}")
            if not tm.armed:
                self._change(ap.MAV_CMD_COMPONENT_ARM_DISARM, (1.0, 0.0, 0.0), lambda: bool(tm.armed), "arm")
        finally:
            with self._lock:
                self._end_sequence()
        self.hover.reset_flight()
        log.info("t=%.2f MAVLink %s armed in %s", self._clock.now(), self.rules.name,
                 self.rules.mode_name(tm.custom_mode))

    def limits(self) -> CommandLimits:
        v = self.vehicle
        return CommandLimits(max_tilt_rad=v.max_tilt_rad, max_yaw_rate_rad_s=v.max_yaw_rate_rad_s,
                             max_thrust_n=min(v.max_thrust_n, v.hover_thrust_n / self.hover_ratio))

    def _inject_own_fault(self, name: str, params: dict[str, float]) -> bool:
        """unknown_messages (count): well-formed frames of message ids the dialect does not define."""
        if name != "unknown_messages":
            return False
        self._emulator.unknown_next(int(params.get("count", 1)))
        return True

    def send_vision_pose(self, t_capture_s: float, r_I: np.ndarray, R_IH: np.ndarray, reset: bool) -> bool:
        """VISION_POSITION_ESTIMATE of a pose in I (z down: MAVLink's local NED frame, no conversion), when
        the `send_vision_pose` parameter is on; `reset` counts up its reset counter. True when sent."""
        with self._lock:
            if self._closed or not self.params.send_vision_pose or not self.transport.alive:
                return False
            if reset:
                self._vision_resets = (self._vision_resets + 1) % 256
            roll, pitch, yaw = euler_from_matrix(R_IH)
            covariance = [math.nan] + [0.0] * 20  # "If unknown, assign NaN value to first element"
            self.mav.vision_position_estimate_send(int(round(t_capture_s * 1e6)), float(r_I[0]), float(r_I[1]),
                                                   float(r_I[2]), roll, pitch, yaw, covariance, self._vision_resets)
            return True

    # -- the hover thrust, the setpoint stream and the connection ---------------------------------------------
    def _hover_estimate(self, prior: float) -> HoverThrustEstimate:
        p, v = self.params, self.vehicle
        return HoverThrustEstimate(prior, p.hover_estimate_bound, p.hover_estimate_tau_s, v.mass_kg, v.g_m_s2)

    def _update_hover(self, sample: ImuSample) -> None:
        """Each IMU sample while the executive flies the vehicle refines the hover thrust (hal.mavlink.hover)."""
        if not self.telemetry.armed or self._sequencing or not self.rules.in_control(self.telemetry.custom_mode):
            return
        thrust = self._command.thrust_n
        normalised = thrust_to_normalised(thrust, self.vehicle.hover_thrust_n, self.hover.ratio)
        self.hover.update(sample.t_s, thrust, normalised, sample.accel_H[2])

    def _integrate_yaw(self, yaw_rate_rad_s: float, dt_s: float) -> None:
        """yaw* = the autopilot's yaw + the integrated yaw-rate command, kept within max_yaw_lead_rad of it."""
        reported = self.telemetry.yaw_reported
        if self._yaw_sp is None or not self.telemetry.armed:
            self._yaw_sp = reported if reported is not None else 0.0
        sp = wrap_angle(self._yaw_sp + yaw_rate_rad_s * dt_s)
        if reported is not None:
            lead = wrap_angle(sp - reported)
            lead = min(self.params.max_yaw_lead_rad, max(-self.params.max_yaw_lead_rad, lead))
            sp = wrap_angle(reported + lead)
        self._yaw_sp = sp

    def _begin_sequence(self) -> None:
        """Arming or disarming: stream the idle command, yaw at the reported yaw."""
        self._sequencing = True
        self._command = AttitudeCommand.idle()
        self._yaw_sp = None
        self._last_write_s = self._clock.now()

    def _end_sequence(self) -> None:
        self._sequencing = False
        self._command = AttitudeCommand.idle()
        self._last_write_s = self._clock.now()  # the idle command counts as renewed

    def _connect(self) -> None:
        """Prove the link: a HEARTBEAT from the autopilot, then ask for the streams we read."""
        with self._lock:
            self._send_due(self._clock.now())
        if not self._wait_until(lambda: self.telemetry.last_heartbeat_s is not None, self.params.connect_timeout_s):
            raise HalError(f"no HEARTBEAT from autopilot {self.params.target_system}:{self.params.target_component} "
                           f"on {self._link_name()} within {self.params.connect_timeout_s:.1f} s")
        streams = {ap.MSG_ATTITUDE: self.params.attitude_rate_hz, self.rules.imu_message: self.params.imu_rate_hz,
                   ap.MSG_SYS_STATUS: self.params.status_rate_hz}
        streams.setdefault(self.rules.baro_message, self.params.baro_rate_hz)
        for msg_id, rate in streams.items():
            result = self.command(ap.MAV_CMD_SET_MESSAGE_INTERVAL, (float(msg_id), 1e6 / rate))
            if result != mavlink.MAV_RESULT_ACCEPTED:
                log.warning("MAVLink SET_MESSAGE_INTERVAL(%d, %.0f Hz): %s", msg_id, rate,
                            "no answer" if result is None else RESULT_NAMES.get(result, result))
        prior, source = self._hover_prior()
        self.hover = self._hover_estimate(prior)
        log.info("MAVLink %s hover thrust %.3f from %s (online estimate within +-%.0f %%)", self.rules.name, prior,
                 source, 100.0 * self.params.hover_estimate_bound)
        self._wait_until(lambda: self.telemetry.attitude is not None, 4.0 / self.params.attitude_rate_hz)
