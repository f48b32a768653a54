"""The synthetic "two rounds around a church" scene: what a render is made of.

It recreates the acquisition of Yasin et al. (the seed paper's database): a church
photographed from two circles around it, 364 photos at 1-degree steps on the first round
and 114 at 3-degree steps on the second (478, numbered in acquisition order), every camera
looking at the building. Presets, the cameras of every photo and the summary of a render.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from app.rotations import quaternion_from_matrix
from app.scene.geometry import look_at


@dataclass(frozen=True)
class RoundSpec:
    """One circle of photos: ``n_photos`` at ``step_deg`` azimuth steps from ``start_deg``.

    radius, height: camera circle (metres, around the scene centre); target_z: height of
    the point on the building's axis every camera looks at (above the camera: looking up).
    """

    n_photos: int
    step_deg: float
    radius: float
    height: float
    target_z: float
    start_deg: float = 0.0


@dataclass(frozen=True)
class SceneConfig:
    """Everything that defines a rendered scene besides the seed.

    tex_res: facade texture resolution (px per metre, level 0 of the mip pyramid);
    point_density: random 3D points per square metre of face (plus texture corners);
    exposure, gamma, white_balance: the per-photo photometric jitter (``app.scene.render
    .develop``): gain 1 +- exposure, tone curve exponent 1 +- gamma, per-channel gain
    1 +- white_balance, each drawn uniformly; 0 turns one off (the draws still happen, so
    noise and blur stay the same photo for photo);
    noise, blur: the sensor noise and lens blur ranges;
    max_observations: rows per point in ``observations.mat`` (the paper's 102); a point seen
    more often keeps its most frontal sightings (``app.scene.write.observation_tensor``).
    """

    name: str
    width: int
    height: int
    fov_deg: float
    rounds: tuple[RoundSpec, ...]
    centre: tuple[float, float] = (-2.5, -2.0)
    tex_res: float = 32.0
    point_density: float = 1.0
    exposure: float = 0.15
    gamma: float = 0.08
    white_balance: float = 0.03
    noise: tuple[float, float] = (1.0, 3.0)
    blur: tuple[float, float] = (0.3, 0.8)
    max_observations: int = 102

    def __post_init__(self) -> None:
        for name in ("exposure", "gamma", "white_balance"):
            value = getattr(self, name)
            if not 0.0 <= value < 1.0:
                raise ValueError(f"{name} jitter must be in [0, 1), got {value}")

    @property
    def n_images(self) -> int:
        return sum(r.n_photos for r in self.rounds)

    @property
    def photometric(self) -> dict[str, float]:
        """The photometric jitter: {"exposure", "gamma", "white_balance"} half-ranges."""
        return {"exposure": self.exposure, "gamma": self.gamma, "white_balance": self.white_balance}


PRESETS: dict[str, SceneConfig] = {
    "paper": SceneConfig(
        "paper",
        640,
        480,
        60.0,
        (RoundSpec(364, 1.0, 45.0, 1.6, 9.0), RoundSpec(114, 3.0, 56.0, 5.0, 10.0)),
    ),
    "small": SceneConfig(
        "small",
        320,
        240,
        60.0,
        (RoundSpec(40, 1.5, 45.0, 1.6, 9.0, 30.0), RoundSpec(20, 3.0, 56.0, 5.0, 10.0, 30.0)),
    ),
}


@dataclass(frozen=True)
class SceneCamera:
    """One photo's exact camera: position (3,) float64, R_cw (3, 3) float64 camera-to-world,
    qwxyz (4,) float64 the same rotation as a quaternion; sequence is 1-based."""

    name: str
    sequence: int
    round: int
    azimuth_deg: float
    label: str
    position: np.ndarray
    R_cw: np.ndarray
    qwxyz: np.ndarray


@dataclass(frozen=True)
class SceneSummary:
    """What ``render_scene`` wrote: counts and timing (seconds, wall clock)."""

    out: Path
    preset: str
    seed: int
    n_images: int
    n_points: int
    n_observations: int
    n_truncated: int
    seconds: float
    contact_sheet: Path


def observations_note(n_truncated: int, max_observations: int) -> str:
    """What ``observations.mat`` keeps of the points seen in more photos than it has rows for
    (the paper's 102), in words."""
    if n_truncated == 0:
        return (
            f"no point was seen in more than {max_observations} photos: observations.mat "
            "keeps every sighting"
        )
    points = "1 point was" if n_truncated == 1 else f"{n_truncated} points were"
    return (
        f"{points} seen in more than {max_observations} photos: observations.mat keeps "
        f"{max_observations} sightings of each"
    )


def get_preset(preset: str) -> SceneConfig:
    """The named preset; ValueError listing the valid names otherwise."""
    if preset not in PRESETS:
        raise ValueError(f"unknown scene preset {preset!r}; choose one of {sorted(PRESETS)}")
    return PRESETS[preset]


def _label(round_no: int, az: float) -> str:
    return f"r{round_no}-{az:03.0f}deg" if float(az).is_integer() else f"r{round_no}-{az:05.1f}deg"


def scene_cameras(config: SceneConfig) -> list[SceneCamera]:
    """Cameras of every photo in acquisition order (round 1 first, then round 2)."""
    cams: list[SceneCamera] = []
    cx, cy = config.centre
    for r, spec in enumerate(config.rounds, start=1):
        for k in range(spec.n_photos):
            az = spec.start_deg + k * spec.step_deg
            a = np.radians(az)
            C = np.array([cx + spec.radius * np.cos(a), cy + spec.radius * np.sin(a), spec.height])
            R = look_at(C, np.array([cx, cy, spec.target_z]))
            seq = len(cams) + 1
            cams.append(
                SceneCamera(
                    f"{seq:04d}.png",
                    seq,
                    r,
                    float(az),
                    _label(r, az),
                    C,
                    R,
                    quaternion_from_matrix(R),
                )
            )
    return cams
