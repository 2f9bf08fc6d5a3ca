"""hal/wire and the links on it: UDP on loopback with one peer, each datagram parsed on its own, signing keys and
timestamps that outlive the process, non-finite telemetry dropped at the HAL edge, and a seeded fuzz of the
ground-station link, the MAVLink backend's receive path and the AscTec parsers.

Every socket binds or sends to 127.0.0.1 only and is closed by the test that opened it. Every random source is a
fixed numpy generator. Run as ``python -m tests.test_wire fuzz N`` this module prints the fuzz figures (datagrams
tried / clean error / accepted / traceback / hang) for N datagrams per target as one JSON object.
"""

from __future__ import annotations

import json
import logging
import math
import socket
import sys
import time
from collections import Counter

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from executive.gcs import LINK_SCHEMES, GroundStationLink
from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.backend import HalError
from hal.mavlink.backend import MavlinkBackend
from hal.mavlink.params import MavlinkParams
from hal.wire.mavlink_reader import MavlinkReader
from hal.wire.mavlink_signing import default_state_path, key_from_file, key_from_passphrase, key_id
from hal.wire.mavlink_transport import open_transport, parse_url
from tests.hal_contract import advance
from tests.test_mavlink import KEY, LOOPBACK, FakeGroundStation

JUNK = (b"\xfd\x40", b"\xfd", b"\xfe\x10", b"\x00\x01\x02", b"\xfd\xff\x00\x00\x00\x01\x01")
HANG_S = 2.0
FIGURES = ("tried", "clean error", "accepted", "traceback", "hang")


def new_tally() -> Counter:
    return Counter(dict.fromkeys(FIGURES, 0))


def timed(tally: Counter, t0: float) -> None:
    """Count a hang (over HANG_S) and keep the slowest datagram, in microseconds."""
    elapsed = time.perf_counter() - t0
    tally["hang"] += elapsed > HANG_S
    tally["slowest_us"] = max(tally["slowest_us"], round(elapsed * 1e6))


def link_to(gcs: FakeGroundStation, accepted: list, **kwargs) -> GroundStationLink:
    link = GroundStationLink(f"udpout:{LOOPBACK}:{gcs.port}", KEY, lambda c, s: accepted.append(c), **kwargs)
    assert gcs.wait(lambda: gcs.vehicle is not None)  # its first HEARTBEAT told the ground station where it is
    return link


def stranger() -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind((LOOPBACK, 0))
    return sock


# -- transports: loopback, one peer, URLs ----------------------------------------------------------------------------
def test_udpout_sends_from_loopback_and_hears_only_its_peer():
    peer, other = stranger(), stranger()
    t = open_transport(f"udpout:{LOOPBACK}:{peer.getsockname()[1]}")
    try:
        assert t.local_address[0] == LOOPBACK and t.datagrams
        assert t.write(b"hello")
        data, address = peer.recvfrom(100)
        assert data == b"hello" and address == t.local_address
        other.sendto(b"forged", t.local_address)
        peer.sendto(b"one", t.local_address)
        peer.sendto(b"two", t.local_address)
        deadline = time.monotonic() + 2.0
        chunks: list[bytes] = []
        while len(chunks) < 2 and time.monotonic() < deadline:
            t.wait_readable(0.05)
            chunks += t.read_chunks()
        assert chunks == [b"one", b"two"]  # datagram boundaries kept; the other sender's never delivered
        assert t.rx_bytes == 6
    finally:
        t.close()
        peer.close()
        other.close()


def test_udpout_beyond_loopback_needs_an_explicit_bind_and_unknown_schemes_are_refused(monkeypatch):
    with pytest.raises(HalError, match="beyond loopback; add \\?bind=ADDR"):
        open_transport("udpout:192.0.2.7:14550")
    assert parse_url("udpout:192.0.2.7:14550?bind=0.0.0.0").bind == "0.0.0.0"  # deliberate: accepted (not opened)
    peer = stranger()
    t = open_transport(f"udpout:{LOOPBACK}:{peer.getsockname()[1]}?bind={LOOPBACK}:0")
    assert t.local_address[0] == LOOPBACK
    t.close()
    peer.close()
    opened = []
    monkeypatch.setattr("hal.wire.transport.SerialTransport.__init__", lambda self, *a, **k: opened.append(a))
    for url, says in (("foo:bar", "unknown scheme 'foo'"), ("sim", "nor a device path"),
                      ("udpin:127.0.0.1:1?bind=x", "only option"), ("serial:", "no serial device")):
        with pytest.raises(HalError, match=says):
            open_transport(url)
    with pytest.raises(HalError, match="scheme 'tcp' is not offered here"):
        open_transport("tcp:127.0.0.1:5760", ("udpout", "udpin"))
    assert opened == []
    open_transport("/dev/ttyMAVLINK_MISSING,57600")
    open_transport("serial:/dev/ttyUSB7")
    assert opened == [("/dev/ttyMAVLINK_MISSING", 57600, "/dev/ttyMAVLINK_MISSING,57600"),
                      ("/dev/ttyUSB7", 921600, "serial:/dev/ttyUSB7")]
    assert LINK_SCHEMES == ("udpout", "udpin", "tcp", "serial")


def test_the_reader_parses_each_datagram_on_its_own_and_a_stream_across_reads():
    frame = bytes(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3).pack(mavlink.MAVLink(None, 255, 190)))
    datagrams = MavlinkReader(datagrams=True)
    for junk in JUNK:
        bad = datagrams.messages(junk)
        assert bad and all(m.get_type() == "BAD_DATA" for m in bad)
        assert [m.get_type() for m in datagrams.messages(frame)] == ["HEARTBEAT"]
    stream = MavlinkReader(datagrams=False)
    assert stream.messages(frame[:7]) == [] and [m.get_type() for m in stream.messages(frame[7:])] == ["HEARTBEAT"]


# -- the ground-station link -------------------------------------------------------------------------------------------
def test_junk_datagrams_never_swallow_the_next_signed_command():
    gcs, accepted = FakeGroundStation(), []
    link = link_to(gcs, accepted)
    try:
        assert link.transport.local_address[0] == LOOPBACK
        for i in range(20):
            gcs.send(JUNK[i % len(JUNK)])
            gcs.send(gcs.frame(gcs.pause(resume=bool(i % 2))))
        assert gcs.wait(lambda: len(accepted) == 20)
        assert accepted == ["pause", "resume"] * 10 and link.rx_errors >= 20 and not link.rejections
    finally:
        link.close()
        gcs.close()


def test_a_signed_command_from_another_sender_is_never_heard():
    gcs, accepted = FakeGroundStation(), []
    link = link_to(gcs, accepted)
    other = stranger()
    try:
        for _ in range(5):
            other.sendto(gcs.frame(gcs.abort()), gcs.vehicle)  # fresh and correctly signed, from the wrong address
        gcs.send(gcs.frame(gcs.pause(resume=False)))
        assert gcs.wait(lambda: accepted == ["pause"])
        time.sleep(0.1)
        assert accepted == ["pause"] and link.transport.rx_bytes == len(gcs.frame(gcs.pause(resume=False)))
    finally:
        link.close()
        gcs.close()
        other.close()


def test_signing_timestamps_outlive_the_process_so_a_captured_command_is_a_replay(tmp_path):
    state = tmp_path / "signing.json"
    gcs, accepted = FakeGroundStation(), []
    captured = gcs.frame(gcs.pause(resume=False))
    first = link_to(gcs, accepted, state_path=state)
    try:
        gcs.send(captured)
        assert gcs.wait(lambda: accepted == ["pause"])
        sent_until = first.mav.signing.timestamp
    finally:
        first.close()
    saved = json.loads(state.read_text())
    assert saved["key_id"] == key_id(KEY) and KEY.hex() not in state.read_text()
    assert saved["rx"] == {"0:255:190": gcs.timestamp} and saved["tx"]["0"] >= sent_until
    gcs.vehicle = None
    second = link_to(gcs, accepted, state_path=state)  # a new process with the same key, well within 60 s
    try:
        assert second.mav.signing.timestamp > saved["tx"]["0"]  # and its own frames continue, never repeat
        gcs.send(captured)
        assert gcs.wait(lambda: second.rejections == {"replay": 1})
        gcs.send(gcs.frame(gcs.pause(resume=True)))
        assert gcs.wait(lambda: accepted == ["pause", "resume"])
    finally:
        second.close()
    gcs.vehicle = None
    in_memory = link_to(gcs, accepted)  # without a state file the same capture would get through
    try:
        gcs.send(captured)
        assert gcs.wait(lambda: accepted == ["pause", "resume", "pause"])
    finally:
        in_memory.close()
        gcs.close()


def test_a_broken_or_foreign_state_file_is_a_one_line_error(tmp_path):
    state = tmp_path / "signing.json"
    for text, says in (("{not json", "unreadable signing state"),
                       (json.dumps({"key_id": key_id(bytes(32)), "rx": {}, "tx": {}}), "another key"),
                       (json.dumps({"key_id": key_id(KEY), "rx": {"1:2": 5}, "tx": {}}), "LINK:SYSTEM:COMPONENT")):
        state.write_text(text)
        with pytest.raises(ValueError, match=says) as caught:
            GroundStationLink(f"udpout:{LOOPBACK}:9", KEY, lambda c, s: None, state_path=state)
        assert str(state) in str(caught.value) and "\n" not in str(caught.value)


def test_key_files_and_the_default_state_path(tmp_path, monkeypatch):
    key = tmp_path / "key"
    key.write_text("5a" * 32 + "\n")
    assert key_from_file(key) == bytes([0x5A] * 32)
    key.write_text("weiss-scaramuzza-siegwart-2011\n")
    assert key_from_file(key) == KEY == key_from_passphrase("weiss-scaramuzza-siegwart-2011")
    for text, says in (("", "empty"), ("\n \n", "empty"), ("too short", "9 characters is too short"),
                       ("c0ffee" * 7, "42 hex characters")):
        key.write_text(text)
        with pytest.raises(ValueError, match=says):
            key_from_file(key)
    key.write_bytes(b"\xff\xfe\x00")
    with pytest.raises(ValueError, match="not text"):
        key_from_file(key)
    with pytest.raises(ValueError, match="cannot read the key file"):
        key_from_file(tmp_path / "missing")
    monkeypatch.setenv("XDG_STATE_HOME", str(tmp_path / "state"))
    assert default_state_path(KEY) == tmp_path / "state" / "mav-executive" / f"signing-{key_id(KEY)}.json"
    assert default_state_path(KEY) != default_state_path(bytes(32))


# -- the MAVLink backend's receive path ----------------------------------------------------------------------------------
def emulated(seed: int = 5) -> MavlinkBackend:
    b = MavlinkBackend(MavlinkParams(autopilot="px4"), seed=seed)
    advance(b, 0.2)
    return b


def from_vehicle(b: MavlinkBackend, msg) -> bytes:
    """A frame as the emulated autopilot (system 1, component 1) would send it."""
    return bytes(msg.pack(mavlink.MAVLink(None, 1, 1)))


def test_the_backend_parses_each_datagram_on_its_own_from_loopback():
    b = emulated()
    try:
        assert b.transport.local_address[0] == LOOPBACK
        for i, junk in enumerate(JUNK):
            b.peer.transport.write(junk)
            b.peer.transport.write(from_vehicle(b, mavlink.MAVLink_command_ack_message(4200 + i, 0, 0, 0, 1, 191)))
        before = b.stats.rx_errors
        advance(b, 0.05)
        assert all(4200 + i in b.telemetry.acks for i in range(len(JUNK)))
        assert b.stats.rx_errors - before >= len(JUNK) and b.read().link.connected
    finally:
        b.close()


def test_non_finite_attitude_and_imu_are_dropped_and_counted_at_the_hal_edge():
    b = emulated()
    nan, inf = math.nan, math.inf
    try:
        before = b.read().link.rx_errors
        for msg in (mavlink.MAVLink_attitude_message(10_000, nan, 0.0, 0.0, 0.0, 0.0, 0.0),
                    mavlink.MAVLink_attitude_message(10_001, 0.0, 0.0, inf, 0.0, 0.0, 0.0),
                    mavlink.MAVLink_highres_imu_message(10_002_000, -inf, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F),
                    mavlink.MAVLink_highres_imu_message(10_003_000, 0, 0, -9.8, 0, nan, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F)):
            b.peer.transport.write(from_vehicle(b, msg))
            advance(b, 0.01)
            batch = b.read()
            assert batch.attitude is None or all(map(math.isfinite, (batch.attitude.roll_rad, batch.attitude.pitch_rad,
                                                                      batch.attitude.yaw_rad)))
            assert all(math.isfinite(v) for s in batch.imu for v in (*s.accel_H, *s.gyro_H))
            assert b.telemetry.yaw_reported is not None and math.isfinite(b.telemetry.yaw_reported)
        assert b.stats.bad_values == 4 and batch.link.rx_errors - before >= 4 and batch.link.connected
    finally:
        b.close()


# -- fuzz ------------------------------------------------------------------------------------------------------------------
def mutate(frame: bytes, rng: np.random.Generator) -> bytes:
    """One corruption of a frame: bit flips, a cut, a tail, a new length byte, junk before it, random bytes."""
    data = bytearray(frame)
    kind = int(rng.integers(7))
    if kind == 0:
        for _ in range(int(rng.integers(1, 4))):
            i = int(rng.integers(len(data)))
            data[i] ^= 1 << int(rng.integers(8))
    elif kind == 1:
        del data[int(rng.integers(len(data))):]
    elif kind == 2:
        data += rng.integers(0, 256, int(rng.integers(1, 40)), dtype=np.uint8).tobytes()
    elif kind == 3 and len(data) > 1:
        data[1] = int(rng.integers(256))
    elif kind == 4:
        data[:0] = rng.choice(JUNK + (rng.integers(0, 256, 5, dtype=np.uint8).tobytes(),))
    elif kind == 5:
        data = data + frame
    else:
        data = bytearray(rng.integers(0, 256, int(rng.integers(0, 300)), dtype=np.uint8).tobytes())
    return bytes(data)


def fuzz_ground_station(count: int, seed: int = 20260) -> Counter:
    """`count` corrupted datagrams (of replayed, wrongly signed and unsigned commands), each followed by a fresh
    correctly signed command, through GroundStationLink.receive: the tally of both."""
    rng = np.random.default_rng(seed)
    gcs, accepted = FakeGroundStation(), []
    link = link_to(gcs, accepted)
    tally = new_tally()
    try:
        seen = [gcs.frame(gcs.pause(resume=False))]
        link.receive(seen[0])
        bases = seen + [gcs.frame(gcs.abort(), key=key_from_passphrase("not the key")), gcs.frame(gcs.abort(), key=None),
                        gcs.frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3))]
        for i in range(count):
            datagram = mutate(bases[int(rng.integers(len(bases)))], rng)
            _tally_one(link, datagram, accepted, tally)
            good = len(accepted)
            link.receive(gcs.frame(gcs.pause(resume=bool(i % 2))))
            tally["good command accepted after it"] += len(accepted) - good
    finally:
        link.close()
        gcs.close()
    return tally


def _errors(link: GroundStationLink) -> int:
    return link.rx_errors + sum(link.verifier.rejected.values()) + link.ignored


def _tally_one(link: GroundStationLink, datagram: bytes, accepted: list, tally: Counter) -> None:
    errors, commands = _errors(link), len(accepted)
    t0 = time.perf_counter()
    try:
        link.receive(datagram)
    except Exception:  # noqa: BLE001 - counted: the figure must be 0
        tally["traceback"] += 1
    timed(tally, t0)
    tally["tried"] += 1
    if len(accepted) > commands:
        tally["accepted"] += 1
    elif _errors(link) > errors:
        tally["clean error"] += 1
    else:
        tally["empty datagram" if not datagram else "ignored (valid, harmless)"] += 1


def fuzz_backend(count: int, seed: int = 20261) -> Counter:
    """`count` corrupted or non-finite datagrams from the emulated autopilot's own address into the MAVLink
    backend, one per lockstep step: the tally, and whether anything non-finite came out of read()."""
    rng = np.random.default_rng(seed)
    b = emulated(seed=9)
    nan = (math.nan, math.inf, -math.inf)
    tally = new_tally()
    try:
        for i in range(count):
            v = nan[i % 3]
            base = (mavlink.MAVLink_attitude_message(i, 0.1, v, 0.0, 0.0, 0.0, 0.0),
                    mavlink.MAVLink_highres_imu_message(i * 1000, v, 0, -9.8, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x3F),
                    mavlink.MAVLink_heartbeat_message(2, 12, 0x81, 0, 4, 3),
                    mavlink.MAVLink_sys_status_message(0, 0, 0, 500, 12100, -1, -1, 0, 0, 0, 0, 0, 0))
            frame = from_vehicle(b, base[int(rng.integers(len(base)))])
            datagram = frame if rng.random() < 0.2 else mutate(frame, rng)
            errors = b.stats.rx_errors
            t0 = time.perf_counter()
            try:
                b.peer.transport.write(datagram)
                advance(b, 0.005)
                batch = b.read()
            except Exception:  # noqa: BLE001 - counted: the figure must be 0
                tally["traceback"] += 1
                continue
            timed(tally, t0)
            tally["tried"] += 1
            tally["clean error" if b.stats.rx_errors > errors else "accepted"] += 1
            values = [v for s in batch.imu for v in (*s.accel_H, *s.gyro_H)]
            if batch.attitude is not None:
                values += [batch.attitude.roll_rad, batch.attitude.pitch_rad, batch.attitude.yaw_rad]
            tally["non-finite passed on"] += not all(map(math.isfinite, values))
        tally["connected at the end"] = int(b.read().link.connected)
    finally:
        b.close()
    return tally


def fuzz_asctec(count: int, seed: int = 20262) -> Counter:
    """`count` corrupted chunks through each AscTec stream parser (both directions, LL and HL); accepted: no
    error event (valid frames, or bytes kept for the next read)."""
    rng = np.random.default_rng(seed)
    frames = [ll.encode_frame(d, bytes(ll.payload_sizes(d)[0])) for d in (ll.PD_LLSTATUS, ll.PD_IMUCALCDATA,
                                                                          ll.PD_RCDATA)]
    frames += [ll.encode_ack(ll.PD_CTRLINPUT), ll.encode_poll(0x0005), ll.encode_estop()]
    frames += [hl.encode_device_frame(hl.PACKET_IMU, bytes(30)), hl.encode_host_frame(hl.PACKET_MOTORS, b"\x01")]
    parsers = [ll.ReplyParser(), ll.CommandParser(), hl.DeviceFrameParser(), hl.HostFrameParser()]
    tally = new_tally()
    for _ in range(count):
        chunk = mutate(frames[int(rng.integers(len(frames)))], rng)
        for parser in parsers:
            t0 = time.perf_counter()
            try:
                events = parser.feed(chunk)
            except Exception:  # noqa: BLE001 - counted: the figure must be 0
                tally["traceback"] += 1
                continue
            timed(tally, t0)
            tally["tried"] += 1
            tally["clean error" if any(isinstance(e, ll.RxError) for e in events) else "accepted"] += 1
    return tally


def test_fuzzed_datagrams_on_the_ground_station_link_raise_nothing_and_hide_no_command():
    tally = fuzz_ground_station(3000)
    assert tally["tried"] == 3000 and tally["traceback"] == tally["hang"] == tally["accepted"] == 0
    assert tally["good command accepted after it"] == 3000 and tally["clean error"] > 2900


def test_fuzzed_datagrams_from_a_stranger_are_never_even_read():
    rng = np.random.default_rng(20263)
    gcs, accepted = FakeGroundStation(), []
    link = link_to(gcs, accepted)
    other = stranger()
    try:
        for _ in range(500):
            other.sendto(mutate(gcs.frame(gcs.abort()), rng), gcs.vehicle)
        other.sendto(gcs.frame(gcs.abort()), gcs.vehicle)
        gcs.send(gcs.frame(gcs.pause(resume=False)))
        assert gcs.wait(lambda: accepted == ["pause"])
        assert link.rx_errors == 0 and not link.verifier.rejected and link._thread.is_alive()
    finally:
        link.close()
        gcs.close()
        other.close()


def test_fuzzed_datagrams_on_the_mavlink_backend_raise_nothing_and_pass_no_non_finite_value():
    tally = fuzz_backend(600)
    assert tally["tried"] == 600 and tally["traceback"] == tally["hang"] == tally["non-finite passed on"] == 0
    assert tally["accepted"] > 50  # the unharmed finite frames still get through
    assert tally["clean error"] > 400 and tally["connected at the end"] == 1


def test_fuzzed_bytes_on_the_asctec_parsers_raise_nothing():
    tally = fuzz_asctec(5000)
    assert tally["tried"] == 4 * 5000 and tally["traceback"] == tally["hang"] == 0 and tally["clean error"] > 5000


def main(argv: list[str]) -> int:
    """``fuzz N``: the fuzz figures for N datagrams per target, as one JSON object on the last line."""
    count = int(argv[1]) if len(argv) > 1 else 20_000
    logging.getLogger("executive.gcs").setLevel(logging.ERROR)  # thousands of rejections, each logged
    logging.getLogger("hal").setLevel(logging.ERROR)
    t0 = time.perf_counter()
    figures = {"ground_station": fuzz_ground_station(count), "mavlink_backend": fuzz_backend(count // 4),
               "asctec_parsers": fuzz_asctec(count)}
    for name, tally in figures.items():
        print(f"{name}: " + ", ".join(f"{k} {v}" for k, v in sorted(tally.items())))
    print(json.dumps({"wall_s": round(time.perf_counter() - t0, 1), **{k: dict(v) for k, v in figures.items()}}))
    return 0


if __name__ == "__main__" and sys.argv[1:2] == ["fuzz"]:
    sys.exit(main(sys.argv[1:]))
