"""Geometry of the synthetic church scene: planar faces, camera poses, projection.

World frame: metres, right-handed, x east, y north, z up; the ground is the plane z = 0 and
the building stands around the origin. Cameras follow ``app.maps.model``: R_cw maps camera
axes (x right, y down, z forward) to the world, a pinhole K projects camera points.

The layout recreates the acquisition of Yasin et al. (the seed paper, section on the image
database): a church photographed from two circles around it, every camera looking at the
building's centre.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Face:
    """One planar, convex, outward-facing polygon of the building.

    vertices: (V, 3) float64 world points, counter-clockwise seen from outside.
    origin: (3,) float64 world point of texture pixel (0, 0) (top-left of the bounding box).
    u, v: (3,) float64 unit vectors in the face plane; texture columns run along u and rows
      along v (v points "down" the face), so texel (c, r) sits at origin + (c*u + r*v) / res.
    normal: (3,) float64 outward unit normal.
    size: (width_m, height_m) of the bounding box in the plane.
    kind: "wall", "gable", "roof" or "spire"; block: name of the block it belongs to.
    """

    vertices: np.ndarray
    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    normal: np.ndarray
    size: tuple[float, float]
    kind: str
    block: str

    def plane_coords(self) -> np.ndarray:
        """(V, 2) float64 polygon in plane metres (along u, along v) from ``origin``."""
        d = self.vertices - self.origin
        return np.stack([d @ self.u, d @ self.v], axis=1)


def _unit(a: np.ndarray) -> np.ndarray:
    return a / np.linalg.norm(a)


def make_face(vertices: list[tuple[float, float, float]], kind: str, block: str) -> Face:
    """Face from world vertices given counter-clockwise seen from outside.

    u is horizontal (for roofs: along the eaves) and v follows the steepest descent in the
    plane, so textures stand upright on walls and run down the slope on roofs.
    """
    p = np.asarray(vertices, dtype=np.float64)
    n = _unit(np.cross(p[1] - p[0], p[2] - p[0]))
    up = np.array([0.0, 0.0, 1.0])
    horiz = np.cross(up, n)
    if np.linalg.norm(horiz) < 1e-9:  # horizontal face: pick x as u
        u = np.array([1.0, 0.0, 0.0])
    else:
        u = _unit(horiz)
    v = np.cross(u, n)  # in plane and downward: (u, v, -n) are like camera axes facing it
    d = p - p[0]
    cu, cv = d @ u, d @ v
    origin = p[0] + cu.min() * u + cv.min() * v
    size = (float(cu.max() - cu.min()), float(cv.max() - cv.min()))
    return Face(p, origin, u, v, n, size, kind, block)


def box_faces(
    name: str,
    x: tuple[float, float],
    y: tuple[float, float],
    height: float,
    roof: str = "gable-x",
    ridge: float = 0.0,
    skip: tuple[str, ...] = (),
) -> list[Face]:
    """Walls and roof of a rectangular block standing on the ground.

    roof: "gable-x" (ridge along x, gables on the x ends), "gable-y", "pyramid" (a spire of
    apex height ``height + ridge``) or "flat". skip: walls left out ("+x", "-x", "+y", "-y")
    because another block covers them.
    """
    x0, x1 = x
    y0, y1 = y
    h, top = height, height + ridge
    xm, ym = (x0 + x1) / 2, (y0 + y1) / 2
    faces: list[Face] = []
    walls = {
        "-y": [(x0, y0, 0), (x1, y0, 0), (x1, y0, h), (x0, y0, h)],
        "+x": [(x1, y0, 0), (x1, y1, 0), (x1, y1, h), (x1, y0, h)],
        "+y": [(x1, y1, 0), (x0, y1, 0), (x0, y1, h), (x1, y1, h)],
        "-x": [(x0, y1, 0), (x0, y0, 0), (x0, y0, h), (x0, y1, h)],
    }
    gable_sides = {"gable-x": ("-x", "+x"), "gable-y": ("-y", "+y")}.get(roof, ())
    for side, quad in walls.items():
        if side in skip:
            continue
        if side in gable_sides and ridge > 0:  # pentagon: wall plus its gable triangle
            a, b = quad[2], quad[3]
            apex = (b[0], ym, top) if roof == "gable-x" else (xm, b[1], top)
            faces.append(make_face([quad[0], quad[1], a, apex, b], "wall", name))
        else:
            faces.append(make_face(quad, "wall", name))
    if roof == "gable-x":
        faces.append(
            make_face([(x0, y0, h), (x1, y0, h), (x1, ym, top), (x0, ym, top)], "roof", name)
        )
        faces.append(
            make_face([(x1, y1, h), (x0, y1, h), (x0, ym, top), (x1, ym, top)], "roof", name)
        )
    elif roof == "gable-y":
        faces.append(
            make_face([(x1, y0, h), (x1, y1, h), (xm, y1, top), (xm, y0, top)], "roof", name)
        )
        faces.append(
            make_face([(x0, y1, h), (x0, y0, h), (xm, y0, top), (xm, y1, top)], "roof", name)
        )
    elif roof == "pyramid":
        apex = (xm, ym, top)
        c = [(x0, y0, h), (x1, y0, h), (x1, y1, h), (x0, y1, h)]
        for i in range(4):
            faces.append(make_face([c[i], c[(i + 1) % 4], apex], "spire", name))
    else:
        faces.append(make_face([(x0, y0, h), (x1, y0, h), (x1, y1, h), (x0, y1, h)], "roof", name))
    return faces


def church_faces() -> list[Face]:
    """The church (nave, east tower with spire, two aisles, transept, choir, parish house) and
    eight street lamps around it.

    Blocks may overlap; the renderer's depth test resolves what is in front.
    """
    faces: list[Face] = []
    faces += box_faces("nave", (-14.0, 9.0), (-5.0, 5.0), 12.0, "gable-x", 6.0)
    faces += box_faces("tower", (9.0, 16.0), (-3.5, 3.5), 30.0, "pyramid", 14.0, skip=("-x",))
    faces += box_faces("aisle-n", (-12.0, 9.0), (5.0, 9.0), 7.0, "gable-x", 2.0, skip=("-y",))
    faces += box_faces("aisle-s", (-12.0, 9.0), (-9.0, -5.0), 7.0, "gable-x", 2.0, skip=("+y",))
    faces += box_faces("transept", (-9.0, -3.0), (-13.0, 13.0), 11.0, "gable-y", 5.0)
    faces += box_faces("choir", (-21.0, -14.0), (-4.0, 4.0), 10.0, "gable-x", 4.5, skip=("+x",))
    faces += box_faces("parish", (-2.0, 6.0), (-18.0, -13.0), 8.0, "gable-x", 3.0)
    faces += lamp_faces()
    return faces


def lamp_faces(centre: tuple[float, float] = (-2.5, -2.0), radius: float = 27.0) -> list[Face]:
    """Street lamps on a ring around the church: a post and a lantern each, street clutter
    that hides slices of the facades from some viewpoints."""
    faces: list[Face] = []
    for k, az in enumerate((15, 70, 115, 160, 200, 250, 290, 335)):
        a = np.radians(az)
        x, y = centre[0] + radius * np.cos(a), centre[1] + radius * np.sin(a)
        faces += box_faces(f"lamp-{k}", (x - 0.12, x + 0.12), (y - 0.12, y + 0.12), 4.2, "flat")
        lantern = box_faces(
            f"lamp-{k}", (x - 0.3, x + 0.3), (y - 0.3, y + 0.3), 0.7, "pyramid", 0.3
        )
        for f in lantern:  # lift the lantern onto the post
            lifted = [tuple(p + np.array([0.0, 0.0, 4.2])) for p in f.vertices]
            faces.append(make_face(lifted, f.kind, f.block))
    return faces


def look_at(position: np.ndarray, target: np.ndarray) -> np.ndarray:
    """(3, 3) float64 R_cw of a level camera at ``position`` looking at ``target``.

    Columns are the camera's x (right), y (down) and z (forward) axes in the world.
    """
    z = _unit(target - position)
    x = _unit(np.cross(z, np.array([0.0, 0.0, 1.0])))
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def intrinsics(width: int, height: int, fov_deg: float) -> np.ndarray:
    """(3, 3) float64 pinhole K with horizontal field of view ``fov_deg``, square pixels.

    Pixel centres at integers (OpenCV), so the principal point is ((W-1)/2, (H-1)/2).
    """
    f = (width / 2) / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0, (width - 1) / 2], [0, f, (height - 1) / 2], [0, 0, 1.0]])


def project(
    K: np.ndarray, R_cw: np.ndarray, C: np.ndarray, X: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Pinhole projection x = K R_cw^T (X - C).

    X: (N, 3) float64 world points. Returns (xy (N, 2) float64 pixels, depth (N,) float64).
    """
    Xc = (X - C) @ R_cw
    z = Xc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        xy = (Xc[:, :2] / z[:, None]) * np.array([K[0, 0], K[1, 1]]) + K[:2, 2]
    return xy, z
