"""Foxglove's well-known message types as JSON Schemas (jsonschema encoding), and builders of their messages.

Foxglove Studio recognises a channel by its schema name (`foxglove.PoseInFrame`, ...) and draws it in its 3D,
Image and Log panels. The schemas below state the fields of Foxglove's published message definitions that these
messages use (each message carries every field its type requires). Frames: `world` is the inertial frame I
(x forward, y right, z down, as everywhere inside); `map` is the same origin with z up (a static
FrameTransform map -> world, a half turn about x), the natural fixed frame of a 3D view.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

WORLD, MAP = "world", "map"
LINE_STRIP, LINE_LOOP, LINE_LIST = 0, 1, 2
LOG_LEVEL = {"DEBUG": 1, "INFO": 2, "WARNING": 3, "ERROR": 4, "FATAL": 5}


# -- schemas --------------------------------------------------------------------------------------------------
def _obj(title: str, required: bool = True, **properties) -> dict:
    schema = {"title": title, "type": "object", "properties": properties}
    if required:
        schema["required"] = list(properties)
    return schema


def _arr(items: dict) -> dict:
    return {"type": "array", "items": items}


NUM, STR, BOOL = {"type": "number"}, {"type": "string"}, {"type": "boolean"}
TIME = _obj("time", sec={"type": "integer", "minimum": 0}, nsec={"type": "integer", "minimum": 0, "maximum": 999999999})
DURATION = _obj("duration", sec={"type": "integer"}, nsec={"type": "integer", "minimum": 0, "maximum": 999999999})
VECTOR3 = _obj("foxglove.Vector3", x=NUM, y=NUM, z=NUM)
POINT3 = _obj("foxglove.Point3", x=NUM, y=NUM, z=NUM)
QUATERNION = _obj("foxglove.Quaternion", x=NUM, y=NUM, z=NUM, w=NUM)
POSE = _obj("foxglove.Pose", position=VECTOR3, orientation=QUATERNION)
COLOR = _obj("foxglove.Color", r=NUM, g=NUM, b=NUM, a=NUM)
CUBE = _obj("foxglove.CubePrimitive", pose=POSE, size=VECTOR3, color=COLOR)
LINE = _obj("foxglove.LinePrimitive", type={"type": "integer", "enum": [LINE_STRIP, LINE_LOOP, LINE_LIST]},
            pose=POSE, thickness=NUM, scale_invariant=BOOL, points=_arr(POINT3), color=COLOR, colors=_arr(COLOR),
            indices=_arr({"type": "integer", "minimum": 0}))
TEXT = _obj("foxglove.TextPrimitive", pose=POSE, billboard=BOOL, font_size=NUM, scale_invariant=BOOL, color=COLOR,
            text=STR)
_ANY_PRIMITIVE = _arr({"type": "object"})  # arrows, spheres, cylinders, triangles, models: always empty here
ENTITY = _obj("foxglove.SceneEntity", timestamp=TIME, frame_id=STR, id=STR, lifetime=DURATION, frame_locked=BOOL,
              metadata=_arr(_obj("foxglove.KeyValuePair", key=STR, value=STR)), arrows=_ANY_PRIMITIVE,
              cubes=_arr(CUBE), spheres=_ANY_PRIMITIVE, cylinders=_ANY_PRIMITIVE, lines=_arr(LINE),
              triangles=_ANY_PRIMITIVE, texts=_arr(TEXT), models=_ANY_PRIMITIVE)
DELETION = _obj("foxglove.SceneEntityDeletion", timestamp=TIME, type={"type": "integer", "enum": [0, 1]}, id=STR)

SCHEMAS: dict[str, dict] = {
    "foxglove.PoseInFrame": _obj("foxglove.PoseInFrame", timestamp=TIME, frame_id=STR, pose=POSE),
    "foxglove.FrameTransform": _obj("foxglove.FrameTransform", timestamp=TIME, parent_frame_id=STR,
                                    child_frame_id=STR, translation=VECTOR3, rotation=QUATERNION),
    "foxglove.SceneUpdate": _obj("foxglove.SceneUpdate", deletions=_arr(DELETION), entities=_arr(ENTITY)),
    "foxglove.Log": _obj("foxglove.Log", timestamp=TIME, level={"type": "integer", "enum": [0, 1, 2, 3, 4, 5]},
                         message=STR, name=STR, file=STR, line={"type": "integer", "minimum": 0}),
    "foxglove.CompressedImage": _obj("foxglove.CompressedImage", timestamp=TIME, frame_id=STR,
                                     data={"type": "string", "contentEncoding": "base64"}, format=STR),
}


# -- message builders -----------------------------------------------------------------------------------------
def stamp(ns: int) -> dict:
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _xyz(v) -> dict:
    x, y, z = (float(a) for a in np.asarray(v, float).ravel()[:3])
    return {"x": x, "y": y, "z": z}


def quaternion(R: np.ndarray | None) -> dict:
    """A rotation matrix as a Foxglove quaternion (identity for None)."""
    if R is None:
        return {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
    x, y, z, w = Rotation.from_matrix(np.asarray(R, float).reshape(3, 3)).as_quat()
    return {"x": float(x), "y": float(y), "z": float(z), "w": float(w)}


def _pose(r, R=None) -> dict:
    return {"position": _xyz(r), "orientation": quaternion(R)}


def pose_in_frame(ns: int, r_I, R_IH=None) -> dict:
    return {"timestamp": stamp(ns), "frame_id": WORLD, "pose": _pose(r_I, R_IH)}


def frame_transform(ns: int, parent: str, child: str, r, R=None) -> dict:
    return {"timestamp": stamp(ns), "parent_frame_id": parent, "child_frame_id": child, "translation": _xyz(r),
            "rotation": quaternion(R)}


def map_to_world(ns: int) -> dict:
    """The static z-up `map` frame over the z-down inertial frame `world`."""
    return frame_transform(ns, MAP, WORLD, (0.0, 0.0, 0.0), np.diag([1.0, -1.0, -1.0]))


def log(ns: int, level: str, message: str, name: str) -> dict:
    return {"timestamp": stamp(ns), "level": LOG_LEVEL[level], "message": message, "name": name, "file": "",
            "line": 0}


def compressed_image(ns: int, frame_id: str, data_b64: str, image_format: str) -> dict:
    return {"timestamp": stamp(ns), "frame_id": frame_id, "data": data_b64, "format": image_format}


def color(r: float, g: float, b: float, a: float = 1.0) -> dict:
    return {"r": r, "g": g, "b": b, "a": a}


def line(points, rgba: dict, kind: int = LINE_STRIP, thickness: float = 0.02) -> dict:
    return {"type": kind, "pose": _pose((0, 0, 0)), "thickness": thickness, "scale_invariant": False,
            "points": [_xyz(p) for p in points], "color": rgba, "colors": [], "indices": []}


def cube(center, size, yaw_rad: float, rgba: dict) -> dict:
    return {"pose": _pose(center, Rotation.from_euler("z", yaw_rad).as_matrix()), "size": _xyz(size), "color": rgba}


def entity(ns: int, entity_id: str, cubes=(), lines=(), metadata: dict[str, str] | None = None) -> dict:
    return {"timestamp": stamp(ns), "frame_id": WORLD, "id": entity_id, "lifetime": {"sec": 0, "nsec": 0},
            "frame_locked": False, "metadata": [{"key": k, "value": v} for k, v in (metadata or {}).items()],
            "arrows": [], "cubes": list(cubes), "spheres": [], "cylinders": [], "lines": list(lines),
            "triangles": [], "texts": [], "models": []}


def world_scene(ns: int, world, geofence, waypoints: list) -> dict:
    """Walls and boxes (cubes), window rims (loops), the geofence (its box's edges) and the waypoint path, in `world`."""
    entities = []
    grey, gold, red, blue = color(0.6, 0.6, 0.65, 0.6), color(1.0, 0.8, 0.0), color(1.0, 0.2, 0.2), color(0, 0.6, 1)
    for i, wall in enumerate(world.walls):
        (x0, y0), (x1, y1) = wall.start_m, wall.end_m
        yaw = math.atan2(y1 - y0, x1 - x0)
        rims = []
        for j, o in enumerate(wall.openings):
            c = wall.center_of(j)
            a = np.linspace(0.0, 2 * math.pi, 48, endpoint=False)
            rims.append(line(np.stack([c[0] + o.radius_m * np.cos(a) * math.cos(yaw),
                                       c[1] + o.radius_m * np.cos(a) * math.sin(yaw),
                                       c[2] - o.radius_m * np.sin(a)], axis=1), gold, LINE_LOOP, 0.03))
        wall_box = cube(((x0 + x1) / 2, (y0 + y1) / 2, -wall.height_m / 2),
                        (wall.length_m, wall.thickness_m, wall.height_m), yaw, grey)
        entities.append(entity(ns, f"wall_{i}", cubes=[wall_box], lines=rims))
    for i, box in enumerate(world.boxes):
        (x0, y0), (x1, y1) = box.min_m, box.max_m
        entities.append(entity(ns, f"box_{i}", cubes=[cube(((x0 + x1) / 2, (y0 + y1) / 2, -box.height_m / 2),
                                                            (x1 - x0, y1 - y0, box.height_m), 0.0,
                                                            color(0.65, 0.55, 0.4, 0.8))]))
    if geofence is not None:
        (xa, xb), (ya, yb), top = geofence.x_m, geofence.y_m, -geofence.max_height_m
        corners = [(x, y, z) for z in (0.0, top) for x, y in ((xa, ya), (xb, ya), (xb, yb), (xa, yb))]
        edges = [corners[i] for a, b in [(0, 1), (1, 2), (2, 3), (3, 0), (4, 5), (5, 6), (6, 7), (7, 4),
                                         (0, 4), (1, 5), (2, 6), (3, 7)] for i in (a, b)]
        entities.append(entity(ns, "geofence", lines=[line(edges, red, LINE_LIST, 0.02)]))
    if waypoints:
        entities.append(entity(ns, "waypoints", lines=[line(waypoints, blue, LINE_STRIP, 0.015)]))
    return {"deletions": [], "entities": entities}
