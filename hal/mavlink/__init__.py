"""MAVLink backend (PX4 OFFBOARD / ArduPilot GUIDED_NOGPS attitude control) and a signed ground-station link.

`MavlinkBackend` (backend.py) streams SET_ATTITUDE_TARGET to a PX4 or ArduPilot autopilot and reads
its ATTITUDE, IMU, battery and HEARTBEAT into the HAL's SensorBatch (telemetry.py); commands.py holds
the COMMAND_LONG / PARAM exchanges, autopilot.py the per-autopilot rules, convert.py the unit and
frame conversions, hover.py the hover thrust (the vehicle's parameter, refined online), params.py the
mission parameters; the UDP / TCP / serial links and MAVLink 2 signing are link plumbing in hal.wire. vehicle_sim.py is an emulated vehicle that speaks the same
protocol on 127.0.0.1, running an emulated autopilot (firmware.py) on the simulator's physics; it
is imported only when a mission asks for it. gcs.py is `GroundStationLink`, an executive observer
that sends telemetry to a ground station and accepts its abort / pause / resume commands only when
MAVLink 2 signing verifies.
"""
