"""The geometry check of a mission file: every place it flies to inside the geofence and clear of the walls.

The flown path is the executive's: a vertical climb from the start to the takeoff height, straight legs
(takeoff point -> waypoint 1 -> ... -> last waypoint, at the waypoint heights), then, when the plan lands,
a vertical descent. No waypoints is a takeoff-hover-land mission, accepted only with `land: true`. The
vehicle is the simulator's collision sphere (`physics.collision_radius_m`, its default on other backends);
that radius is the margin to the geofence, to every wall and to the rim of every opening a leg passes
through. Errors are "key.path: reason" so the loader can point at the line.
"""

from __future__ import annotations

from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np

from hal.simparams import SimParams
from hal.world import MAX_BOXES, World, leg_touches

MAX_WALLS = 64
MAX_WAYPOINTS = 500
HOVER_HINT = ("needs at least one waypoint when the plan does not land (no waypoints and land: true is a "
              "takeoff-hover-land mission)")


def sim_params(params: Any, depth: int = 3) -> SimParams | None:
    """The simulator's parameters in a backend's parameters: themselves, or nested in an emulator's."""
    if isinstance(params, SimParams):
        return params
    if depth == 0 or not is_dataclass(params):
        return None
    for f in fields(params):
        found = sim_params(getattr(params, f.name), depth - 1)
        if found is not None:
            return found
    return None


def vehicle_radius_m(mission: Any) -> float:
    """The vehicle's sphere against walls: the simulator's collision sphere (its default on other backends)."""
    return (sim_params(mission.backend.params) or SimParams()).physics.collision_radius_m


def check_geometry(mission: Any) -> None:
    """Raise ValueError("key.path: reason") for the first point or leg of the mission the vehicle cannot fly."""
    plan, world = mission.mission, mission.world
    if not plan.waypoints and not plan.land:
        raise ValueError(f"mission.waypoints: {HOVER_HINT}")
    if len(plan.waypoints) > MAX_WAYPOINTS:
        raise ValueError(f"mission.waypoints: at most {MAX_WAYPOINTS} waypoints, got {len(plan.waypoints)}")
    if len(world.walls) > MAX_WALLS:
        raise ValueError(f"world.walls: at most {MAX_WALLS} walls, got {len(world.walls)}")
    if len(world.boxes) > MAX_BOXES:
        raise ValueError(f"world.boxes: at most {MAX_BOXES} boxes, got {len(world.boxes)}")
    sim = sim_params(mission.backend.params) or SimParams()
    radius = vehicle_radius_m(mission)
    ground = np.array([sim.start_xy_m[0], sim.start_xy_m[1], 0.0])
    takeoff = np.array([sim.start_xy_m[0], sim.start_xy_m[1], -plan.takeoff_height_m])
    points = [("mission.takeoff_height_m", "the takeoff point", takeoff)]
    points += [(f"mission.waypoints[{i}]", f"waypoint {i}", np.array([w.xy_m[0], w.xy_m[1], -w.height_m]))
               for i, w in enumerate(plan.waypoints)]
    for key, name, r_I in points:
        _check_point(mission.geofence, world, key, name, r_I, radius)
    legs = [("mission.takeoff_height_m", "the climb from the start", ground, takeoff)]
    legs += [(points[i][0], f"the leg from {points[i - 1][1]} to {points[i][1]}", points[i - 1][2], points[i][2])
             for i in range(1, len(points))]
    if plan.land:
        legs.append(("mission.land", f"the descent from {points[-1][1]}", points[-1][2],
                     np.array([points[-1][2][0], points[-1][2][1], 0.0])))
    for key, name, r0, r1 in legs:
        _check_leg(world, key, name, r0, r1, radius)


def _check_point(fence: Any, world: World, key: str, name: str, r_I: np.ndarray, radius: float) -> None:
    """Inside the geofence by the vehicle's radius, and not touching a wall."""
    x, y, height = float(r_I[0]), float(r_I[1]), -float(r_I[2])
    inside = (fence.x_m[0] + radius <= x <= fence.x_m[1] - radius and fence.y_m[0] + radius <= y <= fence.y_m[1] - radius
              and height <= fence.max_height_m - radius)
    if not inside:
        raise ValueError(f"{key}: {name} ({x:g}, {y:g}) at {height:g} m is outside the geofence (x {list(fence.x_m)}, "
                         f"y {list(fence.y_m)}, up to {fence.max_height_m:g} m) less the vehicle radius {radius:g} m")
    hit = world.collision(r_I, radius)
    if hit is not None:
        raise ValueError(f"{key}: {name} ({x:g}, {y:g}) at {height:g} m is inside {world.obstacle_name(hit)} "
                         f"(or within the vehicle radius {radius:g} m of it)")


def _check_leg(world: World, key: str, name: str, r0: np.ndarray, r1: np.ndarray, radius: float) -> None:
    """A straight leg keeps the vehicle's sphere off every wall, passing walls only through their openings."""
    for index, wall in enumerate(world.walls):
        if not leg_touches(wall, r0, r1, radius):
            continue
        opening = wall.crossing(r0, r1)
        if opening is not None:
            raise ValueError(f"{key}: {name} passes through opening {opening} of wall {index} with less than the "
                             f"vehicle radius {radius:g} m to its rim")
        raise ValueError(f"{key}: {name} hits wall {index} (outside its openings, vehicle radius {radius:g} m)")
    for index, box in enumerate(world.boxes):
        if box.leg_touches(r0, r1, radius):
            raise ValueError(f"{key}: {name} hits box {index} (vehicle radius {radius:g} m)")
