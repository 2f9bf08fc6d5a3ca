"""The ground-station link's reports: PX4 modes a ground station decodes, read-only parameters, home position,
SYS_STATUS and BATTERY_STATUS, the state name on STATUSTEXT (signed commands: tests/test_mavlink.py)."""

from __future__ import annotations

import pytest
from pymavlink import mavutil
from pymavlink.dialects.v20 import ardupilotmega as mavlink

from executive.gcs import GroundStationLink
from executive.gcs_info import PX4_MODES, heartbeat_mode, mission_parameters, sensor_bits
from executive.mission.model import load_mission
from executive.vocabulary import State
from tests.doubles import Harness
from tests.test_mavlink import EMAV, KEY, LOOPBACK, FakeGroundStation

DECODED = {  # what a ground station shows for each state: the table in executive.gcs_info
    "preflight": "MISSION", "takeoff": "TAKEOFF", "acquire": "TAKEOFF", "flight_hover": "LOITER",
    "flight_realign": "LOITER", "flight_waypoint": "MISSION", "safethrust": "STABILIZED", "land": "LAND",
    "blindland": "LAND", "landed": "LAND", "abort": "LAND", "emergency": "MANUAL",
}


@pytest.mark.parametrize("state", [s for s in State if s is not State.FLIGHT])
def test_every_state_has_a_px4_mode_that_pymavlink_decodes_by_name(state):
    for armed in (False, True):
        base, custom = heartbeat_mode(state, armed)
        beat = mavlink.MAVLink_heartbeat_message(2, mavlink.MAV_AUTOPILOT_PX4, base, custom, 4, 3)
        assert mavutil.mode_string_v10(beat) == DECODED[state]
        assert bool(base & mavlink.MAV_MODE_FLAG_SAFETY_ARMED) is armed
        assert base & mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
        auto = PX4_MODES[state][0] == mavutil.PX4_CUSTOM_MAIN_MODE_AUTO
        assert bool(base & mavlink.MAV_MODE_FLAG_AUTO_ENABLED) is auto
        assert bool(base & mavlink.MAV_MODE_FLAG_MANUAL_INPUT_ENABLED) is not auto


def test_sensor_bits_follow_the_health_flags():
    present, enabled, healthy = sensor_bits("flight_hover", (), True, 10)
    assert healthy == present and enabled == present
    _, enabled, healthy = sensor_bits("preflight", ("estimator_lost", "battery_low"), False, 0)
    for bit in ("VISION_POSITION", "BATTERY", "3D_GYRO", "3D_ACCEL"):
        assert not healthy & getattr(mavlink, f"MAV_SYS_STATUS_SENSOR_{bit}")
    assert not enabled & mavlink.MAV_SYS_STATUS_SENSOR_MOTOR_OUTPUTS
    assert not enabled & mavlink.MAV_SYS_STATUS_SENSOR_XY_POSITION_CONTROL


@pytest.fixture
def linked():
    """A harness executive with a ground-station link to a fake ground station on loopback."""
    gcs = FakeGroundStation()
    parameters = mission_parameters(load_mission(EMAV))
    h = Harness()
    link = GroundStationLink(f"udpout:{LOOPBACK}:{gcs.port}", KEY, h.ex.operator, parameters=parameters)
    h.ex.observers.append(link)
    yield h, link, gcs, parameters
    link.close()
    gcs.close()


def _text(m) -> str:
    return m.text.decode() if isinstance(m.text, bytes) else m.text


def test_the_heartbeat_reports_the_px4_mode_and_the_first_gcs_heartbeat_gets_the_state_name(linked):
    h, link, gcs, _ = linked
    h.put("flight_hover")
    h.track(r_I=(0.0, 0.0, -1.0))
    h.tick()
    assert h.ex.state == "flight_hover"
    assert gcs.wait(lambda: any(mavutil.mode_string_v10(b) == "LOITER" for b in gcs.of_type("HEARTBEAT")), 3.0)
    assert {b.autopilot for b in gcs.of_type("HEARTBEAT")} == {mavlink.MAV_AUTOPILOT_PX4}
    gcs.send(gcs.frame(mavlink.MAVLink_heartbeat_message(6, 8, 0, 0, 4, 3), key=None))
    assert gcs.wait(lambda: any(_text(m) == f"state {h.ex.state}" for m in gcs.of_type("STATUSTEXT")))


def test_parameters_are_listed_read_by_name_and_index_and_not_set(linked):
    h, link, gcs, parameters = linked
    h.tick()
    assert gcs.wait(lambda: gcs.vehicle is not None)
    gcs.send(gcs.frame(mavlink.MAVLink_param_request_list_message(1, 191), key=None))
    assert gcs.wait(lambda: len(gcs.of_type("PARAM_VALUE")) == len(parameters))
    values = gcs.of_type("PARAM_VALUE")
    assert [(v.param_id, v.param_index, v.param_count) for v in values] == [
        (name, i, len(parameters)) for i, name in enumerate(parameters)]
    assert [v.param_value for v in values] == pytest.approx(list(parameters.values()), rel=1e-6)
    assert parameters["MIS_WP_COUNT"] == 4 and parameters["MIS_TAKEOFF_ALT"] == 1.0
    gcs.received.clear()
    gcs.send(gcs.frame(mavlink.MAVLink_param_request_read_message(1, 191, b"GF_MAX_HGT", -1), key=None))
    gcs.send(gcs.frame(mavlink.MAVLink_param_request_read_message(1, 191, b"", 2), key=None))
    gcs.send(gcs.frame(mavlink.MAVLink_param_set_message(1, 191, b"VEH_MASS", 9.0, 9), key=None))
    gcs.send(gcs.frame(mavlink.MAVLink_param_request_read_message(1, 191, b"NO_SUCH_PARAM", -1), key=None))
    gcs.send(gcs.frame(mavlink.MAVLink_param_request_list_message(7, 191), key=None))  # another vehicle's
    assert gcs.wait(lambda: len(gcs.of_type("PARAM_VALUE")) == 3)
    got = [(v.param_id, v.param_value) for v in gcs.of_type("PARAM_VALUE")]
    assert got == [("GF_MAX_HGT", pytest.approx(parameters["GF_MAX_HGT"])),
                   ("MIS_CRUISE_SPD", pytest.approx(parameters["MIS_CRUISE_SPD"])),
                   ("VEH_MASS", pytest.approx(parameters["VEH_MASS"]))]  # unchanged: read-only
    assert link.parameters["VEH_MASS"] == pytest.approx(1.2)


def test_home_position_is_sent_once_set_and_on_request(linked):
    h, link, gcs, _ = linked
    h.tick()
    assert gcs.wait(lambda: gcs.vehicle is not None)
    ask = mavlink.MAVLink_command_long_message(1, 191, 410, 0, 0, 0, 0, 0, 0, 0, 0)
    gcs.send(gcs.frame(ask, key=None))
    assert gcs.wait(lambda: gcs.of_type("COMMAND_ACK"))
    assert gcs.of_type("COMMAND_ACK")[-1].result == mavlink.MAV_RESULT_TEMPORARILY_REJECTED  # no pose yet
    h.put("flight_hover")
    h.track(r_I=(0.4, -0.2, -1.1))
    h.tick()
    assert gcs.wait(lambda: len(gcs.of_type("HOME_POSITION")) == 1)
    gcs.send(gcs.frame(ask, key=None))
    request = mavlink.MAVLink_command_long_message(1, 191, 512, 0, mavlink.MAVLINK_MSG_ID_HOME_POSITION, 0, 0, 0, 0,
                                                   0, 0)
    gcs.send(gcs.frame(request, key=None))
    interval = mavlink.MAVLink_command_long_message(1, 191, 511, 0, 33, 1e5, 0, 0, 0, 0, 0)
    gcs.send(gcs.frame(interval, key=None))
    assert gcs.wait(lambda: len(gcs.of_type("HOME_POSITION")) == 3 and len(gcs.of_type("COMMAND_ACK")) == 4)
    home = gcs.of_type("HOME_POSITION")[-1]
    assert (home.x, home.y, home.z) == pytest.approx((0.4, -0.2, -1.1)) and home.latitude == home.longitude == 0
    assert [(a.command, a.result) for a in gcs.of_type("COMMAND_ACK")[1:]] == [
        (410, mavlink.MAV_RESULT_ACCEPTED), (512, mavlink.MAV_RESULT_ACCEPTED), (511, mavlink.MAV_RESULT_UNSUPPORTED)]
    assert link.accepted == [] and sum(link.rejections.values()) == 0  # read-only: no operator command, no refusal


def test_sys_status_and_battery_status_carry_the_battery_and_health(linked):
    h, link, gcs, _ = linked
    h.backend.battery_v = 11.73
    h.put("flight_hover")
    h.track()
    for _ in range(3):
        h.tick()
    assert gcs.wait(lambda: gcs.of_type("SYS_STATUS") and gcs.of_type("BATTERY_STATUS"))
    status, battery = gcs.of_type("SYS_STATUS")[-1], gcs.of_type("BATTERY_STATUS")[-1]
    assert status.voltage_battery == 11730 and battery.voltages[0] == 11730 and battery.voltages[1] == 0xFFFF
    assert status.battery_remaining == -1 and battery.current_battery == -1
    assert status.onboard_control_sensors_health & mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION
    h.lose()
    h.run_for(3.0)  # past the status period, with the estimator lost
    assert gcs.wait(lambda: not gcs.of_type("SYS_STATUS")[-1].onboard_control_sensors_health
                    & mavlink.MAV_SYS_STATUS_SENSOR_VISION_POSITION)
