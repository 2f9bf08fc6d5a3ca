"""Byte transports with counters and failure latching: the base every link uses, and the serial port.

A failed read or write (device unplugged, peer gone: a pty whose master was closed reads EIO, a
closed TCP stream) marks the transport dead (`error`) instead of raising, so a backend reports a
lost link rather than crashing. The byte counters let a lockstep clock wait until every byte the
peer wrote has arrived (`read_until_total`). A datagram transport (`datagrams`) keeps each datagram
apart in `read_chunks`, so a parser can take every one on its own.
"""

from __future__ import annotations

import select
import time
from abc import ABC, abstractmethod

import serial

from hal.backend import HalError


class Transport(ABC):
    """One open link; a failed read or write marks it dead (`error`) instead of raising."""

    datagrams = False  # True: each chunk read is one whole datagram; False: a piece of a byte stream

    def __init__(self, url: str) -> None:
        self.url = url
        self.rx_bytes = 0
        self.tx_bytes = 0
        self.error: str | None = None
        self.soft_errors = 0  # transient send/receive failures that did not kill the link (ICMP refusals)

    @property
    def alive(self) -> bool:
        return self.error is None

    @abstractmethod
    def fileno(self) -> int:
        """For select()."""

    @abstractmethod
    def _send(self, data: bytes) -> bool:
        """Send; False when there is nobody to send to yet."""

    @abstractmethod
    def _recv(self) -> bytes:
        """Whatever has arrived (one datagram or a chunk of stream), b'' when nothing."""

    @abstractmethod
    def _close(self) -> None: ...

    def write(self, data: bytes) -> bool:
        """Send bytes; False when the link is dead or has no peer yet."""
        if not self.alive:
            return False
        try:
            sent = self._send(data)
        except (ConnectionRefusedError, BlockingIOError):
            self.soft_errors += 1
            return False
        except OSError as exc:
            self._fail(f"write failed: {exc}")
            return False
        if sent:
            self.tx_bytes += len(data)
        return sent

    def read_available(self) -> bytes:
        """Everything that has arrived, without waiting."""
        return b"".join(self.read_chunks())

    def read_chunks(self) -> list[bytes]:
        """Everything that has arrived, without waiting, one chunk per receive (a datagram on UDP)."""
        chunks = []
        refusals = 0
        while self.alive:
            try:
                data = self._recv()
            except ConnectionRefusedError:  # UDP: an ICMP "port unreachable" for an earlier datagram
                self.soft_errors += 1
                refusals += 1
                if refusals > 16:
                    break
                continue
            except OSError as exc:
                self._fail(f"read failed: {exc}")
                break
            if not data:
                break
            self.rx_bytes += len(data)
            chunks.append(data)
        return chunks

    def wait_readable(self, timeout_s: float) -> bool:
        """Block until data may be read or the timeout passed."""
        if not self.alive:
            return False
        try:
            readable, _, _ = select.select([self.fileno()], [], [], max(0.0, timeout_s))
        except (OSError, ValueError) as exc:
            self._fail(f"select failed: {exc}")
            return False
        return bool(readable)

    def read_until_total(self, total: int, timeout_s: float) -> bytes:
        """Read until `total` bytes have arrived since opening (the lockstep barrier), or the timeout;
        everything that has arrived by then."""
        return b"".join(self.read_chunks_until_total(total, timeout_s))

    def read_chunks_until_total(self, total: int, timeout_s: float) -> list[bytes]:
        """`read_until_total`, one chunk per receive (a datagram on UDP)."""
        chunks = self.read_chunks()
        deadline = time.monotonic() + timeout_s
        while self.alive and self.rx_bytes < total:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._fail(f"lockstep: {total - self.rx_bytes} bytes never arrived within {timeout_s:.1f} s")
                break
            self.wait_readable(remaining)
            chunks += self.read_chunks()
        return chunks

    def close(self) -> None:
        try:
            self._close()
        except OSError:
            pass
        if self.error is None:
            self.error = "closed"

    def _fail(self, reason: str) -> None:
        if self.error is None:
            self.error = reason


class SerialTransport(Transport):
    """A serial device (the Pelican's port, a telemetry radio, USB to a flight controller): raw 8N1, no flow control."""

    def __init__(self, device: str, baud: int, url: str | None = None) -> None:
        super().__init__(url or device)
        try:
            self._ser = serial.Serial(port=device, baudrate=baud, bytesize=serial.EIGHTBITS, parity=serial.PARITY_NONE,
                                      stopbits=serial.STOPBITS_ONE, timeout=0, write_timeout=1.0,
                                      xonxoff=False, rtscts=False, dsrdtr=False)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HalError(f"cannot open serial port {device}: {exc}") from None

    def fileno(self) -> int:
        return self._ser.fileno()

    def _send(self, data: bytes) -> bool:
        try:
            self._ser.write(data)
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None
        return True

    def _recv(self) -> bytes:
        try:
            return self._ser.read(max(1, self._ser.in_waiting))
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None

    def _close(self) -> None:
        try:
            self._ser.close()
        except serial.SerialException as exc:
            raise OSError(str(exc)) from None
