"""EMD backend: the ordinal histogram distance between grey-level histograms.

For one-dimensional histograms over ordered bins with equal mass, the Earth Mover's Distance
(Rubner et al. 1998) reduces to the L1 distance of the cumulative histograms, the ordinal
histogram distance of Serratosa & Sanfeliu (2006) that the seed paper uses (Yasin et al.,
Equation 1):

    D(A, B) = sum_{i=1}^{T-1} | sum_{j<=i} (H_j(A) - H_j(B)) |

with T = 256 grey levels and each histogram normalised to sum to one. Lower is better.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.errors import InvalidImage, MapError, NotFound
from app.maps.extract import grey_histogram as map_histogram
from app.maps.model import ReferenceMap

N_BINS = 256


def grey_histogram(gray: np.ndarray) -> np.ndarray:
    """(256,) float64 histogram of a greyscale photo, normalised to sum to one.

    gray: (H, W) uint8. Raises InvalidImage for an empty or non-uint8 2-D array.
    """
    arr = np.asarray(gray)
    if arr.ndim != 2 or arr.size == 0:
        raise InvalidImage(f"expected a non-empty (H, W) greyscale image, got shape {arr.shape}")
    if arr.dtype != np.uint8:
        raise InvalidImage(f"expected a uint8 greyscale image, got dtype {arr.dtype}")
    # The same histogram the map stores for its references (app.maps.extract).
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
    """

    reference_ids: np.ndarray
    reference_cdf: np.ndarray
    query_hists: np.ndarray
    row_of_id: dict[int, int]
    higher_is_better: bool = False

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


class EmdBackend:
    """Grey-level histogram matching with Equation 1 (the paper's EMD column)."""

    name = "emd"
    higher_is_better = False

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
        )
