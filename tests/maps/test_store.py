"""Map storage: reload identity, add/remove/compact surviving reloads, search semantics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.describe.extract import describe_file
from app.errors import InvalidSource, NotFound
from app.maps.generation import VERSION
from app.maps.store import open_map
from app.maps.writer import MapWriter
from tests.maps.conftest import as_version


def _same_map(a, b) -> None:
    np.testing.assert_array_equal(a.image_ids, b.image_ids)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.histograms, b.histograms)
    for i in a.image_ids:
        fa, fb = a.image_features(int(i)), b.image_features(int(i))
        np.testing.assert_array_equal(fa.descriptors, fb.descriptors)
        np.testing.assert_array_equal(fa.xy, fb.xy)
        assert a.image(int(i)).name == b.image(int(i)).name


def test_reload_is_identical(small_map: Path, small_scene: Path) -> None:
    a, b = open_map(small_map), open_map(small_map)
    assert len(a.image_ids) == 60 and a.generation == b.generation
    _same_map(a, b)
    np.testing.assert_array_equal(a.descriptors, b.descriptors)
    np.testing.assert_array_equal(a.desc_image, b.desc_image)
    np.testing.assert_array_equal(a.desc_laplacian, b.desc_laplacian)
    np.testing.assert_array_equal(a.point_descriptors, b.point_descriptors)
    # poses are the scene's: first row is picture 1 of cameras.mat
    first = a.image(int(a.image_ids[0]))
    assert first.sequence == 1 and first.name == "0001.png"
    np.testing.assert_allclose(np.linalg.norm(first.orientation), 1.0)


def test_arrays_are_consistent(small_map: Path) -> None:
    m = open_map(small_map)
    n = len(m.descriptors)
    assert m.descriptors.dtype == np.float32 and m.descriptors.shape[1] == 64
    assert m.desc_image.shape == m.desc_keypoint.shape == m.desc_laplacian.shape == (n,)
    assert set(np.unique(m.desc_laplacian)) <= {-1, 1}
    np.testing.assert_allclose(m.histograms.sum(axis=1), 1.0, rtol=1e-5)
    assert all(0 < m.image(int(i)).n_keypoints <= 1000 for i in m.image_ids)
    # descriptor id -> (image, keypoint) -> the same descriptor again
    for gid in (0, n // 2, n - 1):
        f = m.image_features(int(m.desc_image[gid]))
        np.testing.assert_array_equal(f.descriptors[m.desc_keypoint[gid]], m.descriptors[gid])
    # observed points index points3d, and most have a descriptor
    obs = m.observed_points(int(m.image_ids[10]))
    assert len(obs) and obs.max() < len(m.points3d)
    seen = ~np.isnan(m.point_descriptors[:, 0])
    assert seen.mean() > 0.3


def test_search_finds_stored_descriptors(small_map: Path) -> None:
    m = open_map(small_map)
    rng = np.random.default_rng(0)
    ids = rng.choice(len(m.descriptors), 50, replace=False)
    dist, got = m.search(m.descriptors[ids], 3)
    assert dist.shape == got.shape == (50, 3) and got.dtype == np.int64
    np.testing.assert_array_equal(got[:, 0], ids)
    np.testing.assert_allclose(dist[:, 0], 0.0, atol=1e-5)
    assert np.all(np.diff(dist, axis=1) >= 0)


def test_add_then_remove_survive_reload(map_copy: Path, small_scene: Path) -> None:
    writer = MapWriter(map_copy)
    before = writer.snapshot
    photo = small_scene / "images" / "0007.png"
    snap = writer.add(photo, (1.0, 2.0, 3.0), label="extra", name="extra.png")
    (new_id,) = set(snap.image_ids.tolist()) - set(before.image_ids.tolist())
    expected = describe_file(photo, snap.extract_config)
    np.testing.assert_array_equal(snap.image_features(new_id).descriptors, expected.descriptors)
    assert len(snap.descriptors) == len(before.descriptors) + len(expected.xy)
    # its descriptors are searchable and map back to it
    _, got = snap.search(expected.descriptors[:20], 1)
    assert set(snap.desc_image[got[:, 0]]) <= {new_id, before.image_ids[6]}
    reloaded = open_map(map_copy)
    _same_map(snap, reloaded)
    np.testing.assert_array_equal(reloaded.image(new_id).position, [1.0, 2.0, 3.0])
    with pytest.raises(InvalidSource, match="already exists in map"):
        writer.add(photo, (0, 0, 0), name="extra.png")

    victim = int(before.image_ids[3])
    snap = writer.remove(victim)
    assert victim not in snap.image_ids and len(snap.image_ids) == 60
    with pytest.raises(NotFound):
        snap.image(victim)
    victim_desc = before.image_features(victim).descriptors
    _, got = snap.search(victim_desc, 2)
    assert victim not in set(snap.desc_image[got[got >= 0]])
    reloaded = open_map(map_copy)
    _same_map(snap, reloaded)
    _, got = reloaded.search(victim_desc, 2)
    assert victim not in set(reloaded.desc_image[got[got >= 0]])
    snap = writer.remove(new_id)
    assert new_id not in open_map(map_copy).image_ids
    with pytest.raises(NotFound):
        writer.remove(new_id)


def test_compact_keeps_content(map_copy: Path, small_scene: Path) -> None:
    writer = MapWriter(map_copy)
    writer.add(small_scene / "images" / "0002.png", (0, 0, 1), name="again.png")
    writer.remove(int(writer.snapshot.image_ids[0]))
    before = writer.snapshot
    after = writer.compact()
    assert after.info()["added_since_base"] == 0 and after.info()["removed_since_base"] == 0
    assert after.info()["descriptors"] == before.info()["descriptors"]
    _same_map(before, after)
    _same_map(after, open_map(map_copy))
    assert sorted(p.name for p in map_copy.glob("gen-*")) == [after.manifest["base"]]


def test_set_meta_persists(map_copy: Path) -> None:
    writer = MapWriter(map_copy)
    snap = writer.set_meta("note", {"a": [1, 2]})
    assert snap.meta["note"] == {"a": [1, 2]}
    assert open_map(map_copy).meta["note"] == {"a": [1, 2]}
    with pytest.raises(TypeError):
        writer.set_meta("bad", object())


def test_snapshots_are_independent(map_copy: Path, small_scene: Path) -> None:
    writer = MapWriter(map_copy)
    first = writer.snapshot
    n_first = len(first.descriptors)
    second = writer.add(small_scene / "images" / "0005.png", (0, 0, 0), name="later.png")
    kept = second.descriptors.copy()
    third = writer.add(small_scene / "images" / "0006.png", (0, 0, 1), name="later2.png")
    assert len(first.descriptors) == n_first and len(first.image_ids) == 60
    np.testing.assert_array_equal(second.descriptors, kept)
    assert len(third.descriptors) == len(kept) + third.image(int(third.image_ids[1])).n_keypoints
    new_id = max(int(i) for i in third.image_ids)
    s, e = np.nonzero(third.desc_image == new_id)[0][[0, -1]]
    np.testing.assert_array_equal(
        third.descriptors[s : e + 1], third.image_features(new_id).descriptors
    )
    _, got = first.search(first.descriptors[:10], 5)
    assert got.max() < n_first


def test_keypoint_fields_are_those_of_features() -> None:
    """Feature files and Map.features() name the arrays after app.features.Features."""
    import dataclasses

    from app.describe.extract import KEYPOINT_FIELDS
    from app.features import Features

    assert tuple(f.name for f in dataclasses.fields(Features)) == KEYPOINT_FIELDS


def test_reopen_follows_another_writer_and_keeps_the_loaded_base(
    map_copy: Path, small_scene: Path
) -> None:
    """A reader (another worker) picks up adds and removes of a writer (another process)
    over the base it loaded, and a compaction's new base in full."""
    from app.maps.store import reopen

    reader = open_map(map_copy)
    writer = MapWriter(map_copy)
    photo = small_scene / "images" / "0010.png"
    added = writer.add(photo, (1.0, 2.0, 3.0), name="again.png")
    new_id = int(added.image_ids[added.image_ids > reader.image_ids.max()][0])
    seen = reopen(reader)
    assert seen.generation == added.generation and seen._base is reader._base  # not reloaded
    _same_map(seen, open_map(map_copy))
    q = seen.image_features(new_id).descriptors
    top2 = seen.desc_image[seen.search(q, 2)[1]]  # the photo is in the map twice now
    assert np.mean((top2 == new_id).any(axis=1)) > 0.9
    second = writer.add(small_scene / "images" / "0011.png", (0.0, 0.0, 1.0), name="b.png")
    gone = writer.remove(new_id)  # an added image: the base stays
    after = reopen(seen)
    assert after.generation == gone.generation > second.generation
    assert after._base is reader._base and new_id not in after.image_ids.tolist()
    _same_map(after, open_map(map_copy))
    compacted = writer.remove(int(reader.image_ids[0]))  # exact index: compacted at once
    fresh = reopen(after)
    assert fresh.generation == compacted.generation and fresh._base.name != reader._base.name
    _same_map(fresh, open_map(map_copy))
    assert reopen(fresh).generation == fresh.generation  # nothing new: the same content


def test_descriptors_are_stored_once_in_the_index(map_copy: Path, small_map: Path) -> None:
    import gc
    import json

    manifest = json.loads((map_copy / "manifest.json").read_text())
    base = map_copy / manifest["base"]
    assert manifest["version"] == VERSION and not (base / "descriptors.npy").exists()
    m = open_map(map_copy)
    desc = m.descriptors
    assert desc.dtype == np.float32 and desc.shape == (m.n_descriptors, 64)
    assert not desc.flags.writeable
    np.testing.assert_allclose(np.linalg.norm(desc[:100], axis=1), 1.0, rtol=1e-5)
    first = m.image_features(int(m.image_ids[0])).descriptors.copy()
    del m
    gc.collect()
    np.testing.assert_array_equal(desc[: len(first)], first)  # the view keeps its index alive


@pytest.mark.parametrize("version", [1, 2, 3])
def test_an_older_format_is_read_alike_and_compacted_into_the_current_one(
    map_copy: Path, small_map: Path, version: int
) -> None:
    """Version 1: descriptors.npy, no pose points; 2: descriptors.npy and pose points; 3: no
    whole-image descriptors."""
    import json

    old_dir = as_version(map_copy, version)
    old, new = open_map(old_dir), open_map(small_map)
    _same_map(old, new)
    np.testing.assert_array_equal(old.descriptors, new.descriptors)
    if version < 3:
        assert old.descriptors.base is not None  # read from descriptors.npy (memory-mapped)
    else:
        assert old.global_hog is None and new.global_hog is not None
    q = new.image_features(int(new.image_ids[5])).descriptors
    np.testing.assert_array_equal(old.search(q, 2)[1], new.search(q, 2)[1])
    if version == 1:
        assert len(old.pose_points) == 0 < len(new.pose_points)
    else:
        np.testing.assert_array_equal(old.pose_points.xyz, new.pose_points.xyz)
        np.testing.assert_array_equal(old.pose_points.obs_kp, new.pose_points.obs_kp)
    MapWriter(old_dir).compact()
    manifest = json.loads((old_dir / "manifest.json").read_text())
    base = manifest["base"]
    assert manifest["version"] == VERSION and not (old_dir / base / "descriptors.npy").exists()
    assert f"{base}/pose_points3d.npy" in manifest["files"]
    assert f"{base}/global_hog.npy" in manifest["files"]
    again = open_map(old_dir)
    _same_map(again, new)
    np.testing.assert_array_equal(again.descriptors, new.descriptors)
    np.testing.assert_array_equal(again.pose_points.xyz, old.pose_points.xyz)


def test_a_layout_that_no_version_wrote_is_refused(map_copy: Path) -> None:
    """The file table must be the one of its version and index kind: a version-2 manifest
    without descriptors.npy, or a version-3 one listing it beside an HNSW or exact index."""
    import json

    from app.errors import MapError

    manifest = json.loads((map_copy / "manifest.json").read_text())
    (map_copy / "manifest.json").write_text(json.dumps({**manifest, "version": 2}))
    with pytest.raises(MapError, match=r"no checksum for .*descriptors\.npy"):
        open_map(map_copy)
    as_version(map_copy, 2)
    manifest = json.loads((map_copy / "manifest.json").read_text())
    (map_copy / "manifest.json").write_text(json.dumps({**manifest, "version": 3}))
    with pytest.raises(MapError, match=r"lists '.*descriptors\.npy', which is not a file"):
        open_map(map_copy)


def test_an_ivf_generation_keeps_its_descriptors_beside_the_index(map_copy: Path) -> None:
    import json

    before = open_map(map_copy)
    MapWriter(map_copy).compact(index_kind="ivf")
    manifest = json.loads((map_copy / "manifest.json").read_text())
    assert manifest["index"]["kind"] == "ivf"
    assert (map_copy / manifest["base"] / "descriptors.npy").is_file()
    after = open_map(map_copy)
    np.testing.assert_array_equal(after.descriptors, before.descriptors)
