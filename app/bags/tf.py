"""A fixed mounting: rigid transforms between frames, from ``/tf_static`` or given by hand.

``Rigid`` is a transform T_parent_child (a point x in the child frame is at R @ x + t in the
parent frame; R's columns are the child's axes in the parent). ``StaticTree`` chains the
static transforms of a bag to give any frame in another (tf2's static tree; the time-varying
``/tf`` is not read).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from app.errors import InvalidSource
from app.rotations import matrix_from_quaternion, quaternion_from_matrix

# A camera at the body's origin looking along its x axis (REP 103 body: x forward, y left,
# z up; the camera's optical axes: x right, y down, z forward), qw, qx, qy, qz.
FORWARD_CAMERA = (0.5, -0.5, 0.5, -0.5)


@dataclass(frozen=True)
class Rigid:
    """T_parent_child: rotation R (3, 3) float64 and translation t (3,) float64."""

    R: np.ndarray
    t: np.ndarray

    @staticmethod
    def identity() -> Rigid:
        return Rigid(np.eye(3), np.zeros(3))

    @staticmethod
    def of(t: Iterable[float], q_wxyz: Iterable[float]) -> Rigid:
        return Rigid(
            matrix_from_quaternion(np.asarray(list(q_wxyz), np.float64)),
            np.asarray(list(t), np.float64),
        )

    def __matmul__(self, other: Rigid) -> Rigid:
        """T_a_c = T_a_b @ T_b_c."""
        return Rigid(self.R @ other.R, self.R @ other.t + self.t)

    def inverse(self) -> Rigid:
        return Rigid(self.R.T, -self.R.T @ self.t)

    @property
    def quaternion(self) -> np.ndarray:
        """(4,) qw, qx, qy, qz of R."""
        return quaternion_from_matrix(self.R)


def parse_mounting(values: Iterable[float]) -> Rigid:
    """T_body_camera from 7 numbers X Y Z QW QX QY QZ (the camera's centre in the body frame,
    metres, and the camera-to-body rotation, camera axes OpenCV's); ValueError otherwise."""
    v = np.asarray(list(values), np.float64)
    if v.shape != (7,) or not np.isfinite(v).all():
        raise ValueError(f"a mounting is 7 finite numbers X Y Z QW QX QY QZ, got {v.tolist()}")
    if np.linalg.norm(v[3:]) < 1e-9:
        raise ValueError("the mounting's quaternion QW QX QY QZ is zero")
    return Rigid.of(v[:3], v[3:] / np.linalg.norm(v[3:]))


class StaticTree:
    """The static transforms of a bag, as a tree any two connected frames are chained in."""

    def __init__(self, transforms: Iterable[tuple[str, str, np.ndarray, np.ndarray]]) -> None:
        self._edges: dict[str, list[tuple[str, Rigid]]] = {}
        for parent, child, t, q in transforms:
            T = Rigid.of(t, q)  # T_parent_child
            self._edges.setdefault(parent, []).append((child, T))
            self._edges.setdefault(child, []).append((parent, T.inverse()))

    @property
    def frames(self) -> list[str]:
        return sorted(self._edges)

    def lookup(self, target: str, source: str) -> Rigid:
        """T_target_source: where the ``source`` frame sits in ``target``; InvalidSource when
        no chain of static transforms joins them."""
        if target == source:
            return Rigid.identity()
        seen = {target}
        queue: list[tuple[str, Rigid]] = [(target, Rigid.identity())]
        while queue:
            frame, T = queue.pop(0)
            for nxt, step in self._edges.get(frame, []):
                if nxt in seen:
                    continue
                chained = T @ step
                if nxt == source:
                    return chained
                seen.add(nxt)
                queue.append((nxt, chained))
        known = ", ".join(self.frames) or "none"
        raise InvalidSource(
            f"no static transform joins frame {target!r} to {source!r} (/tf_static frames: "
            f"{known}); give the camera's mounting with --mounting X Y Z QW QX QY QZ"
        )
