"""EMD backend: the ordinal histogram distance between grey-level histograms.

For one-dimensional histograms over ordered bins with equal mass, the Earth Mover's Distance
(Rubner et al. 1998) reduces to the L1 distance of the cumulative histograms, the ordinal
histogram distance of Serratosa & Sanfeliu (2006) that the seed paper uses (Yasin et al.,
Equation 1):

    D(A, B) = sum_{i=1}^{T-1} | sum_{j<=i} (H_j(A) - H_j(B)) |

with T = 256 grey levels and each histogram normalised to sum to one. Lower is better.

It refuses (``RULES``, bounds calibrated on the map, ``app.backends.refusal``) when the closest
reference histogram is farther than the map's own photos are from their neighbours' (``best``)
or when it is not clearly closer than the others (``contrast`` = best / median distance): a
flat grey photo, or one of another place, is about equally far from every reference. On the
478-photo paper map the map's own photos reach best <= 5.8 and contrast <= 0.30, unrelated
pictures best >= 8.5 and contrast >= 0.40; the bounds (slack 1.25 on the calibrated
quantile) leave room for a photo taken between references or in other light.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from app.backends.refusal import Judged, Rule, contrast, judge, read_limits
from app.describe.extract import grey_histogram as map_histogram
from app.errors import InvalidImage, MapError, NotFound
from app.maps.model import ReferenceMap

N_BINS = 256

RULES = (
    Rule(
        "best",
        upper=True,
        slack=1.25,
        message="no reference photo has a grey-level histogram this close to the map's "
        "photos (best distance {value:.3g} > {limit:.3g}); the photo may show a place the "
        "map does not cover",
    ),
    Rule(
        "contrast",
        upper=True,
        slack=1.25,
        message="the best histogram distance is not clearly below the others (best / median "
        "= {value:.3f} > {limit:.3f}); EMD cannot tell where this photo was taken",
    ),
)


def grey_histogram(gray: np.ndarray) -> np.ndarray:
    """(256,) float64 histogram of a greyscale photo, normalised to sum to one.

    gray: (H, W) uint8. Raises InvalidImage for an empty or non-uint8 2-D array.
    """
    arr = np.asarray(gray)
    if arr.ndim != 2 or arr.size == 0:
        raise InvalidImage(f"expected a non-empty (H, W) greyscale image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise InvalidImage(f"expected a uint8 greyscale image, got dtype {arr.dtype}")
    # The same histogram the map stores for its references (app.describe.extract).
    return map_histogram(arr).astype(np.float64)


def cumulative(histograms: np.ndarray) -> np.ndarray:
    """(..., T-1) float64 partial sums sum_{j<=i} H_j for i = 1..T-1 (the last bin is dropped:
    for normalised histograms its cumulative sum is 1 for every image)."""
    h = np.asarray(histograms, dtype=np.float64)
    return np.cumsum(h, axis=-1)[..., :-1]


def emd_distances(query_hist: np.ndarray, reference_hists: np.ndarray) -> np.ndarray:
    """(R,) float64 Equation 1 between one histogram (T,) and each row of (R, T), vectorised."""
    q = cumulative(query_hist)
    refs = cumulative(reference_hists)
    return np.abs(refs - q[None, :]).sum(axis=1)


@dataclass(frozen=True)
class EmdScorer:
    """Prepared references of a map for EMD scoring.

    reference_ids: (R,) int64 image ids, in map row order.
    reference_cdf: (R, 255) float64 cumulative histograms of those references.
    query_hists: (M, 256) float64 histograms of every map photo (for map queries), by map row.
    row_of_id: image id -> map row.
    limits: the refusal bounds calibrated on the map (None: not calibrated, never refuses).
    """

    reference_ids: np.ndarray
    reference_cdf: np.ndarray
    query_hists: np.ndarray
    row_of_id: dict[int, int]
    higher_is_better: bool = False
    limits: dict[str, float] | None = field(default=None)
    rules: tuple[Rule, ...] = RULES

    def _score_hist(self, hist: np.ndarray) -> np.ndarray:
        q = cumulative(hist)
        return np.abs(self.reference_cdf - q[None, :]).sum(axis=1)

    def score_image(self, gray: np.ndarray) -> np.ndarray:
        """(R,) float64 Equation 1 distances of an uploaded (H, W) uint8 photo."""
        return self._score_hist(grey_histogram(gray))

    def score_map_image(self, image_id: int) -> np.ndarray:
        """(R,) float64 Equation 1 distances of a photo of the map, from its stored histogram."""
        row = self.row_of_id.get(int(image_id))
        if row is None:
            raise NotFound(f"image {image_id} is not in this map")
        return self._score_hist(self.query_hists[row])

    def _judged(self, scores: np.ndarray, exclude: int | None = None) -> Judged:
        if exclude is not None:
            scores = np.where(self.reference_ids == int(exclude), np.inf, scores)
        kept = scores[np.isfinite(scores)]
        evidence = {"best": float(kept.min()), "contrast": contrast(kept)}
        return Judged(scores, judge(evidence, RULES, self.limits))

    def judge_image(self, gray: np.ndarray) -> Judged:
        """Scores of an uploaded photo and the verdict of ``RULES`` on them."""
        return self._judged(self.score_image(gray))

    def judge_map_image(self, image_id: int, exclude: int | None = None) -> Judged:
        """The same for a photo of the map (as an upload of it would be judged); the
        reference ``exclude`` (leave-one-out) scores +inf and is left out of the evidence."""
        return self._judged(self.score_map_image(image_id), exclude)


class EmdBackend:
    """Grey-level histogram matching with Equation 1 (the paper's EMD column)."""

    name = "emd"
    higher_is_better = False
    fixed_rule: str | None = None  # its bounds are calibrated (``RULES``)

    def prepare(self, ref_map: ReferenceMap, reference_ids: np.ndarray | None = None) -> EmdScorer:
        """Cumulative histograms of the references (all map photos unless restricted)."""
        ids = np.asarray(ref_map.image_ids, dtype=np.int64)
        hists = np.asarray(ref_map.histograms, dtype=np.float64)
        if hists.shape != (len(ids), N_BINS):
            raise MapError(
                f"map histograms have shape {hists.shape}, expected ({len(ids)}, {N_BINS}); "
                "rebuild the map with `python -m app map rebuild`"
            )
        sums = hists.sum(axis=1, keepdims=True)
        hists = np.divide(hists, sums, out=np.zeros_like(hists), where=sums > 0)
        if reference_ids is None:
            ref_rows = np.arange(len(ids))
        else:
            ref_rows = np.asarray(ref_map.row_of(np.asarray(reference_ids, dtype=np.int64)))
        return EmdScorer(
            reference_ids=ids[ref_rows],
            reference_cdf=cumulative(hists[ref_rows]),
            query_hists=hists,
            row_of_id={int(i): r for r, i in enumerate(ids)},
            limits=read_limits(getattr(ref_map, "meta", None), self.name),
        )
