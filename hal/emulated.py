"""What an emulated device is besides its protocol: the AscTec pty emulator and the MAVLink vehicle peer.

Both fly a `hal.sim.backend.SimBackend` (the physical vehicle and world) and step it as the host's
lockstep clock asks (`step_to`) or on the wall clock (`serve`); both read the board's sensors from
it, corrupt, drop or silence their side of the wire on request (faults), and can be killed. A
device class provides its wire (`_receive`, `_close_wire`), what it does with the host's bytes
(`_on_host_bytes`), its firmware step before the physics (`_before_physics`) and what it sends
after (`_reply`), and the state the fault calls use: `params` (corrupt_probability,
drop_probability) and `_rng` (a seeded numpy Generator).

The board's barometer is the simulator's (`SensorBatch.baro`: the true height plus a reference, a
random-walk drift and white noise, seeded), so the protocols' height fields carry a pressure altitude,
never the truth.
"""

from __future__ import annotations

import signal
import threading
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass, field, replace

from hal.simparams import FaultSpec, SimParams
from hal.types import AttitudeEstimate, BaroSample, CameraFrame, ImuSample


@dataclass
class BoardSensors:
    """What the emulated board measured since its previous report (fed from the sim's sensor models)."""

    imu: list[ImuSample] = field(default_factory=list)
    attitude: AttitudeEstimate | None = None
    battery_v: float = 0.0
    baro: list[BaroSample] = field(default_factory=list)
    last_baro: BaroSample | None = None

    def take_baro(self) -> BaroSample | None:
        """The newest barometer reading since the previous call (None: no new one); it stays `last_baro`."""
        if not self.baro:
            return None
        self.last_baro, self.baro = self.baro[-1], []
        return self.last_baro


def mean_sample(samples: list[ImuSample], t_s: float) -> ImuSample:
    """The mean of IMU samples, stamped t (a board's filtered value)."""
    n = len(samples)
    accel = tuple(sum(s.accel_H[i] for s in samples) / n for i in range(3))
    gyro = tuple(sum(s.gyro_H[i] for s in samples) / n for i in range(3))
    return ImuSample(t_s, accel, gyro)


class EmulatedDevice(ABC):
    """Base of the emulated link ends: stepping, sensors, injectable faults, wall-clock serving."""

    def _init_device(self, sim_params: SimParams, sensors: BoardSensors) -> SimParams:
        """The state every device has; returns the world to simulate: the timed link drops are the
        device's own (its side of the wire goes silent), not the simulator's."""
        self._link_drops = [f for f in sim_params.faults if f.kind == "link_drop"]
        self.sensors = sensors
        self.camera_frames: list[CameraFrame] = []  # the camera side channel (not part of the link)
        self.frames_sent = self.frames_dropped = self.frames_corrupted = 0
        self.killed = False
        self._corrupt_left = self._drop_left = self._corrupt_uplink_left = 0
        self._lock = threading.RLock()
        return replace(sim_params, faults=tuple(f for f in sim_params.faults if f.kind != "link_drop"))

    @abstractmethod
    def _receive(self, expected_total: int | None, timeout_s: float) -> bytes:
        """The host's bytes: in lockstep every one it has written (`expected_total`), else what arrived."""

    @abstractmethod
    def _on_host_bytes(self, data: bytes, t_s: float) -> None: ...

    @abstractmethod
    def _before_physics(self, t_s: float) -> None:
        """The firmware's step at t: references to the simulated vehicle."""

    @abstractmethod
    def _reply(self, t_s: float) -> None:
        """Send what is due at t, after the physics (unless the link is dead)."""

    @abstractmethod
    def _close_wire(self) -> None: ...

    @property
    def time_s(self) -> float:
        return self.sim.time_s

    def link_dead(self, t_s: float) -> bool:
        return any(f.active(t_s) for f in self._link_drops)

    def step_to(self, t_s: float, host_tx_bytes: int | None = None, barrier_timeout_s: float = 2.0) -> None:
        """One device step: service the host's bytes, integrate to t_s, send the replies.

        With `host_tx_bytes` (lockstep) every byte the host has written so far is read before
        anything else; without it (wall clock) whatever has arrived is serviced.
        """
        with self._lock:
            t0 = self.time_s
            data = self._receive(host_tx_bytes, barrier_timeout_s)
            if data and not self.link_dead(t0):
                if self._corrupt_uplink_left > 0:
                    self._corrupt_uplink_left -= 1
                    data = self._flip_bit(data)
                self._on_host_bytes(data, t0)
            self._before_physics(t0)
            self.sim.advance_to(t_s)
            batch = self.sim.read()
            s = self.sensors
            s.imu.extend(batch.imu)
            if batch.attitude is not None:
                s.attitude = batch.attitude
            if batch.battery_v is not None:
                s.battery_v = batch.battery_v
            s.baro.extend(batch.baro)  # the simulator's barometer: the board's
            self.camera_frames.extend(batch.frames)
            self._reply(self.time_s)

    def _through_faults(self, frame: bytes) -> bytes | None:
        """A frame on its way to the host after the injected and random faults: None when dropped."""
        p = self.params
        if self._drop_left > 0 or (p.drop_probability and self._rng.random() < p.drop_probability):
            self._drop_left = max(0, self._drop_left - 1)
            self.frames_dropped += 1
            return None
        if self._corrupt_left > 0 or (p.corrupt_probability and self._rng.random() < p.corrupt_probability):
            self._corrupt_left = max(0, self._corrupt_left - 1)
            frame = self._flip_bit(frame)
            self.frames_corrupted += 1
        return frame

    # -- faults ---------------------------------------------------------------------------------------------
    def _flip_bit(self, data: bytes) -> bytes:
        """One seeded random bit of `data` inverted."""
        out = bytearray(data)
        index = int(self._rng.integers(0, len(out)))
        out[index] ^= 1 << int(self._rng.integers(0, 8))
        return bytes(out)

    def corrupt_next(self, frames: int) -> None:
        """Flip one bit in each of the next `frames` frames sent to the host."""
        self._corrupt_left += frames

    def drop_next(self, frames: int) -> None:
        """Never send the next `frames` frames to the host."""
        self._drop_left += frames

    def corrupt_uplink(self, reads: int) -> None:
        """Flip one bit in each of the next `reads` reads of host bytes (corrupted commands)."""
        self._corrupt_uplink_left += reads

    def dead_link(self, duration_s: float) -> None:
        """Silence the link both ways from now on for `duration_s` (the radio is out of range)."""
        self._link_drops.append(FaultSpec("link_drop", start_s=self.time_s, duration_s=duration_s))

    def kill(self) -> None:
        """The device's side of the wire dies; the vehicle flies on under its own fallback."""
        with self._lock:
            if not self.killed:
                self.killed = True
                self._close_wire()

    def close(self) -> None:
        self.kill()

    # -- wall clock -------------------------------------------------------------------------------------------
    def serve(self, stop: threading.Event, period_s: float) -> None:
        """Run the device on the wall clock until `stop` is set or the device is killed."""
        t0 = time.monotonic() - self.time_s
        while not stop.is_set() and not self.killed:
            self.step_to(time.monotonic() - t0)
            delay = t0 + self.time_s + period_s - time.monotonic()
            if delay > 0:
                stop.wait(delay)


def serve_until_terminated(device: EmulatedDevice, port: object, period_s: float) -> int:
    """A device as a process: print ``PORT <port>``, serve in real time until SIGTERM or Ctrl-C, close."""
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    print(f"PORT {port}", flush=True)
    try:
        device.serve(stop, period_s)
    except KeyboardInterrupt:
        pass
    finally:
        device.close()
    return 0
