"""Public entry points: detect and describe SURF features (Bay et al. 2008).

Yasin et al. extract SURF from every map photo and every robot query with these functions.
"""

from __future__ import annotations

import time

import numpy as np

from app.features._jit import kernel_guard
from app.features.config import SurfConfig
from app.features.descriptor import descriptors as _descriptors
from app.features.hessian import DXX, DXY, DYY, SIZE0, layer_sizes, scale_pattern
from app.features.hessian import detect_keypoints as _detect
from app.features.image import to_gray
from app.features.integral import integral_image
from app.features.orientation import orientations
from app.features.types import Features

_DEFAULT = SurfConfig()


def detect_and_describe(image: np.ndarray, config: SurfConfig = _DEFAULT) -> Features:
    """SURF keypoints and descriptors of one image, strongest first.

    image: (H, W) or (H, W, 3) BGR, uint8 or another dtype of the rule in ``app.features.image``.
    Returns ``Features`` (empty arrays when nothing passes the threshold). Keypoints whose
    orientation or descriptor window cannot be sampled are dropped, as OpenCV does; with
    ``max_keypoints`` the strongest N of the rest are kept.
    """
    if not isinstance(config, SurfConfig):
        raise ValueError(f"config must be a SurfConfig, got {type(config).__name__}")
    gray = to_gray(image)
    with kernel_guard():
        return _detect_and_describe(gray, config)


def _detect_and_describe(gray: np.ndarray, config: SurfConfig) -> Features:
    integral = integral_image(gray)
    kps = _detect(integral, config)
    angle, ok = orientations(integral, kps.xy, kps.size, config.upright)
    keep = np.flatnonzero(ok)
    if config.max_keypoints is not None:
        keep = keep[: config.max_keypoints]
    if keep.size == 0:
        return Features.empty(config.descriptor_size)
    xy, size, angle = kps.xy[keep], kps.size[keep], angle[keep]
    desc = _descriptors(gray, xy, size, angle, config.upright, config.extended, integral)
    return Features(
        xy=xy,
        size=size,
        angle=angle,
        response=kps.response[keep],
        octave=kps.octave[keep],
        laplacian=kps.laplacian[keep],
        descriptors=desc,
    )


def _hessian_at(
    integral: np.ndarray, xy: np.ndarray, size: np.ndarray, config: SurfConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(response, octave, laplacian) at given keypoints, from the pyramid filter nearest in size.

    The filter is placed with its centre at the rounded position; it equals the detector's
    value when the keypoint sits on the sampling grid. Outside the image the response is 0.
    """
    sizes = np.array(sorted({(sz, o) for o, sz, _ in layer_sizes(config)}))
    nearest = np.abs(sizes[None, :, 0] - size[:, None]).argmin(axis=1)
    filt, octave = sizes[nearest, 0], sizes[nearest, 1].astype(np.int32)
    response = np.zeros(len(size), np.float32)
    lap = np.ones(len(size), np.int8)
    height, width = integral.shape[0] - 1, integral.shape[1] - 1
    for n in np.unique(filt):
        idx = np.flatnonzero(filt == n)
        x0 = np.rint(xy[idx, 0] - (n - 1) / 2).astype(np.int64)
        y0 = np.rint(xy[idx, 1] - (n - 1) / 2).astype(np.int64)
        fits = (x0 >= 0) & (y0 >= 0) & (x0 + n <= width) & (y0 + n <= height)
        idx, x0, y0 = idx[fits], x0[fits, None], y0[fits, None]
        d = []
        for pattern in (DXX, DYY, DXY):
            boxes, w = scale_pattern(pattern, SIZE0, int(n))
            bx0, by0, bx1, by1 = (x0 + boxes[:, 0], y0 + boxes[:, 1], x0 + boxes[:, 2],
                                  y0 + boxes[:, 3])  # fmt: skip
            sums = integral[by1, bx1] - integral[by0, bx1] - integral[by1, bx0]
            d.append(((sums + integral[by0, bx0]) * w).sum(axis=1).astype(np.float32))
        response[idx] = d[0] * d[1] - np.float32(0.81) * d[2] * d[2]
        lap[idx] = np.where(d[0] + d[1] > 0, 1, -1)
    return response, octave, lap


def describe(
    image: np.ndarray,
    xy: np.ndarray,
    size: np.ndarray,
    angle: np.ndarray | None = None,
    config: SurfConfig = _DEFAULT,
) -> Features:
    """Descriptors at given keypoints, in the given order (no keypoint is dropped).

    xy: (N, 2) positions in OpenCV pixel coordinates; size: (N,) filter sizes (> 0).
    angle: (N,) degrees, or None to compute each orientation (270 for upright configs).
    Raises ``ValueError`` when shapes disagree, a keypoint lies outside the image or cannot
    be oriented (wavelet larger than the image); ``response``, ``octave`` and ``laplacian``
    come from the pyramid filter nearest in size at the rounded position.
    """
    if not isinstance(config, SurfConfig):
        raise ValueError(f"config must be a SurfConfig, got {type(config).__name__}")
    gray = to_gray(image)
    xy = np.asarray(xy, dtype=np.float32)
    if xy.size == 0:
        xy = np.zeros((0, 2), np.float32)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy must have shape (N, 2), got {xy.shape}")
    size = np.asarray(size, dtype=np.float32).reshape(-1)
    n = xy.shape[0]
    if size.shape != (n,):
        raise ValueError(f"size must have shape ({n},) to match xy, got {size.shape}")
    if not (np.isfinite(xy).all() and np.isfinite(size).all() and (size > 0).all()):
        raise ValueError("xy must be finite and every size finite and > 0")
    height, width = gray.shape
    outside = (xy[:, 0] < 0) | (xy[:, 1] < 0) | (xy[:, 0] > width - 1) | (xy[:, 1] > height - 1)
    if outside.any():
        raise ValueError(
            f"{int(outside.sum())} keypoints lie outside the {width}x{height} image "
            f"(first at index {int(np.flatnonzero(outside)[0])})"
        )
    if n == 0:
        return Features.empty(config.descriptor_size)
    with kernel_guard():
        return _describe(gray, xy, size, angle, config)


def _describe(
    gray: np.ndarray,
    xy: np.ndarray,
    size: np.ndarray,
    angle: np.ndarray | None,
    config: SurfConfig,
) -> Features:
    n = xy.shape[0]
    integral = integral_image(gray)
    if angle is None:
        angle_, ok = orientations(integral, xy, size, config.upright)
        if not ok.all():
            bad = np.flatnonzero(~ok)
            raise ValueError(
                f"{bad.size} keypoints cannot be oriented (first at index {int(bad[0])}, "
                f"size {float(size[bad[0]]):g}); their wavelet does not fit the image"
            )
    else:
        angle_ = np.asarray(angle, dtype=np.float32).reshape(-1)
        if angle_.shape != (n,) or not np.isfinite(angle_).all():
            raise ValueError(f"angle must be None or ({n},) finite degrees")
        angle_ = np.mod(angle_, np.float32(360.0)).astype(np.float32)
    desc = _descriptors(
        gray, xy, size, angle_, config.upright and angle is None, config.extended, integral
    )
    response, octave, lap = _hessian_at(integral, xy, size, config)
    return Features(
        xy=xy,
        size=size,
        angle=angle_,
        response=response,
        octave=octave,
        laplacian=lap,
        descriptors=desc,
    )


def warm_up() -> float:
    """Compile (or load from the on-disk cache) every kernel; returns the seconds it took.

    The first extraction in a fresh process otherwise pays this cost (seconds, tens of
    seconds with a cold cache); a server calls this once at start-up.
    """
    t0 = time.perf_counter()
    yy, xx = np.mgrid[0:160, 0:160]
    blobs = 128 + 100 * np.sin(xx / 5.0) * np.cos(yy / 7.0)
    image = np.clip(blobs, 0, 255).astype(np.uint8)
    for config in (SurfConfig(), SurfConfig(upright=True, extended=True)):
        found = detect_and_describe(image, config)
        if len(found):
            describe(image, found.xy[:4], found.size[:4], config=config)
    return time.perf_counter() - t0
