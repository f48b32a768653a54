"""The answer of ``POST /localize``: matches, averages, estimate, pose, timings, track."""

from __future__ import annotations

from pydantic import BaseModel, ConfigDict, Field


class Position(BaseModel):
    """Camera centre in world coordinates (map units, usually metres)."""

    model_config = ConfigDict(json_schema_extra={"example": {"x": 12.5, "y": -3.2, "z": 1.6}})
    x: float
    y: float
    z: float


class MatchOut(BaseModel):
    rank: int = Field(description="1 = best")
    image_id: int
    name: str
    label: str
    score: float = Field(
        description="surf: ratio-test votes of this reference (raw; higher is better); icp_bp "
        "and emd: a distance (the alignment's error, the histograms' EMD; lower is better)"
    )
    position: Position
    orientation: list[float] | None = Field(
        default=None, description="camera-to-world quaternion qw, qx, qy, qz, when known"
    )
    inliers: int | None = Field(
        default=None,
        description="geometric verification: PnP inliers this reference observes, or "
        "fundamental-matrix RANSAC inliers when it has no 3D points (null: not verified)",
    )
    confidence: float | None = Field(
        default=None,
        ge=0,
        le=1,
        description="0..1 that this reference shows the photo's place, from its geometric "
        "verification (null: not verified, or a backend without verification)",
    )


class PoseOut(BaseModel):
    """The photo's camera, solved by PnP on the map's 3D points and verified."""

    position: Position
    orientation: list[float] = Field(description="camera-to-world quaternion qw, qx, qy, qz")
    inliers: int = Field(description="2D-3D correspondences consistent with the pose")
    reprojection_px: float = Field(description="RMS reprojection error of the inliers, pixels")
    method: str = Field(description="'pnp'")
    covariance: list[float] = Field(
        min_length=36,
        max_length=36,
        description="6x6 covariance, row-major, of (x, y, z, rotation about the map's X, Y, Z "
        "axes): map units and radians, the order of REP 103 and geometry_msgs/"
        "PoseWithCovariance. The rotation is a small rotation of the camera frame expressed "
        "in the map frame: the true camera-to-map rotation is exp([w]x) R, R the answer's. "
        "From the PnP Jacobian and the inliers' reprojection noise, inflated as calibrated on "
        "the map's own photos (95 % of true poses inside its 95 % ellipsoid)",
    )


class AverageOut(BaseModel):
    n: int = Field(description="how many of the best references are averaged")
    position: Position
    score: float = Field(description="their mean score")


COVARIANCE_3 = (
    "covariance of the position, 3x3 row-major (x, y, z; map units squared, REP 103 axes "
    "of the map frame)"
)


class EstimateOut(BaseModel):
    position: Position
    method: str = Field(description="'best' or 'mean_topN': the average selected for this map")
    n: int
    covariance: list[float] | None = Field(
        default=None,
        min_length=9,
        max_length=9,
        description=COVARIANCE_3 + ": the extent of one place of the map (its radius as two "
        "standard deviations per axis)",
    )


class TimingOut(BaseModel):
    decode: float
    features: float
    search: float
    verify: float = 0.0
    pose: float = 0.0
    knn: float = Field(default=0.0, description="of search: the k-NN search alone (ms)")
    total: float
    track: float | None = Field(default=None, description="the session's track step (ms)")


class MapRef(BaseModel):
    name: str
    generation: int


class ImageOut(BaseModel):
    """The photo as sent (upright: its EXIF orientation applied, as a viewer shows it) and
    the working size it was localized at (VPR_MAX_SIDE)."""

    width: int
    height: int
    working_width: int
    working_height: int
    exif_orientation: int = Field(
        default=1,
        ge=1,
        le=8,
        description="the file's EXIF orientation, applied before localizing (1: none; "
        "6: stored turned 90 degrees anticlockwise, so turned clockwise)",
    )


class TrackOut(BaseModel):
    """Where the session's frames so far put the robot (a Bayes filter over the map)."""

    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "localized": True,
                "image_id": 42,
                "name": "0042.png",
                "position": {"x": 11.9, "y": 13.8, "z": 1.6},
                "covariance": [0.8, 0.1, 0.0, 0.1, 0.6, 0.0, 0.0, 0.0, 0.5],
                "confidence": 0.97,
                "frames": 12,
                "on_map": 0.99,
                "velocity": 1.0,
                "restarted": False,
                "reason": None,
            }
        }
    )
    localized: bool = Field(description="confidence >= the track's threshold (0.9)")
    image_id: int | None = Field(description="the reference the track is at")
    name: str | None
    position: Position | None = Field(description="belief-weighted position near it")
    covariance: list[float] | None = Field(
        default=None,
        min_length=9,
        max_length=9,
        description=COVARIANCE_3 + ": the belief's spread about position, with half a "
        "reference spacing per axis as a floor",
    )
    confidence: float = Field(
        ge=0,
        le=1,
        description="P(on the map and within the place radius of image_id): of the answers "
        "given confidence c, a share c is right",
    )
    frames: int = Field(description="frames of this track (since its start or map change)")
    on_map: float = Field(ge=0, le=1, description="P(the robot is on the map at all)")
    velocity: float = Field(description="mean speed of the belief, references per frame")
    restarted: bool = Field(default=False, description="this frame started the track over")
    reason: str | None = Field(default=None, description="why the track started over")


class GeoOut(BaseModel):
    """The answer on the globe (a map with a geodetic origin), in the shape of OGC GeoPose
    Basic: position WGS84 lat, lon (degrees) and h (metres above the ellipsoid, as the map's
    origin was given), orientation camera-to-ENU at that spot."""

    lat: float
    lon: float
    h: float
    orientation: list[float] | None = Field(
        default=None,
        description="camera-to-local-ENU quaternion qw, qx, qy, qz (camera axes OpenCV's), "
        "with a pose; null for a place's position",
    )
    of: str = Field(description="'pose' or 'estimate': which position this is")


class PriorOut(BaseModel):
    """The prior the candidates were narrowed to: only references within ``radius`` of
    ``centre`` could answer."""

    centre: Position
    radius: float = Field(description="map units (metres on a geo-referenced map)")
    horizontal: bool = Field(default=False, description="the distance in x, y only (lat, lon)")
    source: str = Field(
        description="'query' (near or lat, lon) or 'session' (the session's track was sure "
        "of the robot's place: VPR_SESSION_PRIOR)"
    )


class LocalizeResponse(BaseModel):
    """Where the photo was taken, or why that cannot be said."""

    model_config = ConfigDict(
        json_schema_extra={
            "example": {
                "localized": True,
                "reason": None,
                "backend": "surf",
                "n_features": 812,
                "matches": [
                    {
                        "rank": 1,
                        "image_id": 42,
                        "name": "0042.png",
                        "label": "r1-041deg",
                        "score": 187.0,
                        "position": {"x": 11.9, "y": 13.8, "z": 1.6},
                        "orientation": [0.65, -0.27, 0.27, -0.65],
                        "inliers": 164,
                        "confidence": 0.99,
                    }
                ],
                "averages": [{"n": 1, "position": {"x": 11.9, "y": 13.8, "z": 1.6}, "score": 187}],
                "estimate": {
                    "position": {"x": 11.9, "y": 13.8, "z": 1.6},
                    "method": "best",
                    "n": 1,
                },
                "pose": {
                    "position": {"x": 12.31, "y": 13.52, "z": 1.61},
                    "orientation": [0.66, -0.26, 0.27, -0.65],
                    "inliers": 171,
                    "reprojection_px": 0.48,
                    "method": "pnp",
                    "covariance": [
                        (4e-4 if i < 21 else 3e-7) if i % 7 == 0 else 0.0 for i in range(36)
                    ],
                },
                "pose_reason": None,
                "timing_ms": {
                    "decode": 2.1,
                    "features": 118.0,
                    "search": 9.5,
                    "verify": 6.1,
                    "pose": 14.2,
                    "total": 145.2,
                },
                "map": {"name": "default", "generation": 3},
                "image": {
                    "width": 4032,
                    "height": 3024,
                    "working_width": 1600,
                    "working_height": 1200,
                    "exif_orientation": 1,
                },
            }
        }
    )
    localized: bool
    reason: str | None = Field(default=None, description="why not localized (else null)")
    backend: str
    n_features: int = Field(
        description="SURF features of the query (-1 if not extracted: emd compares grey-level "
        "histograms and extracts none)"
    )
    matches: list[MatchOut]
    averages: list[AverageOut]
    estimate: EstimateOut | None
    pose: PoseOut | None = Field(default=None, description="6-DoF camera pose, when verified")
    pose_reason: str | None = Field(default=None, description="why there is no pose (else null)")
    timing_ms: TimingOut
    map: MapRef
    image: ImageOut | None = Field(default=None, description="sent and working size")
    track: TrackOut | None = Field(
        default=None, description="the session's track (with ?session=ID), else null"
    )
    geo: GeoOut | None = Field(
        default=None, description="the answer in WGS84, on a map with a geodetic origin"
    )
    prior: PriorOut | None = Field(
        default=None, description="the prior the candidates were narrowed to, else null"
    )
    track_reason: str | None = Field(
        default=None,
        description="with ?session=ID and no track: why (the session store failed; the "
        "frame's own answer above stands)",
    )
