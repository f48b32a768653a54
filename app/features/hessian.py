"""Fast-Hessian detector: box-filter responses, 3x3x3 maxima, quadratic refinement.

Bay et al. 2008, sec. 3: det(H_approx) = Dxx Dyy - (0.9 Dxy)^2 (eq. 3) from box filters on the
integral image, filter sizes (9 + 6 l) * 2**o with sampling step 2**o in octave o, non-maximum
suppression in a 3x3x3 scale-space neighbourhood and interpolation of the maximum in position
and scale (Brown & Lowe 2002). The layer layout and the index arithmetic follow OpenCV's
``fastHessianDetector`` so that positions, sizes and responses are directly comparable.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from numba import prange

from app.features._jit import jit
from app.features.config import SurfConfig
from app.features.refine import refine_maxima

SIZE0 = 9  # filter side of the first layer (sigma 1.2)
SIZE_INC = 6  # side increment between layers, even so centres stay aligned

# Box lobes on the 9x9 filter: (x0, y0, x1, y1, weight); each weight is divided by the box
# area, so a lobe contributes the mean of its pixels (Bay et al. 2008, fig. 1).
DXX = ((0, 2, 3, 7, 1), (3, 2, 6, 7, -2), (6, 2, 9, 7, 1))
DYY = ((2, 0, 7, 3, 1), (2, 3, 7, 6, -2), (2, 6, 7, 9, 1))
DXY = ((1, 1, 4, 4, 1), (5, 1, 8, 4, -1), (1, 5, 4, 8, -1), (5, 5, 8, 8, 1))


@dataclass(frozen=True)
class Keypoints:
    """Detections before orientation, strongest first.

    xy: (N, 2) float32; size: (N,) float32; response: (N,) float32; octave: (N,) int32;
    laplacian: (N,) int8. Same conventions as ``Features``.
    """

    xy: np.ndarray
    size: np.ndarray
    response: np.ndarray
    octave: np.ndarray
    laplacian: np.ndarray


def scale_pattern(
    pattern: tuple[tuple[int, ...], ...], old: int, new: int
) -> tuple[np.ndarray, np.ndarray]:
    """Box lobes of a filter of side ``old`` rescaled to side ``new``.

    Returns boxes (n, 4) int64 (x0, y0, x1, y1), corners rounded half to even, and weights
    (n,) float64 = lobe weight / box area, so each lobe is a mean.
    """
    ratio = np.float32(new) / np.float32(old)
    src = np.asarray(pattern, dtype=np.float32)
    boxes = np.rint(src[:, :4] * ratio).astype(np.int64)
    area = (boxes[:, 2] - boxes[:, 0]) * (boxes[:, 3] - boxes[:, 1])
    weights = (src[:, 4] / area.astype(np.float32)).astype(np.float64)
    return boxes, weights


def layer_sizes(config: SurfConfig) -> list[tuple[int, int, int]]:
    """(octave, filter size, sampling step) of every computed layer, octave by octave."""
    return [
        (o, (SIZE0 + SIZE_INC * layer) << o, 1 << o)
        for o in range(config.n_octaves)
        for layer in range(config.n_octave_layers + 2)
    ]


@jit(parallel=True)
def _responses(s, geo, wts, tasks, flat):  # pragma: no cover
    """det of the box Hessian (eq. 3, 0.9 weight on Dxy) for every layer in one launch.

    tasks (T, 2): (layer, grid row) pairs; geo (L, 28) int64 and wts (L, 10) float64 hold each
    layer's geometry and lobe weights (``_layer_tables``). Sample (i, j) of a layer's grid
    has its filter's top-left corner at (j, i) * step and is stored at det[i + m, j + m],
    m = (size // 2) // step, as OpenCV lays it out; layer l's det is the slice of ``flat``
    at geo[l, 7] of shape geo[l, 5:7]. Dxx and Dyy are three abutting lobes, so 8 lookups
    each suffice; the offsets are hoisted into scalars so the inner loop only reads s.
    """
    for t in prange(tasks.shape[0]):
        g, w = geo[tasks[t, 0]], wts[tasks[t, 0]]
        step, cols, margin, det_cols, offset = g[1], g[3], g[4], g[6], g[7]
        gx0, gx1, gx2, gx3, gya, gyb = g[8], g[9], g[10], g[11], g[12], g[13]
        hy0, hy1, hy2, hy3, hxa, hxb = g[14], g[15], g[16], g[17], g[18], g[19]
        p0, p1, p2, p3, q0, q1, q2, q3 = g[20], g[21], g[22], g[23], g[24], g[25], g[26], g[27]
        ux0, ux1, ux2, uy0, uy1, uy2 = w[0], w[1], w[2], w[3], w[4], w[5]
        v0, v1, v2, v3 = w[6], w[7], w[8], w[9]
        i = tasks[t, 1]
        y = i * step
        base = offset + (i + margin) * det_cols + margin
        ra, rb = s[y + gya], s[y + gyb]
        r0, r1, r2, r3 = s[y + hy0], s[y + hy1], s[y + hy2], s[y + hy3]
        t0, t1, t2, t3 = s[y + p1], s[y + p3], s[y + q1], s[y + q3]
        for j in range(cols):
            x = j * step
            c0 = rb[x + gx0] - ra[x + gx0]
            c1 = rb[x + gx1] - ra[x + gx1]
            c2 = rb[x + gx2] - ra[x + gx2]
            c3 = rb[x + gx3] - ra[x + gx3]
            dxx = (c1 - c0) * ux0 + (c2 - c1) * ux1 + (c3 - c2) * ux2
            e0 = r0[x + hxb] - r0[x + hxa]
            e1 = r1[x + hxb] - r1[x + hxa]
            e2 = r2[x + hxb] - r2[x + hxa]
            e3 = r3[x + hxb] - r3[x + hxa]
            dyy = (e1 - e0) * uy0 + (e2 - e1) * uy1 + (e3 - e2) * uy2
            # Dxy: boxes (p0..p2, p1..p3), (q0..q2, p1..p3), (p0..p2, q1..q3), (q0..q2, q1..q3)
            dxy = (
                (t0[x + p0] + t1[x + p2] - t1[x + p0] - t0[x + p2]) * v0
                + (t0[x + q0] + t1[x + q2] - t1[x + q0] - t0[x + q2]) * v1
                + (t2[x + p0] + t3[x + p2] - t3[x + p0] - t2[x + p2]) * v2
                + (t2[x + q0] + t3[x + q2] - t3[x + q0] - t2[x + q2]) * v3
            )
            fxx, fyy, fxy = np.float32(dxx), np.float32(dyy), np.float32(dxy)
            flat[base + j] = fxx * fyy - np.float32(0.81) * fxy * fxy


@jit(parallel=True)
def _maxima(flat, tasks, threshold, mask):  # pragma: no cover
    """Mark samples above threshold and strictly above their 26 scale-space neighbours.

    tasks (T, 6): (offset below, offset, offset above, cols, row, margin) per searched row of a
    middle layer (the three layers share one grid); mask is flat like ``flat``.
    """
    for t in prange(tasks.shape[0]):
        o0, o1, o2, cols, i = tasks[t, 0], tasks[t, 1], tasks[t, 2], tasks[t, 3], tasks[t, 4]
        margin = tasks[t, 5]
        for j in range(margin, cols - margin):
            k = i * cols + j
            v = flat[o1 + k]
            if v <= threshold:
                continue
            ok = True
            for di in range(-1, 2):  # stops at the first neighbour not below v
                for dj in range(-1, 2):
                    n = k + di * cols + dj
                    if v <= flat[o0 + n] or v <= flat[o2 + n]:
                        ok = False
                        break
                    if (di != 0 or dj != 0) and v <= flat[o1 + n]:
                        ok = False
                        break
                if not ok:
                    break
            if ok:
                mask[o1 + k] = 1


def _layer_tables(
    layers: list[tuple[int, int, int]], height: int, width: int
) -> tuple[np.ndarray, np.ndarray, list[tuple[int, int, int]]]:
    """Geometry (L, 28) int64, weights (L, 10) float64 and (offset, rows, cols) of each det."""
    geo = np.zeros((len(layers), 28), np.int64)
    wts = np.zeros((len(layers), 10), np.float64)
    shapes, offset = [], 0
    for index, (_, size, step) in enumerate(layers):
        rows, cols = height // step, width // step
        bxx, wxx, byy, wyy, bxy, wxy = _patterns(size)
        grid_rows = 1 + (height - size) // step if size <= min(height, width) else 0
        grid_cols = 1 + (width - size) // step if size <= min(height, width) else 0
        geo[index, :8] = (size, step, grid_rows, grid_cols, (size // 2) // step, rows, cols, offset)
        geo[index, 8:14] = (bxx[0, 0], bxx[1, 0], bxx[2, 0], bxx[2, 2], bxx[0, 1], bxx[0, 3])
        geo[index, 14:20] = (byy[0, 1], byy[1, 1], byy[2, 1], byy[2, 3], byy[0, 0], byy[0, 2])
        geo[index, 20:28] = (*bxy[0], *bxy[3])
        wts[index] = (*wxx, *wyy, *wxy)
        shapes.append((offset, rows, cols))
        offset += rows * cols
    return geo, wts, shapes


@lru_cache(maxsize=64)
def _patterns(size: int) -> tuple[np.ndarray, ...]:
    """(boxes, weights) of Dxx, Dyy and Dxy for a filter of side ``size``, flattened; made
    once per size (read-only)."""
    out = (
        *scale_pattern(DXX, SIZE0, size),
        *scale_pattern(DYY, SIZE0, size),
        *scale_pattern(DXY, SIZE0, size),
    )
    for a in out:
        a.setflags(write=False)
    return out


@dataclass(frozen=True)
class _Plan:
    """What the detection of an image of one size computes where: the layer tables, the
    (layer, row) tasks of the responses, the middle layers searched for maxima and the
    (below, offset, above, cols, row, margin) rows of that search. Read-only."""

    geo: np.ndarray
    wts: np.ndarray
    shapes: tuple[tuple[int, int, int], ...]
    tasks: np.ndarray
    middle: tuple[int, ...]
    rows: np.ndarray


@lru_cache(maxsize=16)
def _plan(
    layers: tuple[tuple[int, int, int], ...], n_octave_layers: int, height: int, width: int
) -> _Plan:
    """The ``_Plan`` of ``layers`` (``layer_sizes``) on a height x width image, made once per
    size (a map's photos and its queries share a working size)."""
    geo, wts, shapes = _layer_tables(list(layers), height, width)
    grid_rows = geo[:, 2]
    tasks = np.column_stack([
        np.repeat(np.arange(len(layers), dtype=np.int64), grid_rows),
        np.concatenate([np.arange(r, dtype=np.int64) for r in grid_rows]),
    ]) if len(layers) else np.zeros((0, 2), np.int64)  # fmt: skip
    per_octave = n_octave_layers + 2
    middle = tuple(
        index
        for index in range(len(layers))
        if 0 < index % per_octave <= n_octave_layers and layers[index + 1][1] <= min(height, width)
    )
    parts = [np.zeros((0, 6), np.int64)]
    for index in middle:
        offset, rows, cols = shapes[index]
        margin = (layers[index + 1][1] // 2) // layers[index][2] + 1
        below, above = shapes[index - 1][0], shapes[index + 1][0]
        i = np.arange(margin, rows - margin, dtype=np.int64)
        part = np.empty((i.size, 6), np.int64)
        part[:] = (below, offset, above, cols, 0, margin)
        part[:, 4] = i
        parts.append(part)
    plan = _Plan(geo, wts, tuple(shapes), tasks, middle, np.concatenate(parts))
    for a in (plan.geo, plan.wts, plan.tasks, plan.rows):
        a.setflags(write=False)
    return plan


def _empty_keypoints() -> Keypoints:
    z = np.zeros(0, np.float32)
    return Keypoints(np.zeros((0, 2), np.float32), z, z, np.zeros(0, np.int32), z.astype(np.int8))


def detect_keypoints(integral: np.ndarray, config: SurfConfig) -> Keypoints:
    """Fast-Hessian keypoints of an image given its (H + 1, W + 1) float64 integral image.

    Sorted like OpenCV: response, then size, then octave descending, then y descending, x.
    """
    height, width = integral.shape[0] - 1, integral.shape[1] - 1
    layers = layer_sizes(config)
    plan = _plan(tuple(layers), config.n_octave_layers, height, width)
    shapes = plan.shapes
    flat = np.zeros(shapes[-1][0] + shapes[-1][1] * shapes[-1][2], np.float32)
    _responses(integral, plan.geo, plan.wts, plan.tasks, flat)
    dets = [flat[o : o + r * c].reshape(r, c) for o, r, c in shapes]
    mask = np.zeros(flat.shape, np.uint8)
    if len(plan.rows):
        _maxima(flat, plan.rows, np.float32(config.hessian_threshold), mask)

    # the maxima of every layer at once, in each layer's row-major order (read as bool, which
    # numpy scans ~10x faster than uint8: the mask holds 0 and 1 alone)
    marked = np.flatnonzero(mask.view(np.bool_))
    found = []
    for index in plan.middle:
        octave, size, step = layers[index]
        offset, rows, cols = shapes[index]
        lo, hi = np.searchsorted(marked, [offset, offset + rows * cols])
        if hi == lo:
            continue
        ii, jj = np.divmod(marked[lo:hi] - offset, cols)
        d0, d1, d2 = dets[index - 1], dets[index], dets[index + 1]
        out = np.empty((ii.size, 6), np.float64)
        ds = size - layers[index - 1][1]
        refine_maxima(ii, jj, d0, d1, d2, integral, size, step, ds, _patterns(size), out)
        out = out[out[:, 5] > 0]
        found.append(np.column_stack([out[:, :5], np.full(len(out), octave)]))

    if not found:
        return _empty_keypoints()
    table = np.concatenate(found)
    xy = table[:, :2].astype(np.float32)
    size_ = table[:, 2].astype(np.float32)
    response = table[:, 3].astype(np.float32)
    octave_ = table[:, 5].astype(np.int32)
    order = np.lexsort((xy[:, 0], -xy[:, 1], -octave_, -size_, -response))
    return Keypoints(
        xy=xy[order],
        size=size_[order],
        response=response[order],
        octave=octave_[order],
        laplacian=table[order, 4].astype(np.int8),
    )
