"""MAVLink 2 message signing: keys, timestamps and a verifier that never lets a bad frame change its state.

A signed MAVLink 2 frame ends in link_id (1 byte), timestamp (6 bytes, 10 us units since
2015-01-01 00:00 UTC) and signature = first 6 bytes of sha256(secret_key + frame[:-6]); the
incompat flag 0x01 marks it. pymavlink's own check (`MAVLink.check_signature`, 2.4.50) records a
stream's timestamp before it compares the signature, so one forged frame with a far-future
timestamp would lock the real sender out; `SignatureVerifier` checks the signature first and only
then advances the per-stream (link_id, system, component) timestamp, and rejects a new stream whose
timestamp is more than a minute behind its clock (the limit pymavlink uses).
"""

from __future__ import annotations

import hashlib
import hmac
import struct
import time
from collections import Counter
from typing import Callable

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us
MAX_NEW_STREAM_AGE_S = 60.0
MAVLINK_IFLAG_SIGNED = 0x01
SIGNATURE_BLOCK_BYTES = 13
KEY_BYTES = 32


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's ``signing setup PASSPHRASE`` derives: sha256 of the passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def check_key(key: bytes) -> bytes:
    if not isinstance(key, (bytes, bytearray)) or len(key) != KEY_BYTES:
        raise ValueError(f"key: a MAVLink 2 signing key is {KEY_BYTES} bytes")
    return bytes(key)


def signing_timestamp(unix_s: float) -> int:
    """A signing timestamp (10 us since 2015-01-01 UTC) of a UNIX time."""
    return max(0, int((unix_s - SIGNING_EPOCH_UNIX_S) * TIMESTAMP_UNITS_PER_S))


def frame_signature_fields(frame: bytes) -> tuple[int, int, int, int] | None:
    """(link_id, timestamp, system, component) of a signed MAVLink 2 frame; None when it is not signed."""
    if len(frame) < 10 + 2 + SIGNATURE_BLOCK_BYTES or frame[0] != 0xFD or not frame[2] & MAVLINK_IFLAG_SIGNED:
        return None
    link_id = frame[-13]
    low, high = struct.unpack("<IH", frame[-12:-6])
    return link_id, low + (high << 32), frame[5], frame[6]


def sign_frame(frame_without_signature: bytes, key: bytes) -> bytes:
    """The 6-byte signature of a frame whose link_id and timestamp are already appended."""
    return hashlib.sha256(key + frame_without_signature).digest()[:6]


class SignatureVerifier:
    """Accepts a frame only if it is signed with the key and newer than anything seen on its stream."""

    def __init__(self, key: bytes, unix_clock: Callable[[], float] = time.time) -> None:
        self.key = check_key(key)
        self._unix_clock = unix_clock
        self.stream_timestamps: dict[tuple[int, int, int], int] = {}
        self.newest_timestamp = 0
        self.rejected: Counter[str] = Counter()
        self.accepted = 0

    def local_timestamp(self) -> int:
        """Our notion of now: the clock, or the newest accepted timestamp if that is ahead."""
        return max(signing_timestamp(self._unix_clock()), self.newest_timestamp)

    def check(self, frame: bytes) -> str | None:
        """None if the frame is authentic and fresh; else the reason ('unsigned', 'bad_signature',
        'replay', 'stale'), counted in `rejected`. A rejected frame changes no state."""
        reason = self._reason(bytes(frame))
        if reason is None:
            self.accepted += 1
        else:
            self.rejected[reason] += 1
        return reason

    def _reason(self, frame: bytes) -> str | None:
        fields = frame_signature_fields(frame)
        if fields is None:
            return "unsigned"
        if not hmac.compare_digest(sign_frame(frame[:-6], self.key), frame[-6:]):
            return "bad_signature"
        link_id, timestamp, system, component = fields
        stream = (link_id, system, component)
        last = self.stream_timestamps.get(stream)
        if last is not None and timestamp <= last:
            return "replay"
        if last is None and timestamp + MAX_NEW_STREAM_AGE_S * TIMESTAMP_UNITS_PER_S < self.local_timestamp():
            return "stale"
        self.stream_timestamps[stream] = timestamp
        self.newest_timestamp = max(self.newest_timestamp, timestamp)
        return None
