"""The AscTec backend: codecs on the protocol notes' byte fixtures, the pty emulator, the HAL contract, link faults.

Every random source is seeded: the emulator and the simulator from the backend's seed, the
bit-error tests from fixed numpy generators.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from executive import plugins
from executive.flight import run_mission
from hal.asctec import codec_hl as hl
from hal.asctec import codec_ll as ll
from hal.asctec import scaling
from hal.asctec.backend import AscTecBackend
from hal.asctec.crc import CHECK_VALUE, crc16
from hal.asctec.emulator import Emulator
from hal.asctec.params import HL_IMU_SIZES, AscTecParams, EmulatorParams
from hal.asctec.scaling import ThrustCurve
from hal.asctec.session import AscTecLinkStats, LlSession
from hal.backend import HalError, NotSupported, WallClock
from hal.sim.backend import SimBackend
from hal.simparams import FaultSpec, SimParams
from hal.types import AttitudeCommand
from hal.vehicle import VehicleParams
from hal.wire.transport import SerialTransport
from hal.world import World
from tests.hal_contract import LinkContract, advance, fly, tilted_flight_against_truth
from tests.link_flights import (assert_the_failsafe_lands_within_half_a_second, executive_on,
                                fly_and_kill_the_link_in_hover)
from tests.shipped import mocap_mission

ROOT = Path(__file__).resolve().parents[1]
EMAV = ROOT / "missions" / "emav_window.yaml"
TRANSPORTS = ("ll", "hl")


def backend(transport: str = "ll", seed: int = 3, **params) -> AscTecBackend:
    emulator = params.pop("emulator", EmulatorParams())
    return AscTecBackend(AscTecParams(transport=transport, emulator=emulator, **params), seed=seed)


# -- the HAL contract, on both transports and every firmware variant ------------------------------------
class TestAscTecLlContract(LinkContract):
    """The LL backend set to the LL generation the emulated vehicle runs."""

    @pytest.fixture(params=tuple(scaling.LL_FIRMWARES))
    def variant(self, request):
        return request.param

    def make_backend(self, variant=None):
        return backend("ll", ll_firmware=variant, emulator=EmulatorParams(ll_firmware=variant))


class TestAscTecHlContract(LinkContract):
    """The HL backend with its default (HLI_IMU by length) against each HL firmware's layout."""

    @pytest.fixture(params=HL_IMU_SIZES)
    def variant(self, request):
        return request.param

    def make_backend(self, variant=None):
        return backend("hl", emulator=EmulatorParams(hl_imu_bytes=variant))


# -- CRC ------------------------------------------------------------------------------------------------
def _crc_update_c(crc: int, byte: int) -> int:
    """The routine of AscTec's manual, ported line by line (8-bit `data`, hence the masks)."""
    data = (byte ^ (crc & 0xFF)) & 0xFF
    data = (data ^ (data << 4)) & 0xFF
    return ((((data << 8) | ((crc >> 8) & 0xFF)) ^ (data >> 4) ^ (data << 3)) & 0xFFFF)


def test_crc_matches_the_check_value_and_the_manuals_routine():
    assert crc16(b"123456789") == CHECK_VALUE == 0x9DB8
    rng = np.random.default_rng(11)
    for n in list(range(0, 12)) + [int(v) for v in rng.integers(12, 300, 40)]:
        data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
        expected = 0xFF
        for byte in data:
            expected = _crc_update_c(expected, byte)
        assert crc16(data) == expected
        assert crc16(data[n // 2:], crc16(data[:n // 2])) == expected  # chained over two buffers


# -- LL codec -------------------------------------------------------------------------------------------
def test_ctrl_input_encodes_to_the_protocol_notes_fixture():
    cmd = ll.CtrlInput(pitch=100, roll=-50, yaw=0, thrust=2000, ctrl=0x0F)
    wire = bytes.fromhex("3e2a3e6469" "6400" "ceff" "0000" "d007" "0f00" "bbb2")
    assert ll.encode_ctrl_input(cmd) == wire
    assert cmd.expected_chksum & 0xFFFF == 0xB2BB
    assert ll.CtrlInput.checksum_of(0, 0, 0, 0, 0b1100) == 0b1100 - 21846  # CCNY's "- 21846" form
    (event,) = ll.CommandParser().feed(wire)
    assert isinstance(event, ll.Control) and event.cmd.checksum_ok and event.cmd.range_error() is None
    assert (event.cmd.pitch, event.cmd.roll, event.cmd.thrust, event.cmd.ctrl) == (100, -50, 2000, 0x0F)


def test_ll_command_strings_ack_and_frame_layout():
    assert ll.encode_poll(ll.REQ_LL_STATUS | ll.REQ_IMU_CALCDATA | ll.REQ_RC_DATA) == b">*>p\x0d\x00"
    assert ll.encode_ack(ll.PD_CTRLINPUT) == b">a\x17a<"
    assert ll.encode_estop() == b">*>me"
    assert (ll.LlStatus.size(), ll.ImuCalcData.size(), ll.RcData.size()) == (16, 92, 33)
    status = ll.LlStatus(battery_voltage_1=11900, cpu_load=1000, flying=1, motors_on=1, flightMode=97)
    payload = status.pack()
    frame = ll.encode_frame(ll.PD_LLSTATUS, payload)
    assert frame[:3] == b">*>" and frame[3:5] == b"\x10\x00" and frame[5] == 0x02
    assert frame[6:22] == payload and frame[22:24] == crc16(payload).to_bytes(2, "little") and frame[-3:] == b"<#<"
    assert len(frame) == len(payload) + 11
    events = ll.ReplyParser().feed(frame + ll.encode_ack(0x17))
    assert events == [ll.Frame(ll.PD_LLSTATUS, payload), ll.Ack(0x17)]
    assert ll.LlStatus.unpack(events[0].payload) == status


def test_every_ll_struct_round_trips_through_a_frame():
    values = {ll.PD_LLSTATUS: ll.LlStatus(12000, 0, 0, 1000, 1, -3, 1, 1, 97, 42),
              ll.PD_IMUCALCDATA: ll.ImuCalcData(*range(-13, 13)),
              ll.PD_RCDATA: ll.RcData(tuple(range(100, 116)), 1)}
    parser = ll.ReplyParser()
    for descriptor, value in values.items():
        (frame,) = parser.feed(ll.encode_frame(descriptor, value.pack()))
        assert ll.STRUCTS[descriptor].unpack(frame.payload) == value


def _flipped(frame: bytes, bit: int) -> bytes:
    out = bytearray(frame)
    out[bit // 8] ^= 1 << (bit % 8)
    return bytes(out)


def test_every_single_bit_error_in_an_ll_frame_is_rejected_and_the_stream_recovers():
    bad = ll.encode_frame(ll.PD_LLSTATUS, ll.LlStatus(11111, flightMode=97).pack())
    good_payload = ll.LlStatus(12222, flightMode=97).pack()
    good = ll.encode_frame(ll.PD_LLSTATUS, good_payload) * 10
    for bit in range(len(bad) * 8):
        events = ll.ReplyParser().feed(_flipped(bad, bit) + good)
        frames = [e for e in events if isinstance(e, ll.Frame)]
        known = [f for f in frames if f.descriptor in ll.STRUCTS]
        assert known == [ll.Frame(ll.PD_LLSTATUS, good_payload)] * 10, bit
        # The LL's CRC covers the payload only: a flipped descriptor survives as an unknown packet.
        assert any(isinstance(e, ll.RxError) for e in events) or len(frames) == 11, bit


def test_every_single_bit_error_in_an_hl_frame_is_rejected_and_the_stream_recovers():
    bad = hl.encode_device_frame(hl.PACKET_IMU, hl.HliImu(timestamp=1, acc_z=1000).pack())
    good_payload = hl.HliImu(timestamp=2, acc_z=1000).pack()
    good = hl.encode_device_frame(hl.PACKET_IMU, good_payload) * 10
    for bit in range(len(bad) * 8):
        events = hl.DeviceFrameParser().feed(_flipped(bad, bit) + good)
        packets = [e for e in events if isinstance(e, hl.Packet)]
        assert packets == [hl.Packet(hl.PACKET_IMU, good_payload)] * 10, bit
        assert any(isinstance(e, ll.RxError) for e in events), bit


# -- HL codec ---------------------------------------------------------------------------------------------
def test_hl_frames_encode_to_the_protocol_notes_fixtures():
    control = hl.encode_packet(hl.HliCmdLl(x=0, y=0, yaw=0, z=2048))
    assert control == bytes.fromhex("612a3e" "08" "06" "00" "0000" "0000" "0000" "0008" "2c44")
    ack = hl.encode_device_frame(hl.PACKET_ACK, hl.HliAck(0x05).pack())
    assert ack == bytes.fromhex("ff09" "01" "11" "05" "2424")
    assert (hl.HliImu.size(), hl.HliStatus.size(), hl.HliRcData.size(), hl.HliCmdLl.size()) == (32, 46, 24, 8)
    (packet,) = hl.HostFrameParser().feed(hl.encode_packet(hl.HliMotors(1), flag=0x05))
    assert (packet.packet_id, packet.flag, packet.decode()) == (hl.PACKET_MOTORS, 0x05, hl.HliMotors(1))


# -- scaling -----------------------------------------------------------------------------------------------
def test_si_to_counts_follows_the_stick_scales_and_clamps():
    assert scaling.angle_to_stick(math.radians(51.175)) == 2047
    assert scaling.angle_to_stick(math.radians(80.0)) == 2047
    assert scaling.angle_to_stick(math.radians(-2.5)) == -100  # 0.025 deg per count
    assert scaling.yaw_rate_to_stick(math.radians(120.0)) == 1000  # 0.12 deg/s per count
    assert scaling.yaw_rate_to_stick(math.radians(-300.0)) == -1700  # never a motor gesture
    curve = ThrustCurve()
    for counts in range(0, 4096, 97):
        assert abs(curve.counts_for(curve.newtons_at(counts)) - counts) <= 1
    assert curve.counts_for(-1.0) == 0 and curve.counts_for(1e3) == 4095
    cmd = (0.1, -0.2, 0.5, 12.0)  # roll, pitch, yaw rate, thrust
    ll_counts = scaling.ll_command_counts(*cmd, curve)
    roll, pitch, rate, thrust = scaling.ll_command_si(*ll_counts, curve)
    assert roll == pytest.approx(0.1, abs=math.radians(0.0125)) and pitch == pytest.approx(-0.2, abs=math.radians(0.0125))
    assert rate == pytest.approx(0.5, abs=math.radians(0.06)) and thrust == pytest.approx(12.0, abs=0.01)
    # Both transports put the same sticks on the LL (the HL firmware's writeCommand(x, -y, -yaw, z)).
    assert scaling.hl_to_ll_command(*scaling.hl_command_counts(*cmd, curve)) == ll_counts


@pytest.mark.parametrize("firmware", tuple(scaling.LL_FIRMWARES))
def test_telemetry_counts_convert_to_si_in_the_body_frame(firmware):
    axes = scaling.LL_FIRMWARES[firmware]
    f_rest = (0.0, 0.0, -9.81)
    assert scaling.ll_acc_counts(*f_rest, axes) == (0, 0, -10000)
    accel, gyro, angles = (0.3, -0.2, -9.7), (0.1, -0.05, 0.4), (0.05, -0.1, 3.0)
    assert scaling.ll_acc_si(*scaling.ll_acc_counts(*accel, axes), axes) == pytest.approx(accel, abs=1e-3)
    assert scaling.ll_rates_si(*scaling.ll_rates_counts(*gyro, axes), axes) == pytest.approx(gyro, abs=3e-4)
    assert scaling.ll_angles_si(*scaling.ll_angles_counts(*angles, axes), axes) == pytest.approx(angles, abs=2e-5)
    c = scaling.hl_imu_counts(accel, gyro, *angles)
    a2, g2, ang2 = scaling.hl_imu_si(c[0:3], c[3:6], *c[6:9])
    assert a2 == pytest.approx(accel, abs=0.01) and g2 == pytest.approx(gyro, abs=3e-4)
    assert ang2 == pytest.approx(angles, abs=2e-4)
    assert scaling.hl_imu_counts(f_rest, (0, 0, 0), 0, 0, 0)[2] == 1000  # specific force, +1 g up in ENU


# What ETH's HL firmware does with the LL's data to make HLI_IMU (ENU), per LL generation, sign by sign:
# (acc x, y, z), (rate roll, pitch, yaw), (angle roll, pitch) in asctec_hl_firmware/sdk.c sendImuData.
ETH_SENDIMUDATA_SIGNS = {
    "pre2012": ((-1, -1, -1), (-1, 1, -1), (-1, 1)),  # before 986cabe: acc_x = -LL.acc_x, ang_roll = -LL.angle_roll
    "from2012": ((1, -1, -1), (1, -1, -1), (1, -1)),  # @c132196, "LL firmware 2012 is NED now"
}


@pytest.mark.parametrize("firmware", tuple(scaling.LL_FIRMWARES))
def test_the_ll_sign_tables_are_what_eths_hl_firmware_undoes_for_each_generation(firmware):
    """Our LL counts, turned into ENU the way sdk.c does for that generation, have the signs of our HL counts."""
    axes = scaling.LL_FIRMWARES[firmware]
    acc_signs, rate_signs, angle_signs = ETH_SENDIMUDATA_SIGNS[firmware]
    accel, gyro, (roll, pitch, yaw) = (0.4, -0.3, -9.6), (0.2, -0.15, 0.25), (0.07, -0.05, 1.0)
    acc_ll = scaling.ll_acc_counts(*accel, axes)
    nick_rate, roll_rate, yaw_rate = scaling.ll_rates_counts(*gyro, axes)
    nick, roll_c, _ = scaling.ll_angles_counts(roll, pitch, yaw, axes)
    hl = scaling.hl_imu_counts(accel, gyro, roll, pitch, yaw)
    via_firmware = ([s * a for s, a in zip(acc_signs, acc_ll)]
                    + [s * r for s, r in zip(rate_signs, (roll_rate, nick_rate, yaw_rate))]
                    + [s * a for s, a in zip(angle_signs, (roll_c, nick))])
    assert np.sign(via_firmware).tolist() == np.sign(hl[:8]).tolist()


def test_a_2012_ll_frame_reads_in_the_body_frame_by_default():
    """IMU_CALCDATA as the 2012 LL sends it (body FRD): +5 deg roll, +3 deg nick, +0.05 g on x at rest."""
    frame = ll.encode_frame(ll.PD_IMUCALCDATA, ll.ImuCalcData(
        angle_nick=3000, angle_roll=5000, angle_yaw=90000, angvel_nick=648, angvel_roll=-324,
        acc_x_calib=500, acc_y_calib=-870, acc_z_calib=-9950, height_reference=1234).pack())
    session = LlSession(AscTecParams(), None, AscTecLinkStats())
    session.on_bytes(frame, 1.0)
    ((sample,), att, (baro,)) = session.imu, session.attitude, session.baro
    assert (att.roll_rad, att.pitch_rad, att.yaw_rad) == pytest.approx(np.radians((5.0, 3.0, 90.0)))
    assert sample.gyro_H == pytest.approx((math.radians(-5.0), math.radians(10.0), 0.0))
    assert sample.accel_H == pytest.approx((500 * 9.81e-4, -870 * 9.81e-4, -9950 * 9.81e-4))  # 1/10000 g
    assert baro.altitude_m == 1.234 and baro.t_s == sample.t_s


# -- the emulator, driven byte by byte ----------------------------------------------------------------------
class RawHost:
    """A bare host on the emulator's pty: write bytes, run one lockstep step, get the reply bytes."""

    def __init__(self, transport: str = "ll", **emulator) -> None:
        self.emu = Emulator(transport, EmulatorParams(**emulator), VehicleParams(), World(), 5, ThrustCurve())
        self.port = SerialTransport(self.emu.port_path, 230400)

    def step(self, send: bytes = b"", dt_s: float = 0.01) -> bytes:
        if send:
            self.port.write(send)
        self.emu.step_to(self.emu.time_s + dt_s, host_tx_bytes=self.port.tx_bytes)
        return self.port.read_until_total(self.emu.tx_bytes, 2.0)

    def hold(self, message: bytes, seconds: float, every_s: float = 0.1) -> bytes:
        """Resend a message every `every_s` for `seconds` (a stick held in place)."""
        out = b""
        for i in range(round(seconds / 0.01)):
            out += self.step(message if i % round(every_s / 0.01) == 0 else b"")
        return out

    def status(self) -> ll.LlStatus:
        frames = [e for e in ll.ReplyParser().feed(self.step(ll.encode_poll(ll.REQ_LL_STATUS)))
                  if isinstance(e, ll.Frame)]
        return ll.LlStatus.unpack(frames[-1].payload)

    def close(self) -> None:
        self.port.close()
        self.emu.close()


@pytest.fixture
def raw_ll():
    host = RawHost("ll")
    yield host
    host.close()


GESTURE = ll.encode_ctrl_input(ll.CtrlInput(0, 0, -2047, 0, ll.CTRL_YAW | ll.CTRL_THRUST))
NEUTRAL = ll.encode_ctrl_input(ll.CtrlInput(0, 0, 0, 0, ll.CTRL_ATTITUDE_THRUST))


def test_emulator_answers_a_poll_with_one_valid_frame_per_bit_in_bit_order(raw_ll):
    events = ll.ReplyParser().feed(raw_ll.step(ll.encode_poll(0x000D)))
    assert [e.descriptor for e in events] == [ll.PD_LLSTATUS, ll.PD_IMUCALCDATA, ll.PD_RCDATA]
    status, imu, rc = (ll.STRUCTS[e.descriptor].unpack(e.payload) for e in events)
    assert status.flightMode == ll.FLIGHTMODE_ACC | ll.FLIGHTMODE_SERIAL_ENABLED and not status.motors_on
    assert imu.acc_z_calib == pytest.approx(-10000, abs=150) and rc.serial_switch_on and rc.lock == 1
    reply = raw_ll.step(NEUTRAL)
    assert reply == b">a\x17a<"  # a correct command is acknowledged...
    assert raw_ll.status().flightMode == 97  # ..."SERIAL LINK ACTIVE"


def test_emulator_refuses_bad_checksums_and_out_of_range_commands(raw_ll):
    bad_sum = bytearray(NEUTRAL)
    bad_sum[-1] ^= 0x01
    assert raw_ll.step(bytes(bad_sum)) == b""  # no ack
    assert raw_ll.status().chksum_error == 1
    too_much = ll.CtrlInput(0, 0, 0, 5000, ll.CTRL_ATTITUDE_THRUST)
    assert raw_ll.step(ll.encode_ctrl_input(too_much)) == b""  # checksum right, value out of range
    assert raw_ll.emu.core.range_errors == 1 and raw_ll.emu.core.serial_cmd is None


def test_motors_start_and_stop_only_on_the_held_gesture(raw_ll):
    raw_ll.hold(GESTURE, 0.3)
    raw_ll.step(NEUTRAL)
    assert not raw_ll.status().motors_on  # held too briefly
    raw_ll.hold(GESTURE, 0.7)
    assert raw_ll.status().motors_on and raw_ll.emu.sim.armed
    raw_ll.hold(GESTURE, 1.0)
    assert raw_ll.status().motors_on  # holding on does not toggle back: the sticks must be released
    flying_full_yaw = ll.encode_ctrl_input(ll.CtrlInput(0, 0, -2047, 1500, ll.CTRL_ATTITUDE_THRUST))
    raw_ll.hold(flying_full_yaw, 1.0)
    assert raw_ll.status().motors_on  # full yaw with thrust up is a yaw command, not the gesture
    raw_ll.step(ll.encode_ctrl_input(ll.CtrlInput(0, 0, 0, 0, ll.CTRL_ATTITUDE_THRUST)))
    raw_ll.hold(GESTURE, 0.7)
    assert not raw_ll.status().motors_on and not raw_ll.emu.sim.armed


def test_axes_without_their_ctrl_bit_stay_on_the_rc_sticks(raw_ll):
    raw_ll.hold(GESTURE, 0.7)
    raw_ll.step(NEUTRAL)
    assert raw_ll.status().motors_on
    sim = raw_ll.emu.sim
    no_thrust_bit = ll.encode_ctrl_input(ll.CtrlInput(0, 0, 0, 3000, ll.CTRL_PITCH | ll.CTRL_ROLL | ll.CTRL_YAW))
    raw_ll.hold(no_thrust_bit, 1.0)
    assert sim.on_ground  # thrust stays with the safety pilot, whose stick is down on the ground
    with_thrust_bit = ll.encode_ctrl_input(ll.CtrlInput(0, 0, 0, 3000, ll.CTRL_ATTITUDE_THRUST))
    raw_ll.hold(with_thrust_bit, 1.0)
    assert not sim.on_ground


def test_without_the_serial_switch_commands_are_acked_but_not_applied():
    host = RawHost("ll", serial_switch_on=False)
    try:
        replies = host.hold(GESTURE, 1.0)
        assert replies.count(b">a\x17a<") == 10
        status = host.status()
        assert not status.motors_on and not status.flightMode & ll.FLIGHTMODE_SERIAL_ENABLED
        host.emu.set_serial_switch(True)
        host.hold(GESTURE, 0.7)
        assert host.status().motors_on
    finally:
        host.close()


def test_hl_firmware_acks_and_its_watchdog_needs_commands_at_10_hz():
    host = RawHost("hl")
    try:
        host.step(b"a")  # autobaud
        reply = host.step(hl.encode_packet(hl.HliBaudrate(0, 230400), flag=0x05))
        assert bytes.fromhex("ff0901110524" "24") in reply  # the protocol notes' ack frame
        config = hl.HliConfig(position_control_axis_enable=hl.AXIS_ATTITUDE_THRUST)
        host.step(hl.encode_packet(config, flag=0x07))
        command = hl.encode_packet(hl.HliCmdLl(0, 0, 0, 0))
        host.hold(command, 1.0, every_s=0.2)  # 5 Hz: windows alternate empty and full
        assert host.emu.device.watchdog <= 0 and not host.emu.core.serial_active
        t_start = host.emu.time_s
        applied_at = None
        for i in range(60):
            host.step(command if i % 5 == 0 else b"")  # 20 Hz
            if applied_at is None and host.emu.core.serial_active:
                applied_at = host.emu.time_s
        assert applied_at is not None and 0.2 <= applied_at - t_start <= 0.4  # "min 3 packets required"
        for _ in range(40):
            host.step()
        assert not host.emu.core.serial_active  # "fall back after 3 missed packets"
        statuses = [hl.HliStatus.unpack(p.payload) for p in hl.DeviceFrameParser().feed(host.hold(b"", 1.0))
                    if isinstance(p, hl.Packet) and p.packet_id == hl.PACKET_STATUS]
        assert statuses and statuses[-1].rx_packets == statuses[-1].rx_packets_good > 0
    finally:
        host.close()


# -- the backend against the emulator --------------------------------------------------------------------------
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_a_commanded_climb_reaches_the_emulated_vehicle_through_the_protocol(transport):
    b = backend(transport, seed=2)
    try:
        truth = b.evaluation_channel()
        b.read()
        advance(b, 0.5)
        imu = b.read().imu
        assert len(imu) == pytest.approx(50, abs=2)  # poll / subscription rate 100 Hz
        b.arm()
        assert b.read().armed and truth.latest().on_ground
        fly(b, 1.15 * b.vehicle.hover_thrust_n, 2.0)
        state = truth.latest()
        assert not state.on_ground and state.height_m > 0.3
        batch = b.read()
        assert batch.link.connected and batch.link.rx_errors == 0 and b.stats.missed_replies == 0
        mean_accel = np.mean([s.accel_H for s in batch.imu], axis=0)
        assert mean_accel[2] < -10.0  # climbing: specific force above g
    finally:
        b.close()


def test_camera_frames_calibration_and_truth_come_from_the_emulated_world():
    b = backend("ll", seed=2)
    try:
        assert b.camera_calibration() == SimBackend(seed=2).camera_calibration()
        advance(b, 1.0)
        frames = b.read().frames
        assert len(frames) == pytest.approx(30, abs=1)
        assert frames[0].image.shape == (480, 752)
        assert b.evaluation_channel().latest().t_s == pytest.approx(b.clock().now())
    finally:
        b.close()


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_corrupted_and_dropped_replies_are_counted_and_never_raise(transport):
    b = backend(transport, seed=4)
    try:
        advance(b, 0.2)
        b.read()
        b.inject_fault("corrupt_replies", count=10)
        advance(b, 0.5)
        batch = b.read()
        assert 10 <= batch.link.rx_errors <= 30 and batch.link.connected
        assert len(batch.imu) >= 35
        b.inject_fault("drop_replies", count=10)
        advance(b, 0.5)
        batch = b.read()
        assert b.stats.missed_replies >= 5 and batch.link.connected
    finally:
        b.close()


def test_noisy_link_keeps_flying_and_corrupted_commands_are_refused_by_the_vehicle():
    b = backend("ll", seed=4, emulator=EmulatorParams(corrupt_probability=0.05))
    try:
        b.arm()
        b.inject_fault("corrupt_commands", count=20)
        fly(b, 1.1 * b.vehicle.hover_thrust_n, 2.0)
        batch = b.read()
        assert batch.link.connected and batch.link.rx_errors > 10
        assert b.stats.vehicle_rx_errors > 0  # LL_STATUS.chksum_error went up
        assert not b.evaluation_channel().latest().on_ground
    finally:
        b.close()


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_arming_is_refused_with_the_serial_switch_off(transport):
    b = backend(transport, emulator=EmulatorParams(serial_switch_on=False))
    try:
        advance(b, 0.6)
        with pytest.raises(HalError, match="switch"):
            b.arm()
        assert not b.read().armed
    finally:
        b.close()


def test_a_link_drop_in_the_mission_faults_silences_the_serial_link():
    faults = (FaultSpec("link_drop", start_s=1.0, duration_s=0.5),)
    b = backend("hl", emulator=EmulatorParams(sim=SimParams(faults=faults)))
    try:
        states = []
        while b.clock().now() < 2.5:
            advance(b, 0.01)
            states.append((b.clock().now(), b.read().link.connected))
        lost = [t for t, up in states if not up]
        assert 1.0 < lost[0] <= 1.5 and lost[-1] < 1.5 + 0.1 and states[-1][1]
    finally:
        b.close()


def test_a_command_the_executive_stopped_renewing_is_not_kept_alive(caplog):
    b = backend("ll", seed=2)
    try:
        b.arm()
        fly(b, 1.1 * b.vehicle.hover_thrust_n, 1.0)
        assert b.emulator.core.serial_active
        advance(b, 1.0 + 0.5 + 0.1)  # command_hold_s, then the LL's command timeout
        assert not b.emulator.core.serial_active and "stream stopped" in caplog.text
        b.write(AttitudeCommand(0.0, 0.0, 0.0, b.vehicle.hover_thrust_n))
        advance(b, 0.05)
        assert b.emulator.core.serial_active
    finally:
        b.close()


def test_the_same_seed_gives_the_same_bytes_and_samples():
    def run():
        b = backend("ll", seed=9, emulator=EmulatorParams(corrupt_probability=0.02))
        try:
            b.arm()
            fly(b, 1.2 * b.vehicle.hover_thrust_n, 1.0)
            imu = b.read().imu
            return imu, b.transport.rx_bytes, b.transport.tx_bytes, b.stats, b.evaluation_channel().latest().r_I
        finally:
            b.close()
    first, second = run(), run()
    assert first[:4] == second[:4]
    assert np.array_equal(first[4], second[4])


def test_parameters_are_checked():
    for bad, match in [(dict(transport="can"), "transport"), (dict(baud=9600), "baud"),
                       (dict(transport="hl", command_rate_hz=10.0), "command_rate_hz"),
                       (dict(link_timeout_s=0.6), "link_timeout_s"), (dict(rc_rate_hz=500.0), "rc_rate_hz")]:
        with pytest.raises(ValueError, match=match):
            AscTecParams(**bad).validate()
    with pytest.raises(ValueError, match="newtons"):
        ThrustCurve(newtons=(0.0, 1.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0)).validate()
    for bad, match in [(dict(ll_firmware="2011"), "ll_firmware"), (dict(hl_imu_bytes=34), "hl_imu_bytes")]:
        with pytest.raises(ValueError, match=match):
            AscTecParams(**bad).validate()
        with pytest.raises(ValueError, match=match):
            EmulatorParams(**bad).validate()
    with pytest.raises(ValueError, match="hl_imu_bytes"):
        EmulatorParams(hl_imu_bytes=None).validate()  # an emulated firmware sends one layout


# -- firmware variants: HL IMU layouts, LL sign generations, the check at rest -------------------------------
def test_an_hl_imu_of_38_bytes_decodes_with_its_motor_speeds():
    """HLI_IMU as HL_interface.h@c132196 lays it out: the 32-byte fields, then uint8_t motors[6]."""
    payload = struct.pack("<q3h3h2hHih6B", 123456, 10, -20, 1000, 66, -33, 0, 500, -250, 9000, 4321, -12,
                          120, 118, 121, 119, 0, 0)
    assert len(payload) == 38
    (packet,) = hl.DeviceFrameParser().feed(hl.encode_device_frame(hl.PACKET_IMU, payload))
    imu = packet.decode()
    assert isinstance(imu, hl.HliImuMotors) and imu.motors == (120, 118, 121, 119, 0, 0)
    assert (imu.timestamp, imu.acc_z, imu.ang_roll, imu.ang_yaw, imu.height) == (123456, 1000, 500, 9000, 4321)
    assert hl.Packet(hl.PACKET_IMU, payload[:32]).decode() == hl.HliImu(*struct.unpack("<q3h3h2hHih", payload[:32]))
    assert hl.Packet(hl.PACKET_IMU, payload[:35]).decode() is None  # neither layout


@pytest.mark.parametrize("imu_bytes", HL_IMU_SIZES)
def test_the_hl_backend_reads_either_imu_layout_and_decodes_the_motors(imu_bytes):
    b = backend("hl", emulator=EmulatorParams(hl_imu_bytes=imu_bytes))
    try:
        b.arm()
        fly(b, 1.1 * b.vehicle.hover_thrust_n, 1.0)
        batch = b.read()
        assert len(batch.imu) >= 95 and batch.link.rx_errors == 0 and b.session.imu_layout == imu_bytes
        speeds = b.session.motor_speeds
        assert speeds is None if imu_bytes == 32 else (speeds[:4] == (speeds[0],) * 4 and 100 < speeds[0] < 200)
    finally:
        b.close()


def test_an_hl_imu_layout_other_than_the_configured_one_is_dropped_and_logged(caplog):
    b = backend("hl", hl_imu_bytes=32, emulator=EmulatorParams(hl_imu_bytes=38))
    try:
        advance(b, 0.5)
        assert b.read().imu == () and b.stats.malformed >= 45
        assert "the firmware sends 38-byte HLI_IMU packets, but hl_imu_bytes is 32: dropped" in caplog.text
    finally:
        b.close()


@pytest.mark.parametrize("backend_fw, vehicle_fw", [("from2012", "pre2012"), ("pre2012", "from2012")])
def test_a_wrong_ll_generation_fails_the_truth_check_instead_of_flying_mirrored(backend_fw, vehicle_fw):
    """The contract's check, run on a mismatched pair: roll and pitch (angles and rates) come out mirrored."""
    b = backend("ll", ll_firmware=backend_fw, emulator=EmulatorParams(ll_firmware=vehicle_fw))
    try:
        errors = tilted_flight_against_truth(b)
    finally:
        b.close()
    assert errors["angle"] > 0.15 and errors["roll_rate"] > 0.15 and errors["pitch_rate"] > 0.05, errors
    with pytest.raises(AssertionError):
        assert errors["angle"] < 0.04


def _tilted_rest_frames(firmware: str, roll_rad: float, n: int = 120) -> bytes:
    """IMU_CALCDATA of a vehicle standing on a slope (rolled by roll_rad), as the LL of that generation sends it."""
    axes, g = scaling.LL_FIRMWARES[firmware], scaling.G_M_S2
    nick, roll, yaw = scaling.ll_angles_counts(roll_rad, 0.0, 0.3, axes)
    acc = scaling.ll_acc_counts(0.0, -g * math.sin(roll_rad), -g * math.cos(roll_rad), axes)
    value = ll.ImuCalcData(angle_nick=nick, angle_roll=roll, angle_yaw=yaw, acc_x_calib=acc[0], acc_y_calib=acc[1],
                           acc_z_calib=acc[2])
    return ll.encode_frame(ll.PD_IMUCALCDATA, value.pack()) * n


@pytest.mark.parametrize("vehicle_fw", tuple(scaling.LL_FIRMWARES))
def test_standing_tilted_the_rest_check_tells_the_ll_generation(vehicle_fw):
    for backend_fw in scaling.LL_FIRMWARES:
        session = LlSession(AscTecParams(ll_firmware=backend_fw), None, AscTecLinkStats())
        session.motors_on = False
        session.on_bytes(_tilted_rest_frames(vehicle_fw, math.radians(4.0)), 1.0)
        verdict, roll = session.rest.verdict()
        assert verdict == ("agrees" if backend_fw == vehicle_fw else "mirrored")
        assert abs(math.degrees(roll)) == pytest.approx(4.0, abs=0.01)
        level = LlSession(AscTecParams(ll_firmware=backend_fw), None, AscTecLinkStats())
        level.motors_on = False
        level.on_bytes(_tilted_rest_frames(vehicle_fw, math.radians(1.0)), 1.0)
        assert level.rest.verdict()[0] is None  # on level ground the configured generation stands


def test_arming_is_refused_when_the_vehicle_stands_tilted_and_its_roll_is_mirrored():
    b = backend("ll", ll_firmware="pre2012", emulator=EmulatorParams(ll_firmware="from2012"))
    try:
        advance(b, 0.3)
        b.session.on_bytes(_tilted_rest_frames("from2012", math.radians(5.0)), b.clock().now())
        with pytest.raises(HalError, match="wrong sign.*set ll_firmware: from2012"):
            b.arm()
        assert not b.read().armed
    finally:
        b.close()


# -- the barometer and the emergency cut -------------------------------------------------------------------------
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_the_height_fields_carry_a_pressure_altitude_not_the_truth(transport):
    b = backend(transport, seed=6)
    try:
        advance(b, 2.0)
        baro = b.read().baro
        truth_height = b.evaluation_channel().latest().height_m
        altitudes = np.array([s.altitude_m for s in baro])
        assert len(altitudes) >= 190 and np.mean(altitudes) == pytest.approx(
            b.params.emulator.sim.baro.reference_altitude_m + truth_height, abs=0.1)
        assert 0.03 < np.std(altitudes) < 0.1  # the barometer's noise (the LL quantises to mm)
    finally:
        b.close()


def test_the_ll_emergency_cut_sends_the_estop_and_is_logged(caplog):
    b = backend("ll", seed=2)
    try:
        b.arm()
        fly(b, 1.2 * b.vehicle.hover_thrust_n, 1.0)
        assert not b.evaluation_channel().latest().on_ground
        b.emergency_disarm()
        assert not b.read().armed and not b.emulator.sim.armed
        assert any(why == "motors off (emergency stop)" for _, why in b.emulator.core.events)
        assert "EMERGENCY motor cut" in caplog.text
    finally:
        b.close()


# -- a real port on the wall clock, against an emulator process ----------------------------------------------
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_real_port_mode_detects_a_hung_and_a_killed_peer(transport):
    peer = subprocess.Popen([sys.executable, "-m", "hal.asctec.emulator", "--transport", transport, "--seed", "1"],
                            stdout=subprocess.PIPE, text=True, cwd=ROOT)
    b = None
    try:
        word, port = peer.stdout.readline().split()
        assert word == "PORT"
        b = AscTecBackend(AscTecParams(transport=transport, port=port), seed=1)
        assert isinstance(b.clock(), WallClock) and b.camera_calibration() is None and not b.supports_faults()
        with pytest.raises(NotSupported):
            b.evaluation_channel()
        with pytest.raises(NotSupported):
            b.inject_fault("link_drop", duration_s=1.0)
        imu, t0 = [], time.monotonic()
        while len(imu) < 15 and time.monotonic() - t0 < 5.0:  # a deadline, not a timing: the machine is shared
            imu += b.read().imu
            time.sleep(0.05)
        assert len(imu) >= 15
        b.arm()
        for _ in range(20):
            b.write(AttitudeCommand(0.0, 0.0, 0.0, 12.5))
            time.sleep(0.05)
        assert b.read().armed and b.read().link.connected
        for sig, back in ((signal.SIGSTOP, signal.SIGCONT), (signal.SIGKILL, None)):
            peer.send_signal(sig)
            t0 = time.monotonic()
            while b.read().link.connected and time.monotonic() - t0 < 5.0:
                time.sleep(0.005)
            assert not b.read().link.connected, sig  # detected (how fast is the link timeout's business)
            if back is not None:
                peer.send_signal(back)
                t0 = time.monotonic()
                while not b.read().link.connected and time.monotonic() - t0 < 5.0:
                    time.sleep(0.005)
                assert b.read().link.connected
    finally:
        if b is not None:
            b.close()
        peer.kill()
        peer.wait()


# -- the executive on the AscTec backend ------------------------------------------------------------------------
def test_killing_the_emulator_mid_flight_is_caught_by_the_failsafe(caplog):
    caplog.set_level(logging.INFO)
    mission = mocap_mission(EMAV)
    b = AscTecBackend(AscTecParams(), mission.vehicle, mission.world, mission.seed)
    records, killed_at = fly_and_kill_the_link_in_hover(mission, b)
    assert_the_failsafe_lands_within_half_a_second(records, killed_at)
    assert "AscTec ll link lost" in caplog.text and "failsafe: link_lost" in caplog.text
    assert not b.emulator.sim.crashed  # the emulated safety pilot landed it


@pytest.mark.sitl
def test_emav_window_mission_on_asctec_has_the_sim_outcome():
    """`executive run missions/emav_window.yaml --backend asctec` (needs the executive.backends entry point)."""
    try:
        plugins.load("backend", "asctec")
    except plugins.PluginError as exc:
        pytest.fail(f"register the backend: executive.backends asctec = hal.asctec.backend:AscTecBackend ({exc})")
    mission = mocap_mission(EMAV)
    sim = run_mission(mission).summary
    for transport in TRANSPORTS:
        if transport == "hl":
            mission = dataclasses.replace(mission, backend=dataclasses.replace(
                mission.backend, name="asctec", params=AscTecParams(transport="hl")))
            asctec = run_mission(mission).summary
        else:
            asctec = run_mission(mission, backend_name="asctec").summary
        assert asctec["outcome"] == sim["outcome"] == "landed", (transport, asctec["transitions"])
        assert asctec["window_passed"] is sim["window_passed"] is True
        assert [s for _, s in asctec["states"]] == [s for _, s in sim["states"]]
        assert not any(e.startswith("crash") for _, e in asctec["events"])


@pytest.mark.sitl
def test_the_hl_backend_flies_and_lands_the_emav_mission_on_38_byte_imu_firmware():
    """`--backend asctec` over HL against the current ETH firmware (HLI_IMU with motors[6]): a normal landing."""
    mission = mocap_mission(EMAV)
    params = dataclasses.replace(AscTecBackend.adopt_params(mission.backend.params), transport="hl")
    b = AscTecBackend(dataclasses.replace(params, emulator=dataclasses.replace(params.emulator, hl_imu_bytes=38)),
                      mission.vehicle, mission.world, mission.seed)
    records = []
    ex = executive_on(mission, b, [records.append])
    try:
        ex.run(mission.max_time_s)
    finally:
        ex.estimator.close()
        b.close()
    end = b.evaluation_channel().latest()
    assert ex.state == "landed" and end.on_ground and not end.crashed and not b.emulator.core.motors_on
    assert b.session.imu_layout == 38 and b.stats.malformed == 0 and b.session.motor_speeds == (0,) * 6
    assert sum(len(r.batch.imu) for r in records) > 90 * records[-1].t_s  # every IMU packet read (100 Hz)
    assert all(r.batch.baro for r in records[5:])


def test_a_mission_written_for_the_sim_keeps_its_world_on_the_asctec_emulator():
    """`--backend asctec` on a sim mission: the emulator flies the mission's wind, camera and faults."""
    from executive.assembly import _params_for

    mission = mocap_mission(EMAV)
    params = _params_for(mission, "backend", "asctec", AscTecBackend)
    assert params.emulator.sim == mission.backend.params and params.emulator.sim.wind.gust_std_m_s == 0.3


def test_a_missing_port_is_a_hal_error():
    with pytest.raises(HalError, match="cannot open serial port"):
        AscTecBackend(AscTecParams(port="/dev/ttyASCTEC_MISSING"))
