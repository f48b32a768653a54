"""Refinement of Fast-Hessian maxima: quadratic interpolation in position and scale.

Brown & Lowe 2002, as used by Bay et al. 2008 (sec. 3.3) and OpenCV's ``interpolateKeypoint``:
fit a 3D quadratic to the 3x3x3 det(H) neighbourhood and move to its extremum; keypoints
whose offset exceeds one sample in any dimension are dropped. The sign of the trace of the
Hessian at the maximum (the Laplacian) is measured here too.
"""

from __future__ import annotations

import numpy as np

from app.features._jit import jit


@jit()
def _lobes3(s, x, y, b, w, horizontal):  # pragma: no cover
    """Dxx (horizontal) or Dyy of three equal abutting lobes, from 8 lookups instead of 12."""
    if horizontal:
        y0, y1 = y + b[0, 1], y + b[0, 3]
        c0 = s[y1, x + b[0, 0]] - s[y0, x + b[0, 0]]
        c1 = s[y1, x + b[1, 0]] - s[y0, x + b[1, 0]]
        c2 = s[y1, x + b[2, 0]] - s[y0, x + b[2, 0]]
        c3 = s[y1, x + b[2, 2]] - s[y0, x + b[2, 2]]
    else:
        x0, x1 = x + b[0, 0], x + b[0, 2]
        c0 = s[y + b[0, 1], x1] - s[y + b[0, 1], x0]
        c1 = s[y + b[1, 1], x1] - s[y + b[1, 1], x0]
        c2 = s[y + b[2, 1], x1] - s[y + b[2, 1], x0]
        c3 = s[y + b[2, 3], x1] - s[y + b[2, 3], x0]
    return (c1 - c0) * w[0] + (c2 - c1) * w[1] + (c3 - c2) * w[2]


@jit()
def _hessian(s, x, y, bxx, wxx, byy, wyy, bxy, wxy):  # pragma: no cover
    """(Dxx, Dyy, Dxy) as float32 box means for the filter whose top-left corner is (x, y)."""
    dxx = _lobes3(s, x, y, bxx, wxx, True)
    dyy = _lobes3(s, x, y, byy, wyy, False)
    dxy = 0.0
    for k in range(4):
        x0, y0, x1, y1 = bxy[k, 0] + x, bxy[k, 1] + y, bxy[k, 2] + x, bxy[k, 3] + y
        dxy += (s[y0, x0] + s[y1, x1] - s[y1, x0] - s[y0, x1]) * wxy[k]
    return np.float32(dxx), np.float32(dyy), np.float32(dxy)


@jit()
def _solve3(a, b):  # pragma: no cover
    """x with a @ x = b by Cramer's rule; zeros when a is singular."""
    det = (
        a[0, 0] * (a[1, 1] * a[2, 2] - a[1, 2] * a[2, 1])
        - a[0, 1] * (a[1, 0] * a[2, 2] - a[1, 2] * a[2, 0])
        + a[0, 2] * (a[1, 0] * a[2, 1] - a[1, 1] * a[2, 0])
    )
    x = np.zeros(3)
    if abs(det) < 1e-30:
        return x
    for c in range(3):
        m = a.copy()
        m[:, c] = b
        x[c] = (
            m[0, 0] * (m[1, 1] * m[2, 2] - m[1, 2] * m[2, 1])
            - m[0, 1] * (m[1, 0] * m[2, 2] - m[1, 2] * m[2, 0])
            + m[0, 2] * (m[1, 0] * m[2, 1] - m[1, 1] * m[2, 0])
        ) / det
    return x


@jit()
def refine_maxima(ii, jj, d0, d1, d2, s, size, step, ds, pattern, out):  # pragma: no cover
    """Quadratic interpolation of each maximum in (x, y, scale); drop offsets beyond 1.

    The 3x3 system of second differences is solved for the offset (Brown & Lowe 2002);
    pattern holds the layer's boxes and weights for the sign of the trace (the Laplacian).
    out: (n, 6) float64 rows (x, y, size, response, laplacian, ok).
    """
    bxx, wxx, byy, wyy, bxy, wxy = pattern
    half = (size // 2) // step
    a = np.empty((3, 3))
    b = np.empty(3)
    for n in range(ii.shape[0]):
        i, j = ii[n], jj[n]
        v = np.float64(d1[i, j])
        b[0] = -(d1[i, j + 1] - d1[i, j - 1]) / 2.0
        b[1] = -(d1[i + 1, j] - d1[i - 1, j]) / 2.0
        b[2] = -(d2[i, j] - d0[i, j]) / 2.0
        a[0, 0] = d1[i, j - 1] - 2.0 * v + d1[i, j + 1]
        a[1, 1] = d1[i - 1, j] - 2.0 * v + d1[i + 1, j]
        a[2, 2] = d0[i, j] - 2.0 * v + d2[i, j]
        a[0, 1] = a[1, 0] = (
            d1[i + 1, j + 1] - d1[i + 1, j - 1] - d1[i - 1, j + 1] + d1[i - 1, j - 1]
        ) / 4.0
        a[0, 2] = a[2, 0] = (d2[i, j + 1] - d2[i, j - 1] - d0[i, j + 1] + d0[i, j - 1]) / 4.0
        a[1, 2] = a[2, 1] = (d2[i + 1, j] - d2[i - 1, j] - d0[i + 1, j] + d0[i - 1, j]) / 4.0
        x = _solve3(a, b)
        ok = (x[0] != 0 or x[1] != 0 or x[2] != 0) and np.abs(x).max() <= 1.0
        top, left = step * (i - half), step * (j - half)
        dxx, dyy, _ = _hessian(s, left, top, bxx, wxx, byy, wyy, bxy, wxy)
        out[n, 0] = left + (size - 1) * 0.5 + x[0] * step
        out[n, 1] = top + (size - 1) * 0.5 + x[1] * step
        out[n, 2] = np.rint(size + x[2] * ds)
        out[n, 3] = v
        out[n, 4] = 1.0 if dxx + dyy > 0 else -1.0
        out[n, 5] = 1.0 if ok else 0.0
