"""XFeat keypoints and descriptors (Potje et al., "XFeat: Accelerated Features for Lightweight
Image Matching", CVPR 2024), run by OpenCV's own DNN module: no deep-learning framework.

The network (``weights/xfeat.onnx``, 2.6 MB; provenance and licence in ``weights/README.md``)
maps a grey image whose sides are multiples of 32 to three 1/8-resolution maps:

- ``feats`` (64, H/8, W/8): dense descriptors;
- ``keypoints`` (65, H/8, W/8): logits of where, within each 8x8 cell, a keypoint lies (64
  positions) or that the cell has none (the 65th);
- ``heatmap`` (1, H/8, W/8): the reliability of a descriptor there.

What turns them into sparse features (the paper's section 3, written here): a softmax over the
65 logits, the "none" channel dropped and the 64 others unfolded into their cell's 8x8 pixels
give a full-resolution keypoint probability; its 5x5 local maxima above ``THRESHOLD`` are the
candidates, scored by that probability times the bilinearly sampled reliability; the
strongest N keep a descriptor sampled bicubically from the unit-normalised descriptor map and
normalised again. Sampling addresses the 1/8 maps as the network was trained to read them: a
pixel x of a W-wide image at u = x * (W/8) / (W - 1) - 0.5.

XFeat learned its descriptors from internet photos of landmarks under every light (MegaDepth)
and synthetic warps: what SURF's fixed gradient sums lack at night (docs/place-recognition.md, "At
night"). The features have no
scale or orientation of their own: ``size`` is the 8-pixel cell the descriptor describes (in the
caller's pixels), ``angle`` 0, ``octave`` 0 and ``laplacian`` +1.

One network per process, loaded at first use, run by one thread at a time (an OpenCV
``Net`` keeps per-call state; its forward pass already uses OpenCV's threads). The
dynamic-shape model needs OpenCV 5 (4.x cannot parse it): ``XFeatUnavailable`` says so.
"""

from __future__ import annotations

import threading
from pathlib import Path

import cv2
import numpy as np

from app.features.image import to_gray
from app.features.types import Features

WEIGHTS = Path(__file__).with_name("weights") / "xfeat.onnx"
CELL = 8  # pixels per cell of the 1/8 maps
STRIDE = 32  # the network's input sides must be multiples of this
THRESHOLD = 0.05  # keypoint probability a candidate needs (the paper's detection threshold)
NMS_WINDOW = 5
DEFAULT_TOP_K = 1000

_lock = threading.Lock()
_loaded: list[cv2.dnn.Net] = []


class XFeatUnavailable(RuntimeError):
    """The XFeat network cannot run with this OpenCV (or its weights are missing)."""


def _net() -> cv2.dnn.Net:
    """The process's network (call with ``_lock`` held)."""
    if not _loaded:
        if not WEIGHTS.is_file():
            raise XFeatUnavailable(f"the XFeat weights are missing: {WEIGHTS}")
        try:
            net = cv2.dnn.readNetFromONNX(str(WEIGHTS))
        except cv2.error as exc:
            raise XFeatUnavailable(
                f"OpenCV {cv2.__version__} cannot load the XFeat network (it needs OpenCV 5, "
                f"as constraints.txt pins): {str(exc).strip().splitlines()[-1]}"
            ) from exc
        _loaded.append(net)
    return _loaded[0]


def network_input(gray: np.ndarray) -> tuple[np.ndarray, tuple[float, float]]:
    """((1, 1, h, w) float32 in [0, 1], (sx, sy)) of a (H, W) uint8 image: resized to the
    nearest multiples of 32 at or below its sides (at least 32), as XFeat's own reader does;
    (sx, sy) are the image's pixels per network pixel."""
    height, width = gray.shape
    w = max(STRIDE, width // STRIDE * STRIDE)
    h = max(STRIDE, height // STRIDE * STRIDE)
    x = gray.astype(np.float32) * np.float32(1.0 / 255.0)
    if (w, h) != (width, height):
        x = np.asarray(cv2.resize(x, (w, h), interpolation=cv2.INTER_LINEAR), np.float32)
    return np.ascontiguousarray(x[None, None]), (width / w, height / h)


def forward(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The network on (1, 1, h, w): feats (64, h/8, w/8), logits (65, h/8, w/8), reliability
    (h/8, w/8), float32."""
    with _lock:
        net = _net()
        net.setInput(x)
        feats, logits, heat = net.forward(["feats", "keypoints", "heatmap"])
    return feats[0], logits[0], heat[0, 0]


def keypoint_probability(logits: np.ndarray) -> np.ndarray:
    """(8h, 8w) probability that each pixel holds its cell's keypoint, from (65, h, w) logits."""
    z = np.exp(logits - logits.max(axis=0, keepdims=True))
    p = z[: CELL * CELL] / z.sum(axis=0, keepdims=True)
    _, h, w = p.shape
    # channel (row r, column c) of a cell is the cell's pixel (r, c)
    return np.ascontiguousarray(
        p.reshape(CELL, CELL, h, w).transpose(2, 0, 3, 1).reshape(h * CELL, w * CELL)
    )


def local_maxima(prob: np.ndarray) -> np.ndarray:
    """(N, 2) int64 (x, y) of the pixels that are the maximum of their 5x5 window and above
    ``THRESHOLD``; the last column and row are left out (the sampling below reads past them)."""
    peak = cv2.dilate(prob, np.ones((NMS_WINDOW, NMS_WINDOW), np.uint8))
    ys, xs = np.nonzero((prob == peak) & (prob > THRESHOLD))
    h, w = prob.shape
    keep = (xs < w - 1) & (ys < h - 1)
    return np.stack([xs[keep], ys[keep]], axis=1).astype(np.int64)


def map_coordinates(xy: np.ndarray, width: int, height: int, w8: int, h8: int) -> np.ndarray:
    """(N, 2) float64 coordinates on a (h8, w8) map of pixels ``xy`` of a width x height input."""
    xy = np.asarray(xy, np.float64)
    u = xy[:, 0] * w8 / max(width - 1, 1) - 0.5
    v = xy[:, 1] * h8 / max(height - 1, 1) - 0.5
    return np.stack([u, v], axis=1)


def sample_bilinear(m: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, C) float32 bilinear samples of a (C, h, w) map at ``uv``; taps outside count 0."""
    c, h, w = m.shape
    x0 = np.floor(uv[:, 0]).astype(np.int64)
    y0 = np.floor(uv[:, 1]).astype(np.int64)
    fx = (uv[:, 0] - x0).astype(np.float32)
    fy = (uv[:, 1] - y0).astype(np.float32)
    out = np.zeros((len(uv), c), np.float32)
    for dx, dy, wt in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)),
                       (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):  # fmt: skip
        xi, yi = x0 + dx, y0 + dy
        ok = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
        out[ok] += wt[ok, None] * m[:, yi[ok], xi[ok]].T
    return out


def _cubic_weights(t: np.ndarray, a: float = -0.75) -> np.ndarray:
    """(N, 4) Keys cubic-convolution weights of the taps at offsets -1, 0, 1, 2."""
    d = np.stack([1 + t, t, 1 - t, 2 - t], axis=1)
    near = ((a + 2) * d - (a + 3)) * d * d + 1
    far = ((a * d - 5 * a) * d + 8 * a) * d - 4 * a
    return np.where(d <= 1, near, far).astype(np.float32)


def sample_bicubic(m: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """(N, C) float32 bicubic samples (Keys, a = -0.75) of a (C, h, w) map; taps outside 0."""
    _, h, w = m.shape
    x0 = np.floor(uv[:, 0]).astype(np.int64)
    y0 = np.floor(uv[:, 1]).astype(np.int64)
    wx = _cubic_weights((uv[:, 0] - x0).astype(np.float32))
    wy = _cubic_weights((uv[:, 1] - y0).astype(np.float32))
    rows = np.ascontiguousarray(m.transpose(1, 2, 0))  # (h, w, C): one gather per tap
    out = np.zeros((len(uv), m.shape[0]), np.float32)
    for j in range(4):
        yi = y0 + j - 1
        in_y = (yi >= 0) & (yi < h)
        for i in range(4):
            xi = x0 + i - 1
            ok = in_y & (xi >= 0) & (xi < w)
            out[ok] += (wx[ok, i] * wy[ok, j])[:, None] * rows[yi[ok], xi[ok]]
    return out


def sparse_features(
    feats: np.ndarray, logits: np.ndarray, reliability: np.ndarray, top_k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(xy (N, 2) float32 network pixels, score (N,) float32, descriptors (N, 64) float32 unit
    rows) of the network's outputs, strongest first, at most ``top_k``."""
    prob = keypoint_probability(logits)
    height, width = prob.shape
    h8, w8 = reliability.shape
    xy = local_maxima(prob)
    uv = map_coordinates(xy, width, height, w8, h8)
    score = prob[xy[:, 1], xy[:, 0]] * sample_bilinear(reliability[None], uv)[:, 0]
    order = np.argsort(-score, kind="stable")[:top_k]
    order = order[score[order] > 0]
    xy, uv, score = xy[order], uv[order], score[order]
    unit = feats / np.maximum(np.linalg.norm(feats, axis=0, keepdims=True), 1e-12)
    desc = sample_bicubic(unit, uv)
    desc /= np.maximum(np.linalg.norm(desc, axis=1, keepdims=True), 1e-12)
    return xy.astype(np.float32), score.astype(np.float32), desc.astype(np.float32)


def detect_and_describe_xfeat(image: np.ndarray, top_k: int | None = DEFAULT_TOP_K) -> Features:
    """XFeat features of one image (any size; uint8 or a dtype of ``app.features.image``),
    strongest first, at most ``top_k`` (None: every candidate), in the image's own pixels."""
    gray = to_gray(image)
    x, (sx, sy) = network_input(gray)
    k = int(top_k) if top_k is not None else gray.size
    xy, score, desc = sparse_features(*forward(x), top_k=max(k, 0))
    n = len(xy)
    xy = (xy + 0.5) * np.array([sx, sy], np.float32) - 0.5
    return Features(
        xy=np.ascontiguousarray(xy, np.float32),
        size=np.full(n, CELL * 0.5 * (sx + sy), np.float32),
        angle=np.zeros(n, np.float32),
        response=score,
        octave=np.zeros(n, np.int32),
        laplacian=np.ones(n, np.int8),
        descriptors=np.ascontiguousarray(desc, np.float32),
    )
