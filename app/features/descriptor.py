"""SURF descriptor (Bay et al. 2008, sec. 4.2), laid out like OpenCV's.

A square window of side 20s (21s with the border the differences need) is sampled along the
keypoint's orientation with bilinear interpolation, reduced to a 21x21 patch by area
averaging (each patch pixel covers s x s), and Haar responses of size 2s are taken as
differences of 2x2 patch pixels. They are weighted by a Gaussian of sigma 3.3 (in units of
s) and summed over 4x4 sub-regions of 5x5 samples into (sum dx, sum dy, sum |dx|, sum |dy|)
per sub-region (OpenCV's order); the extended variant splits the sums of dx and |dx| by the
sign of dy and vice versa. The vector is normalised to unit length (contrast invariance).

Cost: OpenCV samples every pixel of the window, up to 600 x 600 for the largest keypoints.
Windows wider than 2 * LEVEL_CELLS pixels are sampled here on a 2**L block-mean image
instead, with at least LEVEL_CELLS samples per side (two per patch cell); on the reference
images the distance to OpenCV's descriptors stays under 0.06 at the 90th percentile
(median 0.001) while the descriptor stage does a fraction of the work
(docs/design-figures.md, "SURF").
"""

from __future__ import annotations

import numpy as np
from numba import prange

from app.features._jit import jit
from app.features.integral import integral_image
from app.features.orientation import gaussian_kernel

PATCH = 20  # samples per side of the descriptor window
DESC_SIGMA = 3.3  # Gaussian weight sigma, in units of s
FLT_EPSILON = 1.1920929e-07
LEVEL_CELLS = 42  # window samples per side from which a coarser image level is used
MAX_LEVEL = 8


@jit()
def _bands(src, dst):  # pragma: no cover
    """Resampling weights src -> dst samples as in OpenCV's ``resize(INTER_AREA)``.

    Shrinking averages each output over its source interval (partial end pixels weighted by
    their overlap); enlarging uses INTER_AREA's linear weights. Output c is
    sum(w[c, t] * source[lo[c] + t] for t < n[c]). Returns lo, n (dst,) int64, w (dst, m).
    """
    lo = np.zeros(dst, np.int64)
    n = np.zeros(dst, np.int64)
    w = np.zeros((dst, src // dst + 3), np.float32)
    scale = src / dst
    if src < dst:
        inv = dst / src
        for dx in range(dst):
            sx = int(np.floor(dx * scale))
            fx = (dx + 1) - (sx + 1) * inv
            fx = 0.0 if fx <= 0 else fx - np.floor(fx)
            if sx >= src - 1:
                lo[dx], n[dx], w[dx, 0] = src - 1, 1, 1.0
            else:
                lo[dx], n[dx] = sx, 2
                w[dx, 0], w[dx, 1] = 1.0 - fx, fx
        return lo, n, w
    for dx in range(dst):
        f1 = dx * scale
        f2 = f1 + scale
        cell = min(scale, src - f1)
        s1 = int(np.ceil(f1))
        s2 = min(int(np.floor(f2)), src - 1)
        s1 = min(s1, s2)
        k = 0
        lo[dx] = s1
        if s1 - f1 > 1e-3:
            lo[dx] = s1 - 1
            w[dx, 0] = (s1 - f1) / cell
            k = 1
        for _ in range(s1, s2):
            w[dx, k] = 1.0 / cell
            k += 1
        if f2 - s2 > 1e-3:
            w[dx, k] = min(min(f2 - s2, 1.0), cell) / cell
            k += 1
        n[dx] = k
    return lo, n, w


@jit()
def _sample(img, x, y):  # pragma: no cover
    """Bilinear sample rounded to 0..255, nearest clamped pixel outside the interior."""
    rows, cols = img.shape
    ix, iy = int(np.floor(x)), int(np.floor(y))
    if 0 <= ix < cols - 1 and 0 <= iy < rows - 1:
        return _bilinear(img, ix, iy, np.float32(x - ix), np.float32(y - iy))
    cx = min(max(int(np.rint(x)), 0), cols - 1)
    cy = min(max(int(np.rint(y)), 0), rows - 1)
    return np.float32(img[cy, cx])


@jit()
def _bilinear(img, ix, iy, a, b):  # pragma: no cover
    one = np.float32(1.0)
    v = (
        img[iy, ix] * (one - a) * (one - b)
        + img[iy, ix + 1] * a * (one - b)
        + img[iy + 1, ix] * (one - a) * b
        + img[iy + 1, ix + 1] * a * b
    )
    return np.rint(v)


@jit()
def _window_patch(img, cx, cy, angle, win, spacing, upright, patch):  # pragma: no cover
    """Sample the rotated win x win window (sample spacing ``spacing`` pixels of ``img``) and
    area-reduce it into patch (21, 21) float32, rounded to 0..255 like OpenCV's 8-bit patch."""
    rows, cols = img.shape
    lo, cnt, band = _bands(win, PATCH + 1)
    row = np.empty(win, np.float32)
    lines = np.empty((win, PATCH + 1), np.float32)
    offset = -np.float32(win - 1) / np.float32(2.0) * spacing
    rad = np.float32(angle * np.float32(np.pi / 180.0))
    sin_d = -np.float32(np.sin(rad))
    cos_d = np.float32(np.cos(rad))
    start_x = cx + offset * cos_d + offset * sin_d
    start_y = cy - offset * sin_d + offset * cos_d
    sx0 = int(np.rint(cx + offset))
    sy0 = int(np.rint(cy - offset))
    sin_d, cos_d = sin_d * spacing, cos_d * spacing
    # Interior fast path: every sample of the window is bilinear without clamping.
    last = np.float32(win - 1)
    xs = (start_x, start_x + last * cos_d, start_x + last * sin_d, start_x + last * (cos_d + sin_d))
    ys = (start_y, start_y - last * sin_d, start_y + last * cos_d, start_y + last * (cos_d - sin_d))
    inside = (
        not upright
        and min(xs) >= 1.0
        and min(ys) >= 1.0
        and max(xs) < cols - 2.0
        and max(ys) < rows - 2.0
    )
    one = np.float32(1.0)
    cos64, sin64 = np.float64(cos_d), np.float64(sin_d)
    patch[:, :] = 0.0
    for i in range(win):
        px = np.float64(start_x + i * sin_d)
        py = np.float64(start_y + i * cos_d)
        if inside:
            for j in range(win):
                x = px + j * cos64
                y = py - j * sin64
                ix, iy = int(x), int(y)
                a, b = np.float32(x - ix), np.float32(y - iy)
                row[j] = np.rint(
                    img[iy, ix] * (one - a) * (one - b)
                    + img[iy, ix + 1] * a * (one - b)
                    + img[iy + 1, ix] * (one - a) * b
                    + img[iy + 1, ix + 1] * a * b
                )
        elif upright:
            for j in range(win):
                row[j] = img[min(max(sy0 - j, 0), rows - 1), min(max(sx0 + i, 0), cols - 1)]
        else:
            for j in range(win):
                row[j] = _sample(img, px + j * cos64, py - j * sin64)
        for c in range(PATCH + 1):
            acc = np.float32(0.0)
            base = lo[c]
            for t in range(cnt[c]):
                acc += band[c, t] * row[base + t]
            lines[i, c] = acc
    for r in range(PATCH + 1):
        for t in range(cnt[r]):
            w = band[r, t]
            for c in range(PATCH + 1):
                patch[r, c] += w * lines[lo[r] + t, c]
    for r in range(PATCH + 1):
        for c in range(PATCH + 1):
            patch[r, c] = min(max(np.rint(patch[r, c]), 0.0), 255.0)


@jit(parallel=True)
def _descriptors(img, xy, win, spacing, angle, upright, extended, weights, out):  # pragma: no cover
    """One descriptor per keypoint into out (N, 64|128) float32."""
    for k in prange(xy.shape[0]):
        patch = np.empty((PATCH + 1, PATCH + 1), np.float32)
        _window_patch(img, xy[k, 0], xy[k, 1], angle[k], win[k], spacing[k], upright, patch)
        vec = out[k]
        vec[:] = 0.0
        for i in range(PATCH):
            for j in range(PATCH):
                w = weights[i, j]
                tx = (patch[i, j + 1] - patch[i, j] + patch[i + 1, j + 1] - patch[i + 1, j]) * w
                ty = (patch[i + 1, j] - patch[i, j] + patch[i + 1, j + 1] - patch[i, j + 1]) * w
                base = ((i // 5) * 4 + j // 5) * (8 if extended else 4)
                if extended:
                    o = 0 if ty >= 0 else 2
                    vec[base + o] += tx
                    vec[base + o + 1] += abs(tx)
                    o = 4 if tx >= 0 else 6
                    vec[base + o] += ty
                    vec[base + o + 1] += abs(ty)
                else:
                    vec[base] += tx
                    vec[base + 1] += ty
                    vec[base + 2] += abs(tx)
                    vec[base + 3] += abs(ty)
        sq = 0.0
        for t in range(vec.shape[0]):
            sq += np.float64(vec[t]) * vec[t]
        inv = np.float32(1.0 / (np.sqrt(sq) + FLT_EPSILON))
        for t in range(vec.shape[0]):
            vec[t] *= inv


def descriptor_weights() -> np.ndarray:
    """(20, 20) float32 Gaussian weights (sigma 3.3 samples) over the descriptor window."""
    g = gaussian_kernel(PATCH, DESC_SIGMA)
    return np.outer(g, g).astype(np.float32)


def block_means(gray: np.ndarray, factor: int, integral: np.ndarray | None = None) -> np.ndarray:
    """(H // f, W // f) float32 means of f x f pixel blocks; block (u, v) is centred on
    original pixel coordinates (f u + (f - 1) / 2, f v + (f - 1) / 2).

    From the (H + 1, W + 1) float64 ``integral`` of the uint8 image (made here when not
    given): four lookups a block. Its sums are whole numbers and f * f a power of two, so
    every mean is exact, the same as averaging the pixels."""
    h, w = gray.shape[0] // factor, gray.shape[1] // factor
    s = integral_image(gray) if integral is None else integral
    f, hf, wf = factor, h * factor, w * factor
    sums = s[f : hf + 1 : f, f : wf + 1 : f] - s[:hf:f, f : wf + 1 : f]
    sums -= s[f : hf + 1 : f, :wf:f] - s[:hf:f, :wf:f]
    return (sums / (f * f)).astype(np.float32)


def sampling_plan(size: np.ndarray, max_level: int = MAX_LEVEL) -> tuple[np.ndarray, ...]:
    """Per keypoint: image level L, window samples, and their spacing in level-L pixels.

    The window of side 21 s is sampled at every pixel (OpenCV's way) while it has fewer than
    ``2 * LEVEL_CELLS`` pixels per side; larger windows are sampled on the 2**L block-mean
    image with at least LEVEL_CELLS samples per side, which keeps at least two samples per
    patch cell in each direction and bounds the cost per keypoint.
    """
    scale = size.astype(np.float32) * np.float32(1.2) / np.float32(9.0)
    win = (np.float32(PATCH + 1) * scale).astype(np.int64)
    level = np.floor(np.log2(np.maximum(win, 1) / LEVEL_CELLS)).astype(np.int64)
    level = np.clip(level, 0, max_level)
    samples = np.where(level == 0, win, win >> level)
    spacing = np.where(level == 0, 1.0, win / samples / (1 << level)).astype(np.float32)
    return level, np.maximum(samples, 1), spacing


def descriptors(
    gray: np.ndarray,
    xy: np.ndarray,
    size: np.ndarray,
    angle: np.ndarray,
    upright: bool,
    extended: bool,
    integral: np.ndarray | None = None,
) -> np.ndarray:
    """(N, 64|128) float32 unit descriptors at keypoints (xy (N, 2), size (N,), angle (N,) deg);
    ``integral``: the image's ``integral_image`` when the caller has it (made here if needed)."""
    n = xy.shape[0]
    out = np.zeros((n, 128 if extended else 64), np.float32)
    if n == 0:
        return out
    xy = np.ascontiguousarray(xy, dtype=np.float32)
    angle = np.ascontiguousarray(angle, dtype=np.float32)
    weights = descriptor_weights()
    max_level = int(np.clip(np.floor(np.log2(min(gray.shape) / 2.0)), 0, MAX_LEVEL))
    level, samples, spacing = sampling_plan(np.asarray(size), max_level)
    if integral is None and level.max(initial=0) > 0:
        integral = integral_image(gray)
    for lev in np.unique(level):
        idx = np.flatnonzero(level == lev)
        f = 1 << int(lev)
        img = gray if f == 1 else block_means(gray, f, integral)
        part = np.zeros((idx.size, out.shape[1]), np.float32)
        _descriptors(
            img,
            ((xy[idx] - (f - 1) / 2.0) / f).astype(np.float32),
            samples[idx],
            spacing[idx],
            angle[idx],
            bool(upright) and f == 1,
            bool(extended),
            weights,
            part,
        )
        out[idx] = part
    return out
