"""MAVLink 2 messages from a transport's reads: each datagram parsed on its own, a byte stream continuously.

pymavlink's robust parser takes a frame's length from its header and waits for that many bytes, so a
junk or truncated datagram fed to one persistent parser would swallow the frames of the datagrams
after it (a 2-byte ``fd 40`` eats the next signed command). A datagram is one or more whole frames:
`MavlinkReader` gives each one a fresh parser and reports bytes left over at its end as a truncated
frame (BAD_DATA), so nothing carries over. A stream (serial, TCP) keeps one parser: frames may span reads.
"""

from __future__ import annotations

from pymavlink.dialects.v20 import ardupilotmega as mavlink

TRUNCATED = "truncated frame at the end of a datagram"


def robust_parser() -> mavlink.MAVLink:
    """A pymavlink parser that returns BAD_DATA for corrupted frames instead of raising (no signing key:
    signatures are checked apart, by hal.wire.mavlink_signing)."""
    parser = mavlink.MAVLink(None)
    parser.robust_parsing = True
    return parser


class MavlinkReader:
    """Decodes the chunks a transport read: whole datagrams (`datagrams`) or pieces of a stream."""

    def __init__(self, datagrams: bool) -> None:
        self.datagrams = datagrams
        self._stream = robust_parser()

    def messages(self, chunk: bytes) -> list[mavlink.MAVLink_message]:
        """The messages (BAD_DATA and UNKNOWN_n included) of one read."""
        if not self.datagrams:
            return self._stream.parse_buffer(chunk) or []
        parser = robust_parser()
        messages = parser.parse_buffer(chunk) or []
        if parser.buf_len():
            messages.append(mavlink.MAVLink_bad_data(bytes(parser.buf[parser.buf_index:]), TRUNCATED))
        return messages
