"""Place recognition on a two-stage map: a shortlist by whole-image code, the local features of
that shortlist read from storage; the same answers as the k-NN over every descriptor, adds
that the first stage finds at once, removals it never answers, checks that stay cheap."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from app.describe.config import preset_config
from app.describe.extract import describe_file
from app.errors import MapError
from app.localize.place.recognize import recognize
from app.localize.place.settings import RecognitionConfig
from app.maps.build import build_map
from app.maps.importers import load_source
from app.maps.model import MapSource
from app.maps.store import open_map
from app.maps.writer import MapWriter


@pytest.fixture(scope="module")
def halves(small_scene_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> dict:
    """The small scene's even photos as a two-stage map and as an HNSW map; odd ones queries."""
    src = load_source(small_scene_dir)
    even = tuple(im for im in src.images if im.sequence % 2 == 0)
    odd = [im for im in src.images if im.sequence % 2 == 1]
    root = tmp_path_factory.mktemp("two-stage")
    cfg = preset_config("robust")
    two = build_map(MapSource(images=even, name="even"), root / "two", cfg, index_kind="two-stage")
    build_map(MapSource(images=even, name="even"), root / "hnsw", cfg, index_kind="hnsw")
    queries = [describe_file(im.path, two.extract_config) for im in odd[::3]]
    return {"two": root / "two", "hnsw": root / "hnsw", "queries": queries, "odd": odd[::3]}


def _winners(ref_map, queries, cfg=None) -> list[int]:
    out = []
    for q in queries:
        rec = recognize(ref_map, q, cfg)
        out.append(int(ref_map.image_ids[rec.order[0]]))
    return out


def test_two_stage_answers_as_the_search_over_every_descriptor(halves: dict) -> None:
    two, hnsw = open_map(halves["two"]), open_map(halves["hnsw"])
    assert two.first_stage is not None and hnsw.first_stage is None
    info = two.info()
    assert info["search"] == "two-stage" and info["index"]["kind"] == "two-stage"
    assert info["first_stage"]["memory_bytes_per_reference"] > 0
    # a first stage narrower than the map: it has to find the place
    cfg = replace(RecognitionConfig(), first_stage=10)
    got, want = _winners(two, halves["queries"], cfg), _winners(hnsw, halves["queries"])
    agree = np.mean(np.array(got) == np.array(want))
    assert agree >= 0.8, (got, want)
    # the candidates are the first stage's: every verified reference comes from it
    rec = recognize(two, halves["queries"][0], cfg)
    assert len(rec.order) == 10 and len(rec.evidence.shortlist) <= 10


def test_an_added_photo_is_found_and_a_removed_one_never_answered(
    halves: dict, tmp_path: Path
) -> None:
    path = tmp_path / "map"
    shutil.copytree(halves["two"], path)
    writer = MapWriter(path)
    im = halves["odd"][0]
    new_id, snap = writer.add_reference(im.path, im.position, name="added.png")
    query = halves["queries"][0]  # the photo just added
    cfg = replace(RecognitionConfig(), first_stage=10)
    rec = recognize(snap, query, cfg)
    assert int(snap.image_ids[rec.order[0]]) == new_id
    assert snap.info()["added_since_base"] == 1
    snap = writer.remove(new_id)
    rec = recognize(snap, query, cfg)
    assert new_id not in snap.image_ids[rec.order].tolist()
    first = int(snap.image_ids[rec.order[0]])
    snap = writer.remove(first)  # a base reference: skipped by the first stage
    rec = recognize(snap, query, cfg)
    assert first not in snap.image_ids[rec.order].tolist()
    again = writer.compact()
    assert again.first_stage is not None and len(again.image_ids) == len(snap.image_ids)
    assert _winners(again, [query], cfg) == _winners(snap, [query], cfg)


def test_opening_checks_the_local_arrays_by_size_and_deep_reads_them(
    halves: dict, tmp_path: Path
) -> None:
    path = tmp_path / "map"
    shutil.copytree(halves["two"], path)
    base = json.loads((path / "manifest.json").read_text())["base"]
    kp = path / base / "kp_size.npy"
    data = bytearray(kp.read_bytes())
    data[-1] ^= 0xFF  # one flipped byte, same size
    kp.write_bytes(bytes(data))
    open_map(path)  # by size: opened in the time of the small files
    with pytest.raises(MapError, match="crc32"):
        open_map(path, verify="deep")
    codes = path / base / "global_codes.npy"
    good = codes.read_bytes()
    blob = bytearray(good)
    blob[-1] ^= 0xFF
    codes.write_bytes(bytes(blob))
    with pytest.raises(MapError, match="global_codes"):
        open_map(path)  # the first stage's own files are always checksummed
    codes.write_bytes(good)
    kp.write_bytes(bytes(data[:-8]))
    with pytest.raises(MapError, match="size"):
        open_map(path)


def test_a_wide_prior_on_a_two_stage_map_compares_its_best_by_code(halves: dict) -> None:
    """A prior wider than the first stage's shortlist: its references ranked by their codes
    (read for the prior's rows alone), the best ``first_stage`` searched; the answer stays
    inside the ball and is the one the whole map gives where the ball holds it."""
    from app.localize.place.prior import Prior
    from app.localize.place.references import references

    two = open_map(halves["two"])
    stage = two.first_stage
    assert stage is not None
    cfg = replace(RecognitionConfig(), first_stage=6, shortlist=6)
    refs = references(two)
    # the codes of given rows are the ones the first stage searches
    code = stage.encode(halves["queries"][0].descriptors[:1000], halves["queries"][0].hog)
    top_scores, top_rows = stage.search(code, 5)
    np.testing.assert_allclose(stage.scores(code, top_rows), top_scores, rtol=1e-3, atol=1e-4)
    for q, im in zip(halves["queries"], halves["odd"], strict=True):
        free = recognize(two, q, cfg)
        prior = Prior(im.position, 1e6)  # every reference
        rec = recognize(two, q, cfg, prior=prior)
        assert rec.evidence.votes is not None
        compared = np.flatnonzero(rec.evidence.votes > 0)  # only the searched get votes
        assert np.bincount(refs.conditions[compared]).max() <= cfg.first_stage  # a round each
        assert int(rec.order[0]) == int(free.order[0])
