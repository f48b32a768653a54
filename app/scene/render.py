"""Rendering one photo of the synthetic church: sky, paving, textured faces, visibility.

Faces are drawn back to front after back-face culling (painter's algorithm), each texture
mapped by the homography of its plane (cv2.warpPerspective of a mip level chosen from the
projected scale); an exact per-pixel inverse-depth test on top of the painter's order lets
blocks overlap. The same pass writes a face-id buffer, from which the visible 3D points of the
photo are read: in front of the camera, inside the frame, on a face turned to the camera and
not hidden by another face (the observations of Yasin et al.'s database).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from app.scene.geometry import Face, project
from app.scene.texture import face_texture, value_noise

SUN = np.array([0.45, -0.55, 0.70]) / np.linalg.norm([0.45, -0.55, 0.70])
_HORIZON = np.array([232, 222, 212], np.float32)  # BGR
_ZENITH = np.array([205, 150, 95], np.float32)


@dataclass(frozen=True)
class World:
    """The static scene, built once per seed and shared by every photo.

    faces: the building's faces; pyramids[i]: mip levels of face i's shaded texture, each
    (H_l, W_l, 3) uint8 with level l at ``res / 2**l`` px per metre.
    points: (P, 3) float64 world points on the faces; point_face: (P,) int32 their face.
    clouds: (Hc, Wc) float32 in [0, 1] cloud cover over azimuth (columns, 0..360 deg) and
    elevation (rows, 0..90 deg). ground: (Hg, Wg) float32 stains in about [-1, 1], 0.5 m a
    pixel, tiled over the ground plane.
    """

    faces: tuple[Face, ...]
    pyramids: tuple[tuple[np.ndarray, ...], ...]
    res: float
    points: np.ndarray
    point_face: np.ndarray
    clouds: np.ndarray
    ground: np.ndarray


def _sample_face_points(
    face: Face, corners: np.ndarray, res: float, density: float, rng: np.random.Generator
) -> np.ndarray:
    """(n, 3) float64 points on the face: texture corners plus uniform random points.

    Points closer than 5 cm to the polygon's edge are dropped (their pixel is ambiguous).
    """
    plane = face.plane_coords().astype(np.float32)
    wm, hm = face.size
    n = rng.poisson(density * wm * hm)
    uv = np.concatenate([corners / res, rng.uniform((0, 0), (wm, hm), (n, 2))])
    keep = [cv2.pointPolygonTest(plane, (float(a), float(b)), True) > 0.05 for a, b in uv]
    uv = uv[np.asarray(keep, bool)] if len(uv) else uv
    return face.origin + uv[:, :1] * face.u + uv[:, 1:2] * face.v


def build_world(faces: list[Face], seed: int, res: float, density: float) -> World:
    """Textures, mip pyramids, lighting and 3D points of the scene for a seed."""
    pyramids, points, owner = [], [], []
    for i, face in enumerate(faces):
        rng = np.random.default_rng([seed, 1, i])
        tex, corners = face_texture(face, res, rng)
        light = 0.62 + 0.48 * max(0.0, float(face.normal @ SUN))
        tex = np.clip(tex.astype(np.float32) * light, 0, 255).astype(np.uint8)
        levels = [tex]
        while min(levels[-1].shape[:2]) > 8 and len(levels) < 6:
            levels.append(cv2.pyrDown(levels[-1]))
        pyramids.append(tuple(levels))
        pts = _sample_face_points(face, corners, res, density, rng)
        points.append(pts)
        owner.append(np.full(len(pts), i, np.int32))
    rng = np.random.default_rng([seed, 2])
    c = 0.6 * value_noise(rng, (96, 720), 24) + 0.4 * value_noise(rng, (96, 720), 6)
    clouds = np.clip((c - 0.15) * 1.8, 0, 1).astype(np.float32)
    ground = 0.7 * value_noise(rng, (512, 512), 24) + 0.3 * value_noise(rng, (512, 512), 4)
    return World(
        tuple(faces),
        tuple(pyramids),
        res,
        np.concatenate(points),
        np.concatenate(owner),
        clouds,
        ground.astype(np.float32),
    )


def _rays(K: np.ndarray, R_cw: np.ndarray, width: int, rows: np.ndarray) -> np.ndarray:
    """(len(rows), W, 3) float64 unit world directions of the pixel centres of some rows."""
    x, y = np.meshgrid(np.arange(width, dtype=np.float64), rows.astype(np.float64))
    pix = np.stack([x, y, np.ones_like(x)], axis=-1)
    d = pix @ (R_cw @ np.linalg.inv(K)).T
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


def _sky(world: World, d: np.ndarray) -> np.ndarray:
    """(..., 3) float32 sky colour of unit directions d: a gradient with world-fixed clouds."""
    elev = np.arcsin(np.clip(d[..., 2], 0, 1))
    az = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2 * np.pi)
    hc, wc = world.clouds.shape
    mx = (az * (wc / (2 * np.pi))).astype(np.float32)
    my = (elev * ((hc - 1) / (np.pi / 2))).astype(np.float32)
    cloud = cv2.remap(world.clouds, mx, my, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)
    t = (np.clip(elev / 0.9, 0, 1) ** 0.6).astype(np.float32)[..., None]
    sky = _HORIZON * (1 - t) + _ZENITH * t
    c = 0.8 * cloud[..., None]
    return sky * (1 - c) + np.float32(245) * c


def _paving(world: World, d: np.ndarray, C: np.ndarray, f: float) -> np.ndarray:
    """(..., 3) float32 ground colour seen along unit directions d (all pointing down).

    Running-bond stone slabs (0.8 m) with joints, tone per slab from a hash of its index, large
    stains from world-fixed noise, lawn beyond 70 m, haze with distance. Joint and slab
    contrast fade with the ground footprint of a pixel, so far paving does not alias.
    """
    dz = np.minimum(d[..., 2], -1e-4)
    dist = -C[2] / dz
    gx, gy = C[0] + dist * d[..., 0], C[1] + dist * d[..., 1]
    slab = 0.8
    row = np.floor(gy / slab)
    sx = gx / slab + 0.5 * (row % 2)
    col = np.floor(sx)
    fx, fy = sx - col, gy / slab - row
    h = (col.astype(np.int64) * 73856093) ^ (row.astype(np.int64) * 19349663)
    tone = (h & 0xFFFF) / 65535.0 - 0.5
    foot = dist / f / np.maximum(-dz, 0.02)  # metres per pixel along the ground
    joint = np.minimum(np.minimum(fx, 1 - fx), np.minimum(fy, 1 - fy)) < 0.03
    stain = cv2.remap(
        world.ground,
        (gx * 2).astype(np.float32),
        (gy * 2).astype(np.float32),
        cv2.INTER_LINEAR,
        borderMode=cv2.BORDER_WRAP,
    )
    g = 150 * (1 + 0.22 * tone * np.clip(1 - foot / 0.6, 0, 1) + 0.12 * stain)
    g -= 52 * joint * np.clip(1 - foot / 0.12, 0, 1)
    out = np.stack([g * 0.93, g * 1.0, g * 1.05], axis=-1)
    lawn = np.hypot(gx, gy) > 70 + 3 * stain
    grass = np.stack([55 + 20 * stain, 115 + 30 * stain, 85 + 20 * stain], axis=-1)
    out = np.where(lawn[..., None], grass, out)
    haze = (1 - np.exp(-dist / 350.0))[..., None]
    return (out * (1 - haze) + _HORIZON * haze).astype(np.float32)


def _background(
    world: World, K: np.ndarray, R_cw: np.ndarray, C: np.ndarray, width: int, height: int
) -> np.ndarray:
    """(H, W, 3) float32 sky above the horizon and paving below it.

    Cameras have no roll, so the horizon is a pixel row: rows above it are sky, below ground.
    """
    rows = np.arange(height)
    dz = (
        R_cw
        @ np.linalg.inv(K)
        @ np.stack([np.full(height, (width - 1) / 2), rows, np.ones(height)])
    )[2]
    img = np.empty((height, width, 3), np.float32)
    down = dz < -1e-4
    if (~down).any():
        img[~down] = _sky(world, _rays(K, R_cw, width, rows[~down]))
    if down.any():
        img[down] = _paving(world, _rays(K, R_cw, width, rows[down]), C, float(K[0, 0]))
    return img


def render_view(
    world: World, K: np.ndarray, R_cw: np.ndarray, C: np.ndarray, width: int, height: int
) -> tuple[np.ndarray, np.ndarray]:
    """Noise-free photo and face-id buffer of one camera.

    Returns (img (H, W, 3) float32 BGR in 0..255, face_id (H, W) int16, -1 where no face).
    """
    img = _background(world, K, R_cw, C, width, height)
    fid = np.full((height, width), -1, np.int16)
    zbuf = np.zeros((height, width), np.float64)  # inverse depth, 0 = infinitely far
    R_wc = R_cw.T
    back_proj = R_cw @ np.linalg.inv(K)
    order = []
    for i, f in enumerate(world.faces):
        centre = f.vertices.mean(axis=0)
        if f.normal @ (C - centre) <= 1e-6:
            continue  # back face
        order.append((-np.linalg.norm(centre - C), i))
    for _, i in sorted(order):
        f = world.faces[i]
        xy, z = project(K, R_cw, C, f.vertices)
        if np.any(z < 0.1):
            continue
        x0, y0 = np.floor(xy.min(axis=0)).astype(int)
        x1, y1 = np.ceil(xy.max(axis=0)).astype(int) + 1
        x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, width), min(y1, height)
        if x1 <= x0 or y1 <= y0:
            continue
        scale = K[0, 0] / max(float((f.vertices.mean(axis=0) - C) @ R_cw[:, 2]), 0.1)
        pyr = world.pyramids[i]
        level = int(np.clip(np.floor(np.log2(max(world.res / scale, 1.0))), 0, len(pyr) - 1))
        s = world.res / 2**level
        H = K @ np.stack([R_wc @ f.u / s, R_wc @ f.v / s, R_wc @ (f.origin - C)], axis=1)
        T = np.array([[1, 0, -x0], [0, 1, -y0], [0, 0, 1]], np.float64)
        bw, bh = x1 - x0, y1 - y0
        warped = cv2.warpPerspective(
            pyr[level], T @ H, (bw, bh), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        mask = np.zeros((bh, bw), np.uint8)
        poly = np.round((xy - (x0, y0)) * 16).astype(np.int32)
        cv2.fillPoly(mask, [poly], 1, lineType=cv2.LINE_8, shift=4)
        a = back_proj.T @ f.normal / (f.normal @ (f.origin - C))
        gx, gy = np.meshgrid(np.arange(x0, x1), np.arange(y0, y1))
        invz = a[0] * gx + a[1] * gy + a[2]
        sub = zbuf[y0:y1, x0:x1]
        upd = (mask > 0) & (invz > sub * (1 + 1e-9))
        img[y0:y1, x0:x1][upd] = warped[upd]
        fid[y0:y1, x0:x1][upd] = i
        sub[upd] = invz[upd]
    return img, fid


def visible_points(
    world: World, K: np.ndarray, R_cw: np.ndarray, C: np.ndarray, fid: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Points this camera sees: (idx (n,) int64 into world.points, xy (n, 2) float64 pixels).

    A point is seen when it is in front of the camera, projects inside the frame, lies on a
    face turned to the camera, and the face-id buffer shows its own face at its pixel.
    """
    height, width = fid.shape
    xy, z = project(K, R_cw, C, world.points)
    normals = np.stack([f.normal for f in world.faces])[world.point_face]
    facing = np.einsum("ij,ij->i", normals, C - world.points) > 0
    ok = (z > 0.1) & facing
    ok &= (xy[:, 0] >= -0.5) & (xy[:, 0] < width - 0.5) & (xy[:, 1] >= -0.5)
    ok &= xy[:, 1] < height - 0.5
    idx = np.flatnonzero(ok)
    px = np.round(xy[idx]).astype(int)
    px[:, 0] = np.clip(px[:, 0], 0, width - 1)
    px[:, 1] = np.clip(px[:, 1], 0, height - 1)
    seen = fid[px[:, 1], px[:, 0]] == world.point_face[idx]
    return idx[seen], xy[idx[seen]]


def develop(
    img: np.ndarray,
    rng: np.random.Generator,
    exposure: float,
    noise: tuple[float, float],
    blur: tuple[float, float],
    gamma: float = 0.08,
    white_balance: float = 0.03,
) -> np.ndarray:
    """(H, W, 3) uint8 photo from a clean render: exposure, white balance, blur, sensor noise.

    exposure, gamma, white_balance: half-ranges of the gain, of the tone curve's exponent and
    of the per-channel gains around 1 (0 = off); noise: (min, max) sigma in grey levels; blur:
    (min, max) Gaussian sigma in pixels. Every draw comes from ``rng`` (one stream per photo),
    in the same order whatever the ranges, so a photo rendered with the jitter off differs
    from its jittered twin only by its tone curve.
    """
    gain = 1 + rng.uniform(-exposure, exposure)
    wb = 1 + rng.uniform(-white_balance, white_balance, 3)
    g = rng.uniform(1 - gamma, 1 + gamma)
    levels = np.arange(256, dtype=np.float64)[:, None]
    lut = 255.0 * np.clip(levels * (gain * wb) / 255.0, 0, 1) ** g  # (256, 3) tone curves
    clean = np.clip(np.round(img), 0, 255).astype(np.uint8)
    toned = cv2.LUT(clean, np.round(lut).astype(np.uint8).reshape(256, 1, 3)).astype(np.float32)
    blurred = np.asarray(cv2.GaussianBlur(toned, (0, 0), rng.uniform(*blur)), np.float32)
    sigma = np.float32(rng.uniform(*noise))
    blurred += sigma * rng.standard_normal(blurred.shape, dtype=np.float32)
    return np.clip(np.round(blurred), 0, 255).astype(np.uint8)
