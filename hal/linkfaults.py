"""Link faults an emulated device injects on its own side of the wire: bit flips, drops, a dead link.

Shared by the AscTec pty emulator and the MAVLink vehicle peer. The host class provides the state
it reads and writes: `_rng` (a seeded numpy Generator), `_corrupt_left`, `_drop_left`,
`_corrupt_uplink_left` (counts of frames or reads still to spoil), `_link_drops` (timed FaultSpecs)
and `time_s`.
"""

from __future__ import annotations

from hal.sim.faults import FaultSpec


class LinkFaultInjection:
    """Mixin: the fault-injection calls of an emulated link end."""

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
