"""A build's features kept on disk while it runs (``app.describe.spool``): what is stored
is what is read back, a build that extracts through it writes the map a build from features
held in memory writes, and nothing of it is left behind, whether the build succeeds or not."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from app.describe.config import preset_config
from app.describe.extract import describe_file
from app.describe.pool import extract_all
from app.describe.spool import FeatureSpool
from app.errors import InvalidSource
from app.maps.build import build_map
from app.maps.importers import load_source
from app.maps.model import MapSource


def _same(a, b) -> bool:
    return (a.width, a.height) == (b.width, b.height) and all(
        x.tobytes() == y.tobytes() and x.dtype == y.dtype
        for x, y in zip(a.arrays().values(), b.arrays().values(), strict=True)
    ) and a.arrays().keys() == b.arrays().keys()  # fmt: skip


def test_what_is_stored_is_read_back_in_any_order(small_scene_dir: Path, tmp_path: Path) -> None:
    cfg = preset_config("robust")
    paths = [im.path for im in load_source(small_scene_dir).images[:3]]
    feats = [describe_file(Path(p), cfg) for p in paths]
    spool = FeatureSpool(tmp_path / "spool", 3)
    for i in (2, 0):
        spool[i] = feats[i]
    assert not spool.complete()
    with pytest.raises(IndexError, match="not stored"):
        spool[1]
    spool[1] = feats[1]
    assert spool.complete() and len(spool) == 3
    assert all(_same(a, b) for a, b in zip(spool, feats, strict=True))
    assert _same(spool[-1], feats[2]) and [f.width for f in spool[1:]] == [
        feats[1].width,
        feats[2].width,
    ]
    with pytest.raises(IndexError):
        spool[3]
    spool.remove()
    assert not (tmp_path / "spool").exists()


def test_an_extraction_into_a_spool_gives_the_features_of_a_list(
    small_scene_dir: Path, tmp_path: Path
) -> None:
    cfg = preset_config("robust")
    paths = [im.path for im in load_source(small_scene_dir).images[:4]]
    held = extract_all(paths, cfg, workers=2)
    spooled = extract_all(paths, cfg, workers=2, spool=FeatureSpool(tmp_path / "s", 4))
    assert isinstance(spooled, FeatureSpool)
    assert all(_same(a, b) for a, b in zip(spooled, held, strict=True))


def _files(snap) -> dict:
    return {rel: e["crc32"] for rel, e in snap.manifest["files"].items()}


def test_a_build_through_the_spool_is_the_build_from_memory_and_leaves_nothing(
    small_scene_dir: Path, tmp_path: Path
) -> None:
    src = load_source(small_scene_dir)
    source = MapSource(images=src.images[:10], name="spool")
    cfg = preset_config("robust")
    held = extract_all([im.path for im in source.images], cfg, workers=1)
    from_memory = build_map(source, tmp_path / "a", cfg, features=held)
    extracted = build_map(source, tmp_path / "b", cfg, workers=2)
    assert _files(extracted) == _files(from_memory)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b"]
    # a photo that cannot be read fails the build, which leaves no map and no spool behind
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not an image")
    broken = dataclasses.replace(
        source, images=(*source.images[:3], dataclasses.replace(source.images[3], path=bad))
    )
    with pytest.raises(InvalidSource, match="bad.png"):
        build_map(broken, tmp_path / "c", cfg, workers=2)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a", "b", "bad.png"]
