"""The world model: the ground's look, walls and circular openings (the EMAV window), with their geometry.

Shared by the simulator (collisions, pass-through, the camera's ground), the missions that describe
a world and the rerun viewer that draws it. A wall is a vertical slab standing on the ground
between two footprint points; heights are measured up from the ground (h = -z_I). The vehicle is a
sphere for collisions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from hal.ranges import above, check_range, check_ranges, closed

SKIMAGE_TEXTURES = ("gravel", "grass", "brick")


@dataclass(frozen=True)
class GroundRegion:
    """An axis-aligned rectangle of the ground painted with a special pattern (a fault)."""

    kind: str  # "textureless" | "checker"
    x_min_m: float
    y_min_m: float
    x_max_m: float
    y_max_m: float
    cell_m: float = 0.1  # checker cell size

    def validate(self) -> None:
        if self.kind not in ("textureless", "checker"):
            raise ValueError(f"kind: must be textureless or checker, got {self.kind!r}")
        check_ranges(self, REGION_RANGES)
        if not (self.x_max_m > self.x_min_m and self.y_max_m > self.y_min_m):
            raise ValueError("x_max_m: needs x_max_m > x_min_m and y_max_m > y_min_m")


REGION_RANGES = {"x_min_m": closed(-1000.0, 1000.0), "y_min_m": closed(-1000.0, 1000.0),
                 "x_max_m": closed(-1000.0, 1000.0), "y_max_m": closed(-1000.0, 1000.0), "cell_m": closed(0.01, 100.0)}


@dataclass(frozen=True)
class GroundSpec:
    """What the ground looks like: a mosaic of skimage photos or an image file, over an extent."""

    texture: str = field(default="mosaic", metadata={"file": True, "builtin": ("mosaic",) + SKIMAGE_TEXTURES})
    """"mosaic", one of SKIMAGE_TEXTURES, or an image file stretched over the extent."""
    x_min_m: float = -6.0
    y_min_m: float = -6.0
    size_m: float = 12.0
    resolution_m_px: float = 0.003
    seed: int = 0
    regions: tuple[GroundRegion, ...] = ()

    def validate(self) -> None:
        check_ranges(self, GROUND_RANGES)
        if len(self.regions) > MAX_REGIONS:
            raise ValueError(f"regions: at most {MAX_REGIONS} regions, got {len(self.regions)}")
        for index, region in enumerate(self.regions):
            try:
                region.validate()
            except ValueError as exc:
                raise ValueError(f"regions[{index}].{exc}") from None
        if not 0 < self.resolution_m_px <= self.size_m / 64:
            raise ValueError(f"resolution_m_px: must be in (0, size_m / 64], got {self.resolution_m_px}")
        if self.size_m / self.resolution_m_px > 16384:
            raise ValueError(f"resolution_m_px: {self.size_m / self.resolution_m_px:.0f} px a side is over 16384")


GROUND_RANGES = {"x_min_m": closed(-1000.0, 1000.0), "y_min_m": closed(-1000.0, 1000.0),
                 "size_m": above(0.0, 1000.0), "seed": closed(0, 10 ** 9)}
MAX_REGIONS = 64


@dataclass(frozen=True)
class Opening:
    """A circular hole in a wall: centre along the wall from its first point, centre height, diameter."""

    center_along_m: float
    center_height_m: float
    diameter_m: float = 1.0

    @property
    def radius_m(self) -> float:
        return self.diameter_m / 2.0


@dataclass(frozen=True)
class Wall:
    """A vertical wall from footprint point start to end (x, y in I), with optional openings."""

    start_m: tuple[float, float]
    end_m: tuple[float, float]
    height_m: float = 2.5
    thickness_m: float = 0.1
    openings: tuple[Opening, ...] = ()

    @property
    def length_m(self) -> float:
        return math.hypot(self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1])

    def validate(self) -> None:
        check_ranges(self, WALL_RANGES)
        if len(self.openings) > MAX_OPENINGS:
            raise ValueError(f"openings: at most {MAX_OPENINGS} openings in a wall, got {len(self.openings)}")
        if self.length_m <= 0:
            raise ValueError("end_m: a wall needs two different footprint points")
        for i, o in enumerate(self.openings):  # each opening fits inside the wall
            check_range(f"openings[{i}].diameter_m", o.diameter_m, above(0.0, min(self.length_m, self.height_m)))
            check_range(f"openings[{i}].center_along_m", o.center_along_m,
                        closed(o.radius_m, self.length_m - o.radius_m))
            check_range(f"openings[{i}].center_height_m", o.center_height_m,
                        closed(o.radius_m, self.height_m - o.radius_m))

    def local(self, r_I: np.ndarray) -> tuple[float, float, float]:
        """(along, normal, height) of a point: along the wall from start, signed normal distance, height."""
        dx, dy = self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1]
        length = math.hypot(dx, dy)
        ux, uy = dx / length, dy / length
        px, py = float(r_I[0]) - self.start_m[0], float(r_I[1]) - self.start_m[1]
        return px * ux + py * uy, -px * uy + py * ux, -float(r_I[2])

    def collides(self, r_I: np.ndarray, radius_m: float) -> bool:
        """True when a sphere of radius_m at r_I touches solid wall (not inside an opening)."""
        along, normal, height = self.local(r_I)
        d = max(0.0, abs(normal) - self.thickness_m / 2.0)
        if d >= radius_m:
            return False
        rho = math.sqrt(radius_m * radius_m - d * d)  # radius of the sphere's slice in the wall plane
        ca = min(max(along, 0.0), self.length_m)
        ch = min(max(height, 0.0), self.height_m)
        if math.hypot(along - ca, height - ch) >= rho:
            return False  # the slice misses the wall rectangle
        for opening in self.openings:
            if math.hypot(along - opening.center_along_m, height - opening.center_height_m) + rho <= opening.radius_m:
                return False
        return True

    def crossing(self, r0_I: np.ndarray, r1_I: np.ndarray) -> int | None:
        """Index of the opening the segment r0 -> r1 passes through, if it crosses the wall plane in one."""
        a0, n0, h0 = self.local(r0_I)
        a1, n1, h1 = self.local(r1_I)
        if (n0 > 0) == (n1 > 0) or n0 == n1:
            return None
        s = n0 / (n0 - n1)
        along, height = a0 + s * (a1 - a0), h0 + s * (h1 - h0)
        for index, opening in enumerate(self.openings):
            if math.hypot(along - opening.center_along_m, height - opening.center_height_m) <= opening.radius_m:
                return index
        return None

    def center_of(self, index: int) -> np.ndarray:
        """Inertial position (z down) of an opening's centre."""
        opening = self.openings[index]
        dx, dy = self.end_m[0] - self.start_m[0], self.end_m[1] - self.start_m[1]
        s = opening.center_along_m / self.length_m
        return np.array([self.start_m[0] + s * dx, self.start_m[1] + s * dy, -opening.center_height_m])


@dataclass(frozen=True)
class Box:
    """A solid block standing on the ground (a crate, a step, a table): an axis-aligned footprint and a height."""

    min_m: tuple[float, float]
    max_m: tuple[float, float]
    height_m: float = 0.3

    def validate(self) -> None:
        check_ranges(self, BOX_RANGES)
        if not (self.max_m[0] > self.min_m[0] and self.max_m[1] > self.min_m[1]):
            raise ValueError("max_m: a box needs max_m above min_m in x and in y")

    @property
    def lo(self) -> tuple[float, float, float]:
        """The box's lower corner in (x, y, height)."""
        return (self.min_m[0], self.min_m[1], 0.0)

    @property
    def hi(self) -> tuple[float, float, float]:
        return (self.max_m[0], self.max_m[1], self.height_m)

    def clearance(self, r_I: np.ndarray) -> float:
        """Distance from r_I to the box (0 inside)."""
        p = (float(r_I[0]), float(r_I[1]), -float(r_I[2]))
        return math.sqrt(sum(max(lo - x, 0.0, x - hi) ** 2 for x, lo, hi in zip(p, self.lo, self.hi)))

    def collides(self, r_I: np.ndarray, radius_m: float) -> bool:
        return self.clearance(r_I) < radius_m

    def over(self, x: float, y: float) -> bool:
        """(x, y) is strictly inside the box's footprint."""
        return self.min_m[0] < x < self.max_m[0] and self.min_m[1] < y < self.max_m[1]

    def carries(self, r_I: np.ndarray) -> bool:
        """The point is above the box's top, inside its footprint: the gear, not the sphere, meets the box there."""
        return self.over(float(r_I[0]), float(r_I[1])) and -float(r_I[2]) >= self.height_m

    def leg_touches(self, r0_I: np.ndarray, r1_I: np.ndarray, radius_m: float, tolerance_m: float = 0.01) -> bool:
        """True when a sphere moving straight from r0 to r1 comes within tolerance_m of the box."""
        p0 = (float(r0_I[0]), float(r0_I[1]), -float(r0_I[2]))
        v = (float(r1_I[0]) - p0[0], float(r1_I[1]) - p0[1], -float(r1_I[2]) - p0[2])
        return _near_box(p0, v, self.lo, self.hi, radius_m + tolerance_m) is not None


BOX_RANGES = {"min_m": closed(-1000.0, 1000.0), "max_m": closed(-1000.0, 1000.0), "height_m": above(0.0, 100.0)}
MAX_BOXES = 64


@dataclass(frozen=True)
class World:
    """The ground the camera sees, and the walls and boxes the vehicle must not touch (the camera sees them too)."""

    ground: GroundSpec = GroundSpec()
    walls: tuple[Wall, ...] = ()
    boxes: tuple[Box, ...] = ()

    def collision(self, r_I: np.ndarray, radius_m: float) -> int | None:
        """Index of the first wall a sphere touches, or None; boxes count after the walls (len(walls) + i)."""
        for index, wall in enumerate(self.walls):
            if wall.collides(r_I, radius_m):
                return index
        for index, box in enumerate(self.boxes):
            if box.collides(r_I, radius_m):
                return len(self.walls) + index
        return None

    def floor_m(self, x: float, y: float) -> float:
        """Height of what the vehicle stands on at (x, y): the top of the box it is over, else the ground (0)."""
        if not self.boxes:  # every physics step asks: most worlds have none
            return 0.0
        return max((b.height_m for b in self.boxes if b.over(x, y)), default=0.0)

    def obstacle_name(self, index: int) -> str:
        """"wall i" or "box j" of a `collision` index."""
        return f"wall {index}" if index < len(self.walls) else f"box {index - len(self.walls)}"

    def landing_xy(self, x: float, y: float, clearance_m: float) -> tuple[float, float]:
        """The nearest (x, y) from which a vertical descent to the ground keeps `clearance_m` from every wall (a
        wall is solid below its openings): pushed out along each close wall's normal, on the side it is on."""
        for _ in range(4):  # a corner pushes out of one wall into the next: a few rounds settle it
            moved = False
            for wall in self.walls:
                along, normal, _ = wall.local((x, y, 0.0))
                keep = wall.thickness_m / 2.0 + clearance_m
                if -clearance_m < along < wall.length_m + clearance_m and abs(normal) < keep:
                    ux = (wall.end_m[0] - wall.start_m[0]) / wall.length_m
                    uy = (wall.end_m[1] - wall.start_m[1]) / wall.length_m
                    push = math.copysign(keep, normal if normal != 0.0 else 1.0) - normal
                    x, y, moved = x - uy * push, y + ux * push, True
            for box in self.boxes:  # off a box's footprint: out across its nearest side
                x0, y0, x1, y1 = box.min_m[0] - clearance_m, box.min_m[1] - clearance_m, box.max_m[0] + clearance_m, \
                    box.max_m[1] + clearance_m
                if x0 < x < x1 and y0 < y < y1:
                    exits = ((x - x0, x0, y), (x1 - x, x1, y), (y - y0, x, y0), (y1 - y, x, y1))
                    _, x, y = min(exits)
                    moved = True
            if not moved:
                break
        return x, y

    def sweep(self, r0_I: list[float], r1_I: list[float], radius_m: float) -> tuple[int | None, list[tuple[int, int]]]:
        """A sphere moved from r0 to r1 (one simulation step): the wall it touches at r1, or None and the
        (wall, opening) pairs it passed through."""
        if self.boxes:  # a side or an edge; over the top the gear meets it (the simulator's floor, `floor_m`)
            r = np.array(r1_I)
            for b_index, box in enumerate(self.boxes):
                if box.collides(r, radius_m) and not box.carries(r):
                    return len(self.walls) + b_index, []
        if not self.walls:
            return None, []
        near = self.near_walls(r1_I[0], r1_I[1], radius_m + 0.05)
        if not near:
            return None, []
        r = np.array(r1_I)
        for w_index in near:
            if self.walls[w_index].collides(r, radius_m):
                return w_index, []
        passed = []
        for w_index in near:
            opening = self.walls[w_index].crossing(np.array(r0_I), r)
            if opening is not None:
                passed.append((w_index, opening))
        return None, passed

    def near_walls(self, x: float, y: float, margin_m: float) -> list[int]:
        """Walls whose plane is within margin of (x, y): the only ones worth an exact test this step."""
        near = []
        for index, wall in enumerate(self.walls):
            (x0, y0), (x1, y1) = wall.start_m, wall.end_m
            length = wall.length_m
            normal = (-(x - x0) * (y1 - y0) + (y - y0) * (x1 - x0)) / length
            if abs(normal) < margin_m + wall.thickness_m / 2:
                near.append(index)
        return near


# -- Stated ranges of a wall, and the clearance of a straight leg (the mission file's geometry check) ----------

WALL_RANGES = {"start_m": closed(-1000.0, 1000.0), "end_m": closed(-1000.0, 1000.0),
               "height_m": above(0.0, 100.0), "thickness_m": above(0.0, 10.0)}
MAX_OPENINGS = 8


def wall_clearance(wall: Wall, r_I: np.ndarray) -> float:
    """Room around r_I: a sphere of radius r there touches solid wall exactly when this is < r (the test of
    `Wall.collides`). It changes by at most the distance moved, so a point with clearance c can move by
    c - r and still keep a sphere of radius r clear."""
    return _clearance_local(wall, *wall.local(r_I))


def _clearance_local(wall: Wall, along: float, normal: float, height: float) -> float:
    """`wall_clearance` of a point given in the wall's (along, normal, height) coordinates."""
    d = max(0.0, abs(normal) - wall.thickness_m / 2.0)
    to_rectangle = math.hypot(max(0.0, -along, along - wall.length_m), max(0.0, -height, height - wall.height_m))
    clearance = math.hypot(d, to_rectangle)
    for opening in wall.openings:
        inside = opening.radius_m - math.hypot(along - opening.center_along_m, height - opening.center_height_m)
        if inside > 0.0:
            clearance = max(clearance, math.hypot(d, inside))
    return clearance


def leg_touches(wall: Wall, r0_I: np.ndarray, r1_I: np.ndarray, radius_m: float, tolerance_m: float = 0.01) -> bool:
    """True when a sphere of radius_m moving straight from r0 to r1 touches the wall's solid part or comes
    within tolerance_m of it. Exact where the sphere nears the wall's slab (the distance to a box is convex
    along a line); inside that stretch, openings are checked by sphere tracing on `wall_clearance`."""
    reach = radius_m + tolerance_m
    p0, p1 = wall.local(r0_I), wall.local(r1_I)
    v = tuple(b - a for a, b in zip(p0, p1))
    near = _near_box(p0, v, (0.0, -wall.thickness_m / 2.0, 0.0), (wall.length_m, wall.thickness_m / 2.0, wall.height_m),
                     reach)
    if near is None:
        return False
    if not wall.openings:
        return True
    length = math.sqrt(sum(c * c for c in v))
    s, s_end = near
    while True:
        room = _clearance_local(wall, *(a + s * b for a, b in zip(p0, v))) - radius_m
        if room < tolerance_m:
            return True
        if s >= s_end:
            return False
        s = min(s_end, s + room / length) if length > 0.0 else s_end


def _near_box(p: tuple[float, ...], v: tuple[float, ...], lo: tuple[float, ...], hi: tuple[float, ...],
              reach: float) -> tuple[float, float] | None:
    """The s in [0, 1] at which p + s v is closer than reach to the box [lo, hi], or None. The squared
    distance is quadratic in s between the points where a coordinate crosses a face, so each piece is solved."""
    cuts = sorted({0.0, 1.0} | {(bound - p[i]) / v[i] for i in range(3) if v[i] != 0.0 for bound in (lo[i], hi[i])
                                if 0.0 < (bound - p[i]) / v[i] < 1.0})
    found: list[float] = []
    for s0, s1 in zip(cuts, cuts[1:]):
        mid = 0.5 * (s0 + s1)
        qa = qb = qc = 0.0
        for i in range(3):
            x = p[i] + mid * v[i]
            if x < lo[i] or x > hi[i]:
                a, b = (lo[i] - p[i], -v[i]) if x < lo[i] else (p[i] - hi[i], v[i])
                qa, qb, qc = qa + b * b, qb + 2.0 * a * b, qc + a * a
        qc -= reach * reach
        if qa == 0.0:
            if qc < 0.0:
                found += [s0, s1]
            continue
        disc = qb * qb - 4.0 * qa * qc
        if disc > 0.0:
            root = math.sqrt(disc)
            lo_s, hi_s = max(s0, (-qb - root) / (2.0 * qa)), min(s1, (-qb + root) / (2.0 * qa))
            if lo_s <= hi_s:
                found += [lo_s, hi_s]
    return (min(found), max(found)) if found else None
