"""What a place answer's confidence means: calibrated on the map's own photos at build time.

The decision (``app.localize.place.decision``) scores an answer from its inliers: 0 at the
chance level, near 1 at a genuine day-to-day match, times its uniqueness (``confidence_of``,
the *raw* score). How often an answer of a given raw score is right depends on the map, so
each map measures it on its own photos when it is built (``app.localize.place.extent``, the
same queries as the place extent): every sampled photo is asked twice,

- as a photo of a mapped place taken between the references: the photo itself and the
  references within one spacing of it are left out (where another round covers its place,
  the photo's whole round: a day photo against the night references); right when the answer
  lies within the place radius of the photo (plus what the nearest reference left to name
  lies beyond a spacing);
- as a photo of a place the map does not cover: every reference that sees its place is
  left out (within the place radius of it, or as far as one verified above chance, and a
  spacing beyond), so whatever answers is wrong.

So the population has one photo of a mapped place for each photo of an unmapped one: the
prior of a robot session's first frame (``app.localize.tracking``, on the map or not alike).
The share right is fitted as a non-decreasing function of the raw score (isotonic
regression, pool-adjacent-violators; Zadrozny & Elkan 2002), its blocks pooled further until
each holds at least ``MIN_BLOCK`` answers, each block's share taken with a pseudo-count
either way (Laplace) so that a handful of photos does not claim 0 or 1, and kept as a table
(``ConfidenceTable``) in the map's meta. A map without one answers the raw score.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

MIN_SAMPLES = 20  # fewer sampled answers than this: no table (the raw score stands)
MIN_BLOCK = 10  # answers a block of the table holds at least
MAX_KNOTS = 24


@dataclass(frozen=True)
class ConfidenceTable:
    """A non-decreasing map from the raw score to the share of answers right: ``raw`` (K,)
    increasing knots in [0, 1] and ``calibrated`` (K,) their values, linear between, flat
    beyond."""

    raw: np.ndarray
    calibrated: np.ndarray
    n: int

    def __call__(self, raw: float) -> float:
        return float(np.interp(raw, self.raw, self.calibrated))

    def to_json(self) -> dict[str, Any]:
        return {
            "raw": [round(float(v), 6) for v in self.raw],
            "calibrated": [round(float(v), 6) for v in self.calibrated],
            "n": self.n,
        }

    @staticmethod
    def from_json(d: Any) -> ConfidenceTable | None:
        """The table stored in meta (None when absent or malformed)."""
        if not isinstance(d, dict):
            return None
        try:
            raw = np.asarray(d["raw"], np.float64)
            cal = np.asarray(d["calibrated"], np.float64)
            n = int(d.get("n", 0))
        except (KeyError, TypeError, ValueError):
            return None
        ok = raw.ndim == 1 and raw.shape == cal.shape and raw.size >= 1
        ok = ok and bool(np.all(np.isfinite(raw)) and np.all(np.isfinite(cal)))
        ok = ok and bool(np.all(np.diff(raw) >= 0) and np.all((cal >= 0) & (cal <= 1)))
        return ConfidenceTable(raw, cal, n) if ok else None


def fit_table(raw: Sequence[float], right: Sequence[bool]) -> ConfidenceTable | None:
    """The isotonic fit of the module docstring; None with fewer than ``MIN_SAMPLES``."""
    x = np.clip(np.asarray(raw, np.float64), 0.0, 1.0)
    y = np.asarray(right, np.float64)
    if x.size < MIN_SAMPLES or x.size != y.size:
        return None
    order = np.argsort(x, kind="stable")
    x, y = x[order], y[order]
    # pool adjacent violators over blocks of equal raw score first
    keys, start = np.unique(x, return_index=True)
    sums = np.add.reduceat(y, start)
    counts = np.diff(np.r_[start, x.size]).astype(np.float64)
    blocks: list[list[float]] = []  # [sum right, count, lowest raw, highest raw]
    for k, s, c in zip(keys, sums, counts, strict=True):
        blocks.append([float(s), float(c), float(k), float(k)])
        while len(blocks) > 1 and _share(blocks[-2]) > _share(blocks[-1]):
            s2, c2, lo2, _ = blocks.pop(-2)
            blocks[-1] = [blocks[-1][0] + s2, blocks[-1][1] + c2, lo2, blocks[-1][3]]
    blocks = _at_least(blocks, MIN_BLOCK)
    knots_x, knots_y = [], []
    for s, c, lo, hi in blocks:
        value = (s + 1.0) / (c + 2.0)  # a pseudo-count either way
        knots_x += [lo, hi] if hi > lo else [lo]
        knots_y += [value, value] if hi > lo else [value]
    kx, ky = np.asarray(knots_x), np.maximum.accumulate(np.asarray(knots_y))
    if kx.size > MAX_KNOTS:
        keep = np.unique(np.linspace(0, kx.size - 1, MAX_KNOTS).round().astype(np.int64))
        kx, ky = kx[keep], ky[keep]
    return ConfidenceTable(kx, ky, int(x.size))


def _share(block: list[float]) -> float:
    return block[0] / block[1]


def _at_least(blocks: list[list[float]], least: int) -> list[list[float]]:
    """The blocks merged with a neighbour (the one of closer share) until each holds at
    least ``least`` answers (or one block is left)."""
    out = [b[:] for b in blocks]
    while len(out) > 1:
        small = [i for i, b in enumerate(out) if b[1] < least]
        if not small:
            break
        i = min(small, key=lambda j: out[j][1])
        if i == 0:
            j = 1
        elif i == len(out) - 1:
            j = i - 1
        else:
            left, right = out[i - 1], out[i + 1]
            j = (
                i - 1
                if abs(_share(left) - _share(out[i])) <= abs(_share(right) - _share(out[i]))
                else i + 1
            )
        a, b = sorted((i, j))
        merged = [out[a][0] + out[b][0], out[a][1] + out[b][1], out[a][2], out[b][3]]
        out[a : b + 1] = [merged]
    return out
