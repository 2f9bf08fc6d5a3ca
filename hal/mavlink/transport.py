"""Byte links for MAVLink: UDP (listen or send first), TCP client, serial port; errors latched, never raised.

URLs follow pymavlink's spelling: ``udpin:HOST:PORT`` binds HOST:PORT and answers whoever sent the
newest datagram (port 0: the OS picks one, see `local_address`); ``udpout:HOST:PORT`` sends to
HOST:PORT from an ephemeral port; ``tcp:HOST:PORT`` connects; anything else is a serial device,
optionally ``DEVICE,BAUD`` (default 921600). Byte counters let a lockstep clock wait until every
byte the peer wrote has arrived.
"""

from __future__ import annotations

import errno
import select
import socket
import time
from abc import ABC, abstractmethod

from hal.backend import HalError

DEFAULT_SERIAL_BAUD = 921600
UDP_MAX_DATAGRAM = 65535


def parse_host_port(text: str, url: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise HalError(f"bad MAVLink URL {url!r}: expected HOST:PORT")
    try:
        number = int(port)
    except ValueError:
        raise HalError(f"bad MAVLink URL {url!r}: port {port!r} is not a number") from None
    if not 0 <= number <= 65535:
        raise HalError(f"bad MAVLink URL {url!r}: port {number} out of range")
    return host, number


class Transport(ABC):
    """One open link; a failed read or write marks it dead (`error`) instead of raising."""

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
        return b"".join(chunks)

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
        """Read until `total` bytes have arrived since opening (the lockstep barrier), or the timeout."""
        chunks = [self.read_available()]
        deadline = time.monotonic() + timeout_s
        while self.alive and self.rx_bytes < total:
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                self._fail(f"lockstep: {total - self.rx_bytes} bytes never arrived within {timeout_s:.1f} s")
                break
            self.wait_readable(remaining)
            chunks.append(self.read_available())
        return b"".join(chunks)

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


class UdpTransport(Transport):
    """UDP: `listen` binds and replies to the newest sender; otherwise sends to a fixed address."""

    def __init__(self, url: str, host: str, port: int, listen: bool) -> None:
        super().__init__(url)
        self.listen = listen
        try:
            infos = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)
            family, _, _, _, address = infos[0]
            self._sock = socket.socket(family, socket.SOCK_DGRAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if listen:
                self._sock.bind(address)
                self.peer: tuple | None = None
            else:
                self.peer = address
            self._sock.setblocking(False)
        except OSError as exc:
            raise HalError(f"cannot open {url}: {exc}") from None

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    def fileno(self) -> int:
        return self._sock.fileno()

    def _send(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        self._sock.sendto(data, self.peer)
        return True

    def _recv(self) -> bytes:
        try:
            data, address = self._sock.recvfrom(UDP_MAX_DATAGRAM)
        except BlockingIOError:
            return b""
        if self.listen:
            self.peer = address
        return data

    def _close(self) -> None:
        self._sock.close()


class TcpTransport(Transport):
    """TCP client (e.g. a SITL's 5760); the peer closing the stream kills the link."""

    def __init__(self, url: str, host: str, port: int, connect_timeout_s: float = 2.0) -> None:
        super().__init__(url)
        try:
            self._sock = socket.create_connection((host, port), timeout=connect_timeout_s)
            self._sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            self._sock.setblocking(False)
        except OSError as exc:
            raise HalError(f"cannot open {url}: {exc}") from None

    def fileno(self) -> int:
        return self._sock.fileno()

    def _send(self, data: bytes) -> bool:
        self._sock.sendall(data)
        return True

    def _recv(self) -> bytes:
        try:
            data = self._sock.recv(UDP_MAX_DATAGRAM)
        except BlockingIOError:
            return b""
        if not data:
            raise OSError(errno.ECONNRESET, "the peer closed the TCP stream")
        return data

    def _close(self) -> None:
        self._sock.close()


class SerialTransport(Transport):
    """A serial device (telemetry radio, USB to the flight controller), raw 8N1."""

    def __init__(self, url: str, device: str, baud: int) -> None:
        super().__init__(url)
        import serial

        self._serial_errors = (serial.SerialException, OSError)
        try:
            self._ser = serial.Serial(port=device, baudrate=baud, timeout=0, write_timeout=1.0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise HalError(f"cannot open serial port {device}: {exc}") from None

    def fileno(self) -> int:
        return self._ser.fileno()

    def _send(self, data: bytes) -> bool:
        try:
            self._ser.write(data)
        except self._serial_errors as exc:
            raise OSError(str(exc)) from None
        return True

    def _recv(self) -> bytes:
        try:
            return self._ser.read(max(1, self._ser.in_waiting))
        except self._serial_errors as exc:
            raise OSError(str(exc)) from None

    def _close(self) -> None:
        self._ser.close()


def open_transport(url: str) -> Transport:
    """Open the link a URL names (see the module docstring)."""
    kind, sep, rest = url.partition(":")
    if sep and kind in ("udpin", "udpout", "udp"):
        host, port = parse_host_port(rest, url)
        return UdpTransport(url, host, port, listen=kind != "udpout")
    if sep and kind == "tcp":
        host, port = parse_host_port(rest, url)
        return TcpTransport(url, host, port)
    device, _, baud = url.removeprefix("serial:").partition(",")
    try:
        rate = int(baud) if baud else DEFAULT_SERIAL_BAUD
    except ValueError:
        raise HalError(f"bad MAVLink URL {url!r}: baud {baud!r} is not a number") from None
    return SerialTransport(url, device, rate)
