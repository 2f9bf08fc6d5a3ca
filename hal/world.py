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
        if not self.size_m > 0:
            raise ValueError(f"size_m: must be > 0, got {self.size_m}")
        if not 0 < self.resolution_m_px <= self.size_m / 64:
            raise ValueError(f"resolution_m_px: must be in (0, size_m / 64], got {self.resolution_m_px}")
        if self.size_m / self.resolution_m_px > 16384:
            raise ValueError(f"resolution_m_px: {self.size_m / self.resolution_m_px:.0f} px a side is over 16384")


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
        if self.length_m <= 0:
            raise ValueError("end_m: a wall needs two different footprint points")
        if self.height_m <= 0 or self.thickness_m <= 0:
            raise ValueError("height_m: height and thickness must be > 0")
        for i, o in enumerate(self.openings):
            if o.diameter_m <= 0:
                raise ValueError(f"openings[{i}]: diameter_m must be > 0")
            if not (o.radius_m <= o.center_along_m <= self.length_m - o.radius_m
                    and o.radius_m <= o.center_height_m <= self.height_m - o.radius_m):
                raise ValueError(f"openings[{i}]: the opening does not fit inside the wall")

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
class World:
    """The ground the camera sees and the walls the vehicle must not touch."""

    ground: GroundSpec = GroundSpec()
    walls: tuple[Wall, ...] = ()

    def collision(self, r_I: np.ndarray, radius_m: float) -> int | None:
        """Index of the first wall a sphere touches, or None."""
        for index, wall in enumerate(self.walls):
            if wall.collides(r_I, radius_m):
                return index
        return None

    def sweep(self, r0_I: list[float], r1_I: list[float], radius_m: float) -> tuple[int | None, list[tuple[int, int]]]:
        """A sphere moved from r0 to r1 (one simulation step): the wall it touches at r1, or None and the
        (wall, opening) pairs it passed through."""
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
