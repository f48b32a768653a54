"""Orientation assignment from Haar wavelet responses (Bay et al. 2008, sec. 4.1).

Responses of size 4s are sampled on a grid of step s in a disc of radius 6s, weighted by a
Gaussian, and the longest sum vector over a sliding window of pi/3 gives the orientation.
The Gaussian sigma is 2.5 (grid units), OpenCV's value, where the paper says 2s: on graf1 at
hessian 400, 2.5 gives 100% of angles within 10 degrees of OpenCV's (2.0 gives 90%).
"""

from __future__ import annotations

import cv2
import numpy as np
from numba import prange

from app.features._jit import jit

ORI_RADIUS = 6  # disc radius, in units of the scale s
ORI_SIGMA = 2.5  # Gaussian weight sigma, in units of s
ORI_STEP = 5  # degrees between tried window positions
ORI_WINDOW = 60  # window width in degrees (pi/3)


def gaussian_kernel(n: int, sigma: float) -> np.ndarray:
    """(n,) float32 Gaussian centred on (n - 1) / 2, summing to 1: OpenCV's own
    ``getGaussianKernel`` (its bit-exact variant differs from exp(-x^2 / 2 sigma^2) by up
    to 1%, and using it brings our descriptors closer to OpenCV's)."""
    return cv2.getGaussianKernel(n, sigma, cv2.CV_32F)[:, 0].astype(np.float32)


def disc_samples() -> tuple[np.ndarray, np.ndarray]:
    """Grid offsets (n, 2) int64 (x, y) inside the radius-6 disc and their (n,) float32 weights."""
    g = gaussian_kernel(2 * ORI_RADIUS + 1, ORI_SIGMA)
    r = np.arange(-ORI_RADIUS, ORI_RADIUS + 1)
    gx, gy = np.meshgrid(r, r, indexing="ij")
    inside = (gx * gx + gy * gy) <= ORI_RADIUS * ORI_RADIUS
    offsets = np.column_stack([gx[inside], gy[inside]]).astype(np.int64)
    weights = (g[gx[inside] + ORI_RADIUS] * g[gy[inside] + ORI_RADIUS]).astype(np.float32)
    return offsets, weights


@jit(parallel=True)
def _orientations(s, xy, size, offsets, weights, angle, ok):  # pragma: no cover
    """Dominant direction (degrees) per keypoint; ok[k] = 0 when it cannot be sampled."""
    rows, cols = s.shape
    n_samples = offsets.shape[0]
    for k in prange(xy.shape[0]):
        scale = np.float32(size[k] * np.float32(1.2) / np.float32(9.0))
        wave = 2 * int(np.rint(2.0 * scale))
        ok[k] = 0
        if rows < wave or cols < wave:
            continue
        half = wave // 2
        norm = 1.0 / (half * wave)
        shift = np.float32((wave - 1) / 2.0)
        vx = np.empty(n_samples, np.float32)
        vy = np.empty(n_samples, np.float32)
        deg = np.empty(n_samples, np.int64)
        m = 0
        for t in range(n_samples):
            x = int(np.rint(xy[k, 0] + offsets[t, 0] * scale - shift))
            y = int(np.rint(xy[k, 1] + offsets[t, 1] * scale - shift))
            if y < 0 or y >= rows - wave or x < 0 or x >= cols - wave:
                continue
            a, b, c = s[y, x], s[y, x + half], s[y, x + wave]
            d, e, f = s[y + half, x], s[y + half, x + wave], s[y + wave, x]
            g, h = s[y + wave, x + half], s[y + wave, x + wave]
            # dx: right half minus left half; dy: top half minus bottom half (OpenCV's sign)
            rx = ((a + g - b - f) * -1.0 + (b + h - c - g)) * norm
            ry = ((a + e - c - d) - (d + h - e - f)) * norm
            vx[m] = np.float32(rx) * weights[t]
            vy[m] = np.float32(ry) * weights[t]
            phi = np.degrees(np.arctan2(vy[m], vx[m]))
            if phi < 0:
                phi += 360.0
            deg[m] = int(np.rint(phi))
            m += 1
        if m == 0:
            continue
        # Sliding window of 60 degrees (|rounded angle - start| < 30, circularly) at every
        # 5 degrees, as sums over 1-degree bins with a circular prefix sum.
        bins_x = np.zeros(361, np.float64)
        bins_y = np.zeros(361, np.float64)
        for t in range(m):
            b = deg[t] % 360
            bins_x[b + 1] += vx[t]
            bins_y[b + 1] += vy[t]
        for b in range(360):
            bins_x[b + 1] += bins_x[b]
            bins_y[b + 1] += bins_y[b]
        half_w = ORI_WINDOW // 2 - 1
        best_x, best_y, best = np.float32(0.0), np.float32(0.0), np.float32(0.0)
        for start in range(0, 360, ORI_STEP):
            lo, hi = start - half_w, start + half_w + 1  # bins lo..hi-1, wrapped
            sx = bins_x[min(hi, 360)] - bins_x[max(lo, 0)]
            sy = bins_y[min(hi, 360)] - bins_y[max(lo, 0)]
            if lo < 0:
                sx += bins_x[360] - bins_x[360 + lo]
                sy += bins_y[360] - bins_y[360 + lo]
            if hi > 360:
                sx += bins_x[hi - 360]
                sy += bins_y[hi - 360]
            fx, fy = np.float32(sx), np.float32(sy)
            mod = fx * fx + fy * fy
            if mod > best:
                best, best_x, best_y = mod, fx, fy
        phi = np.degrees(np.arctan2(-best_y, best_x))
        if phi < 0:
            phi += 360.0
        if phi >= 360.0:
            phi -= 360.0
        angle[k] = phi
        ok[k] = 1


def orientations(
    integral: np.ndarray, xy: np.ndarray, size: np.ndarray, upright: bool
) -> tuple[np.ndarray, np.ndarray]:
    """Angles (N,) float32 in degrees [0, 360) and a (N,) bool mask of describable keypoints.

    integral: (H + 1, W + 1) float64; xy: (N, 2) float32; size: (N,) float32. A keypoint is
    dropped when its wavelet is larger than the image or no sample of the disc fits. Upright
    keypoints get 270 degrees (OpenCV's U-SURF convention).
    """
    n = xy.shape[0]
    angle = np.zeros(n, np.float32)
    ok = np.zeros(n, np.uint8)
    if n == 0:
        return angle, ok.astype(bool)
    if upright:
        scale = size.astype(np.float32) * np.float32(1.2) / np.float32(9.0)
        wave = 2 * np.rint(2.0 * scale).astype(np.int64)
        fits = (wave <= integral.shape[0]) & (wave <= integral.shape[1])
        return np.full(n, 270.0, np.float32), fits
    offsets, weights = disc_samples()
    xy32 = np.ascontiguousarray(xy, dtype=np.float32)
    _orientations(integral, xy32, size.astype(np.float32), offsets, weights, angle, ok)
    return angle, ok.astype(bool)
