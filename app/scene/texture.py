"""Procedural facade and roof textures of the synthetic church, one image per face.

Structure at several scales, as urban facades have (Yasin et al. rely on such texture for
SURF keypoints): stone courses and joints (0.3-1 m), pilasters and bands (metres), windows
with frames and leaded glass, doors, plaques with text, rose windows and a clock (metres),
grime and grain (centimetres). Every face draws its own random layout from its own seed, so
places can be told apart while the style repeats as real buildings do.

Textures are (H, W, 3) uint8 BGR, ``res`` pixels per metre, row 0 at the top of the face.
"""

from __future__ import annotations

import cv2
import numpy as np

from app.scene.geometry import Face
from app.scene.ornament import WORDS, door, lancet, plaque, wheel

_STONE = {  # BGR base colours per block
    "nave": (150, 178, 196),
    "tower": (138, 162, 180),
    "aisle-n": (146, 170, 190),
    "aisle-s": (128, 160, 186),
    "transept": (142, 174, 200),
    "choir": (132, 152, 172),
    "parish": (170, 205, 222),
}


def value_noise(rng: np.random.Generator, shape: tuple[int, int], cell_px: float) -> np.ndarray:
    """(H, W) float32 smooth noise in about [-1, 1] with features of ``cell_px`` pixels."""
    h, w = shape
    gh, gw = max(2, int(h / cell_px) + 2), max(2, int(w / cell_px) + 2)
    grid = rng.uniform(-1, 1, (gh, gw)).astype(np.float32)
    big = cv2.resize(
        grid,
        (int((gw - 1) * cell_px) + 1, int((gh - 1) * cell_px) + 1),
        interpolation=cv2.INTER_CUBIC,
    )
    return np.clip(big[:h, :w], -1.5, 1.5)


def ashlar(
    rng: np.random.Generator,
    shape: tuple[int, int],
    res: float,
    course_m: float,
    length_m: tuple[float, float],
    base: np.ndarray,
) -> np.ndarray:
    """(H, W, 3) float32 courses of stone blocks with recessed joints."""
    h, w = shape
    img = np.empty((h, w, 3), np.float32)
    course = max(3.0, course_m * res)
    cols = np.arange(w)
    joint = max(1, round(0.03 * res))
    y = 0.0
    while y < h:
        y0, y1 = int(y), min(h, int(y + course * rng.uniform(0.85, 1.15)))
        n = int(w / (length_m[0] * res)) + 3
        edges = np.cumsum(rng.uniform(*length_m, n) * res) - rng.uniform(0, length_m[1] * res)
        idx = np.searchsorted(edges, cols)
        tone = base * rng.uniform(0.86, 1.12, (n + 1, 1)) + rng.normal(0, 5, (n + 1, 3))
        img[y0:y1] = tone[idx][None]
        img[y0 : y0 + joint] *= 0.62
        on_edge = np.zeros(w, bool)
        e = edges[(edges >= 0) & (edges < w)].astype(int)
        for k in range(joint):
            on_edge[np.clip(e + k, 0, w - 1)] = True
        img[y0:y1, on_edge] *= 0.66
        y = float(y1) if y1 > y0 else y + course
    return img


def wall_texture(face: Face, res: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Texture of a wall (with its gable, if any) and its structural corner points.

    Returns (img (H, W, 3) uint8 BGR, corners (K, 2) float64 texture pixels).
    """
    wm, hm = face.size
    w, h = max(4, int(np.ceil(wm * res))), max(4, int(np.ceil(hm * res)))
    plane = face.plane_coords()
    left = plane[np.abs(plane[:, 0]) < 1e-6]
    body_top = int(left[:, 1].min() * res) if len(left) else 0
    base = np.array(_STONE.get(face.block, (150, 170, 190)), np.float32)
    parish = face.block == "parish"
    if parish:  # rendered plaster over a brick plinth
        img = np.empty((h, w, 3), np.float32)
        img[:] = base
        img *= 1 + 0.05 * value_noise(rng, (h, w), 0.4 * res)[..., None]
        plinth = int(0.9 * res)
        img[h - plinth :] = ashlar(
            rng, (plinth, w), res, 0.08, (0.2, 0.26), np.array([60, 80, 150], np.float32)
        )
    else:
        img = ashlar(rng, (h, w), res, rng.uniform(0.28, 0.42), (0.45, 1.1), base)
        img *= 1 + 0.10 * value_noise(rng, (h, w), 2.5 * res)[..., None]
    frame = tuple(float(c) for c in np.clip(base * 1.18, 0, 255))
    corners: list[tuple[int, int]] = []
    # string course under the eaves and a plinth band
    band = max(2, int(0.25 * res))
    yb = body_top + int(0.4 * res)
    cv2.rectangle(img, (0, yb), (w, yb + band), frame, -1)
    cv2.line(img, (0, yb + band), (w, yb + band), tuple(v * 0.5 for v in frame), 1)
    if not parish:
        yp = h - int(0.7 * res)
        cv2.rectangle(img, (0, yp), (w, h), tuple(v * 0.75 for v in frame), -1)
    body_h = hm - body_top / res
    # bays with pilasters; windows in the bays
    bay_m = rng.uniform(3.0, 4.5)
    n_bays = max(1, int(round(wm / bay_m)))
    bay = w / n_bays
    for b in range(1, n_bays):
        x = int(b * bay)
        pw = int(0.45 * res)
        cv2.rectangle(img, (x - pw // 2, yb), (x + pw // 2, h), frame, -1)
        cv2.line(img, (x + pw // 2, yb), (x + pw // 2, h), tuple(v * 0.55 for v in frame), 2)
        corners += [(x - pw // 2, yb + band), (x + pw // 2, yb + band)]
    tall = face.block == "tower"
    door_bay = int(rng.integers(0, n_bays)) if (rng.random() < 0.55 or tall) else -1
    floors = 4 if tall else (2 if parish else max(1, int(body_h // 6)))
    floor_h = (h - yb) / floors
    for b in range(n_bays):
        cx = int((b + 0.5) * bay)
        for fl in range(floors):
            y_floor_bottom = int(h - fl * floor_h)
            if b == door_bay and fl == 0:
                dw = int(min(bay * 0.5, rng.uniform(1.4, 2.4) * res))
                dh = int(min(floor_h * 0.8, rng.uniform(2.4, 3.6) * res))
                corners += door(img, cx, h - int(0.1 * res), dw, dh, res, rng, frame)
                continue
            ww = int(min(bay * 0.55, rng.uniform(0.9, 1.6) * res))
            wh = int(min(floor_h * 0.6, ww * rng.uniform(1.8, 3.0)))
            sill = y_floor_bottom - int(max(floor_h * 0.22, 0.9 * res))
            if parish:
                x0, y0 = cx - ww // 2, sill - wh // 2
                cv2.rectangle(img, (x0 - 3, y0 - 3), (x0 + ww + 3, sill + 3), (235, 240, 240), -1)
                cv2.rectangle(img, (x0, y0), (x0 + ww, sill), (70, 60, 50), -1)
                cv2.line(img, (cx, y0), (cx, sill), (235, 240, 240), 2)
                cv2.line(
                    img, (x0, (y0 + sill) // 2), (x0 + ww, (y0 + sill) // 2), (235, 240, 240), 2
                )
                shutter = (60, 110, 60) if rng.random() < 0.5 else (50, 70, 120)
                cv2.rectangle(img, (x0 - ww // 2 - 3, y0), (x0 - 4, sill), shutter, -1)
                cv2.rectangle(img, (x0 + ww + 4, y0), (x0 + ww + ww // 2 + 3, sill), shutter, -1)
                corners += [(x0, y0), (x0 + ww, y0), (x0, sill), (x0 + ww, sill)]
            elif body_h > 4 and wh > 4:
                belfry = tall and fl == floors - 1
                if belfry:  # leave room for the clock above
                    wh = min(wh, int(floor_h * 0.4))
                corners += lancet(img, cx, sill, ww, wh, res, rng, frame, belfry)
    if tall and body_top == 0:
        corners += wheel(img, w // 2, int(1.9 * res), int(min(w * 0.3, 1.2 * res)), True, frame)
    if body_top > res * 2.5:  # a gable: rose window in the triangle
        r = int(min(body_top * 0.3, w * 0.15))
        corners += wheel(img, w // 2, int(body_top * 0.62), r, False, frame)
    if rng.random() < 0.8:
        text = WORDS[int(rng.integers(0, len(WORDS)))]
        free = [b for b in range(n_bays) if b != door_bay]  # keep the door clear
        bb = free[int(rng.integers(0, len(free)))] if free else door_bay
        x = int((bb + rng.uniform(0.05, 0.3)) * bay)
        y = h - int(rng.uniform(2.4, 3.4) * res) - (0 if free else int(2.2 * res))
        corners += plaque(img, x, y, text, res, rng)
    # rising damp and grain
    damp = np.clip((np.arange(h) - (h - 1.5 * res)) / (1.5 * res), 0, 1).astype(np.float32)
    img *= (1 - 0.25 * damp)[:, None, None] * (1 + 0.06 * value_noise(rng, (h, w), 0.6 * res))[
        ..., None
    ]
    img += rng.normal(0, 4, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8), np.asarray(corners, np.float64).reshape(-1, 2)


def roof_texture(face: Face, res: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Tiles (or slates on the spire) in staggered rows; returns (img, corners) like walls."""
    wm, hm = face.size
    w, h = max(4, int(np.ceil(wm * res))), max(4, int(np.ceil(hm * res)))
    slate = face.kind == "spire"
    base = np.array((110, 105, 95) if slate else (60, 80, 150), np.float32)
    img = ashlar(rng, (h, w), res, 0.25 if slate else 0.35, (0.22, 0.34), base)
    moss = np.clip(value_noise(rng, (h, w), 1.5 * res), 0, 1)[..., None]
    img = img * (1 - 0.35 * moss) + np.array([60, 110, 90], np.float32) * 0.35 * moss
    row = max(3, int((0.25 if slate else 0.35) * res))
    for y in range(row - 1, h, row):
        cv2.line(img, (0, y), (w, y), tuple(float(v * 0.4) for v in base), 1)
    img += rng.normal(0, 5, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8), np.zeros((0, 2), np.float64)


def metal_texture(
    face: Face, res: float, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """Painted cast iron of a street lamp (glass panes on the lantern); returns (img, corners)."""
    wm, hm = face.size
    w, h = max(4, int(np.ceil(wm * res))), max(4, int(np.ceil(hm * res)))
    img = np.empty((h, w, 3), np.float32)
    img[:] = (48, 58, 40)
    img *= 1 + 0.15 * value_noise(rng, (h, w), 0.3 * res)[..., None]
    if face.kind == "wall" and hm < 1.0:  # lantern glass with a frame
        f = max(1, int(0.06 * res))
        img[f : h - f, f : w - f] = (150, 215, 235)
    img += rng.normal(0, 4, img.shape).astype(np.float32)
    return np.clip(img, 0, 255).astype(np.uint8), np.zeros((0, 2), np.float64)


def face_texture(face: Face, res: float, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Texture and corner points of any face (dispatch on ``face.kind``)."""
    if face.block.startswith("lamp"):
        return metal_texture(face, res, rng)
    if face.kind in ("roof", "spire"):
        return roof_texture(face, res, rng)
    return wall_texture(face, res, rng)
