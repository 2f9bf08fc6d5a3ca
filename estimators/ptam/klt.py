"""Pyramidal Lucas-Kanade point tracking with a predicted start and an optional backward check."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass(frozen=True)
class KltOptions:
    """Window, pyramid depth and stopping rule of one KLT call."""

    window_px: int = 15
    levels: int = 2
    iterations: int = 20
    epsilon_px: float = 0.03
    max_error: float = 30.0  # mean absolute gray difference over the window
    backward_tol_px: float = 0.0  # > 0 runs a backward pass and drops points that do not return


def track(prev: np.ndarray, cur: np.ndarray, uv_prev: np.ndarray, uv_guess: np.ndarray | None,
          options: KltOptions) -> tuple[np.ndarray, np.ndarray]:
    """Positions (N, 2) float64 of points in `cur` and a mask of the points tracked reliably."""
    n = len(uv_prev)
    if n == 0:
        return np.zeros((0, 2)), np.zeros(0, bool)
    p0 = np.ascontiguousarray(uv_prev, np.float32).reshape(-1, 1, 2)
    guess = p0.copy() if uv_guess is None else np.ascontiguousarray(uv_guess, np.float32).reshape(-1, 1, 2)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, options.iterations, options.epsilon_px)
    win = (options.window_px, options.window_px)
    p1, status, err = cv2.calcOpticalFlowPyrLK(prev, cur, p0, guess.copy(), winSize=win, maxLevel=options.levels,
                                               criteria=criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
    ok = (status.reshape(-1) == 1) & (err.reshape(-1) < options.max_error)
    if options.backward_tol_px > 0 and ok.any():
        back, status_b, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, p0.copy(), winSize=win, maxLevel=options.levels,
                                                     criteria=criteria, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
        returned = np.linalg.norm(back.reshape(-1, 2) - p0.reshape(-1, 2), axis=1) < options.backward_tol_px
        ok &= (status_b.reshape(-1) == 1) & returned
    uv = p1.reshape(-1, 2).astype(np.float64)
    h, w = cur.shape
    ok &= (uv[:, 0] >= 0) & (uv[:, 0] <= w - 1) & (uv[:, 1] >= 0) & (uv[:, 1] <= h - 1)
    return uv, ok
