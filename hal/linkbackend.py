"""What the protocol backends (AscTec, MAVLink) share: a link to the real vehicle or to an in-process
emulator of it driven by the simulator, and the side channels only an emulator has.

The emulator (the AscTec pty device, the MAVLink vehicle peer) offers `sim` (its SimBackend),
`camera_frames`, `close()`, `kill()` and the LinkFaultInjection calls.
"""

from __future__ import annotations

import math
import threading
from abc import abstractmethod
from dataclasses import replace
from typing import Any, ClassVar

from hal.backend import Clock, HalError, NotSupported, VehicleBackend
from hal.sim.backend import SimParams
from hal.sim.faults import TIMED_KINDS
from hal.types import CameraCalibration
from hal.vehicle import VehicleParams


class LinkBackend(VehicleBackend):
    """Base of backends that speak a protocol over a link: to hardware (wall clock, an I/O thread) or to
    an emulator (lockstep with its simulator, which also provides a camera, ground truth and faults)."""

    display_name: ClassVar[str] = "link"  # in error messages: "the <name> backend is closed"
    real_link: ClassVar[str] = "a real link"  # what the backend is on when there is no emulator
    kill_fault: ClassVar[str] = "emulator_kill"  # the fault name that kills the emulated device

    def _init_link(self, params: Any, vehicle: VehicleParams | None) -> None:
        """Check the parameters and the vehicle; the state every link backend has before it connects."""
        self.params = params
        self.vehicle = vehicle = vehicle or VehicleParams()
        params.validate()
        vehicle.validate()
        self._lock = threading.RLock()
        self._closed = False
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._clock: Clock

    @property
    @abstractmethod
    def emulated(self) -> Any | None:
        """The in-process emulated vehicle, or None on a real link."""

    @classmethod
    def adopt_params(cls, other: Any) -> Any | None:
        """A mission written for the sim flies on the emulator with the same world, wind and faults."""
        if isinstance(other, SimParams) and cls.Params is not None:
            defaults = cls.Params()  # the lockstep is paced by the backend, not by the emulated sim
            return replace(defaults, realtime=other.realtime, emulator=replace(defaults.emulator, sim=other))
        return None

    def _start_io_thread(self, name: str) -> None:
        """On a real link: service it from a thread on the wall clock (an emulator is serviced in lockstep)."""
        if self.emulated is None:
            self._thread = threading.Thread(target=self._io_loop, name=name, daemon=True)
            self._thread.start()

    @abstractmethod
    def _io_loop(self) -> None:
        """Service the real link until `_stop` is set."""

    def _check_open(self) -> None:
        if self._closed:
            raise HalError(f"the {self.display_name} backend is closed")

    def _camera_frames(self) -> tuple:
        """The emulated camera's frames since the last call (none on a real link)."""
        emu = self.emulated
        if emu is None:
            return ()
        frames, emu.camera_frames = tuple(emu.camera_frames), []
        return frames

    # -- HAL contract ---------------------------------------------------------------------------------
    def clock(self) -> Clock:
        return self._clock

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
        transport = getattr(self, "transport", None)
        if transport is not None:
            transport.close()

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
