"""What stands on the ground, as the camera sees it: the walls' faces and the boxes' sides and tops, as textured
rectangles drawn over the rendered ground with a depth test.

Every pixel has a fixed ray in the camera, (x/z, y/z, 1) (the lens's: `hal.sim.lens.fisheye_rays` or the pinhole's
inverse K), so a facet's hits are one matrix product of the rays of the pixels near it: a plane's depth along each
ray, where the ray meets it in the facet's own coordinates, and the ground's depth behind it. The pixels near a
facet are found on a grid of every `BLOCK_PX`-th ray, grown by one block, so a facet thinner than a block in the
image can be missed (a wall seen edge-on). A facet's texture is a mip-mapped raster in its own metres (brick on
walls, the ground's photographs on boxes), sampled at the level of its median footprint.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from hal.sim.lens import ROW_PX
from hal.world import GroundSpec, World

BLOCK_PX = 4
Z_FRONT_M = 1e-3  # a facet's outline is clipped to this far in front of the camera
EDGE_SAMPLES = 16  # per edge of a facet's outline, projected to bound it (a fisheye bends its straight edges)
WALL_TEXTURE_M_PX = 0.004
BOX_TEXTURE_M_PX = 0.003
WALL_SHADE = 0.75  # a vertical face takes less of the overhead light than the floor
BOX_SIDE_SHADE = 0.8


@dataclass(frozen=True)
class Facet:
    """A textured rectangle: corner `origin_I`, unit axes `u_I` (texture columns) and `v_I` (rows), extents in m,
    circular holes (centre (a, b) in the facet's metres, radius); seen from the side its normal u x v points to."""

    origin_I: tuple[float, float, float]
    u_I: tuple[float, float, float]
    v_I: tuple[float, float, float]
    width_m: float
    height_m: float
    texture: str
    seed: int
    shade: float = 1.0
    holes: tuple[tuple[float, float, float], ...] = ()


def facets(world: World) -> list[Facet]:
    """The camera-visible rectangles of a world: both faces of every wall (with its openings), the four sides and
    the top of every box. Walls' tops and ends (as thin as the wall) are left out."""
    out: list[Facet] = []
    up = (0.0, 0.0, -1.0)
    for i, wall in enumerate(world.walls):
        (x0, y0), (x1, y1) = wall.start_m, wall.end_m
        ux, uy = (x1 - x0) / wall.length_m, (y1 - y0) / wall.length_m
        nx, ny = -uy, ux  # the side `Wall.local` calls positive
        half = wall.thickness_m / 2.0
        holes = tuple((o.center_along_m, o.center_height_m, o.radius_m) for o in wall.openings)
        # The +normal face runs start -> end with up as rows (u x v = +n); the -normal face end -> start.
        out.append(Facet((x0 + half * nx, y0 + half * ny, 0.0), (ux, uy, 0.0), up, wall.length_m, wall.height_m,
                         "brick", 1000 + 2 * i, WALL_SHADE, holes))
        back = tuple((wall.length_m - a, b, r) for a, b, r in holes)
        out.append(Facet((x1 - half * nx, y1 - half * ny, 0.0), (-ux, -uy, 0.0), up, wall.length_m, wall.height_m,
                         "brick", 1001 + 2 * i, WALL_SHADE, back))
    for j, box in enumerate(world.boxes):
        (xa, ya), (xb, yb), h = box.min_m, box.max_m, box.height_m
        seed = 2000 + 8 * j
        sides = [((xa, ya), (1.0, 0.0), xb - xa), ((xb, ya), (0.0, 1.0), yb - ya),
                 ((xb, yb), (-1.0, 0.0), xb - xa), ((xa, yb), (0.0, -1.0), yb - ya)]
        for k, ((px, py), (dx, dy), length) in enumerate(sides):  # counter-clockwise seen from above: u x up is outward
            out.append(Facet((px, py, 0.0), (dx, dy, 0.0), up, length, h, "mosaic", seed + k, BOX_SIDE_SHADE))
        # The top: u along +x, v along -y, so u x v = -z (up, in I).
        out.append(Facet((xa, yb, -h), (1.0, 0.0, 0.0), (0.0, -1.0, 0.0), xb - xa, yb - ya, "mosaic", seed + 4))
    return out


@dataclass(frozen=True)
class FacetGeometry:
    """A facet's plane as arrays (normal, origin, axes), its corners and its outline sampled along the edges (I)."""

    n: np.ndarray
    o: np.ndarray
    u: np.ndarray
    v: np.ndarray
    corners: np.ndarray  # (4, 3)
    outline: np.ndarray  # (4 EDGE_SAMPLES, 3)

    @staticmethod
    def of(facet: Facet) -> "FacetGeometry":
        o, u, v = (np.asarray(x, float) for x in (facet.origin_I, facet.u_I, facet.v_I))
        corners = np.array([o, o + facet.width_m * u, o + facet.width_m * u + facet.height_m * v,
                            o + facet.height_m * v])
        return FacetGeometry(np.cross(u, v), o, u, v, corners, _edge_samples(corners))


def _edge_samples(corners: np.ndarray) -> np.ndarray:
    """Points along each edge of a polygon (N, 3), EDGE_SAMPLES per edge, the corners among them."""
    t = np.linspace(0.0, 1.0, EDGE_SAMPLES, endpoint=False)[None, :, None]
    return (corners[:, None, :] + (np.roll(corners, -1, axis=0) - corners)[:, None, :] * t).reshape(-1, 3)


class FacetTexture:
    """A facet's mip-mapped raster over its own (a, b) metres, square (the longer side)."""

    def __init__(self, facet: Facet) -> None:
        from hal.sim.ground import GroundTexture

        res = WALL_TEXTURE_M_PX if facet.texture == "brick" else BOX_TEXTURE_M_PX
        size = max(facet.width_m, facet.height_m, 64 * res)
        texture = GroundTexture(GroundSpec(texture=facet.texture, x_min_m=0.0, y_min_m=0.0, size_m=size,
                                           resolution_m_px=res, seed=facet.seed))
        self.levels = [np.clip(level * facet.shade, 0, 255).astype(np.uint8) for level in texture.levels]
        self._texture = texture

    def texel(self, level: int) -> np.ndarray:
        """Facet metres (a, b, 1) -> level texel (2x3)."""
        return np.linalg.inv(self._texture.world_from_texture(level))[:2]

    def level_for(self, footprint_m: float) -> int:
        return self._texture.level_for(footprint_m)


class Scene:
    """The facets of a world with their textures (built once per world and process)."""

    def __init__(self, world: World) -> None:
        self.facets = facets(world)
        self.geometry = [FacetGeometry.of(f) for f in self.facets]
        self._textures: dict[int, FacetTexture] = {}

    def texture(self, index: int) -> FacetTexture:
        if index not in self._textures:
            self._textures[index] = FacetTexture(self.facets[index])
        return self._textures[index]

    def __bool__(self) -> bool:
        return bool(self.facets)


@functools.lru_cache(maxsize=4)
def scene_for(world: World) -> Scene:
    return Scene(world)


class SceneRays:
    """Every pixel's ray (x/z, y/z, 1) in the camera (NaN where the lens sees nothing), a coarse grid of them, and
    the lens's projection (camera points (N, 3) to pixels, clamped to its field of view) to bound a facet."""

    def __init__(self, rays: np.ndarray, shape: tuple[int, int], fx: float,
                 project: Callable[[np.ndarray], np.ndarray]) -> None:
        self.shape = shape
        self.fx = fx
        self.project = project
        self.rays = rays.astype(np.float32)  # (H*W, 3)
        h, w = shape
        self.grid = self.rays.reshape(h, w, 3)[::BLOCK_PX, ::BLOCK_PX].copy()  # (rows, cols, 3)
        self.norm = np.linalg.norm(self.rays, axis=1)
        self._dr, self._dc = np.divmod(np.arange(BLOCK_PX * BLOCK_PX), BLOCK_PX)  # a block's pixels
        self.depth = np.full(h * w, np.inf, np.float32)  # the facets' depth buffer, inf again after each frame

    def grid_window(self, geometry: "FacetGeometry", R_CI: np.ndarray, c_I: np.ndarray) -> tuple[slice, slice] | None:
        """The grid rows and columns (one block of margin) where a facet can be seen from a camera at c_I: its outline
        (clipped to the front of the camera when a corner is behind it) projected through the lens."""
        corners_C = (geometry.corners - c_I) @ R_CI.T
        if (corners_C[:, 2] >= Z_FRONT_M).all():
            samples = (geometry.outline - c_I) @ R_CI.T
        else:
            outline = _clip_front(corners_C)
            if len(outline) < 3:
                return None
            samples = _edge_samples(outline)
        uv = self.project(samples)
        u0, v0 = np.floor(uv.min(axis=0) / BLOCK_PX).astype(int) - 1
        u1, v1 = np.ceil(uv.max(axis=0) / BLOCK_PX).astype(int) + 2
        rows = slice(max(v0, 0), min(v1, self.grid.shape[0]))
        cols = slice(max(u0, 0), min(u1, self.grid.shape[1]))
        if rows.start >= rows.stop or cols.start >= cols.stop:
            return None
        return rows, cols

    def near(self, hit_grid: np.ndarray, rows: slice, cols: slice) -> np.ndarray:
        """Pixel indices of the blocks around the grid rays that hit in a window (grown by one block)."""
        h, w = self.shape
        blocks = np.zeros(self.grid.shape[:2], np.uint8)
        blocks[rows, cols] = hit_grid.reshape(rows.stop - rows.start, cols.stop - cols.start)
        r, c = np.nonzero(cv2.dilate(blocks[max(rows.start - 1, 0):rows.stop + 1, max(cols.start - 1, 0):cols.stop + 1],
                                     np.ones((3, 3), np.uint8)))
        r, c = r + max(rows.start - 1, 0), c + max(cols.start - 1, 0)
        pr = (r * BLOCK_PX)[:, None] + self._dr[None, :]
        pc = (c * BLOCK_PX)[:, None] + self._dc[None, :]
        keep = (pr < h) & (pc < w)
        return (pr * w + pc)[keep]


def _clip_front(poly: np.ndarray, z_min: float = Z_FRONT_M) -> np.ndarray:
    """The part of a camera-frame polygon in front of the camera (z >= z_min): Sutherland-Hodgman, one plane."""
    out = []
    for a, b in zip(poly, np.roll(poly, -1, axis=0)):
        if a[2] >= z_min:
            out.append(a)
        if (a[2] >= z_min) != (b[2] >= z_min):
            out.append(a + (b - a) * (z_min - a[2]) / (b[2] - a[2]))
    return np.array(out).reshape(-1, 3)


def pinhole_rays(K: np.ndarray, width: int, height: int) -> np.ndarray:
    u, v = np.meshgrid(np.arange(width, dtype=np.float64), np.arange(height, dtype=np.float64))
    x = (u.ravel() - K[0, 2]) / K[0, 0]
    y = (v.ravel() - K[1, 2]) / K[1, 1]
    return np.column_stack((x, y, np.ones_like(x)))


def draw_scene(image: np.ndarray, scene: Scene, rays: SceneRays, R_CI: np.ndarray, p_C_I: np.ndarray) -> None:
    """Draw the scene's facets over a rendered ground image (in place), nearest first by the depth test."""
    c = np.asarray(p_C_I, float)
    flat = image.reshape(-1)
    depth, drawn = rays.depth, []
    down_C = R_CI[:, 2]  # +z_I (down) in the camera: a ray's z_I per unit of camera depth
    for index, (facet, g) in enumerate(zip(scene.facets, scene.geometry)):
        rel = c - g.o
        if float(g.n @ rel) <= 1e-6:
            continue  # seen from behind
        window = rays.grid_window(g, R_CI, c)
        if window is None:
            continue
        basis = np.column_stack((R_CI @ g.n, R_CI @ g.u, R_CI @ g.v, down_C)).astype(np.float32)  # camera-frame axes
        num, a0, b0 = -float(g.n @ rel), float(rel @ g.u), float(rel @ g.v)
        hit, _, _, _ = _hits(rays.grid[window].reshape(-1, 3) @ basis[:, :3], num, a0, b0, facet)
        if not hit.any():
            continue
        idx = rays.near(hit, *window)
        proj = rays.rays[idx] @ basis
        inside, s, a, b = _hits(proj, num, a0, b0, facet)
        with np.errstate(divide="ignore", invalid="ignore"):
            inside &= s * proj[:, 3] < -c[2]  # nearer than the ground along the ray (no ground: inf there)
        behind = depth[idx]
        if drawn:
            inside &= s < behind
        hits = np.flatnonzero(inside)
        if not len(hits):
            continue
        # The arrays stay whole (masked writes below): compressing each by `inside` cost more than the work
        some = hits[::max(1, len(hits) // 512)]  # the footprint's median from a sample of the hits
        norm = rays.norm[idx[some]]
        footprint = s[some] * norm / (rays.fx * np.maximum(np.abs(proj[some, 0]) / norm, 0.05))
        texture = scene.texture(index)
        level = texture.level_for(float(np.median(footprint)))
        T = texture.texel(level).astype(np.float32)
        map_x = T[0, 0] * a + T[0, 1] * b + T[0, 2]
        map_y = T[1, 0] * a + T[1, 1] * b + T[1, 2]
        flat[idx] = np.where(inside, _sample(texture.levels[level], map_x, map_y), flat[idx])
        depth[idx] = np.where(inside, s, behind)
        drawn.append(idx)
    for idx in drawn:
        depth[idx] = np.inf


def _hits(proj: np.ndarray, num: float, a0: float, b0: float, facet: Facet
          ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Which rays (their camera-frame products with the facet's normal, u and v) meet the facet in front, with
    their depths and facet coordinates."""
    with np.errstate(divide="ignore", invalid="ignore"):
        s = num / proj[:, 0]
        a = a0 + s * proj[:, 1]
        b = b0 + s * proj[:, 2]
        hit = (s > 0.0) & (a >= 0.0) & (a <= facet.width_m) & (b >= 0.0) & (b <= facet.height_m)
    for ha, hb, r in facet.holes:
        hit &= (a - ha) ** 2 + (b - hb) ** 2 > r * r
    return hit, s, a, b


def _sample(level: np.ndarray, map_x: np.ndarray, map_y: np.ndarray) -> np.ndarray:
    """Bilinear samples of a raster at (map_x, map_y), laid out ROW_PX wide for `cv2.remap`."""
    n = len(map_x)
    pad = -n % ROW_PX
    mx = np.concatenate((map_x, np.zeros(pad, np.float32))).reshape(-1, ROW_PX)
    my = np.concatenate((map_y, np.zeros(pad, np.float32))).reshape(-1, ROW_PX)
    out = cv2.remap(level, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    return out.reshape(-1)[:n]

