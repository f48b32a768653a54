"""Killing a writer with SIGKILL mid-save keeps every acknowledged addition."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from app.maps.store import open_map

ROOT = Path(__file__).resolve().parents[2]

WRITER = """
import sys
from app.maps.writer import MapWriter
w = MapWriter(sys.argv[1])
photos = sys.argv[2:]
n = 0
while True:
    for p in photos:
        n += 1
        snap = w.add(p, (n, 0.0, 0.0), name=f"crash-{n}.png")
        print(n, flush=True)  # acknowledged: add() returned
"""


def test_sigkill_mid_save_keeps_acknowledged_adds(map_copy: Path, small_scene: Path) -> None:
    photos = [str(small_scene / "images" / f"{i:04d}.png") for i in (3, 9, 15)]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(
        [sys.executable, "-c", WRITER, str(map_copy), *photos],
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    acked: list[int] = []
    assert proc.stdout is not None
    # wait for a few acknowledgements, then kill at a random point inside the next add
    stamps = []
    while len(acked) < 3:
        line = proc.stdout.readline()
        assert line, "writer exited early"
        acked.append(int(line))
        stamps.append(time.perf_counter())
    # one add takes about this long; kill anywhere inside the next one (extract or save)
    period = (stamps[-1] - stamps[0]) / (len(stamps) - 1)
    time.sleep(float(np.random.default_rng(0).uniform(0.3, 1.0)) * period)
    proc.send_signal(signal.SIGKILL)
    rest, _ = proc.communicate(timeout=30)
    acked += [int(x) for x in rest.split()]
    m = open_map(map_copy)
    names = {m.image(int(i)).name for i in m.image_ids}
    for n in acked:
        assert f"crash-{n}.png" in names
    # the healed snapshot searches the added photos' descriptors too
    last = next(int(i) for i in m.image_ids if m.image(int(i)).name == f"crash-{acked[-1]}.png")
    f = m.image_features(last)
    _, got = m.search(f.descriptors[:10], 1)
    assert (m.desc_image[got[:, 0]] >= 0).all()
    assert m.image(last).position[0] == acked[-1]
    assert len(m.image_ids) >= 60 + len(acked)


def test_commit_without_manifest_is_healed_on_load(map_copy: Path, small_scene: Path) -> None:
    """The state a crash between the SQLite commit and the manifest swap leaves behind."""
    from app.maps.writer import MapWriter

    old_manifest = (map_copy / "manifest.json").read_bytes()
    snap = MapWriter(map_copy).add(small_scene / "images" / "0004.png", (5, 6, 7), name="late.png")
    (map_copy / "manifest.json").write_bytes(old_manifest)  # as if the swap never happened
    healed = open_map(map_copy)
    new_id = max(int(i) for i in snap.image_ids)
    assert healed.image(new_id).name == "late.png" and healed.info()["added_since_base"] == 1
    np.testing.assert_array_equal(
        healed.image_features(new_id).descriptors, snap.image_features(new_id).descriptors
    )
    # the next write persists the healed state
    MapWriter(map_copy).set_meta("after", 1)
    assert new_id in open_map(map_copy).image_ids
