"""The MAVLink backend: HAL contract, SET_ATTITUDE_TARGET per autopilot, arming against libmavsdk, signed GCS commands,
link loss.

Every peer binds or sends to 127.0.0.1 only and is stopped by the test that started it, with bounded timeouts.
Every random source is seeded: the emulated vehicle and the simulator from the backend's seed, angle samples from
fixed numpy generators. Run as ``python -m tests.test_mavlink mavsdk-peer PORT SECONDS`` this module is the
libmavsdk vehicle peer the arming tests start.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from estimators.base import TrackingQuality
from executive import plugins
from executive.assembly import make_backend
from executive.flight import run_mission
from executive.mission.model import Waypoint, load_mission
from executive.tick import Executive
from hal.backend import HalError, NotSupported, WallClock
from hal.mavlink import autopilot as ap
from hal.mavlink.backend import MavlinkBackend
from hal.mavlink.convert import (euler_from_quaternion, normalised_to_thrust, pressure_altitude_m,
                                 pressure_at_altitude_pa, quaternion_from_euler, quaternion_norm, thrust_to_normalised)
from hal.mavlink.hover import HoverThrustEstimate
from hal.mavlink.telemetry import MavlinkLinkStats, Telemetry
from executive.gcs import GroundStationLink, command_for, statustext_chunks
from hal.mavlink.params import MavlinkParams, VehicleSimParams
from hal.types import AttitudeCommand
from hal.vehicle import VehicleParams
from hal.wire.mavlink_signing import SignatureVerifier, key_from_passphrase, signing_timestamp
from tests.doubles import RecordingController, ScriptedEstimator, default_params
from tests.hal_contract import LinkContract, advance, fly, vertical_acceleration_change_in_a_tilt
from tests.link_flights import (assert_the_failsafe_lands_within_half_a_second, executive_on,
                                fly_and_kill_the_link_in_hover)
from tests.shipped import mocap_mission

ROOT = Path(__file__).resolve().parents[1]
MISSIONS = ROOT / "missions"
EMAV = MISSIONS / "emav_window.yaml"
AUTOPILOTS = ("px4", "ardupilot")
LOOPBACK = "127.0.0.1"
KEY = key_from_passphrase("weiss-scaramuzza-siegwart-2011")


def backend(autopilot: str = "px4", seed: int = 3, **params) -> MavlinkBackend:
    return MavlinkBackend(MavlinkParams(autopilot=autopilot, **params), seed=seed)


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((LOOPBACK, 0))
        return s.getsockname()[1]


# -- the HAL contract, on both autopilots (emulated vehicle, lockstep) -------------------------------------------
class TestMavlinkPx4Contract(LinkContract):
    def make_backend(self, variant=None):
        return backend("px4")


ARDUPILOT_VARIANTS = {"boost-compensated": (1, "compensate"), "no-boost": (0, "compensate"),
                      "boost-disabled": (1, "disable")}  # (ATC_ANGLE_BOOST on the vehicle, the backend's angle_boost)


class TestMavlinkArduPilotContract(LinkContract):
    """ArduPilot with and without ATC_ANGLE_BOOST, the backend compensating for it or switching it off."""

    @pytest.fixture(params=tuple(ARDUPILOT_VARIANTS))
    def variant(self, request):
        return request.param

    def make_backend(self, variant=None):
        boost, strategy = ARDUPILOT_VARIANTS[variant]
        return backend("ardupilot", angle_boost=strategy, emulator=VehicleSimParams(angle_boost=boost))


# -- conversions and SET_ATTITUDE_TARGET --------------------------------------------------------------------------
def test_quaternions_follow_the_zyx_convention_of_the_hal():
    c = math.cos(math.pi / 4)
    assert quaternion_from_euler(0.0, 0.0, 0.0) == pytest.approx((1.0, 0.0, 0.0, 0.0))
    assert quaternion_from_euler(math.pi / 2, 0.0, 0.0) == pytest.approx((c, c, 0.0, 0.0))
    assert quaternion_from_euler(0.0, math.pi / 2, 0.0) == pytest.approx((c, 0.0, c, 0.0))
    assert quaternion_from_euler(0.0, 0.0, math.pi / 2) == pytest.approx((c, 0.0, 0.0, c))
    rng = np.random.default_rng(21)
    for roll, pitch, yaw in zip(rng.uniform(-1.2, 1.2, 50), rng.uniform(-1.2, 1.2, 50), rng.uniform(-3.1, 3.1, 50)):
        q = quaternion_from_euler(roll, pitch, yaw)
        assert quaternion_norm(q) == pytest.approx(1.0, abs=1e-12)
        assert euler_from_quaternion(q) == pytest.approx((roll, pitch, yaw), abs=1e-9)
        w, x, y, z = q  # the rotation matrix of q is R_IH = Rz(yaw) Ry(pitch) Rx(roll)
        R_q = np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
                        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
                        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]])
        cr, sr, cp, sp, cy, sy = (math.cos(roll), math.sin(roll), math.cos(pitch), math.sin(pitch), math.cos(yaw),
                                  math.sin(yaw))
        R_zyx = (np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]]) @ np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
                 @ np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]]))
        assert np.allclose(R_q, R_zyx, atol=1e-12)


def test_thrust_is_normalised_through_the_hover_calibration():
    hover = VehicleParams().hover_thrust_n
    assert thrust_to_normalised(hover, hover, 0.5) == pytest.approx(0.5)
    assert thrust_to_normalised(hover, hover, 0.38) == pytest.approx(0.38)
    assert thrust_to_normalised(1.5 * hover, hover, 0.4) == pytest.approx(0.6)
    assert thrust_to_normalised(0.0, hover, 0.5) == 0.0
    assert thrust_to_normalised(-3.0, hover, 0.5) == 0.0 and thrust_to_normalised(5 * hover, hover, 0.5) == 1.0
    assert normalised_to_thrust(thrust_to_normalised(9.0, hover, 0.45), hover, 0.45) == pytest.approx(9.0)


def _wire_round_trip(rules: ap.AutopilotRules, roll: float, pitch: float, yaw_sp: float, yaw_rate: float,
                     thrust_n: float, ratio: float, autopilot_boosts: bool = False):
    """Encode as the backend does, pack to bytes, decode with a fresh parser."""
    hover = VehicleParams().hover_thrust_n
    sp = rules.setpoint(roll, pitch, yaw_sp, yaw_rate, thrust_n, hover, ratio, autopilot_boosts)
    sender = mavlink.MAVLink(None, 1, 191)
    wire = sender.set_attitude_target_encode(1234, 1, 1, sp.type_mask, sp.q, 0.0, 0.0, sp.body_yaw_rate,
                                             sp.thrust).pack(sender)
    (msg,) = mavlink.MAVLink(None).parse_buffer(wire)
    return wire, msg


def test_px4_setpoint_keeps_the_yaw_rate_and_ignores_roll_and_pitch_rates():
    wire, msg = _wire_round_trip(ap.PX4, 0.1, -0.2, 0.5, 0.3, VehicleParams().hover_thrust_n, 0.5)
    assert wire[0] == 0xFD and wire[7] == 82  # MAVLink 2, SET_ATTITUDE_TARGET
    assert msg.type_mask == 0b00000011 == mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE \
        | mavlink.ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
    assert euler_from_quaternion(msg.q) == pytest.approx((0.1, -0.2, 0.5), abs=1e-6)  # float32 on the wire
    assert msg.body_yaw_rate == pytest.approx(0.3) and msg.thrust == pytest.approx(0.5)
    assert (msg.target_system, msg.target_component, msg.time_boot_ms) == (1, 1, 1234)


def test_ardupilot_setpoint_ignores_all_body_rates_and_carries_yaw_in_the_quaternion():
    wire, msg = _wire_round_trip(ap.ARDUPILOT, -0.05, 0.15, -2.0, 0.8, 1.2 * VehicleParams().hover_thrust_n, 0.4)
    assert msg.type_mask == 0b00000111  # all-or-nothing: a mixed rate mask makes Copter hold
    assert not msg.type_mask & (mavlink.ATTITUDE_TARGET_TYPEMASK_THROTTLE_IGNORE
                                | mavlink.ATTITUDE_TARGET_TYPEMASK_ATTITUDE_IGNORE)
    assert euler_from_quaternion(msg.q) == pytest.approx((-0.05, 0.15, -2.0), abs=1e-6)
    assert quaternion_norm(msg.q) == pytest.approx(1.0, abs=1e-3)  # Copter's is_unit_length check
    assert msg.body_yaw_rate == 0.0 and msg.thrust == pytest.approx(0.48)


def test_mode_numbers_and_heartbeat_decoding_per_autopilot():
    assert ap.PX4.mode_command() == (1.0, 6.0, 0.0)
    assert ap.PX4.in_control(393216) and ap.PX4.in_control(6 << 16 | 1 << 24)
    assert not ap.PX4.in_control(ap.px4_custom_mode(4, 6)) and ap.PX4.mode_name(ap.px4_custom_mode(4, 6)) == "AUTO.LAND"
    assert ap.ARDUPILOT.mode_command() == (1.0, 20.0, 0.0)
    assert ap.ARDUPILOT.in_control(20) and not ap.ARDUPILOT.in_control(4)
    assert ap.ARDUPILOT.mode_name(9) == "LAND" and ap.ARDUPILOT.thrust_option == ("GUID_OPTIONS", 8)
    with pytest.raises(ValueError, match="autopilot"):
        ap.rules_for("betaflight")


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_the_vehicle_decodes_what_the_backend_wrote_and_yaw_rate_integrates(autopilot):
    b = backend(autopilot, seed=2)
    try:
        b.arm()
        yaw0 = b.read().attitude.yaw_rad
        ignored_before = b.peer.rejected_setpoints  # ArduPilot ignores the idle stream before GUIDED_NOGPS
        hover = b.vehicle.hover_thrust_n
        for _ in range(8):  # 0.4 s at 0.5 rad/s
            b.write(AttitudeCommand(0.1, -0.05, 0.5, hover))
            advance(b, 0.05)
        sp = b.peer.setpoint
        assert (sp.roll_rad, sp.pitch_rad) == pytest.approx((0.1, -0.05), abs=1e-6)
        v = b.vehicle  # default calibration: thrust 1.0 is the vehicle's max_thrust_n
        # the online hover estimate has moved off its prior by the vibration and noise of 0.4 s of IMU
        assert b.hover_ratio == pytest.approx(v.hover_thrust_n / v.max_thrust_n, rel=0.01) and b.limits().max_thrust_n == 30.0
        tilt = math.cos(0.1) * math.cos(0.05) if autopilot == "ardupilot" else 1.0  # ATC_ANGLE_BOOST 1 boosts
        assert sp.thrust == pytest.approx(b.hover_ratio * tilt, abs=2e-4)  # the estimate moved since the write
        assert math.remainder(sp.yaw_rad - yaw0, 2 * math.pi) == pytest.approx(0.2, abs=0.04)
        assert sp.yaw_rate_rad_s == (pytest.approx(0.5) if autopilot == "px4" else None)
        assert sp.type_mask == ap.rules_for(autopilot).type_mask
        assert b.peer.rejected_setpoints == ignored_before and not b.peer.hold
    finally:
        b.close()


# -- arming and mode sequences against the emulated autopilots ------------------------------------------------------
def test_px4_streams_setpoints_for_over_a_second_then_switches_to_offboard_then_arms():
    b = backend("px4", seed=4)
    try:
        b.arm()
        peer = b.peer
        (t_mode, _, mode_result), (t_arm, _, arm_result) = [c for c in peer.commands if c[1] in (176, 400)]
        assert (mode_result, arm_result) == (0, 0) and t_arm > t_mode
        first_setpoint_t = peer.stream_since_s
        assert t_mode - first_setpoint_t > 1.0  # "receiving the signal for more than a second"
        assert b.custom_mode == 6 << 16 == 393216 and b.read().armed
        sent = b.stats.setpoints_sent
        advance(b, 1.0)  # the executive writes nothing: the backend keeps the stream alive
        assert b.stats.setpoints_sent - sent >= 19  # 20 Hz keep-alive, PX4 needs > 2 Hz
    finally:
        b.close()


def test_px4_refuses_offboard_without_a_stream_and_the_command_is_retried():
    b = backend("px4", seed=4, command_retries=0)
    try:
        assert b.command(ap.MAV_CMD_DO_SET_MODE, ap.PX4.mode_command()) == mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    finally:
        b.close()
    b = backend("px4", seed=4, command_retries=3)
    try:
        assert b.command(ap.MAV_CMD_DO_SET_MODE, ap.PX4.mode_command()) == mavlink.MAV_RESULT_ACCEPTED
        results = [r for _, c, r in b.peer.commands if c == ap.MAV_CMD_DO_SET_MODE]
        assert results[0] == mavlink.MAV_RESULT_TEMPORARILY_REJECTED and results[-1] == mavlink.MAV_RESULT_ACCEPTED
        assert b.stats.command_resends == len(results) - 1 >= 1
    finally:
        b.close()


def test_px4_lands_by_itself_when_the_executive_stops_commanding(caplog):
    caplog.set_level(logging.INFO)
    b = backend("px4", seed=5)
    try:
        truth = b.evaluation_channel()
        b.arm()
        fly(b, 1.1 * b.vehicle.hover_thrust_n, 1.5)
        assert truth.latest().height_m > 0.5
        advance(b, 1.0 + 1.0 + 0.2)  # command_hold_s, then COM_OF_LOSS_T
        assert "setpoint stream stopped" in caplog.text and "offboard setpoints lost" in caplog.text
        advance(b, 25.0)
        assert "OFFBOARD -> AUTO.LAND" in caplog.text  # the next HEARTBEAT's custom_mode
        state = truth.latest()
        assert state.on_ground and not state.crashed and not b.read().armed
    finally:
        b.close()


def test_ardupilot_gets_thrust_as_thrust_or_refuses_to_arm():
    climb_rate_vehicle = VehicleSimParams(guid_options=0)
    b = backend("ardupilot", emulator=climb_rate_vehicle, set_thrust_option=False)
    try:
        with pytest.raises(HalError, match="climb rate"):
            b.arm()
        assert not b.read().armed
    finally:
        b.close()
    b = backend("ardupilot", emulator=climb_rate_vehicle)
    try:
        b.arm()
        assert b.peer.params_store["GUID_OPTIONS"] == 8 and b.custom_mode == 20 and b.read().armed
    finally:
        b.close()


def test_ardupilot_holds_on_a_mixed_body_rate_mask():
    b = backend("ardupilot", seed=6)
    try:
        b.arm()
        fly(b, b.vehicle.hover_thrust_n, 0.2)
        assert not b.peer.hold
        b.mav.set_attitude_target_send(0, 1, 1, ap.BODY_ROLL_RATE_IGNORE | ap.BODY_PITCH_RATE_IGNORE,
                                       quaternion_from_euler(0.3, 0.0, 0.0), 0.0, 0.0, 0.4, 0.7)
        advance(b, 0.02)
        assert b.peer.hold  # "The body rates are ill-defined": the vehicle holds instead
    finally:
        b.close()


# -- firmware variants: ArduPilot's angle boost, the landed check, the hover thrust, the barometer -------------------
def test_towards_a_boosting_ardupilot_the_thrust_goes_without_our_tilt_compensation():
    """get_throttle_boosted divides by cos(tilt) again: the backend sends T cos(roll*) cos(pitch*) so it cancels."""
    roll, pitch, thrust, ratio = 0.4, -0.3, 1.3 * VehicleParams().hover_thrust_n, 0.45
    _, plain = _wire_round_trip(ap.ARDUPILOT, roll, pitch, 0.0, 0.0, thrust, ratio, autopilot_boosts=False)
    _, boosted = _wire_round_trip(ap.ARDUPILOT, roll, pitch, 0.0, 0.0, thrust, ratio, autopilot_boosts=True)
    assert plain.thrust == pytest.approx(1.3 * ratio, rel=1e-6)
    assert boosted.thrust == pytest.approx(1.3 * ratio * math.cos(roll) * math.cos(pitch), rel=1e-6)
    assert boosted.thrust / math.cos(roll) / math.cos(pitch) == pytest.approx(plain.thrust, rel=1e-6)
    assert ap.PX4.angle_boost_param is None and ap.ARDUPILOT.angle_boost_param == "ATC_ANGLE_BOOST"


@pytest.mark.parametrize("vehicle_boost, strategy, boosts_after", [(1, "compensate", True), (0, "compensate", False),
                                                                    (1, "disable", False)])
def test_ardupilot_angle_boost_is_read_before_arming_or_set_and_verified(vehicle_boost, strategy, boosts_after):
    b = backend("ardupilot", angle_boost=strategy, emulator=VehicleSimParams(angle_boost=vehicle_boost))
    try:
        b.arm()
        assert b.autopilot_boosts is boosts_after and b.read().armed
        assert b.peer.params_store["ATC_ANGLE_BOOST"] == (0.0 if strategy == "disable" else float(vehicle_boost))
    finally:
        b.close()


def test_arming_is_refused_when_the_angle_boost_cannot_be_read():
    b = backend("ardupilot")
    try:
        del b.peer.params_store["ATC_ANGLE_BOOST"]  # an autopilot that does not answer for it
        with pytest.raises(HalError, match="no PARAM_VALUE for ATC_ANGLE_BOOST"):
            b.arm()
        assert not b.read().armed
    finally:
        b.close()
    b = backend("px4")
    try:
        b.arm()
        assert b.autopilot_boosts is False  # PX4's offboard thrust is not boosted: nothing to read
    finally:
        b.close()


def test_a_backend_that_ignores_the_boost_climbs_in_a_tilt(monkeypatch):
    """Today's behaviour (no ATC_ANGLE_BOOST check) against a boosting ArduPilot: +15 % thrust at 30 deg."""
    monkeypatch.setattr(MavlinkBackend, "_ensure_angle_boost", lambda self: setattr(self, "autopilot_boosts", False))
    b = backend("ardupilot", emulator=VehicleSimParams(angle_boost=1))
    try:
        excess = vertical_acceleration_change_in_a_tilt(b)
    finally:
        b.close()
    full = VehicleParams().g_m_s2 * (1.0 / math.cos(math.radians(30.0)) - 1.0)  # 1.5 m/s^2 before drag
    assert 0.5 * full < excess < 1.1 * full  # the contract allows 0.35 m/s^2


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_only_the_emergency_cut_forces_a_disarm_in_flight(autopilot, caplog):
    b = backend(autopilot, seed=5)
    try:
        truth = b.evaluation_channel()
        b.arm()
        fly(b, 1.15 * b.vehicle.hover_thrust_n, 1.5)
        plain = b.command(ap.MAV_CMD_COMPONENT_ARM_DISARM, (0.0, 0.0))  # what disarm() sends: param2 0
        assert plain == (mavlink.MAV_RESULT_TEMPORARILY_REJECTED if autopilot == "px4" else mavlink.MAV_RESULT_FAILED)
        assert b.read().armed and not truth.latest().on_ground
        assert any(e == "Disarming denied: not landed" for _, e in b.peer.events)
        b.emergency_disarm()
        assert not b.read().armed and not truth.latest().on_ground
        assert "disarmed (forced)" in [e for _, e in b.peer.events]
        assert "EMERGENCY motor cut" in caplog.text and "cut by a forced disarm (21196)" in caplog.text
    finally:
        b.close()


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_disarm_the_landed_check_keeps_refusing_is_logged_and_never_forced(autopilot, caplog):
    b = backend(autopilot, seed=5, disarm_timeout_s=1.0, emulator=VehicleSimParams(land_detect_s=30.0))
    try:
        b.arm()
        b.disarm()
        assert b.read().armed and not any("forced" in e for _, e in b.peer.events)
        assert "refused to disarm for 1.0 s" in caplog.text
    finally:
        b.close()


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_a_disarm_at_touchdown_waits_for_the_land_detector(autopilot):
    b = backend(autopilot, seed=5, emulator=VehicleSimParams(land_detect_s=1.0))
    try:
        truth = b.evaluation_channel()
        b.arm()
        _hold_height(b, 3.0, 0.5)
        for _ in range(200):  # down at 0.3 m/s
            if truth.latest().on_ground:
                break
            ratio = 1.0 + 1.0 * (float(truth.latest().v_I[2]) - 0.3)
            fly(b, ratio * b.vehicle.hover_thrust_n, 0.05)
        assert truth.latest().on_ground and not truth.latest().crashed
        touchdown = b.clock().now()
        b.disarm()
        disarmed = [t for t, e in b.peer.events if e == "disarmed (commanded, landed)"]
        assert not b.read().armed and len(disarmed) == 1 and disarmed[0] - touchdown >= 1.0 - 0.06
    finally:
        b.close()


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_the_hover_thrust_comes_from_the_vehicle_parameter(autopilot, caplog):
    caplog.set_level(logging.INFO)
    b = backend(autopilot, emulator=VehicleSimParams(hover_param=0.42))
    try:
        name = ap.rules_for(autopilot).hover_param
        assert b.hover.prior == pytest.approx(0.42) and f"from the vehicle's {name}" in caplog.text
        assert b.limits().max_thrust_n == pytest.approx(b.vehicle.hover_thrust_n / 0.42, rel=1e-6)
    finally:
        b.close()
    b = backend(autopilot, hover_thrust_ratio=0.4, emulator=VehicleSimParams(hover_param=0.42))
    try:
        assert b.hover.prior == 0.4  # the mission's value wins (a difference over 10 % would be logged)
    finally:
        b.close()


def _hold_height(b: MavlinkBackend, seconds: float, height_m: float = 1.0) -> None:
    """A vertical PD loop on the emulated truth, level attitude: the vehicle hovers (the test's own pilot)."""
    truth, hover = b.evaluation_channel(), b.vehicle.hover_thrust_n
    for _ in range(round(seconds / 0.05)):
        s = truth.latest()
        ratio = 1.0 + 1.5 * (height_m - s.height_m) + 1.0 * float(s.v_I[2])
        b.write(AttitudeCommand(0.0, 0.0, 0.0, hover * min(1.4, max(0.6, ratio))))
        advance(b, 0.05)


@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_the_online_hover_estimate_corrects_a_wrong_parameter_within_its_bound(autopilot, caplog):
    v = VehicleParams()
    true_ratio = v.hover_thrust_n / v.max_thrust_n
    b = backend(autopilot, seed=4, emulator=VehicleSimParams(hover_param=0.92 * true_ratio))
    try:
        b.arm()
        _hold_height(b, 20.0)
        assert b.hover.prior == pytest.approx(0.92 * true_ratio) and b.hover.samples > 1000
        assert b.hover_ratio == pytest.approx(true_ratio, rel=0.015)  # from 8 % off; the battery moves it a little
    finally:
        b.close()
    b = backend(autopilot, seed=4, hover_estimate_bound=0.05, emulator=VehicleSimParams(hover_param=0.8 * true_ratio))
    try:
        b.arm()
        _hold_height(b, 8.0)
        assert b.hover_ratio == pytest.approx(0.8 * true_ratio * 1.05)  # never past the bound
        assert "hover thrust estimate at its bound" in caplog.text
    finally:
        b.close()


def test_the_hover_estimate_follows_the_accelerometer_and_stays_in_its_bound():
    """Synthetic samples: a vehicle that needs 0.40 at hover, the prior says 0.36."""
    m, g = 1.2, 9.81
    for bound, expected in ((0.2, 0.40), (0.05, 0.378)):
        est = HoverThrustEstimate(0.36, bound, tau_s=2.0, mass_kg=m, g_m_s2=g)
        est.update(0.0, 1.3 * m * g, 0.5, -1.3 * m * g * 0.36 / 0.40 / m)  # liftoff: the accelerometer feels it
        for k in range(1, 4000):
            thrust = m * g * (1.0 + 0.1 * math.sin(0.01 * k))
            produced = thrust * est.ratio / 0.40  # what the motors make of u = ratio T / (m g)
            est.update(0.005 * k, thrust, est.ratio * thrust / (m * g), -produced / m)
        assert est.airborne and est.ratio == pytest.approx(expected, rel=1e-3)
    grounded = HoverThrustEstimate(0.36, 0.2, 2.0, m, g)
    for k in range(400):  # on the ground the accelerometer reads g whatever the thrust: no update
        grounded.update(0.005 * k, 0.9 * m * g, 0.3, -g)
    assert grounded.ratio == 0.36 and not grounded.airborne


def test_px4_pressure_altitude_rides_in_highres_imu_with_its_bits_and_ardupilots_in_scaled_pressure():
    px4 = Telemetry(MavlinkParams(), ap.PX4, MavlinkLinkStats())
    sender = mavlink.MAVLink(None, 1, 1)
    for fields, altitude in ((0b111111, 420.0), (0b111111 | ap.HIGHRES_IMU_BARO_FIELDS, 421.5)):
        msg = sender.highres_imu_encode(1_000_000, 0, 0, -9.8, 0, 0, 0, 0, 0, 0, 950.0, 0, altitude, 25.0, fields)
        px4.handle(mavlink.MAVLink(None).parse_buffer(msg.pack(sender))[0], 1.0)
    (baro,) = px4.take_baro()
    assert baro.altitude_m == 421.5 and len(px4.take(1.1)[0]) == 2
    ardupilot = Telemetry(MavlinkParams(autopilot="ardupilot"), ap.ARDUPILOT, MavlinkLinkStats())
    for t, hpa in ((1.0, 1013.25), (1.1, 898.7457)):  # the standard atmosphere at 0 m and at 1000 m
        msg = sender.scaled_pressure_encode(int(t * 1000), hpa, 0.0, 2500)
        ardupilot.handle(mavlink.MAVLink(None).parse_buffer(msg.pack(sender))[0], t)
    ground, high = ardupilot.take_baro()
    assert ground.altitude_m == 0.0 and high.altitude_m == pytest.approx(1000.0, abs=0.5)
    assert pressure_altitude_m(pressure_at_altitude_pa(37.5), 101325.0) == pytest.approx(37.5, abs=1e-6)


# -- link faults against the emulated vehicle ---------------------------------------------------------------------
def test_corrupted_dropped_and_unknown_frames_are_counted_and_never_raise():
    b = backend("px4", seed=7)
    try:
        advance(b, 0.2)
        before = b.read().link.rx_errors
        b.inject_fault("corrupt_replies", count=10)
        advance(b, 0.5)
        batch = b.read()
        assert batch.link.connected and 8 <= batch.link.rx_errors - before <= 30  # a bad length can swallow a frame
        assert len(batch.imu) >= 40
        before = batch.link.rx_errors
        b.inject_fault("unknown_messages", count=5)
        advance(b, 0.1)
        assert b.read().link.rx_errors - before == 5 and b.stats.unknown >= 5
        lost = b.stats.lost
        b.inject_fault("drop_replies", count=8)
        advance(b, 0.5)
        assert b.read().link.connected and b.stats.lost - lost == 8  # from the autopilot's sequence numbers
    finally:
        b.close()


def test_a_noisy_link_keeps_flying():
    b = backend("ardupilot", seed=8, emulator=VehicleSimParams(corrupt_probability=0.03, drop_probability=0.03))
    try:
        b.arm()
        b.inject_fault("corrupt_commands", count=20)
        fly(b, 1.1 * b.vehicle.hover_thrust_n, 2.0)
        batch = b.read()
        assert batch.link.connected and batch.link.rx_errors > 10 and b.peer.rx_errors > 0
        assert not b.evaluation_channel().latest().on_ground
    finally:
        b.close()


def test_bad_urls_and_a_silent_peer_fail_with_a_hal_error():
    with pytest.raises(HalError, match="no HEARTBEAT"):
        MavlinkBackend(MavlinkParams(url=f"udpin:{LOOPBACK}:{free_udp_port()}", connect_timeout_s=0.3))
    with pytest.raises(HalError, match="cannot open serial port"):
        MavlinkBackend(MavlinkParams(url="/dev/ttyMAVLINK_MISSING"))
    with pytest.raises(HalError, match="port"):
        MavlinkBackend(MavlinkParams(url="udpin:127.0.0.1:notaport"))
    with pytest.raises(ValueError, match="link_timeout_s"):
        MavlinkParams(link_timeout_s=0.8).validate()
    with pytest.raises(ValueError, match="setpoint_rate_hz"):
        MavlinkParams(setpoint_rate_hz=2.0).validate()


def test_the_estimator_pose_goes_out_as_vision_position_estimate():
    b = backend("px4", seed=9, send_vision_pose=True)
    try:
        yaw = 0.4
        R = np.array([[math.cos(yaw), -math.sin(yaw), 0.0], [math.sin(yaw), math.cos(yaw), 0.0], [0.0, 0.0, 1.0]])
        assert b.send_vision_pose(0.5, np.array([1.0, -2.0, -1.5]), R, reset=False)
        advance(b, 0.02)
        ((_, (x, y, z, roll, pitch, yaw_rx)),) = b.peer.vision_poses
        assert (x, y, z) == pytest.approx((1.0, -2.0, -1.5)) and (roll, pitch, yaw_rx) == pytest.approx((0, 0, yaw))
    finally:
        b.close()


def test_the_vision_pose_capability_sends_nothing_unless_asked_to():
    """`send_vision_pose` off (the default) or a closed backend: False, nothing sent."""
    pose = (0.5, np.array([1.0, -2.0, -1.5]), np.eye(3))
    b = backend("px4", seed=9)
    try:
        assert not b.send_vision_pose(*pose, reset=False)
        advance(b, 0.02)
        assert b.peer.vision_poses == []
    finally:
        b.close()
    on = backend("px4", seed=9, send_vision_pose=True)
    on.close()
    assert not on.send_vision_pose(*pose, reset=True)


def test_a_mission_written_for_the_sim_keeps_its_world_on_the_mavlink_emulator():
    """`--backend mavlink` on a sim mission: the emulator flies the mission's wind, camera and faults."""
    from executive.assembly import _params_for

    mission = mocap_mission(EMAV)
    params = _params_for(mission, "backend", "mavlink", MavlinkBackend)
    assert params.emulator.sim == mission.backend.params and params.emulator.sim.wind.gust_std_m_s == 0.3


def test_a_mission_file_configures_the_backend():
    from executive.mission.model import Mission
    from executive.mission.schema import MissionError, load_text

    def resolve(kind: str, name: str) -> type:
        return MavlinkBackend if (kind, name) == ("backend", "mavlink") else plugins.load(kind, name)

    text = EMAV.read_text().replace("  name: sim\n  params:\n", "  name: mavlink\n  params:\n    autopilot: ardupilot\n"
                                    "    hover_thrust_ratio: 0.42\n    emulator:\n      sim:\n", 1)
    text = text.replace("\n    # ", "\n        # ", 2).replace("\n    sensors:", "\n        sensors:", 1)
    text = text.replace("    physics_rate_hz: 600\n    camera:", "        physics_rate_hz: 600\n        camera:", 1)
    text = text.replace("    wind: {mean_m_s", "        wind: {mean_m_s", 1)
    mission = load_text(text, "emav_mavlink.yaml", Mission, resolve, MISSIONS)
    params = mission.backend.params
    assert isinstance(params, MavlinkParams) and params.autopilot == "ardupilot" and params.url == "sim"
    assert params.hover_thrust_ratio == 0.42 and params.emulator.sim.wind.gust_std_m_s == 0.3
    assert params.emulator.sim.sensors == "realistic"
    with pytest.raises(MissionError, match="link_timeout_s"):
        load_text(text.replace("autopilot: ardupilot", "link_timeout_s: 2.0"), "bad.yaml", Mission, resolve, MISSIONS)


# -- the executive on the MAVLink backend ---------------------------------------------------------------------------
@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_killing_the_emulated_vehicles_link_mid_flight_is_caught_by_the_failsafe(autopilot, caplog):
    caplog.set_level(logging.INFO)
    mission = mocap_mission(EMAV)
    b = MavlinkBackend(MavlinkParams(autopilot=autopilot), mission.vehicle, mission.world, mission.seed)
    records, killed_at = fly_and_kill_the_link_in_hover(mission, b)
    assert_the_failsafe_lands_within_half_a_second(records, killed_at)
    assert "MAVLink link lost" in caplog.text and "failsafe: link_lost" in caplog.text
    truth = b.evaluation_channel().latest()
    assert truth.on_ground and not truth.crashed  # the autopilot's own failsafe landed it
    assert not b.peer.armed and any("landing" in e for _, e in b.peer.events)


# -- the ground-station link: signed commands only ---------------------------------------------------------------------
class FakeGroundStation:
    """A ground station on 127.0.0.1 (system 255, component 190): builds frames signed with any key, or unsigned,
    at any timestamp, and records what the vehicle sends."""

    def __init__(self) -> None:
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.sock.settimeout(0.05)
        self.port = self.sock.getsockname()[1]
        self.vehicle: tuple | None = None
        self.parser = mavlink.MAVLink(None)
        self.parser.robust_parsing = True
        self.received: list = []
        self.timestamp = signing_timestamp(time.time())
        self.seq = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._receive, daemon=True)
        self._thread.start()

    def _receive(self) -> None:
        while not self._stop.is_set():
            try:
                data, address = self.sock.recvfrom(65535)
            except (socket.timeout, OSError):
                continue
            self.vehicle = address
            self.received.extend(self.parser.parse_buffer(data) or [])

    def frame(self, msg, key: bytes | None = KEY, timestamp: int | None = None, link_id: int = 0) -> bytes:
        packer = mavlink.MAVLink(None, 255, 190)
        packer.seq = self.seq
        self.seq = (self.seq + 1) % 256
        if key is not None:
            if timestamp is None:
                self.timestamp = max(self.timestamp + 1, signing_timestamp(time.time()))
                timestamp = self.timestamp
            packer.signing.secret_key, packer.signing.sign_outgoing = key, True
            packer.signing.link_id, packer.signing.timestamp = link_id, timestamp
        return bytes(msg.pack(packer))

    @staticmethod
    def abort():
        return mavlink.MAVLink_command_long_message(1, 191, mavlink.MAV_CMD_NAV_LAND, 0, 0, 0, 0, 0, 0, 0, 0)

    @staticmethod
    def pause(resume: bool):
        return mavlink.MAVLink_command_long_message(1, 191, mavlink.MAV_CMD_DO_PAUSE_CONTINUE, 0, float(resume),
                                                    0, 0, 0, 0, 0, 0)

    def send(self, frame: bytes) -> None:
        self.sock.sendto(frame, self.vehicle)

    def wait(self, condition, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if condition():
                return True
            time.sleep(0.01)
        return condition()

    def of_type(self, kind: str) -> list:
        return [m for m in list(self.received) if m.get_type() == kind]

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.sock.close()


def test_the_signature_verifier_rejects_unsigned_forged_replayed_and_stale_frames():
    gcs_frames = FakeGroundStation()
    try:
        verifier = SignatureVerifier(KEY)
        now = gcs_frames.timestamp
        good = gcs_frames.frame(gcs_frames.abort())
        assert verifier.check(gcs_frames.frame(gcs_frames.abort(), key=None)) == "unsigned"
        assert verifier.check(gcs_frames.frame(gcs_frames.abort(), key=key_from_passphrase("guess"))) == "bad_signature"
        # a forged frame far in the future must not lock the real sender out (pymavlink's check would)
        assert verifier.check(gcs_frames.frame(gcs_frames.abort(), key=bytes(32), timestamp=now + 10**9)) \
            == "bad_signature"
        assert verifier.check(good) is None
        assert verifier.check(good) == "replay"
        assert verifier.check(gcs_frames.frame(gcs_frames.abort(), timestamp=now - 120 * 100_000, link_id=3)) == "stale"
        assert verifier.check(gcs_frames.frame(gcs_frames.abort(), link_id=4)) is None  # a fresh stream is fine
        assert verifier.rejected == {"unsigned": 1, "bad_signature": 2, "replay": 1, "stale": 1}
    finally:
        gcs_frames.close()


def test_command_mapping_and_statustext_chunks():
    assert command_for(21, 0.0) == ("abort", 0)
    assert command_for(193, 0.0) == ("pause", 0) and command_for(193, 1.0) == ("resume", 0)
    assert command_for(193, 2.0) == (None, mavlink.MAV_RESULT_DENIED)
    assert command_for(400, 1.0) == (None, mavlink.MAV_RESULT_UNSUPPORTED)
    assert statustext_chunks("preflight -> takeoff", 7) == [(b"preflight -> takeoff", 0, 0)]
    long = "x" * 100
    assert statustext_chunks(long, 7) == [(b"x" * 50, 7, 0), (b"x" * 50, 7, 1), (b"", 7, 2)]
    assert [c[2] for c in statustext_chunks("y" * 120, 9)] == [0, 1, 2]


def reassembled_statustexts(messages) -> list[str]:
    """STATUSTEXT texts, chunks with a shared non-zero id joined in chunk_seq order."""
    texts, chunks = [], {}
    for m in messages:
        text = m.text.decode() if isinstance(m.text, bytes) else m.text
        if m.id == 0:
            texts.append(text)
            continue
        chunks.setdefault(m.id, []).append((m.chunk_seq, text))
        if len(text) < 50:
            texts.append("".join(t for _, t in sorted(chunks.pop(m.id))))
    return texts


def test_only_correctly_signed_ground_station_commands_reach_the_executive(caplog):
    """Unsigned, wrongly signed, replayed and stale aborts change nothing; a correctly signed one lands."""
    caplog.set_level(logging.INFO)
    mission = mocap_mission(EMAV)
    b = make_backend(mission)  # the simulator: the ground-station link works with any backend
    gcs = FakeGroundStation()
    records = []
    ex = executive_on(mission, b, [records.append])
    link = GroundStationLink(f"udpout:{LOOPBACK}:{gcs.port}", KEY, ex.operator)
    ex.observers.append(link)
    t_end = ex.now_s + mission.max_time_s

    def operator_transitions() -> list:
        return [t for r in records for t in r.transitions if t.trigger.startswith("op_")]

    try:
        while ex.state != "flight_hover":
            ex.step(t_end)
        assert gcs.wait(lambda: gcs.vehicle is not None and gcs.of_type("HEARTBEAT"))
        held_back = gcs.frame(gcs.abort())  # signed, intercepted before delivery...
        gcs.send(gcs.frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3)))  # ...then a newer signed frame
        for frame in (gcs.frame(gcs.abort(), key=None),  # unsigned
                      gcs.frame(gcs.abort(), key=key_from_passphrase("not the vehicle's key")),  # wrongly signed
                      held_back,  # delivered late: older than its stream
                      gcs.frame(gcs.abort(), timestamp=gcs.timestamp - 120 * 100_000, link_id=5)):  # 2 min old
            gcs.send(frame)
        assert gcs.wait(lambda: sum(link.rejections.values()) == 4)
        pause = gcs.frame(gcs.pause(resume=False))
        gcs.send(pause)
        assert gcs.wait(lambda: len(link.accepted) == 1)
        for _ in range(4):
            ex.step(t_end)
        assert ex.ctx.progress.paused
        gcs.send(gcs.frame(gcs.pause(resume=True)))
        assert gcs.wait(lambda: len(link.accepted) == 2)
        gcs.send(pause)  # a recorded, accepted command played again
        assert gcs.wait(lambda: sum(link.rejections.values()) == 5)
        for _ in range(10):
            ex.step(t_end)
        assert not ex.ctx.progress.paused and ex.state.startswith("flight")
        assert operator_transitions() == [] and not any("abort" in t.reason for r in records for t in r.transitions)
        assert link.rejections == {"unsigned": 1, "bad_signature": 1, "replay": 2, "stale": 1}
        assert "rejected (unsigned" in caplog.text and "rejected (replay" in caplog.text
        assert [c for c, _ in link.accepted] == ["pause", "resume"]
        assert len(gcs.of_type("COMMAND_ACK")) == 2  # rejected commands get no answer
        gcs.send(gcs.frame(gcs.abort()))
        assert gcs.wait(lambda: len(link.accepted) == 3)
        while not ex.finished:
            ex.step(t_end)
        assert gcs.wait(lambda: any("-> landed" in t for t in reassembled_statustexts(gcs.of_type("STATUSTEXT"))))
    finally:
        link.close()
        gcs.close()
        ex.estimator.close()
        b.close()
    (abort,) = operator_transitions()
    assert abort.dest == "land" and abort.reason.startswith("operator abort from ground station 255:190")
    assert ex.state == "landed" and not b.evaluation_channel().latest().crashed
    assert [(a.command, a.result) for a in gcs.of_type("COMMAND_ACK")] == [(193, 0), (193, 0), (21, 0)]
    texts = reassembled_statustexts(gcs.of_type("STATUSTEXT"))
    assert any(t.startswith("flight_hover -> land (op_abort: operator abort from ground station 255:190")
               for t in texts)
    assert sum(t.count(" -> ") for t in texts) == sum(len(r.transitions) for r in records)
    assert gcs.of_type("ATTITUDE") and gcs.of_type("LOCAL_POSITION_NED")


# -- real peers on loopback: libmavsdk as the vehicle, the emulator as a process, MAVProxy as the ground station -------
class Peer:
    """A peer process whose stdout lines are collected by a thread; stopped with a bounded wait."""

    def __init__(self, argv: list[str], env: dict[str, str] | None = None) -> None:
        self.proc = subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, cwd=ROOT,
                                     env=env)
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.seen: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self.lines.put(line.rstrip("\n"))

    def wait_for(self, prefix: str, timeout_s: float) -> str | None:
        """The first line starting with `prefix` within the timeout (lines seen before count too)."""
        for line in self.seen:
            if line.startswith(prefix):
                return line
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self.lines.get(timeout=max(0.0, min(0.1, deadline - time.monotonic())))
            except queue.Empty:
                if self.proc.poll() is not None and self.lines.empty():
                    return None
                continue
            self.seen.append(line)
            if line.startswith(prefix):
                return line
        return None

    def output(self) -> str:
        while not self.lines.empty():
            self.seen.append(self.lines.get())
        return "\n".join(self.seen)

    def stop(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=5.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(timeout=5.0)


def mavsdk_peer(port: int, seconds: float) -> int:
    """A libmavsdk autopilot on udpout://127.0.0.1:PORT: accepts arm and mode changes, streams attitude and battery."""
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.action_server import ActionServer, AllowableFlightModes
    from mavsdk.plugins.telemetry_server import (AngularVelocityBody, Battery, EulerAngle, PositionNed,
                                                 PositionVelocityNed, TelemetryServer, VelocityNed)

    system = Mavsdk(Configuration.create_with_component_type(ComponentType.AUTOPILOT))
    try:
        print(f"CONNECTION {system.add_any_connection(f'udpout://{LOOPBACK}:{port}')}", flush=True)
        server = system.server_component()
        action, telemetry = ActionServer(server), TelemetryServer(server)
        action.set_armable(True, True)
        action.set_disarmable(True, True)
        action.set_allowable_flight_modes(AllowableFlightModes(can_auto_mode=True, can_guided_mode=True,
                                                               can_stabilize_mode=True))
        requests: queue.SimpleQueue = queue.SimpleQueue()
        action.subscribe_arm_disarm(lambda result, data, _: requests.put(("ARM", bool(data.arm))))
        action.subscribe_flight_mode_change(lambda result, mode, _: requests.put(("MODE", mode.name)))
        print("READY", flush=True)
        armed, mode = False, None
        t0 = time.monotonic()
        while time.monotonic() - t0 < seconds:
            while not requests.empty():
                kind, value = requests.get()
                if kind == "ARM" and value != armed:  # set_armed_state re-fires the callback: act once per change
                    armed = value
                    action.set_armed_state(armed)
                    print(f"ARM {armed}", flush=True)
                elif kind == "MODE" and value != mode:
                    mode = value
                    print(f"MODE {mode}", flush=True)
            stamp_us = int((time.monotonic() - t0) * 1e6)
            telemetry.publish_attitude(EulerAngle(5.0, -3.0, 30.0, stamp_us), AngularVelocityBody(0.01, -0.02, 0.03))
            telemetry.publish_battery(Battery(12.1, 80.0))
            telemetry.publish_position_velocity_ned(PositionVelocityNed(PositionNed(0.0, 0.0, -1.0), VelocityNed()))
            time.sleep(0.02)
    finally:
        system.destroy()
    return 0


def start_mavsdk_peer(port: int, seconds: float) -> Peer:
    pytest.importorskip("mavsdk", reason="libmavsdk (pip install mavsdk) is not installed")
    peer = Peer([sys.executable, "-m", "tests.test_mavlink", "mavsdk-peer", str(port), str(seconds)])
    if peer.wait_for("READY", 15.0) is None:
        peer.stop()
        pytest.skip(f"the libmavsdk peer did not start: {peer.output()[-500:]}")
    return peer


def test_libmavsdk_vehicle_accepts_offboard_and_arming_and_streams_attitude(caplog):
    caplog.set_level(logging.INFO)
    port = free_udp_port()
    peer = start_mavsdk_peer(port, 30.0)
    b = None
    try:
        b = MavlinkBackend(MavlinkParams(url=f"udpin:{LOOPBACK}:{port}", autopilot="px4"))
        assert isinstance(b.clock(), WallClock) and b.camera_calibration() is None and not b.supports_faults()
        with pytest.raises(NotSupported):
            b.evaluation_channel()
        with pytest.raises(NotSupported):
            b.inject_fault("link_drop", duration_s=1.0)
        time.sleep(0.3)
        batch = b.read()
        assert batch.link.connected and batch.battery_v == pytest.approx(12.1) and not batch.armed
        att = batch.attitude  # published in degrees, read in radians
        assert (att.roll_rad, att.pitch_rad, att.yaw_rad) == pytest.approx(
            (math.radians(5.0), math.radians(-3.0), math.radians(30.0)), abs=1e-6)
        t0 = time.monotonic()
        b.arm()  # stream > 1 s, DO_SET_MODE(1, 6, 0), then COMPONENT_ARM_DISARM(1)
        arm_s = time.monotonic() - t0
        assert b.read().armed and b.custom_mode == 393216 and ap.PX4.in_control(b.custom_mode)
        assert peer.wait_for("ARM True", 2.0) and peer.wait_for("MODE OFFBOARD", 2.0)
        assert 1.2 <= arm_s <= 6.0 and b.stats.acks >= 5 and b.link_health(b.clock().now()).rx_errors == 0
        for _ in range(10):
            b.write(AttitudeCommand(0.05, 0.0, 0.1, b.vehicle.hover_thrust_n))
            time.sleep(0.05)
        b.disarm()
        assert not b.read().armed and peer.wait_for("ARM False", 2.0)

        # The executive on this link: killing the peer mid-flight is caught by the failsafe.
        b.arm()
        estimator, controller = ScriptedEstimator(), RecordingController(thrust_n=b.vehicle.hover_thrust_n)
        ex = Executive(b, estimator, controller, b.vehicle, default_params(), [])
        estimator.r_I, estimator.quality = np.array([0.0, 0.0, -1.0]), TrackingQuality.GOOD
        ex.ctx.setpoint.r_I = np.array([0.0, 0.0, -1.0])
        ex.ctx.setpoint.target_r_I = ex.ctx.setpoint.r_I.copy()
        ex.machine.set_state("flight_hover")
        records = [ex.tick() for _ in range(10)]
        assert all(r.batch.link.connected for r in records) and ex.state == "flight_hover"
        peer.proc.send_signal(signal.SIGKILL)
        t_kill = time.monotonic()
        transitions = []
        while not transitions and time.monotonic() - t_kill < 3.0:
            transitions = [t for t in ex.tick().transitions if "link_lost" in t.reason]
        detected_s = time.monotonic() - t_kill
        assert transitions and transitions[0].dest == "land" and detected_s <= 0.5, detected_s
        assert "MAVLink link lost" in caplog.text and "failsafe: link_lost" in caplog.text
        assert not b.read().link.connected  # and read() does not raise
    finally:
        if b is not None:
            b.close()
        peer.stop()


def test_the_emulator_as_a_process_on_the_wall_clock_and_its_death(caplog):
    caplog.set_level(logging.INFO)
    peer = Peer([sys.executable, "-m", "hal.mavlink.vehicle_sim", "--autopilot", "px4", "--seed", "1"])
    b = None
    try:
        line = peer.wait_for("PORT", 15.0)
        assert line is not None, peer.output()
        b = MavlinkBackend(MavlinkParams(url=f"udpout:{LOOPBACK}:{int(line.split()[1])}", autopilot="px4"), seed=1)
        time.sleep(0.3)
        assert len(b.read().imu) >= 40  # 200 Hz requested
        b.arm()
        for _ in range(20):
            b.write(AttitudeCommand(0.0, 0.0, 0.0, 1.05 * b.vehicle.hover_thrust_n))
            time.sleep(0.05)
        batch = b.read()
        assert batch.armed and batch.link.connected and batch.link.rx_errors == 0
        delays = {}
        for sig, back in ((signal.SIGSTOP, signal.SIGCONT), (signal.SIGKILL, None)):
            peer.proc.send_signal(sig)
            t0 = time.monotonic()
            while b.read().link.connected and time.monotonic() - t0 < 2.0:
                time.sleep(0.005)
            delays[sig.name] = time.monotonic() - t0
            assert delays[sig.name] <= 0.5, delays
            if back is not None:
                peer.proc.send_signal(back)
                t0 = time.monotonic()
                while not b.read().link.connected and time.monotonic() - t0 < 2.0:
                    time.sleep(0.005)
                assert b.read().link.connected
        batch = b.read()
        assert not batch.link.connected and batch.battery_v is None
        assert caplog.text.count("MAVLink link lost") == 2
    finally:
        if b is not None:
            b.close()
        peer.stop()


@pytest.mark.mavproxy
def test_mavproxy_as_a_ground_station_sees_the_telemetry():
    """MAVProxy (master udpin, forwarding to a listener) detects the vehicle, relays every telemetry message, shows
    the PX4 mode of the state by name and fetches every mission parameter."""
    target = Path(os.environ.get("MAVPROXY_TARGET", Path(sys.prefix) / "mavproxy"))
    if not (target / "MAVProxy" / "mavproxy.py").is_file():
        message = f"MAVProxy is not installed in {target} (make test-tools: tests/tools/mavproxy.txt)"
        if os.environ.get("CI"):
            pytest.fail(message)
        pytest.skip(message)
    from executive.gcs_info import PX4_MODES, mission_parameters

    master, out = free_udp_port(), free_udp_port()
    listener = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    listener.bind((LOOPBACK, out))
    listener.settimeout(0.1)
    mavproxy = Peer([sys.executable, "-m", "MAVProxy.mavproxy", f"--master=udpin:{LOOPBACK}:{master}",
                     f"--out=udpout:{LOOPBACK}:{out}", "--daemon", "--no-state",
                     "--default-modules=param,cmdlong,mode,wp"],
                    env={**os.environ, "PYTHONPATH": os.pathsep.join([str(target), str(ROOT)])})
    parameters = mission_parameters(load_mission(EMAV))
    link = None
    try:
        link = GroundStationLink(f"udpout:{LOOPBACK}:{master}", KEY, lambda command, source: None,
                                 parameters=parameters)
        assert mavproxy.wait_for("Detected vehicle 1:191", 20.0), mavproxy.output()
        from tests.doubles import Harness

        h = Harness()
        h.ex.observers.append(link)
        h.track()
        parser = mavlink.MAVLink(None)
        parser.robust_parsing = True
        seen: set[str] = set()
        texts = []
        wanted = {"HEARTBEAT", "ATTITUDE", "LOCAL_POSITION_NED", "STATUSTEXT", "SYS_STATUS", "BATTERY_STATUS"}
        deadline = time.monotonic() + 20.0
        received = f"Received {len(parameters)} parameters"  # after MAVProxy's prompt ("LAND> ")
        while time.monotonic() < deadline and not (wanted <= seen and received in mavproxy.output()):
            h.tick()
            try:
                data, _ = listener.recvfrom(65535)
            except socket.timeout:
                continue
            for m in parser.parse_buffer(data) or []:
                if (m.get_srcSystem(), m.get_srcComponent()) == (1, 191):
                    seen.add(m.get_type())
                    if m.get_type() == "STATUSTEXT":
                        texts.append(m.text)
        assert wanted <= seen, seen
        assert any("preflight -> takeoff" in t for t in texts)
        assert received in mavproxy.output(), mavproxy.output()
        assert link.sent["PARAM_VALUE"] >= len(parameters) and link.sent["HOME_POSITION"] >= 1
        shown = {line.rsplit("Mode ", 1)[1] for line in mavproxy.output().splitlines()
                 if line.split("> ")[-1].startswith("Mode ")}
        names = {"MISSION", "TAKEOFF", "LOITER", "STABILIZED", "LAND", "MANUAL"}
        assert shown and shown <= names, mavproxy.output()
        visited = {str(s) for s in h.visited} | {"preflight"}
        expected = {mavutil_name(PX4_MODES[s]) for s in visited}
        assert shown <= expected, (shown, expected)
    finally:
        if link is not None:
            link.close()
        mavproxy.stop()
        listener.close()


def mavutil_name(mode: tuple[int, int]) -> str:
    """The name pymavlink (and so MAVProxy) gives a PX4 (main, sub) mode."""
    from pymavlink import mavutil

    return mavutil.interpret_px4_mode(0, (mode[0] << 16) | (mode[1] << 24))


# -- whole missions --------------------------------------------------------------------------------------------------
@pytest.mark.sitl
@pytest.mark.parametrize("autopilot", AUTOPILOTS)
def test_emav_window_mission_on_mavlink_has_the_sim_outcome(autopilot):
    """`executive run missions/emav_window.yaml --backend mavlink` (needs the executive.backends entry point)."""
    try:
        plugins.load("backend", "mavlink")
    except plugins.PluginError as exc:
        pytest.fail(f"register the backend: executive.backends mavlink = hal.mavlink.backend:MavlinkBackend ({exc})")
    mission = mocap_mission(EMAV)
    sim = run_mission(mission).summary
    if autopilot == "px4":
        result = run_mission(mission, backend_name="mavlink").summary
    else:
        mission = dataclasses.replace(mission, backend=dataclasses.replace(
            mission.backend, name="mavlink", params=MavlinkParams(autopilot=autopilot)))
        result = run_mission(mission).summary
    assert result["outcome"] == sim["outcome"] == "landed", (autopilot, result["transitions"])
    assert result["window_passed"] is sim["window_passed"] is True
    assert not any("link_lost" in t[4] for t in result["transitions"])
    assert not any(e.startswith("crash") for _, e in result["events"])


HOVER = MISSIONS / "hover_60s.yaml"
STEP_M = 1.0  # a lateral step the executive flies at about 30 deg of tilt


def _lateral_step_flight(emulator: VehicleSimParams) -> dict[str, np.ndarray]:
    """`--backend mavlink` on ArduPilot: hover at 1 m, a 1 m lateral step (cruise speed 0: the setpoint
    jumps), hover, land; the truth per executive step (time, height, x, tilt) and the final state."""
    mission = mocap_mission(HOVER)
    plan = dataclasses.replace(mission.mission, cruise_speed_m_s=0.0, waypoints=(
        Waypoint((0.0, 0.0), 1.0, dwell_s=4.0), Waypoint((STEP_M, 0.0), 1.0, dwell_s=4.0)))
    mission = dataclasses.replace(mission, mission=plan, max_time_s=60.0)
    params = dataclasses.replace(MavlinkBackend.adopt_params(mission.backend.params), autopilot="ardupilot")
    b = MavlinkBackend(dataclasses.replace(params, emulator=dataclasses.replace(
        emulator, sim=params.emulator.sim)), mission.vehicle, mission.world, mission.seed)
    truth, rows = b.evaluation_channel(), []

    def record(step) -> None:
        s = truth.latest()
        rows.append((step.t_s, s.height_m, float(s.r_I[0]), math.acos(math.cos(s.euler_rad[0]) * math.cos(s.euler_rad[1]))))

    ex = executive_on(mission, b, [record])
    try:
        ex.run(mission.max_time_s)
    finally:
        ex.estimator.close()
        b.close()
    end = truth.latest()
    assert ex.state == "landed" and end.on_ground and not end.crashed and not b.peer.armed
    return {"rows": np.array(rows)}


def _manoeuvre(rows: np.ndarray) -> np.ndarray:
    """The rows from 1 s before the vehicle is a third of the way across to 3 s after."""
    t_mid = rows[np.argmax(rows[:, 2] > STEP_M / 3.0), 0]
    return rows[(rows[:, 0] > t_mid - 1.0) & (rows[:, 0] < t_mid + 3.0)]


@pytest.mark.sitl
def test_a_lateral_step_at_30_deg_on_a_boosting_ardupilot_flies_as_without_boost(monkeypatch):
    """ATC_ANGLE_BOOST 1 with the backend's compensation flies the step the way an ArduPilot without boost does:
    truth height within 5 cm of it all the way through, and within 5 cm of the hover height (the thrust follows
    the tilt the vehicle has, not the one commanded: it climbed 39 cm); a backend unaware of the boost climbs."""
    reference = _lateral_step_flight(VehicleSimParams(angle_boost=0))["rows"]
    boosted = _lateral_step_flight(VehicleSimParams(angle_boost=1))["rows"]
    monkeypatch.setattr(MavlinkBackend, "_ensure_angle_boost", lambda self: setattr(self, "autopilot_boosts", False))
    unaware = _lateral_step_flight(VehicleSimParams(angle_boost=1))["rows"]
    step, ref = _manoeuvre(boosted), _manoeuvre(reference)
    assert math.degrees(step[:, 3].max()) > 27.0  # the manoeuvre tilts the vehicle about 30 deg
    n = min(len(step), len(ref))
    assert np.max(np.abs(step[:n, 1] - ref[:n, 1])) < 0.05
    hover = np.median(boosted[(boosted[:, 0] > step[0, 0] - 3.0) & (boosted[:, 0] < step[0, 0] - 0.5), 1])
    assert np.max(np.abs(step[:, 1] - hover)) < 0.05
    today = _manoeuvre(unaware)
    n = min(len(today), len(ref))
    assert np.max(today[:n, 1] - ref[:n, 1]) > 0.15  # the double tilt compensation climbs


def main(argv: list[str]) -> int:
    """``python -m tests.test_mavlink mavsdk-peer PORT SECONDS``: the libmavsdk vehicle the arming test starts."""
    if len(argv) == 3 and argv[0] == "mavsdk-peer":
        return mavsdk_peer(int(argv[1]), float(argv[2]))
    print(main.__doc__, file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
