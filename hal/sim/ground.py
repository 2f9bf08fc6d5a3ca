"""The textured ground plane z_I = 0 the simulated downward camera looks at.

The default ground is a non-repeating mosaic of real photographs that ship inside
scikit-image (gravel, grass, brick): random crops, rotations and flips, feather-blended,
so no two places look alike (repetition would be a failure mode of its own). What the ground looks
like is described by `hal.world.GroundSpec`; this module rasterises it.
"""

from __future__ import annotations

import functools
import math
from pathlib import Path

import cv2
import numpy as np

from hal.world import SKIMAGE_TEXTURES, GroundRegion, GroundSpec

class GroundTexture:
    """A mip-mapped raster of the ground with its pixel-to-world mapping (read-only once built)."""

    def __init__(self, spec: GroundSpec) -> None:
        self.spec = spec
        base = _build_raster(spec)
        self.levels: list[np.ndarray] = [base]
        while min(self.levels[-1].shape) > 256:
            self.levels.append(cv2.pyrDown(self.levels[-1]))
        for level in self.levels:
            level.flags.writeable = False  # shared between flights: see ground_texture
        self.mean_gray = float(base.mean())

    def world_from_texture(self, level: int) -> np.ndarray:
        """3x3 affine mapping texture pixel (u, v, 1) of a mip level to world (x, y, 1).

        Texture columns run along +x, rows along +y; level-0 pixel centres at half-integers. `cv2.pyrDown` centres
        pixel i of a level on pixel 2i of the level below, so every level shares level 0's first pixel centre.
        """
        res0 = self.spec.resolution_m_px
        res = res0 * (2 ** level)
        return np.array([
            [res, 0.0, self.spec.x_min_m + 0.5 * res0],
            [0.0, res, self.spec.y_min_m + 0.5 * res0],
            [0.0, 0.0, 1.0],
        ])

    def level_for(self, gsd_m_px: float) -> int:
        """The coarsest mip level still at least as fine as the image's ground sampling distance."""
        if gsd_m_px <= self.spec.resolution_m_px:
            return 0
        level = int(math.floor(math.log2(gsd_m_px / self.spec.resolution_m_px)))
        return min(level, len(self.levels) - 1)


@functools.lru_cache(maxsize=4)
def ground_texture(spec: GroundSpec) -> GroundTexture:
    """The texture of a ground spec, built once per process: a campaign's flights over the same ground
    (one worker process flies many) skip the second-long raster build. Specs are frozen, textures read-only."""
    return GroundTexture(spec)


def _build_raster(spec: GroundSpec) -> np.ndarray:
    """The full-resolution ground raster (uint8), with fault regions painted in."""
    n = int(round(spec.size_m / spec.resolution_m_px))
    if spec.texture == "mosaic":
        raster = _mosaic(n, spec.seed, SKIMAGE_TEXTURES).copy()
    elif spec.texture in SKIMAGE_TEXTURES:
        raster = _mosaic(n, spec.seed, (spec.texture,)).copy()
    else:
        raster = _image_file(spec.texture, n)
    for region in spec.regions:
        _paint_region(raster, spec, region)
    return raster


def load_texture_file(path: str) -> np.ndarray:
    """Read an image file as grayscale; raises FileNotFoundError/ValueError with a one-line reason."""
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"ground texture file not found: {path}")
    image = cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise ValueError(f"ground texture file is not a readable image: {path}")
    return image


def _image_file(path: str, n: int) -> np.ndarray:
    """An image file stretched over the whole ground extent."""
    return cv2.resize(load_texture_file(path), (n, n), interpolation=cv2.INTER_LINEAR)


@functools.lru_cache(maxsize=4)
def _mosaic(n: int, seed: int, names: tuple[str, ...]) -> np.ndarray:
    """Feather-blended random crops of skimage photographs, n x n pixels."""
    import skimage.data

    sources = [getattr(skimage.data, name)().astype(np.float32) for name in names]
    rng = np.random.default_rng(seed)
    patch, stride = 256, 192
    ramp = np.sin(np.linspace(0.0, np.pi, patch, dtype=np.float32)) + 1e-3
    window = np.outer(ramp, ramp)
    cells = int(math.ceil((n - patch) / stride)) + 1
    size = (cells - 1) * stride + patch
    acc = np.zeros((size, size), np.float32)
    wsum = np.zeros((size, size), np.float32)
    for i in range(cells):
        for j in range(cells):
            src = sources[int(rng.integers(len(sources)))]
            y0 = int(rng.integers(src.shape[0] - patch + 1))
            x0 = int(rng.integers(src.shape[1] - patch + 1))
            crop = np.rot90(src[y0:y0 + patch, x0:x0 + patch], int(rng.integers(4)))
            if rng.random() < 0.5:
                crop = crop[:, ::-1]
            # Equalise each crop's contrast so the brick's dark mortar does not dominate.
            crop = (crop - crop.mean()) * (40.0 / (crop.std() + 1e-3)) + 128.0 + rng.normal(0.0, 12.0)
            ys, xs = i * stride, j * stride
            acc[ys:ys + patch, xs:xs + patch] += crop * window
            wsum[ys:ys + patch, xs:xs + patch] += window
    raster = acc[:n, :n] / wsum[:n, :n]
    return np.clip(raster, 0, 255).astype(np.uint8)


def _paint_region(raster: np.ndarray, spec: GroundSpec, region: GroundRegion) -> None:
    """Overwrite a rectangle with a uniform gray (texture-less) or a checkerboard (repetitive)."""
    res = spec.resolution_m_px
    n = raster.shape[0]
    u0 = max(0, int((region.x_min_m - spec.x_min_m) / res))
    u1 = min(n, int((region.x_max_m - spec.x_min_m) / res))
    v0 = max(0, int((region.y_min_m - spec.y_min_m) / res))
    v1 = min(n, int((region.y_max_m - spec.y_min_m) / res))
    if u1 <= u0 or v1 <= v0:
        return
    if region.kind == "textureless":
        raster[v0:v1, u0:u1] = int(raster.mean())
    elif region.kind == "checker":
        cell_px = max(1, int(round(region.cell_m / res)))
        vv, uu = np.mgrid[v0:v1, u0:u1]
        raster[v0:v1, u0:u1] = np.where(((uu // cell_px) + (vv // cell_px)) % 2 == 0, 40, 215).astype(np.uint8)
    else:
        raise ValueError(f"unknown ground region kind {region.kind!r} (textureless, checker)")
