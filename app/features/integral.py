"""Integral image and box sums (Bay et al. 2008, sec. 2.1; Viola & Jones 2001)."""

from __future__ import annotations

import cv2
import numpy as np


def integral_image(gray: np.ndarray) -> np.ndarray:
    """Summed-area table with a zero first row and column.

    gray: (H, W) uint8. Returns (H + 1, W + 1) float64 with
    ``S[y, x] = sum(gray[:y, :x])``, exact for any image below 2**45 pixels.
    """
    return cv2.integral(gray, sdepth=cv2.CV_64F)


def box_sum(integral: np.ndarray, x0: int, y0: int, x1: int, y1: int) -> float:
    """Sum of the pixels with x0 <= x < x1 and y0 <= y < y1, from four lookups (eq. 1)."""
    s = integral
    return float(s[y1, x1] - s[y0, x1] - s[y1, x0] + s[y0, x0])
