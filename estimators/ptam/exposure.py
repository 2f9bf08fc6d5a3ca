"""Exposure normalisation: a global brightness change (an exposure or gain step, the sun behind a cloud)
divided out of each frame before tracking, so KLT, keyframe search and relocalisation compare images
taken at one exposure.

The gain of a frame is measured against the first textured frame the estimator saw: the ratio of a
gray-level quantile over the textured cells of both (flat cells, such as an occluded part of the view or
a blackout, do not count; the quantile is the highest one not saturated, so a bright step that clips half
the image still measures). Changes within a dead band (slow illumination drift, which tracking already
follows) are left alone; beyond it only the excess is corrected, so the correction is continuous.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

QUANTILES = (0.5, 0.25, 0.1, 0.05)


@dataclass(frozen=True)
class ExposureParams:
    """What counts as textured, as saturated, and how much brightness change tracking absorbs itself."""

    dead_band: float = 1.12  # relative gain left to tracking (the illumination drift of a flight)
    max_correction: float = 8.0
    saturated: int = 248  # gray level from which a quantile is taken as clipped
    min_level: int = 6  # a quantile this dark carries no gain (noise floor)
    min_cell_std: float = 4.0  # gray-level std of a cell with texture (noise is ~2)
    min_textured_cells: int = 6  # of the 8 x 5 grid
    grid: tuple[int, int] = (8, 5)
    subsample: int = 4


def textured_quantiles(image: np.ndarray, params: ExposureParams) -> np.ndarray | None:
    """The gray-level QUANTILES over the textured cells of a (subsampled) frame, None when too few cells
    have texture (blackout, occlusion, texture-less ground: nothing to measure a gain on)."""
    small = image[::params.subsample, ::params.subsample]
    h, w = small.shape
    cols, rows = params.grid
    cells = [small[r * h // rows:(r + 1) * h // rows, c * w // cols:(c + 1) * w // cols]
             for r in range(rows) for c in range(cols)]
    textured = [cell.ravel() for cell in cells if float(cell.std()) > params.min_cell_std]
    if len(textured) < params.min_textured_cells:
        return None
    return np.quantile(np.concatenate(textured), QUANTILES)


class ExposureNormaliser:
    """Per-frame gain against the reference frame's, and the frame brought back to the reference exposure."""

    def __init__(self, params: ExposureParams | None = None) -> None:
        self.params = params or ExposureParams()
        self.reference: np.ndarray | None = None
        self.correction = 1.0  # applied to the newest frame

    def measure(self, quantiles: np.ndarray) -> float | None:
        """The frame's gain over the reference, from the highest quantile unsaturated in both."""
        p = self.params
        for q, r in zip(quantiles, self.reference):
            if q < p.saturated and r < p.saturated and min(q, r) > p.min_level:
                return float(q / r)
        return None

    def normalise(self, image: np.ndarray) -> np.ndarray:
        """The frame at the reference exposure (the frame itself within the dead band or when unmeasurable)."""
        p = self.params
        quantiles = textured_quantiles(image, p)
        self.correction = 1.0
        if quantiles is None:
            return image
        if self.reference is None:
            self.reference = quantiles
            return image
        gain = self.measure(quantiles)
        if gain is None:
            return image
        excess = abs(math.log(gain)) - math.log(p.dead_band)
        if excess <= 0.0:
            return image
        self.correction = min(math.exp(excess), p.max_correction) ** (-1.0 if gain > 1.0 else 1.0)
        return cv2.convertScaleAbs(image, alpha=self.correction)
