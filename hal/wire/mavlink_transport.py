"""Byte links from MAVLink URLs: UDP (listen or send first), TCP client, serial port; errors latched, never raised.

URLs follow pymavlink's spelling: ``udpin:HOST:PORT`` binds HOST:PORT and answers whoever sent the
newest datagram (port 0: the OS picks one, see `local_address`); ``udpout:HOST:PORT`` sends to
HOST:PORT from an ephemeral port; ``tcp:HOST:PORT`` connects; anything else is a serial device,
optionally ``DEVICE,BAUD`` (default 921600). The byte counting and failure latching are the
transport base's (hal.wire.transport).
"""

from __future__ import annotations

import errno
import socket

from hal.backend import HalError
from hal.wire.transport import SerialTransport, Transport

LOOPBACK = "127.0.0.1"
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
    return SerialTransport(device, rate, url)
