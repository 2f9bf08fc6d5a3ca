"""Byte links from MAVLink URLs: UDP (listen or send first), TCP client, serial port; errors latched, never raised.

URLs follow pymavlink's spelling: ``udpin:HOST:PORT`` binds HOST:PORT (the address you name: 127.0.0.1
stays on this machine) and answers whoever sent the newest datagram (port 0: the OS picks one, see
`local_address`); ``udpout:HOST:PORT`` sends to HOST:PORT from an ephemeral port on loopback and
takes datagrams from HOST:PORT only (the socket is connected, so the kernel drops any other
sender's); a HOST beyond loopback needs ``udpout:HOST:PORT?bind=ADDR`` (ADDR[:PORT] the local
address to send from, ``0.0.0.0`` for the route's own): the explicit way to open the link beyond
loopback. ``tcp:HOST:PORT`` connects; ``serial:DEVICE[,BAUD]`` or a device path (``/dev/ttyACM0,921600``,
``COM3``; default 921600 baud) is a serial port. Anything else (``foo:bar``, a bare word) is refused,
never opened as a device. The byte counting and failure latching are the transport base's (hal.wire.transport).
"""

from __future__ import annotations

import errno
import ipaddress
import re
import socket
from dataclasses import dataclass

from hal.backend import HalError
from hal.wire.transport import SerialTransport, Transport

LOOPBACK = "127.0.0.1"
DEFAULT_SERIAL_BAUD = 921600
UDP_MAX_DATAGRAM = 65535
SCHEMES = ("udpin", "udpout", "tcp", "serial")  # "udp" is read as udpin
DEVICE_PATH = re.compile(r"^(/|\\\\\.\\|COM\d+)", re.IGNORECASE)  # /dev/..., \\.\COM10, COM3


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


@dataclass(frozen=True)
class LinkUrl:
    """A MAVLink URL taken apart (see the module docstring); nothing is opened."""

    url: str
    scheme: str  # udpin, udpout, tcp or serial ("udp" is udpin)
    host: str = ""
    port: int = 0
    bind: str | None = None  # udpout only: the local ADDR[:PORT] to send from
    device: str = ""
    baud: int = DEFAULT_SERIAL_BAUD


def parse_url(url: str, schemes: tuple[str, ...] = SCHEMES) -> LinkUrl:
    """The parts of a MAVLink URL; HalError naming the URL when it is malformed or its scheme not in `schemes`."""
    kind, sep, rest = url.partition(":")
    has_scheme = bool(sep) and kind.isalpha() and len(kind) > 1  # "/dev/x,57600" and "C:..." name devices
    scheme = ("udpin" if kind == "udp" else kind) if has_scheme else "serial"
    if scheme not in schemes:
        what = f"scheme {kind!r} is not offered here" if scheme in SCHEMES else f"unknown scheme {kind!r}"
        raise HalError(f"bad MAVLink URL {url!r}: {what} (use {', '.join(schemes)})")
    if scheme == "serial":
        if not has_scheme and not DEVICE_PATH.match(url):
            raise HalError(f"bad MAVLink URL {url!r}: neither SCHEME:... ({', '.join(schemes)}) nor a device path")
        device, _, baud = (rest if has_scheme else url).partition(",")
        try:
            rate = int(baud) if baud else DEFAULT_SERIAL_BAUD
        except ValueError:
            raise HalError(f"bad MAVLink URL {url!r}: baud {baud!r} is not a number") from None
        if not device:
            raise HalError(f"bad MAVLink URL {url!r}: no serial device")
        return LinkUrl(url, scheme, device=device, baud=rate)
    address, _, query = rest.partition("?")
    bind = None
    if query:
        name, _, bind = query.partition("=")
        if scheme != "udpout" or name != "bind" or not bind:
            raise HalError(f"bad MAVLink URL {url!r}: the only option is ?bind=ADDR[:PORT], on udpout")
    host, port = parse_host_port(address, url)
    if scheme == "udpout":
        udp_peer(host, port, bind, url)
    return LinkUrl(url, scheme, host, port, bind)


def _resolve(host: str, port: int, url: str) -> tuple[int, tuple]:
    try:
        family, _, _, _, address = socket.getaddrinfo(host, port, type=socket.SOCK_DGRAM)[0]
    except (OSError, UnicodeError) as exc:
        raise HalError(f"cannot open {url}: {exc}") from None
    return family, address


def is_loopback(address: tuple) -> bool:
    return ipaddress.ip_address(address[0].split("%")[0]).is_loopback


def udp_peer(host: str, port: int, bind: str | None, url: str) -> tuple[int, tuple]:
    """(family, address) of a udpout peer; HalError when it is beyond loopback and no `bind` opens the link."""
    family, address = _resolve(host, port, url)
    if bind is None and not is_loopback(address):
        raise HalError(f"cannot open {url}: {address[0]} is beyond loopback; add ?bind=ADDR (the local "
                       f"address to send from, 0.0.0.0 for any) to open the link deliberately")
    return family, address


class UdpTransport(Transport):
    """UDP: `listen` binds and replies to the newest sender; otherwise connected to one peer, from `bind`
    (default: loopback, which reaches only a loopback peer)."""

    datagrams = True

    def __init__(self, url: str, host: str, port: int, listen: bool, bind: str | None = None) -> None:
        super().__init__(url)
        self.listen = listen
        family, address = _resolve(host, port, url) if listen else udp_peer(host, port, bind, url)
        try:
            self._sock = socket.socket(family, socket.SOCK_DGRAM)
            self._sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
            if listen:
                self._sock.bind(address)
                self.peer: tuple | None = None
            else:
                self._sock.bind(self._local(family, bind, url))
                self._sock.connect(address)  # the kernel now delivers datagrams from `address` only
                self.peer = address
            self._sock.setblocking(False)
        except OSError as exc:
            self._sock.close()
            raise HalError(f"cannot open {url}: {exc}") from None

    @staticmethod
    def _local(family: int, bind: str | None, url: str) -> tuple:
        if bind is None:
            return ("::1", 0) if family == socket.AF_INET6 else (LOOPBACK, 0)
        host, port = bind.rsplit(":", 1) if bind.count(":") == 1 else (bind, "0")  # ADDR:PORT, ADDR or an IPv6 ADDR
        return _resolve(*parse_host_port(f"{host}:{port}", url), url)[1]

    @property
    def local_address(self) -> tuple[str, int]:
        return self._sock.getsockname()[:2]

    def fileno(self) -> int:
        return self._sock.fileno()

    def _send(self, data: bytes) -> bool:
        if self.peer is None:
            return False
        if self.listen:
            self._sock.sendto(data, self.peer)
        else:
            self._sock.send(data)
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


def open_transport(url: str, schemes: tuple[str, ...] = SCHEMES) -> Transport:
    """Open the link a URL names (see the module docstring), if its scheme is one of `schemes`."""
    link = parse_url(url, schemes)
    if link.scheme in ("udpin", "udpout"):
        return UdpTransport(url, link.host, link.port, listen=link.scheme == "udpin", bind=link.bind)
    if link.scheme == "tcp":
        return TcpTransport(url, link.host, link.port)
    return SerialTransport(link.device, link.baud, url)
