"""References past what the machine can extract: perturbed copies of real photos' features.

``bench scale`` says how many of a map's references are these. Copy i of source photo s keeps
a random 85-100 % of its keypoints (in order), moves each by a fraction of a pixel, and adds
Gaussian noise to every descriptor (``DESCRIPTOR_NOISE`` a component, then unit length again:
about as far from the original as the same corner seen in another photo) and to its HOG; the
VLAD is then computed from those descriptors when the map is written, as for any photo. So a
copy is a new, plausible reference of the same kind of place, not a duplicate.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from app.describe.extract import ImageFeatures

DESCRIPTOR_NOISE = 0.03
HOG_NOISE = 0.01
KEEP = (0.85, 1.0)


def perturbed(f: ImageFeatures, rng: np.random.Generator) -> ImageFeatures:
    """A perturbed copy of one photo's features (module docstring)."""
    n = len(f.xy)
    keep = np.sort(rng.permutation(n)[: max(1, int(n * rng.uniform(*KEEP)))] if n else [])
    keep = keep.astype(np.int64)
    d = np.asarray(f.descriptors, np.float32)[keep]
    d = d + rng.normal(0.0, DESCRIPTOR_NOISE, d.shape).astype(np.float32)
    d /= np.linalg.norm(d, axis=1, keepdims=True) + 1e-12
    hog = None
    if f.hog is not None:
        hog = np.asarray(f.hog, np.float32) + rng.normal(0, HOG_NOISE, f.hog.shape)
        hog = (np.maximum(hog, 0) / (np.linalg.norm(np.maximum(hog, 0)) + 1e-9)).astype(np.float32)
    xy = np.asarray(f.xy, np.float32)[keep] + rng.uniform(-0.5, 0.5, (len(keep), 2))
    return ImageFeatures(
        xy=xy.astype(np.float32),
        size=np.asarray(f.size)[keep],
        angle=np.asarray(f.angle)[keep],
        response=np.asarray(f.response)[keep],
        octave=np.asarray(f.octave)[keep],
        laplacian=np.asarray(f.laplacian)[keep],
        descriptors=d,
        histogram=f.histogram,
        width=f.width,
        height=f.height,
        hog=hog,
    )


class Replicas(Sequence[ImageFeatures]):
    """``count`` perturbed copies of ``sources``' features, copy i of source i mod S, made
    when read (the same i and seed give the same copy)."""

    def __init__(self, sources: Sequence[ImageFeatures], count: int, seed: int = 0) -> None:
        self.sources, self.n, self.seed = sources, count, seed

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        if not 0 <= i < self.n:
            raise IndexError(i)
        rng = np.random.default_rng([self.seed, int(i)])
        return perturbed(self.sources[i % len(self.sources)], rng)


class Joined(Sequence[ImageFeatures]):
    """Sequences of features one after the other, read through."""

    def __init__(self, *parts: Sequence[ImageFeatures]) -> None:
        self.parts = parts

    def __len__(self) -> int:
        return sum(len(p) for p in self.parts)

    def __getitem__(self, i: Any) -> Any:
        if isinstance(i, slice):
            return [self[j] for j in range(*i.indices(len(self)))]
        for p in self.parts:
            if i < len(p):
                return p[i]
            i -= len(p)
        raise IndexError(i)
