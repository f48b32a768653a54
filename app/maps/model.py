"""Data model of reference maps: what importers produce and what a loaded map offers.

Conventions, stated once for the whole project:
- World coordinates are metres (or the source's map units), right-handed.
- ``position`` is the camera centre in world coordinates, (3,) float64.
- ``orientation`` is a unit quaternion (qw, qx, qy, qz), float64, of the camera-to-world
  rotation R_cw (a point X_c in camera coordinates is at R_cw @ X_c + position in the world).
  Camera axes are OpenCV's: x right, y down, z forward (viewing direction).
- ``intrinsics`` is (fx, fy, cx, cy) in pixels, OpenCV pixel coordinates.
- ``sequence`` is the 1-based acquisition number (the paper's picture number 1..478);
  odd-numbered photos are the paper's queries, even-numbered its references.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

if TYPE_CHECKING:
    from app.features import Features, SurfConfig
    from app.maps.pose_points import PosePoints


@dataclass(frozen=True)
class SourceImage:
    """One photo of an import source, before feature extraction."""

    name: str
    path: Path
    position: np.ndarray  # (3,) float64
    label: str = ""
    orientation: np.ndarray | None = None  # (4,) float64 qw, qx, qy, qz (camera-to-world)
    intrinsics: np.ndarray | None = None  # (4,) float64 fx, fy, cx, cy
    sequence: int = 0  # 1-based acquisition order; 0 = unknown
    round: int = 0  # acquisition round (the paper: 1 = 1-degree circle, 2 = 3-degree circle)


@dataclass(frozen=True)
class MapSource:
    """Everything an importer read: photos with poses and, when known, the SfM 3D points.

    observations: one row per (3D point, photo) sighting, all aligned:
      obs_point (O,) int64 index into points3d, obs_image (O,) int64 index into images,
      obs_xy (O, 2) float32 pixel position in that photo.
    """

    images: tuple[SourceImage, ...]
    points3d: np.ndarray | None = None  # (P, 3) float64
    obs_point: np.ndarray | None = None  # (O,) int64
    obs_image: np.ndarray | None = None  # (O,) int64
    obs_xy: np.ndarray | None = None  # (O, 2) float32
    name: str = "map"
    meta: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class ImageRecord:
    """A reference photo of a loaded map (a row of its SQLite ``images`` table)."""

    id: int
    name: str
    label: str
    position: np.ndarray  # (3,) float64
    orientation: np.ndarray | None  # (4,) float64 qw, qx, qy, qz or None
    intrinsics: np.ndarray | None  # (4,) float64 fx, fy, cx, cy or None
    sequence: int
    round: int
    n_keypoints: int
    width: int
    height: int


class ReferenceMap(Protocol):
    """A loaded, immutable snapshot of a map generation (what backends and the service read).

    Arrays indexed "by row" are aligned with ``image_ids`` (sorted by sequence, then id).
    Implementations: ``app.maps.snapshot.Map``.
    """

    # Read-only attributes (plain attributes or properties both satisfy them).
    @property
    def name(self) -> str: ...

    @property
    def path(self) -> Path: ...

    @property
    def generation(self) -> int: ...

    @property
    def config(self) -> SurfConfig: ...

    @property
    def image_ids(self) -> np.ndarray:
        """(M,) int64."""

    @property
    def positions(self) -> np.ndarray:
        """(M, 3) float64."""

    @property
    def histograms(self) -> np.ndarray:
        """(M, 256) float32, each row sums to 1 (grey levels 0..255)."""

    @property
    def descriptors(self) -> np.ndarray:
        """(N, D) float32, every reference descriptor (may be mmapped)."""

    @property
    def desc_image(self) -> np.ndarray:
        """(N,) int64: image id owning global descriptor id n."""

    @property
    def desc_laplacian(self) -> np.ndarray:
        """(N,) int8: sign of the Laplacian of descriptor n."""

    @property
    def desc_keypoint(self) -> np.ndarray:
        """(N,) int32: keypoint index of descriptor n within its image."""

    @property
    def points3d(self) -> np.ndarray | None:
        """(P, 3) float64."""

    @property
    def point_descriptors(self) -> np.ndarray | None:
        """(P, D) float32, mean descriptor of observations."""

    @property
    def pose_points(self) -> PosePoints:
        """The points a query's pose is solved against (``app.maps.pose_points``)."""

    @property
    def meta(self) -> dict[str, Any]:
        """Free-form, e.g. meta["average_selection"]."""

    def image(self, image_id: int) -> ImageRecord: ...

    def row_of(self, image_ids: np.ndarray) -> np.ndarray:
        """(K,) int64 rows of the given image ids; raises NotFound for an unknown id."""
        ...

    def features(self, image_id: int) -> Features: ...

    def image_features(self, image_id: int) -> Any:
        """The stored ``app.describe.extract.ImageFeatures`` of one image (with its HOG)."""
        ...

    def observed_points(self, image_id: int) -> np.ndarray:
        """(n,) int64 indices into points3d of the points this photo observes."""
        ...

    def image_of(self, ids: np.ndarray) -> np.ndarray:
        """Image id owning each global descriptor id (ids >= 0, any shape)."""
        ...

    def keypoint_of(self, ids: np.ndarray) -> np.ndarray:
        """(n,) int64 keypoint index within its image of each global descriptor id."""
        ...

    def descriptor_block(self, image_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(descriptors (n, D) float32, global ids (n,) int64) of the given images' local
        features, read from storage, in the order given."""
        ...

    def search(
        self, descriptors: np.ndarray, k: int, ef_search: int | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """FAISS k-NN over all reference descriptors.

        descriptors: (Q, D) float32; ef_search: an HNSW index's candidate list for this search
        (default the map's). Returns (dist (Q, k) float32 squared L2,
        ids (Q, k) int64 global descriptor ids, -1 where fewer than k exist).
        """
        ...
