"""The settings of place recognition (``app.localize.place.recognize``), one per detector.

A map's features decide them (``ExtractConfig.detector``): ``RECOGNITION`` holds each
detector's (SURF's are the dataclass's defaults), beside the detector table of
``app.describe.config``; ``recognition_config(map)`` picks them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from app.describe.extract import map_extract_config
from app.localize.place.decision import DecisionConfig
from app.maps.model import ReferenceMap


@dataclass(frozen=True)
class RecognitionConfig:
    """Parameters of place recognition.

    query_descriptors: the query's strongest N searched; knn: neighbours per descriptor;
    vote_ratio, match_ratio: Lowe's ratio (distances) of a vote and of a putative match (0.8:
    day-night pairs of descriptors lie farther apart than day-day ones; 0.7 loses most);
    shortlist: references verified per condition; ef_search: the candidate list of an HNSW
    map index for this search (None: the map's own 8, made for the paper's voting); 16 fits
    the search budget where 32 costs half as much again for no better recall at 1
    (docs/design-figures.md, "Place recognition"); ransac_threshold: the epipolar distance of
    an inlier as a fraction of the working width (2 px at 640); use_vlad, use_hog: the
    whole-image cues (when the map has them); use_zoom: answer the reference of the
    winner's place nearest zero zoom (``app.localize.place.zoom``); decision: ``DecisionConfig``.
    pair_ratio: None verifies on the k-NN search's putatives; a ratio matches each
    shortlisted reference exhaustively instead (mutual nearest neighbours passing that ratio
    within the pair, ``app.localize.verify.mutual_matches``); zoom_cue: ``size`` (the
    inliers' keypoint sizes) or ``spread`` (their distances to their centre, for features
    without a scale). first_stage: on a two-stage map, the references its whole-image codes
    shortlist for the local search (``app.localize.place.shortlist``): 12 holds the right
    place by day and, mostly, by night, and each more costs its exact search
    (docs/scale.md).
    ``recognition_config`` gives each detector's values.
    """

    query_descriptors: int = 1000
    knn: int = 16
    vote_ratio: float = 0.8
    match_ratio: float = 0.8
    shortlist: int = 10
    ef_search: int | None = 16
    ransac_threshold: float = 2.0 / 640.0
    use_vlad: bool = True
    use_hog: bool = True
    use_zoom: bool = True
    decision: DecisionConfig = field(default_factory=DecisionConfig)
    pair_ratio: float | None = None
    zoom_cue: str = "size"
    first_stage: int = 12

    def __post_init__(self) -> None:
        if self.pair_ratio is not None and not 0.0 < self.pair_ratio <= 1.0:
            raise ValueError(f"pair_ratio must be None or in (0, 1], got {self.pair_ratio}")
        if self.zoom_cue not in ("size", "spread"):
            raise ValueError(f"zoom_cue must be 'size' or 'spread', got {self.zoom_cue!r}")
        if self.query_descriptors < 1 or self.knn < 2 or self.shortlist < 1:
            raise ValueError("query_descriptors and shortlist must be >= 1, knn >= 2")
        if self.first_stage < self.shortlist:
            raise ValueError(f"first_stage must be >= shortlist ({self.shortlist})")
        for name in ("vote_ratio", "match_ratio"):
            if not 0.0 < getattr(self, name) < 1.0:
                raise ValueError(f"{name} must be in (0, 1), got {getattr(self, name)}")
        if not 0.0 < self.ransac_threshold < 0.1:
            raise ValueError(f"ransac_threshold must be in (0, 0.1), got {self.ransac_threshold}")


# XFeat (``app.features.xfeat``): its descriptors are less distinctive one by one than SURF's:
# a reference's correspondences are lost among the k nearest of a whole map of neighbouring
# photos, so each shortlisted reference is matched exhaustively (mutual nearest neighbours,
# ratio 0.9 within the pair), and its features have no scale, so the zoom reads their spread.
# Chance, measured with these settings as for SURF (``app.localize.place.decision``): at most 16
# inliers (129 photos of other places against two GardensPoint maps, 300 GardensPoint frames
# against the fountain and the Herz-Jesus map); localized from 1.5 x that; a genuine
# day-to-day match has ~70. A session's track takes one frame as certain only there: XFeat's
# wrong answers between day and night verify with up to ~23 inliers (58 on a repeated
# facade), and a track that trusted 24 followed them at night, where trusting 48-70 did not
# (docs/place-recognition.md, "At night: the xfeat preset"; SURF's track is the same at its 15
# and at 40).
XFEAT_RECOGNITION = RecognitionConfig(
    pair_ratio=0.9,
    zoom_cue="spread",
    decision=DecisionConfig(null_inliers=16, min_inliers=24, sure_inliers=70, trusted_inliers=70),
)


RECOGNITION: dict[str, RecognitionConfig] = {
    "surf": RecognitionConfig(),
    "xfeat": XFEAT_RECOGNITION,
}


def recognition_config(ref_map: ReferenceMap) -> RecognitionConfig:
    """The recognition settings for a map's detector (``ExtractConfig.detector``)."""
    return RECOGNITION[map_extract_config(ref_map).detector]
