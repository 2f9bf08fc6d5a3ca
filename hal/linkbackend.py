"""What the protocol backends (AscTec, MAVLink) share: a link to the real vehicle or to an in-process
emulator of it driven by the simulator, and the side channels only an emulator has.

A protocol backend says how to start its emulator, open a real link, speak its protocol and prove
the link; this base runs the rest: the lockstep or wall-clock I/O, read(), the command stream and
its keep-alive, waiting on the link, link health and its log lines, faults and close. The emulator
(the AscTec pty device, the MAVLink vehicle peer) is imported only when one is asked for, so the
real-hardware path never loads the simulator; it offers `sim` (its SimBackend), `tx_bytes`,
`camera_frames`, `step_to`, `close()`, `kill()` and the fault calls of `hal.emulated.EmulatedDevice`.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from abc import abstractmethod
from dataclasses import dataclass, replace
from typing import Any, Callable, ClassVar

from hal.backend import Clock, HalError, NotSupported, VehicleBackend, WallClock
from hal.lockstep import LockstepClock
from hal.simparams import TIMED_KINDS, SimParams
from hal.types import (AttitudeCommand, AttitudeEstimate, BaroSample, CameraCalibration, ImuSample, LinkHealth,
                       SensorBatch)
from hal.vehicle import VehicleParams
from hal.wire.transport import Transport
from hal.world import World


@dataclass
class LinkStats:
    """Counters of a link since it was opened; each protocol adds its own."""

    crc_errors: int = 0
    framing_errors: int = 0  # bytes that are not part of a frame, bad start/stop/length
    malformed: int = 0  # a frame that does not decode (CRC correct, but length, flags or payload wrong)
    acks: int = 0

    @property
    def rx_errors(self) -> int:
        return self.crc_errors + self.framing_errors + self.malformed


class EmulatorChannels:
    """Mixin of LinkBackend: the side channels only an emulator has (its world's camera, ground truth and
    faults), and a mission written for the sim adopted on the emulator. The host class provides
    `emulated`, `Params`, `display_name`, `real_link` and `kill_fault`."""

    @classmethod
    def adopt_params(cls, other: Any) -> Any | None:
        """A mission written for the sim flies on the emulator with the same world, wind and faults."""
        if isinstance(other, SimParams) and cls.Params is not None:
            defaults = cls.Params()  # the lockstep is paced by the backend, not by the emulated sim
            return replace(defaults, realtime=other.realtime, emulator=replace(defaults.emulator, sim=other))
        return None

    def camera_calibration(self) -> CameraCalibration | None:
        """The emulated camera's calibration (side channel); None on a real link (no camera on it)."""
        return self.emulated.sim.camera_calibration() if self.emulated is not None else None

    def evaluation_channel(self) -> Any:
        """The emulated world's ground truth; NotSupported on a real vehicle."""
        if self.emulated is None:
            raise NotSupported(f"{type(self).__name__} on {self.real_link} has no evaluation channel (ground truth)")
        return self.emulated.sim.truth

    def supports_faults(self) -> bool:
        return self.emulated is not None

    def inject_fault(self, name: str, **params: float) -> None:
        """Emulator faults now: link_drop (duration_s), the kill fault, corrupt_replies, drop_replies,
        corrupt_commands (count), the backend's own (`_inject_own_fault`); the simulator's timed faults
        pass through to the emulated world."""
        emu = self.emulated
        if emu is None:
            raise NotSupported(f"{type(self).__name__} on {self.real_link} cannot inject faults")
        count = int(params.get("count", 1))
        if name == "link_drop":
            emu.dead_link(params.get("duration_s", math.inf))
        elif name == self.kill_fault:
            emu.kill()
        elif name == "corrupt_replies":
            emu.corrupt_next(count)
        elif name == "drop_replies":
            emu.drop_next(count)
        elif name == "corrupt_commands":
            emu.corrupt_uplink(count)
        elif name in TIMED_KINDS:
            emu.sim.inject_fault(name, **params)
        elif not self._inject_own_fault(name, params):
            raise ValueError(f"unknown fault {name!r} for the {self.display_name} emulator")

    def _inject_own_fault(self, name: str, params: dict[str, float]) -> bool:
        """A fault only this backend's emulator has; False when `name` is not one."""
        return False

    def _camera_frames(self) -> tuple:
        """The emulated camera's frames since the last call (none on a real link)."""
        emu = self.emulated
        if emu is None:
            return ()
        frames, emu.camera_frames = tuple(emu.camera_frames), []
        return frames


class ProtocolHooks:
    """Mixin of LinkBackend: what a protocol may add, each with its default, and `emergency_disarm` (the
    emergency path only, logged as such) built on `_emergency_cut`. The host class provides `_lock`,
    `_closed`, `_clock`, `log`, `display_name` and `disarm`."""

    def _accept_command(self, cmd: AttitudeCommand, t_s: float) -> None:
        """A new (clamped) command arrived at t, before it becomes `_command`. Default: nothing."""

    def _take_baro(self) -> tuple[BaroSample, ...]:
        """The pressure altitudes since the previous read. Default: none (a protocol without a barometer)."""
        return ()

    def _heard_from(self, t_s: float) -> bool:
        """A protocol's own liveness condition besides fresh frames (a heartbeat). Default: True."""
        return True

    def emergency_disarm(self) -> None:
        """The emergency motor cut: past any landed check, in flight too."""
        with self._lock:
            if self._closed:
                return
            self.log.error("t=%.2f %s EMERGENCY motor cut requested (forced, no landed check)", self._clock.now(),
                           self.display_name)
        self._emergency_cut()

    def _emergency_cut(self) -> None:
        """Cut the motors past any landed check. Default: `disarm()`."""
        self.disarm()


class LinkBackend(ProtocolHooks, EmulatorChannels, VehicleBackend):
    """Base of backends that speak a protocol over a link: to hardware (wall clock, an I/O thread) or to
    an emulator (lockstep with its simulator, which also provides a camera, ground truth and faults)."""

    display_name: ClassVar[str] = "link"  # in log lines and errors: "the <name> backend is closed"
    real_link: ClassVar[str] = "a real link"  # what the backend is on when there is no emulator
    kill_fault: ClassVar[str] = "emulator_kill"  # the fault name that kills the emulated device
    stale_stream_text: ClassVar[str] = "stream stopped"  # what happens when the executive stops renewing
    log: ClassVar[logging.Logger] = logging.getLogger("hal")
    stats: LinkStats
    transport: Transport | None

    def _init_link(self, params: Any, vehicle: VehicleParams | None, service_rate_hz: float) -> None:
        """Check the parameters and the vehicle; the state every link backend has before it connects.
        The service rate is the I/O rate: the lockstep step and the wall-clock loop's."""
        self.params = params
        self.vehicle = vehicle = vehicle or VehicleParams()
        params.validate()
        vehicle.validate()
        self.service_rate_hz = service_rate_hz
        self._lock = threading.RLock()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._clock: Clock
        self._emulator: Any | None = None
        self.transport = None
        self._connected = False
        self._command = AttitudeCommand.idle()
        self._last_write_s = -math.inf
        self._stale_logged = False

    def _open(self, emulated: bool, world: World | None, seed: int, thread_name: str) -> None:
        """Open the link (the emulator in lockstep, or the real one on the wall clock), start the protocol
        and prove the link; on any failure close again and raise."""
        try:
            if emulated:
                self._emulator = self._start_emulator(world, seed)
                self.transport = self._emulator_transport(self._emulator)
                self._clock = LockstepClock(self._emulator, self.transport, self._service,
                                            1.0 / self.service_rate_hz, self._emulator.sim.params.physics_rate_hz,
                                            self.params.realtime)
            else:
                self.transport = self._open_real_link()
                self._clock = WallClock()
            self._start_protocol()
            if not emulated:  # a real link is serviced from a thread on the wall clock, an emulator in lockstep
                self._thread = threading.Thread(target=self._io_loop, name=thread_name, daemon=True)
                self._thread.start()
            self._connect()
        except Exception:
            self.close()
            raise

    # -- what a protocol provides ----------------------------------------------------------------------
    @property
    @abstractmethod
    def last_rx_s(self) -> float | None:
        """When the newest valid frame arrived (None: never)."""

    @abstractmethod
    def _start_emulator(self, world: World | None, seed: int) -> Any:
        """The emulated vehicle (imported here, not at module level)."""

    @abstractmethod
    def _emulator_transport(self, emulator: Any) -> Transport:
        """The host's transport to the emulated vehicle."""

    @abstractmethod
    def _open_real_link(self) -> Transport:
        """The transport to the real vehicle the parameters name."""

    @abstractmethod
    def _start_protocol(self) -> None:
        """Set up the protocol's host side on the open transport."""

    @abstractmethod
    def _connect(self) -> None:
        """Prove the link before the constructor returns; HalError otherwise."""

    @abstractmethod
    def _take_samples(self, t_s: float) -> tuple[tuple[ImuSample, ...], AttitudeEstimate | None]:
        """The IMU samples and the newest attitude since the previous read."""

    @abstractmethod
    def _battery_and_armed(self) -> tuple[float | None, bool]:
        """The newest battery voltage and whether the vehicle reports its motors armed."""

    @abstractmethod
    def _on_bytes(self, data: bytes, t_s: float) -> None:
        """Decode one read of the transport as of time t: a whole datagram on UDP, a piece of a stream else."""

    @abstractmethod
    def _send_due(self, t_s: float) -> None:
        """Send what is due at t (polls, heartbeats, the command keep-alive)."""

    @abstractmethod
    def _send_command(self, t_s: float) -> None:
        """Send the newest command (`_command`) now."""

    @abstractmethod
    def _stream_watched(self) -> bool:
        """True when a command not renewed for `command_hold_s` must no longer be repeated (motors on)."""

    @abstractmethod
    def _link_up_text(self) -> str: ...

    @abstractmethod
    def _link_lost_text(self, t_s: float) -> str: ...

    @property
    def emulated(self) -> Any | None:
        """The in-process emulated vehicle, or None on a real link."""
        return self._emulator

    # -- HAL contract ---------------------------------------------------------------------------------
    def clock(self) -> Clock:
        return self._clock

    def read(self) -> SensorBatch:
        with self._lock:
            self._check_open()
            t = self._clock.now()
            imu, attitude = self._take_samples(t)
            frames = self._camera_frames()
            link = self.link_health(t)
            self._note_link(t)  # the log line is never later than what the caller sees
            battery_v, armed = self._battery_and_armed()
            return SensorBatch(t_s=t, imu=imu, frames=frames, attitude=attitude,
                               battery_v=battery_v if link.connected else None, link=link, armed=armed,
                               baro=self._take_baro())

    def write(self, cmd: AttitudeCommand) -> None:
        with self._lock:
            self._check_open()
            t = self._clock.now()
            cmd = self.clamp(cmd)
            self._accept_command(cmd, t)
            self._command, self._last_write_s, self._stale_logged = cmd, t, False
            self._send_command(t)

    def close(self) -> None:
        with self._lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        with self._lock:
            self._close_link()
            if self.emulated is not None:
                self.emulated.close()

    def _close_link(self) -> None:
        """Say goodbye on the link if the protocol has a way to, and close it (holding the lock)."""
        if self.transport is not None:
            self.transport.close()

    # -- the link ---------------------------------------------------------------------------------------
    def link_health(self, t_s: float) -> LinkHealth:
        last = self.last_rx_s
        connected = (not self._closed and self.transport is not None and self.transport.alive and last is not None
                     and t_s - last <= self.params.link_timeout_s + 1e-9 and self._heard_from(t_s))
        return LinkHealth(connected=connected, last_rx_s=last if last is not None else 0.0,
                          rx_errors=self.stats.rx_errors)

    def _link_name(self) -> str:
        return f"{self.transport.url} (emulator)" if self.emulated is not None else self.transport.url

    def _note_link(self, t_s: float) -> None:
        connected = self.link_health(t_s).connected
        if connected != self._connected:
            if connected:
                self.log.info("t=%.2f %s", t_s, self._link_up_text())
            else:
                self.log.warning("t=%.2f %s", t_s, self._link_lost_text(t_s))
            self._connected = connected

    def _service(self, t_s: float) -> None:
        """One I/O step at t: decode everything received, note link changes, send what is due."""
        with self._lock:
            if self._closed:
                return
            if self.emulated is not None:
                chunks = self.transport.read_chunks_until_total(self.emulated.tx_bytes, timeout_s=2.0)
            else:
                chunks = self.transport.read_chunks()
            for data in chunks:
                self._on_bytes(data, t_s)
            self._note_link(t_s)
            self._send_due(t_s)

    def _keepalive(self, t_s: float) -> None:
        """Repeat the newest command; with motors on, not once the executive stopped renewing it."""
        if self._stream_watched() and t_s - self._last_write_s > self.params.command_hold_s:
            if not self._stale_logged:
                self.log.warning("t=%.2f %s no new command for %.1f s: %s", t_s, self.display_name,
                                 self.params.command_hold_s, self.stale_stream_text)
                self._stale_logged = True
            return
        self._send_command(t_s)

    def _wait_until(self, done: Callable[[], bool], timeout_s: float) -> bool:
        """Let the link run until done() or the timeout: lockstep steps (the last one ends at the timeout),
        or wall-clock sleeps."""
        t_end = self._clock.now() + timeout_s
        step = 1.0 / self.service_rate_hz
        while True:
            with self._lock:
                if done():
                    return True
                now = self._clock.now()
                if self._closed or now >= t_end - 1e-9:
                    return False
            if self.emulated is None:
                time.sleep(min(step, t_end - now))
                continue
            self._clock.sleep_until(min(t_end, now + step))
            if self._clock.now() <= now:  # less than half a physics step left: lockstep time ends here
                t_end = now

    def _io_loop(self) -> None:
        """Wall-clock mode: service the link at the service rate, and as soon as bytes arrive, until closed."""
        period = 1.0 / self.service_rate_hz
        next_t = self._clock.now()
        while not self._stop.is_set():
            now = self._clock.now()
            self._service(now)
            if now >= next_t:
                next_t = max(next_t + period, now)
            delay = max(0.0, next_t - self._clock.now())
            if self.transport is None or not self.transport.alive:
                self._stop.wait(delay)
            else:
                self.transport.wait_readable(delay)

    def _check_open(self) -> None:
        if self._closed:
            raise HalError(f"the {self.display_name} backend is closed")
