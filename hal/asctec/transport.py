"""The host's serial port (pyserial): raw 8N1, no flow control, with byte counters and failure latching.

A failed read or write (device unplugged, peer gone: a pty whose master was closed reads EIO) marks
the port dead instead of raising, so the backend reports a lost link rather than crashing. The
byte counters let the lockstep clock wait until every byte the peer wrote has arrived.
"""

from __future__ import annotations

import select
import time

import serial

from hal.backend import HalError

SUPPORTED_BAUD = (9600, 19200, 38400, 57600, 115200, 230400, 460800, 921600)


class SerialTransport:
    """One open serial port; all I/O errors are latched into `error`."""

    def __init__(self, port: str, baud: int) -> None:
        self.port = port
        self.rx_bytes = 0
        self.tx_bytes = 0
        self.error: str | None = None
        try:
            self._ser = serial.Serial(port=port, baudrate=baud, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                                      stopbits=serial.STOPBITS_ONE, timeout=0, write_timeout=1.0,
                                      xonxoff=False, rtscts=False, dsrdtr=False)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HalError(f"cannot open serial port {port}: {exc}") from None

    @property
    def alive(self) -> bool:
        return self.error is None and self._ser.is_open

    def write(self, data: bytes) -> bool:
        """Send bytes; False (and the port marked dead) when the device is gone."""
        if not self.alive:
            return False
        try:
            self._ser.write(data)
        except (serial.SerialException, OSError) as exc:
            self._fail(f"write failed: {exc}")
            return False
        self.tx_bytes += len(data)
        return True

    def read_available(self) -> bytes:
        """Whatever has arrived, without waiting."""
        if not self.alive:
            return b""
        try:
            data = self._ser.read(max(1, self._ser.in_waiting))
        except (serial.SerialException, OSError) as exc:
            self._fail(f"read failed: {exc}")
            return b""
        self.rx_bytes += len(data)
        return data

    def read_until_total(self, total: int, timeout_s: float) -> bytes:
        """Read until `total` bytes have arrived since opening (the lockstep barrier), or the timeout."""
        chunks = []
        deadline = time.monotonic() + timeout_s
        while self.alive and self.rx_bytes < total:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._fail(f"lockstep: {total - self.rx_bytes} bytes never arrived within {timeout_s:.1f} s")
                break
            try:
                readable, _, _ = select.select([self._ser.fileno()], [], [], remaining)
                data = self._ser.read(total - self.rx_bytes) if readable else b""
            except (serial.SerialException, OSError, ValueError) as exc:
                self._fail(f"read failed: {exc}")
                break
            self.rx_bytes += len(data)
            chunks.append(data)
        return b"".join(chunks)

    def close(self) -> None:
        try:
            self._ser.close()
        except (serial.SerialException, OSError):
            pass

    def _fail(self, reason: str) -> None:
        if self.error is None:
            self.error = reason
