"""Ornaments drawn onto facade textures: leaded windows, doors, signs, rose windows, a clock.

Each draws into a (H, W, 3) float32 BGR texture in place (``res`` pixels per metre) and
returns the corner points of what it drew, in texture pixels: the structure SURF responds to
(Yasin et al. localize with such facade detail), and where the scene samples 3D points.
"""

from __future__ import annotations

import cv2
import numpy as np

WORDS = (
    "ST MICHAEL",
    "PARISH HALL",
    "MASS 10:30",
    "AD 1874",
    "CHOIR",
    "OFFICE",
    "EXIT",
    "NO 17",
    "SACRISTY",
    "BELLS 1902",
    "CAFE",
    "NOTICES",
    "CRYPT",
    "LIBRARY",
    "SCHOOL",
    "NO 3",
)


def lattice(
    img: np.ndarray, x0: int, y0: int, x1: int, y1: int, rng: np.random.Generator, res: float
) -> None:
    """Leaded stained glass in the box: coloured panes and dark lead lines."""
    cell = max(3, int(0.3 * res))
    for yy in range(y0, y1, cell):
        for xx in range(x0, x1, cell):
            c = rng.choice(
                [
                    (90, 40, 30),
                    (40, 60, 120),
                    (60, 100, 50),
                    (110, 80, 40),
                    (70, 50, 50),
                    (120, 110, 90),
                ]
            )
            c = tuple(float(v * rng.uniform(0.6, 1.3)) for v in c)
            cv2.rectangle(img, (xx, yy), (min(xx + cell, x1), min(yy + cell, y1)), c, -1)
    for yy in range(y0, y1, cell):
        cv2.line(img, (x0, yy), (x1, yy), (25, 25, 25), 1)
    for xx in range(x0, x1, cell):
        cv2.line(img, (xx, y0), (xx, y1), (25, 25, 25), 1)


def lancet(
    img: np.ndarray,
    cx: int,
    sill: int,
    w: int,
    hgt: int,
    res: float,
    rng: np.random.Generator,
    frame: tuple[float, ...],
    louvre: bool = False,
) -> list[tuple[int, int]]:
    """A tall window with a round arch (leaded glass, or belfry louvres); returns its corner
    points (texture pixels)."""
    f = max(2, int(0.15 * res))
    top = sill - hgt
    r = w // 2
    cv2.rectangle(img, (cx - r - f, top + r), (cx + r + f, sill + f), frame, -1)
    cv2.ellipse(img, (cx, top + r), (r + f, r + f), 0, 180, 360, frame, -1)
    glass = np.zeros_like(img)
    if louvre:
        glass[top:sill, cx - r : cx + r] = 35
        for y in range(top + r, sill, max(3, int(0.25 * res))):
            cv2.line(glass, (cx - r, y), (cx + r, y), (120, 130, 135), max(1, int(0.06 * res)))
    else:
        lattice(glass, cx - r, top, cx + r, sill, rng, res)
    mask = np.zeros(img.shape[:2], np.uint8)
    cv2.rectangle(mask, (cx - r, top + r), (cx + r, sill), 255, -1)
    cv2.ellipse(mask, (cx, top + r), (r, r), 0, 180, 360, 255, -1)
    img[mask > 0] = glass[mask > 0]
    cv2.rectangle(
        img,
        (cx - r - 2 * f, sill + f),
        (cx + r + 2 * f, sill + 2 * f),
        tuple(v * 0.8 for v in frame),
        -1,
    )  # sill
    return [(cx - r, sill), (cx + r, sill), (cx - r, top + r), (cx + r, top + r), (cx, top)]


def door(
    img: np.ndarray,
    cx: int,
    bottom: int,
    w: int,
    hgt: int,
    res: float,
    rng: np.random.Generator,
    frame: tuple[float, ...],
) -> list[tuple[int, int]]:
    """An arched wooden door with planks and studs; returns its corner points."""
    r = w // 2
    top = bottom - hgt
    f = max(2, int(0.25 * res))
    cv2.rectangle(img, (cx - r - f, top + r), (cx + r + f, bottom), frame, -1)
    cv2.ellipse(img, (cx, top + r), (r + f, r + f), 0, 180, 360, frame, -1)
    wood = np.array([30, 55, 85], np.float32) * rng.uniform(0.7, 1.3)
    cv2.rectangle(img, (cx - r, top + r), (cx + r, bottom), wood.tolist(), -1)
    cv2.ellipse(img, (cx, top + r), (r, r), 0, 180, 360, wood.tolist(), -1)
    plank = max(2, int(0.18 * res))
    for x in range(cx - r + plank, cx + r, plank):
        cv2.line(img, (x, top + r // 2), (x, bottom), (wood * 0.6).tolist(), 1)
    for y in (top + r + hgt // 5, bottom - hgt // 4):
        cv2.line(img, (cx - r, y), (cx + r, y), (40, 40, 45), max(1, int(0.06 * res)))
    cv2.line(img, (cx, top), (cx, bottom), (20, 30, 40), max(1, int(0.04 * res)))
    return [(cx - r, bottom), (cx + r, bottom), (cx - r, top + r), (cx + r, top + r)]


def plaque(
    img: np.ndarray, x: int, y: int, text: str, res: float, rng: np.random.Generator
) -> list[tuple[int, int]]:
    """A sign with text (cv2.putText); returns its corner points."""
    scale = 0.022 * res
    thick = max(1, int(0.05 * res))
    (tw, th), _ = cv2.getTextSize(text, cv2.FONT_HERSHEY_DUPLEX, scale, thick)
    pad = max(2, int(0.12 * res))
    x = max(0, min(x, img.shape[1] - tw - 2 * pad - 2))  # keep the whole sign on the face
    x1, y1 = x + tw + 2 * pad, y + th + 2 * pad
    dark = rng.random() < 0.5
    bg, fg = ((40, 50, 30), (120, 210, 230)) if dark else ((210, 220, 225), (30, 30, 40))
    patch = np.empty((y1 - y + 1, x1 - x + 1, 3), np.uint8)  # putText draws on 8-bit only
    patch[:] = bg
    cv2.rectangle(patch, (0, 0), (x1 - x, y1 - y), (30, 30, 30), max(1, thick // 2))
    cv2.putText(
        patch, text, (pad, y1 - y - pad), cv2.FONT_HERSHEY_DUPLEX, scale, fg, thick, cv2.LINE_AA
    )
    h, w = img.shape[:2]
    ph, pw = min(patch.shape[0], h - y), min(patch.shape[1], w - x)
    if ph > 0 and pw > 0 and x >= 0 and y >= 0:
        img[y : y + ph, x : x + pw] = patch[:ph, :pw]
    return [(x, y), (x1, y), (x, y1), (x1, y1)]


def wheel(
    img: np.ndarray, cx: int, cy: int, r: int, clock: bool, frame: tuple[float, ...]
) -> list[tuple[int, int]]:
    """A rose window or a clock face of radius r; returns ring points."""
    cv2.circle(img, (cx, cy), r + max(2, r // 8), frame, -1)
    cv2.circle(img, (cx, cy), r, (235, 235, 230) if clock else (90, 60, 50), -1)
    pts = []
    for k in range(12):
        a = 2 * np.pi * k / 12
        p = (int(cx + r * np.cos(a)), int(cy + r * np.sin(a)))
        q = (int(cx + 0.8 * r * np.cos(a)), int(cy + 0.8 * r * np.sin(a)))
        cv2.line(img, q if clock else (cx, cy), p, (20, 20, 20) if clock else frame, 2)
        pts.append(p)
    if clock:
        cv2.line(img, (cx, cy), (cx + int(0.5 * r), cy - int(0.3 * r)), (10, 10, 10), 3)
        cv2.line(img, (cx, cy), (cx - int(0.1 * r), cy - int(0.75 * r)), (10, 10, 10), 2)
    else:
        cv2.circle(img, (cx, cy), r // 3, frame, -1)
    return pts
