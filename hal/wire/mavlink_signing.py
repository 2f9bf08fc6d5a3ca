"""MAVLink 2 message signing: keys, timestamps and a verifier that never lets a bad frame change its state.

A signed MAVLink 2 frame ends in link_id (1 byte), timestamp (6 bytes, 10 us units since
2015-01-01 00:00 UTC) and signature = first 6 bytes of sha256(secret_key + frame[:-6]); the
incompat flag 0x01 marks it. pymavlink's own check (`MAVLink.check_signature`, 2.4.50) records a
stream's timestamp before it compares the signature, so one forged frame with a far-future
timestamp would lock the real sender out; `SignatureVerifier` checks the signature first and only
then advances the per-stream (link_id, system, component) timestamp, and rejects a new stream whose
timestamp is more than a minute behind its clock (the limit pymavlink uses).

The spec asks for the timestamps to outlive the process: `SigningState` keeps the newest timestamp
of every stream heard and of every link id sent on, per key, in a small JSON file (by default
``$XDG_STATE_HOME/mav-executive/signing-KEYID.json``, ``~/.local/state`` without XDG_STATE_HOME; KEYID
a fingerprint, never the key), so a frame captured in one run is a replay in the next.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import string
import struct
import tempfile
import time
from collections import Counter
from pathlib import Path
from typing import Callable

SIGNING_EPOCH_UNIX_S = 1420070400  # 2015-01-01 00:00:00 UTC
TIMESTAMP_UNITS_PER_S = 100_000  # 10 us
MAX_NEW_STREAM_AGE_S = 60.0
MAVLINK_IFLAG_SIGNED = 0x01
SIGNATURE_BLOCK_BYTES = 13
KEY_BYTES = 32
MIN_PASSPHRASE_CHARS = 16
STATE_SAVE_INTERVAL_S = 1.0  # the state file is rewritten at most this often, except when forced


def key_from_passphrase(passphrase: str) -> bytes:
    """The 32-byte key MAVProxy's ``signing setup PASSPHRASE`` derives: sha256 of the passphrase."""
    return hashlib.sha256(passphrase.encode("utf-8")).digest()


def key_from_file(path: str | Path) -> bytes:
    """The key in a key file: 64 hex characters, or a passphrase of at least 16 characters (hashed as
    MAVProxy does); ValueError naming the file for an unreadable, empty or short one."""
    try:
        text = Path(path).read_text(encoding="utf-8").strip()
    except UnicodeDecodeError:
        raise ValueError(f"{path}: the key file is not text (64 hex characters or a passphrase)") from None
    except OSError as exc:
        raise ValueError(f"{path}: cannot read the key file: {exc.strerror or exc}") from None
    if not text:
        raise ValueError(f"{path}: the key file is empty")
    if all(c in string.hexdigits for c in text) and len(text) >= KEY_BYTES:  # meant as a hex key
        if len(text) != 2 * KEY_BYTES:
            raise ValueError(f"{path}: {len(text)} hex characters: a key is {2 * KEY_BYTES}")
        return bytes.fromhex(text)
    if len(text) < MIN_PASSPHRASE_CHARS:
        raise ValueError(f"{path}: a passphrase of {len(text)} characters is too short: use at least "
                         f"{MIN_PASSPHRASE_CHARS}, or a {2 * KEY_BYTES}-hex-character key")
    return key_from_passphrase(text)


def key_id(key: bytes) -> str:
    """A fingerprint that names a key's state file without revealing the key."""
    return hashlib.sha256(b"mav-executive signing state\0" + check_key(key)).hexdigest()[:16]


def default_state_path(key: bytes) -> Path:
    """Where a key's signing timestamps are kept between runs (see the module docstring)."""
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "mav-executive" / f"signing-{key_id(key)}.json"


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


class SigningState:
    """The newest timestamps of one key: per stream received (link_id, system, component) and per link id
    sent on; kept in `path` (None: in memory only), rewritten atomically."""

    def __init__(self, path: Path | None, key: bytes) -> None:
        self.path = path
        self.key_id = key_id(key)
        self.rx: dict[tuple[int, int, int], int] = {}
        self.tx: dict[int, int] = {}
        self._dirty = False
        self._saved_at = -math.inf
        if path is not None and path.exists():
            self._load(path)

    def _load(self, path: Path) -> None:
        try:
            data = json.loads(path.read_text(encoding="utf-8"))
            if data.get("key_id") != self.key_id:
                raise ValueError("it belongs to another key")
            self.rx = {tuple(int(v) for v in stream.split(":")): int(ts) for stream, ts in data["rx"].items()}
            self.tx = {int(link): int(ts) for link, ts in data["tx"].items()}
        except (OSError, ValueError, TypeError, KeyError, AttributeError) as exc:
            raise ValueError(f"{path}: unreadable signing state ({exc}); delete it to start afresh") from None
        if any(len(stream) != 3 for stream in self.rx):
            raise ValueError(f"{path}: unreadable signing state (a stream is not LINK:SYSTEM:COMPONENT)")

    def note_rx(self, stream: tuple[int, int, int], timestamp: int) -> None:
        self.rx[stream] = timestamp
        self._dirty = True

    def note_tx(self, link_id: int, timestamp: int) -> None:
        if timestamp > self.tx.get(link_id, -1):
            self.tx[link_id] = timestamp
            self._dirty = True

    def pending(self, force: bool = False) -> dict | None:
        """What to write now (None: nothing changed, or written within STATE_SAVE_INTERVAL_S and not forced);
        from here on it counts as written. Cheap: take it under the lock that guards the timestamps."""
        if self.path is None or not self._dirty:
            return None
        if not force and time.monotonic() - self._saved_at < STATE_SAVE_INTERVAL_S:
            return None
        self._dirty, self._saved_at = False, time.monotonic()
        return {"key_id": self.key_id, "rx": {":".join(map(str, k)): v for k, v in sorted(self.rx.items())},
                "tx": {str(k): v for k, v in sorted(self.tx.items())}}

    def write(self, data: dict) -> None:
        """Replace the state file atomically (temporary file, fsync, rename, fsync of the folder); OSError."""
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(dir=self.path.parent, prefix=self.path.name, suffix=".tmp")
        try:
            with os.fdopen(fd, "w", encoding="utf-8") as f:
                json.dump(data, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, self.path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        folder = os.open(self.path.parent, os.O_RDONLY)
        try:
            os.fsync(folder)
        finally:
            os.close(folder)


class SignatureVerifier:
    """Accepts a frame only if it is signed with the key and newer than anything seen on its stream
    (in this run or, with a state file, in an earlier one)."""

    def __init__(self, key: bytes, unix_clock: Callable[[], float] = time.time,
                 state: SigningState | None = None) -> None:
        self.key = check_key(key)
        self._unix_clock = unix_clock
        self.state = state if state is not None else SigningState(None, self.key)
        self.stream_timestamps = self.state.rx
        self.newest_timestamp = max(self.stream_timestamps.values(), default=0)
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
        self.state.note_rx(stream, timestamp)
        self.newest_timestamp = max(self.newest_timestamp, timestamp)
        return None
