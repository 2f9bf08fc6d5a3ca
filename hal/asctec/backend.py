"""AscTec Pelican behind the HAL: the LL serial protocol or the ETH HL interface over a serial port.

SI units stop here: commands become stick counts (0.025 deg, 0.12 deg/s, the thrust curve's counts),
telemetry counts become ImuSample / AttitudeEstimate / volts (hal.asctec.scaling). The protocol's
host side is in hal.asctec.session, the link's lockstep and wall-clock plumbing in hal.linkbackend.

Two ways to run:

* ``port: emulator`` starts the device emulator (hal.asctec.emulator, imported only then) in-process
  on a pty and opens the pty's slave end with pyserial. The backend's clock is then the emulator's simulated clock,
  run in lockstep (`LockstepClock`): each step first lets the emulator read every byte the backend
  wrote, service it, integrate the physics and queue its replies, then lets the backend read every
  byte the emulator wrote, decode it and send what is due (polls, command keep-alive). The byte
  counts on both sides make the exchange deterministic although the kernel moves pty bytes
  asynchronously, so a seed gives the same flight as the sim backend, much faster than real time.
  The AscTec link carries no camera: in emulator mode frames, the camera calibration and the ground
  truth (evaluation channel) come from the emulated world through a side channel; on hardware a
  separate camera driver would provide frames and there is no ground truth.
* ``port: /dev/ttyUSB0`` (any device path) uses the wall clock and a background thread that polls
  and streams at the configured rates; no camera, no evaluation channel, no fault injection.
"""

from __future__ import annotations

import logging
import math
from typing import TYPE_CHECKING

from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.asctec import scaling
from hal.asctec.params import AscTecParams
from hal.asctec.session import AscTecLinkStats, HlSession, LlSession, Session
from hal.backend import HalError
from hal.linkbackend import LinkBackend
from hal.types import AttitudeCommand, AttitudeEstimate, BaroSample, CommandLimits, ImuSample
from hal.vehicle import VehicleParams
from hal.wire.transport import SerialTransport, Transport
from hal.world import World

if TYPE_CHECKING:
    from hal.asctec.emulator import Emulator

log = logging.getLogger("hal.asctec")


class AscTecBackend(LinkBackend):
    """AscTec Pelican over the LL serial protocol or the ETH HL interface (real port or emulator)."""

    description = "AscTec Pelican: LL serial protocol or ETH HL interface, on a serial port or the pty emulator"
    Params = AscTecParams
    display_name = "AscTec"
    real_link = "a real port"
    kill_fault = "emulator_kill"
    stale_stream_text = "stream stopped, the vehicle's fallback takes over"
    log = log

    def __init__(self, params: AscTecParams | None = None, vehicle: VehicleParams | None = None,
                 world: World | None = None, seed: int = 0) -> None:
        params = params or AscTecParams()
        self._init_link(params, vehicle, params.poll_rate_hz)
        self.stats = AscTecLinkStats()
        self.session: Session | None = None
        self._last_cmd_tx_s = -math.inf
        self._gesture = False
        self._last_gesture_tx_s = -math.inf
        self._open(params.port == "emulator", world, seed, "asctec-io")

    @property
    def emulator(self) -> Emulator | None:
        """The in-process emulator (None on a real port)."""
        return self._emulator

    # -- the link, for LinkBackend ----------------------------------------------------------------------
    @property
    def last_rx_s(self) -> float | None:
        return self.session.last_rx_s

    def _start_emulator(self, world: World | None, seed: int) -> Emulator:
        from hal.asctec.emulator import Emulator

        p = self.params
        return Emulator(p.transport, p.emulator, self.vehicle, world, seed, p.thrust_curve)

    def _emulator_transport(self, emulator: Emulator) -> Transport:
        return SerialTransport(emulator.port_path, self.params.baud)

    def _open_real_link(self) -> Transport:
        return SerialTransport(self.params.port, self.params.baud)

    def _start_protocol(self) -> None:
        session_cls = LlSession if self.params.transport == "ll" else HlSession
        self.session = session_cls(self.params, self.transport, self.stats)
        self.session.open()

    def _take_samples(self, t_s: float) -> tuple[tuple[ImuSample, ...], AttitudeEstimate | None]:
        s = self.session
        imu, s.imu = tuple(s.imu), []
        attitude, s.attitude = s.attitude, None
        return imu, attitude

    def _take_baro(self) -> tuple[BaroSample, ...]:
        s = self.session
        baro, s.baro = tuple(s.baro), []
        return baro

    def _battery_and_armed(self) -> tuple[float | None, bool]:
        return self.session.battery_v, bool(self.session.motors_on)

    def _on_bytes(self, data: bytes, t_s: float) -> None:
        self.session.on_bytes(data, t_s)

    def _send_due(self, t_s: float) -> None:
        self.session.periodic(t_s)
        if self._gesture:
            if t_s - self._last_gesture_tx_s >= self.params.gesture_repeat_s - 1e-9:
                self._send_gesture(t_s)
        elif t_s - self._last_cmd_tx_s >= 1.0 / self.params.command_rate_hz - 1e-9:
            self._keepalive(t_s)

    def _send_command(self, t_s: float) -> None:
        """The newest command as counts; not while the motor gesture holds the sticks."""
        if self._gesture:
            return
        self.session.send_counts(self._command)
        self._last_cmd_tx_s = t_s

    def _stream_watched(self) -> bool:
        return bool(self.session.motors_on)

    def _link_up_text(self) -> str:
        return f"AscTec {self.params.transport} link up on {self._link_name()}"

    def _link_lost_text(self, t_s: float) -> str:
        reason = self.transport.error or f"no valid frame for {t_s - (self.session.last_rx_s or 0.0):.2f} s"
        return f"AscTec {self.params.transport} link lost: {reason}"

    def _close_link(self) -> None:
        if self.transport is not None:
            if self.session is not None and self.transport.alive:
                self.session.send_release()
            self.transport.close()

    # -- HAL contract -----------------------------------------------------------------------------------
    def arm(self) -> None:
        with self._lock:
            self._check_open()
            if not self.link_health(self._clock.now()).connected:
                raise HalError("cannot arm: no link to the vehicle")
            if self.session.serial_switch_on is False:
                raise HalError("cannot arm: the serial-interface switch on the R/C transmitter is off")
            if self.session.motors_on:
                return
            self._check_signs_at_rest()
            self._command = AttitudeCommand.idle()
        if not self._switch_motors(True):
            raise HalError(f"motors did not start within {self.params.gesture_timeout_s:.1f} s")
        log.info("t=%.2f AscTec motors on", self._clock.now())

    def disarm(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._command = AttitudeCommand.idle()
            if self.session.motors_on is False:
                return
            if not self.link_health(self._clock.now()).connected:
                log.warning("t=%.2f AscTec disarm with the link down: stop gesture sent blind", self._clock.now())
                self._send_stop_blind()
                return
        if self._switch_motors(False):
            log.info("t=%.2f AscTec motors off", self._clock.now())
        else:
            log.error("t=%.2f AscTec motors still reported on %.1f s after the stop request",
                      self._clock.now(), self.params.gesture_timeout_s)

    def _emergency_cut(self) -> None:
        """LL: the emergency stop string (``>*>me``, CCNY's sendEstop) and then the stop gesture; HL: the
        HL firmware has no emergency packet, so the motor-stop request (the stick sequence on the LL)."""
        with self._lock:
            if isinstance(self.session, LlSession) and self.transport is not None and self.transport.alive:
                self.transport.write(ll.encode_estop())
        self.disarm()

    def _check_signs_at_rest(self) -> None:
        """Refuse to arm when the vehicle stands tilted and its roll sign disagrees with gravity: the
        telemetry would arrive mirrored (the wrong LL firmware generation, or an HL firmware that does
        not match the LL's). On level ground there is no verdict and the configured generation stands."""
        verdict, roll = self.session.rest.verdict()
        if verdict == "mirrored":
            if isinstance(self.session, LlSession):
                other = next(name for name in scaling.LL_FIRMWARES if name != self.params.ll_firmware)
                fix = f"the LL speaks the {other!r} generation: set ll_firmware: {other}"
            else:
                fix = "the HL firmware's LL conversion does not match the LL firmware (ETH commit 986cabe)"
            raise HalError(f"cannot arm: at rest the reported roll ({math.degrees(roll):.1f} deg) has the wrong sign "
                           f"for the accelerometer: {fix}")
        setting = f"ll_firmware {self.params.ll_firmware}" if isinstance(self.session, LlSession) else "HL firmware"
        log.info("t=%.2f AscTec telemetry signs at rest: %s (roll %.1f deg, %s)", self._clock.now(),
                 verdict or "no verdict, too level to tell", math.degrees(roll), setting)

    def limits(self) -> CommandLimits:
        v = self.vehicle
        return CommandLimits(
            max_tilt_rad=min(v.max_tilt_rad, scaling.stick_to_angle(scaling.STICK_MAX)),
            max_yaw_rate_rad_s=min(v.max_yaw_rate_rad_s, scaling.stick_to_yaw_rate(scaling.YAW_COMMAND_MAX)),
            max_thrust_n=min(v.max_thrust_n, self.params.thrust_curve.max_thrust_n))

    def _inject_own_fault(self, name: str, params: dict[str, float]) -> bool:
        """serial_switch (on=0/1): the R/C transmitter's serial-interface switch."""
        if name != "serial_switch":
            return False
        self._emulator.set_serial_switch(bool(params.get("on", 0.0)))
        return True

    # -- motors and the connection ----------------------------------------------------------------------
    def _send_gesture(self, t_s: float) -> None:
        self.session.send_gesture()
        self._last_gesture_tx_s = t_s

    def _send_stop_blind(self) -> None:
        if isinstance(self.session, LlSession):
            self.session.send_gesture()
        else:
            self.session.send(hl.HliMotors(0), self.session.next_flag())

    def _connect(self) -> None:
        """Prove the link before returning: an LL_STATUS answer (LL) or the HL handshake and first IMU."""
        s = self.session
        if isinstance(s, LlSession):
            with self._lock:
                s.poll(ll.REQ_LL_STATUS | ll.REQ_RC_DATA)
            if not self._wait_until(lambda: s.motors_on is not None, self.params.connect_timeout_s):
                raise HalError(f"no LL_STATUS from {self._link_name()} within {self.params.connect_timeout_s:.1f} s")
        else:
            for name, packet in (("BAUDRATE", hl.HliBaudrate(0, self.params.baud)), ("CONFIG", s.config()),
                                 ("SUBSCRIPTION", s.subscription())):
                if not self._request_with_ack(packet):
                    raise HalError(f"the HL processor on {self._link_name()} did not acknowledge {name}")
            if not self._wait_until(lambda: s.last_rx_s is not None and s.motors_on is not None,
                                    self.params.connect_timeout_s):
                raise HalError(f"no HL status from {self._link_name()} within {self.params.connect_timeout_s:.1f} s")

    def _request_with_ack(self, packet, tries: int = 5) -> bool:
        s = self.session
        for attempt in range(tries):
            with self._lock:
                flag = s.next_flag()
                s.send(packet, flag)
            if self._wait_until(lambda: flag in s.acks, self.params.ack_timeout_s):
                s.acks.discard(flag)
                return True
            self.stats.acks_missing += 1
        return False

    def _switch_motors(self, on: bool) -> bool:
        """Start or stop the motors through the stick gesture (LL) or HLI_MOTORS (HL); True once reported."""
        s = self.session
        timeout = self.params.gesture_timeout_s
        if isinstance(s, LlSession):
            with self._lock:
                self._gesture = True
                self._send_gesture(self._clock.now())
            try:
                return self._wait_until(lambda: s.motors_on == on, timeout)
            finally:
                with self._lock:
                    self._gesture = False
                    self._command = AttitudeCommand.idle()
                    self._last_write_s = self._clock.now()  # the idle command counts as renewed
                    if not self._closed:
                        self._send_command(self._clock.now())
        t0 = self._clock.now()
        if not self._request_with_ack(hl.HliMotors(1 if on else 0)):
            return False
        remaining = max(0.0, timeout - (self._clock.now() - t0))
        want = hl.MOTORS_ON if on else hl.MOTORS_OFF
        done = self._wait_until(lambda: s.motors_state == want, remaining)
        with self._lock:
            self._command = AttitudeCommand.idle()
            self._last_write_s = self._clock.now()
        return done
