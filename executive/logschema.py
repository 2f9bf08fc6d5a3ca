"""JSON Schemas of the flight log's own records (/mission, /executive/step, /sim/truth), registered with each channel.

They describe exactly what `executive.flightlog` writes, so Foxglove and any JSON Schema validator know every field:
units are in the names (SI), frames too (`r_I` inertial z-down, `R_IH` body to inertial, row-major). JSON has no
infinity or NaN: a non-finite float is written as the string "nan", "inf" or "-inf" (FLOAT admits those).
"""

from __future__ import annotations

FLOAT = {"type": ["number", "string"], "pattern": "^(nan|inf|-inf)$"}
INT, STR, BOOL = {"type": "integer"}, {"type": "string"}, {"type": "boolean"}


def _nullable(schema: dict) -> dict:
    return {"anyOf": [schema, {"type": "null"}]}


def _floats(n: int, description: str) -> dict:
    return {"type": "array", "items": FLOAT, "minItems": n, "maxItems": n, "description": description}


def _tuple(description: str, *items: dict) -> dict:
    return {"type": "array", "prefixItems": list(items), "minItems": len(items), "maxItems": len(items),
            "description": description}


def _record(title: str, description: str, **properties) -> dict:
    return {"$schema": "https://json-schema.org/draft/2020-12/schema", "title": title, "description": description,
            "type": "object", "properties": properties, "required": list(properties)}


def _object(**properties) -> dict:
    return {"type": "object", "properties": properties, "required": list(properties)}


VEC3 = _floats(3, "x, y, z")
POSE = _object(t_capture_s=FLOAT, t_available_s=FLOAT, quality={"enum": ["good", "poor", "lost"]},
               r_I=_nullable(_floats(3, "position in I, m (z down)")),
               R_IH=_nullable(_floats(9, "body-to-inertial rotation, row-major")), keyframes=INT, points=INT,
               scale=_nullable(FLOAT), flags={"type": "array", "items": STR})
BATCH = _object(
    t_s=FLOAT,
    imu={"type": "array", "items": _floats(7, "t_s, accel_H x y z (m/s^2), gyro_H x y z (rad/s)")},
    attitude=_nullable(_floats(4, "t_s, roll, pitch, yaw (rad)")), battery_v=_nullable(FLOAT),
    link=_tuple("connected, last_rx_s, rx_errors", BOOL, _nullable(FLOAT), INT), armed=BOOL,
    frames={"type": "array", "items": _tuple("t_capture_s, seq, width, height, exposure_s", FLOAT, INT, INT, INT,
                                             FLOAT)},
    baro={"type": "array", "items": _floats(2, "t_s, altitude_m")})
REALIGN = _object(applied=BOOL, rotation_rad=FLOAT, delta_r_I=VEC3, reason=STR)

STEP = _record(
    "executive.Step", "One step of the executive: what it saw (sensor batch, poses) and decided (state, command)",
    t_s=FLOAT, state=STR, flags={"type": "array", "items": STR}, action=STR,
    transitions={"type": "array", "items": _tuple("t_s, source, dest, trigger, reason", FLOAT, STR, STR, STR, STR)},
    setpoint_r_I=_nullable(VEC3), command=_nullable(_floats(4, "roll, pitch (rad), yaw rate (rad/s), thrust (N)")),
    forces_I=_nullable(VEC3), realign_count=INT, batch=BATCH, poses={"type": "array", "items": POSE},
    realign=_nullable(REALIGN), estimator_error=_nullable(STR),
    safe_thrust_n=_nullable({**FLOAT, "description": "Eq. (7): the thrust safe thrust would apply, N"}))

TRUTH = _record(
    "executive.Truth", "The simulator's ground truth at the step (its evaluation channel, never the estimator's)",
    t_s=FLOAT, r_I=VEC3, v_I=VEC3, euler_rad=_floats(3, "roll, pitch, yaw"), thrust_n=FLOAT, on_ground=BOOL,
    crashed=BOOL)

MISSION = _record(
    "executive.Mission", "What a replay needs to rebuild the executive, and the log's clock",
    mission_path=STR, mission_text=STR, seed=INT, backend=STR, estimator=STR, controller=STR,
    calibration=_nullable({"type": "object"}), limits={"type": "object"},
    wall_start_ns={"type": "integer", "minimum": 0, "description": "log time of sim_start_s (Unix ns)"},
    sim_start_s={"type": "number", "description": "the executive's clock at wall_start_ns"})

SCHEMAS: dict[str, dict] = {"executive.Mission": MISSION, "executive.Step": STEP, "executive.Truth": TRUTH}
