"""Image features: well-spread corners, a repetition (distinctiveness) test, ORB descriptors, thumbnails.

Corners are Shi-Tomasi minimum-eigenvalue corners with an absolute quality floor, so a blurry
or texture-less image yields few or none instead of noise. A corner whose patch also matches
nearby (a checkerboard, a grating) is ambiguous for tracking and never becomes a map point.
"""

from __future__ import annotations

import cv2
import numpy as np

THUMBNAIL_SIZE = (48, 30)  # width, height: PTAM's small blurry image for relocalisation


def detect_corners(image: np.ndarray, max_corners: int, min_distance_px: float, min_eigen: float,
                   mask: np.ndarray | None = None, border_px: int = 12) -> np.ndarray:
    """Up to max_corners corners (N, 2) float64, at least min_distance_px apart, eigenvalue above min_eigen.

    OpenCV's quality level is relative to the strongest corner; the absolute floor is applied to the
    eigenvalues it returns instead (it selects greedily from the strongest down, so the corners above the
    floor are the ones it would pick with the floor as its threshold), which spares a second eigenvalue image.
    """
    h, w = image.shape
    region = np.zeros((h, w), np.uint8)
    region[border_px:h - border_px, border_px:w - border_px] = 255
    if mask is not None:
        region = cv2.bitwise_and(region, mask)
    corners, eigen = cv2.goodFeaturesToTrackWithQuality(image, max_corners, 1e-4, min_distance_px, region,
                                                        blockSize=3, gradientSize=3, useHarrisDetector=False)
    if corners is None or len(corners) == 0:
        return np.zeros((0, 2))
    return corners.reshape(-1, 2)[eigen.reshape(-1) > min_eigen].astype(np.float64)


def occupancy_mask(shape: tuple[int, int], uv: np.ndarray, radius_px: int) -> np.ndarray:
    """A uint8 mask, 255 everywhere except discs of radius_px around the given pixels."""
    mask = np.full(shape, 255, np.uint8)
    for u, v in np.round(uv).astype(int):
        cv2.circle(mask, (int(u), int(v)), radius_px, 0, -1)
    return mask


class Distinctiveness:
    """The repetitive-texture test of one image (see `distinctive`), for corners asked about as needed.

    Zero-mean NCC as OpenCV's TM_CCOEFF_NORMED, computed directly: a 7 x 7 correlation per corner
    against the window deviations of the whole image, computed once (matchTemplate's DFT per corner
    costs twice as much). A score counts as matchTemplate's does: in [max_similarity, 1.125) it
    is a near-duplicate (rounding can carry an exact match a little over 1), far over 1 it is noise
    in a flat window.
    """

    def __init__(self, image: np.ndarray, patch_px: int = 7, search_px: int = 32, exclusion_px: int = 6,
                 max_similarity: float = 0.9) -> None:
        self.small = cv2.pyrDown(image).astype(np.float32)
        self.patch_px, self.search_px, self.exclusion_px = patch_px, search_px, exclusion_px
        self.max_similarity = max_similarity
        box = (patch_px, patch_px)
        s1 = cv2.boxFilter(self.small, cv2.CV_64F, box, anchor=(0, 0), normalize=False,
                           borderType=cv2.BORDER_CONSTANT)
        s2 = cv2.sqrBoxFilter(self.small, cv2.CV_64F, box, anchor=(0, 0), normalize=False,
                              borderType=cv2.BORDER_CONSTANT)
        # Root of each window's sum of squared deviations (window at its top-left pixel).
        self._window_norm = np.sqrt(np.maximum(s2 - s1 * s1 / (patch_px * patch_px), 0.0)).astype(np.float32)

    def test(self, uv: np.ndarray) -> np.ndarray:
        """Mask of the corners (full-resolution pixels) whose patch has no near-duplicate nearby."""
        return np.array([self._one(u, v) for u, v in np.round(np.asarray(uv).reshape(-1, 2) / 2.0).astype(int)],
                        bool)

    def _one(self, u: int, v: int) -> bool:
        small, n = self.small, self.patch_px
        h, w = small.shape
        half, reach = n // 2, self.search_px + n // 2
        if u - half < 0 or v - half < 0 or u + half >= w or v + half >= h:
            return False
        patch = small[v - half:v + half + 1, u - half:u + half + 1]
        mean, std = cv2.meanStdDev(patch)
        if float(std[0, 0]) < 1.0:
            return False
        template = patch - np.float32(mean[0, 0])
        x0, y0 = max(0, u - reach), max(0, v - reach)
        x1, y1 = min(w, u + reach + 1), min(h, v + reach + 1)
        rows, cols = y1 - y0 - n + 1, x1 - x0 - n + 1
        num = cv2.filter2D(small[y0:y1, x0:x1], cv2.CV_32F, template, anchor=(0, 0),
                           borderType=cv2.BORDER_CONSTANT)[:rows, :cols]
        cu, cv_, e = u - half - x0, v - half - y0, self.exclusion_px
        num[max(0, cv_ - e):cv_ + e + 1, max(0, cu - e):cu + e + 1] = -np.inf
        denom = self._window_norm[y0:y0 + rows, x0:x0 + cols] * np.float32(np.sqrt(np.square(template).sum()))
        similar = (num >= self.max_similarity * denom) & (num < 1.125 * denom) & (denom > 0)
        return not similar.any()


def distinctive(image: np.ndarray, uv: np.ndarray, patch_px: int = 7, search_px: int = 32,
                exclusion_px: int = 6, max_similarity: float = 0.9) -> np.ndarray:
    """Mask of corners whose patch has no near-duplicate nearby (repetitive texture test).

    Runs at half resolution (sizes are half-resolution pixels: the search reaches ~64 full-resolution
    pixels, the tracker's capture range). The patch is correlated (zero-mean NCC) with its
    surroundings; the best score outside an exclusion zone around the corner must stay below
    max_similarity. A checkerboard scores ~0.94, natural textures mostly below 0.9.
    """
    return Distinctiveness(image, patch_px, search_px, exclusion_px, max_similarity).test(uv)


_ORB = None
_RADIUS = 15
_YY, _XX = np.mgrid[-_RADIUS:_RADIUS + 1, -_RADIUS:_RADIUS + 1]
_DISC = (_XX ** 2 + _YY ** 2) <= _RADIUS ** 2
_MOMENT_WEIGHTS = np.column_stack(((_YY * _DISC).ravel(), (_XX * _DISC).ravel())).astype(np.float64)


def ic_angles_deg(image: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """ORB's intensity-centroid orientation of each point, degrees (0 where the disc leaves the image).

    The moments of all discs are one matrix product; its terms and sums are integers far below 2^53, so
    exact in float64 whatever the summation order.
    """
    h, w = image.shape
    angles = np.zeros(len(uv))
    u, v = np.round(np.asarray(uv, float).reshape(-1, 2)).astype(int).T
    inside = np.flatnonzero((u >= _RADIUS) & (u < w - _RADIUS) & (v >= _RADIUS) & (v < h - _RADIUS))
    if len(inside) == 0:
        return angles
    patches = image[v[inside, None, None] + _YY, u[inside, None, None] + _XX].reshape(len(inside), -1)
    moments = patches.astype(np.float64) @ _MOMENT_WEIGHTS
    angles[inside] = np.degrees(np.arctan2(moments[:, 0], moments[:, 1])) % 360.0
    return angles


def orb_descriptors(image: np.ndarray, uv: np.ndarray, size_px: float = 31.0) -> tuple[np.ndarray, np.ndarray]:
    """Oriented ORB descriptors (N, 32) at given pixels and a mask of those OpenCV could describe."""
    global _ORB
    if _ORB is None:
        _ORB = cv2.ORB_create(edgeThreshold=16, patchSize=31)
    descriptors = np.zeros((len(uv), 32), np.uint8)
    valid = np.zeros(len(uv), bool)
    if len(uv) == 0:
        return descriptors, valid
    angles = ic_angles_deg(image, uv)
    keypoints = [cv2.KeyPoint(float(u), float(v), size_px, float(a), 0.0, 0, i)
                 for i, ((u, v), a) in enumerate(zip(uv, angles))]
    keypoints, desc = _ORB.compute(image, keypoints)
    if desc is not None:
        idx = np.array([k.class_id for k in keypoints], int)
        descriptors[idx] = desc
        valid[idx] = True
    return descriptors, valid


def thumbnail(image: np.ndarray) -> np.ndarray:
    """PTAM's relocalisation thumbnail: a small, blurred, zero-mean, unit-norm image."""
    small = cv2.resize(image, THUMBNAIL_SIZE, interpolation=cv2.INTER_AREA).astype(np.float32)
    small = cv2.GaussianBlur(small, (0, 0), 1.0)
    small -= small.mean()
    norm = float(np.linalg.norm(small))
    return small / norm if norm > 1e-6 else small


def texture_fraction(image: np.ndarray, grid: tuple[int, int] = (8, 5), min_std: float = 6.0) -> float:
    """Share of grid cells with some texture (gray-level std above min_std): occlusion and blackout cue."""
    h, w = image.shape
    cols, rows = grid
    textured = 0
    for r in range(rows):
        for c in range(cols):
            cell = image[r * h // rows:(r + 1) * h // rows, c * w // cols:(c + 1) * w // cols]
            textured += float(cell.std()) > min_std
    return textured / (rows * cols)
