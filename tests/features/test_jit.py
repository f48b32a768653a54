"""Kernel compilation: caching falls back to in-memory compilation when it cannot cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

from app.features._jit import get_threads, jit, max_threads, set_threads

ROOT = Path(__file__).resolve().parents[2]


def test_jit_compiles_without_a_cache_location():
    """Code without a source file has no cache locator (like a read-only install with no
    writable NUMBA_CACHE_DIR); numba raises for cache=True, our wrapper compiles anyway."""
    namespace: dict = {}
    exec(compile("def add_one(x):\n    return x + 1\n", "<generated>", "exec"), namespace)
    assert jit()(namespace["add_one"])(41) == 42


def test_thread_count_can_be_set_and_restored():
    before = get_threads()
    set_threads(1)
    assert get_threads() == 1
    set_threads(None)
    assert get_threads() == max_threads()
    set_threads(before)


KERNELS = """
from app.features._jit import jit, kernel_stats


@jit()
def add_one(x):
    return x + 1


@jit()
def twice(x):
    return x * 2
"""

CALL = """
import json, sys
sys.path.insert(0, sys.argv[1])
import kmod
kmod.add_one(41)
if len(sys.argv) > 2:
    kmod.twice(1.5)  # a signature the cache lacks
print(json.dumps(kmod.kernel_stats()))
"""


def test_a_read_only_cache_is_loaded_and_never_written(tmp_path: Path) -> None:
    """As in a read-only image: kernels cached at build time load from NUMBA_CACHE_DIR, a
    kernel it lacks is compiled in memory, and nothing is written there. (Numba's own
    locators are skipped here: root may write anywhere, so the folder is writable.)"""
    (tmp_path / "src").mkdir()
    (tmp_path / "src" / "kmod.py").write_text(KERNELS)
    cache = tmp_path / "cache"
    env = {**os.environ, "PYTHONPATH": str(ROOT), "NUMBA_CACHE_DIR": str(cache)}

    def run(*args: str, **extra: str) -> dict[str, int]:
        argv = [sys.executable, "-c", CALL, str(tmp_path / "src"), *args]
        out = subprocess.run(argv, env={**env, **extra}, capture_output=True, text=True, check=True)
        return json.loads(out.stdout)

    assert run() == {"ready": 1, "from_cache": 0, "compiled": 1}  # the build: cache written
    before = {p: p.stat().st_mtime_ns for p in cache.rglob("*")}
    read_only = {"NUMBA_CACHE_LOCATOR_CLASSES": "app.features._jit.ReadOnlyCacheLocator"}
    assert run("miss", **read_only) == {"ready": 2, "from_cache": 1, "compiled": 1}
    assert {p: p.stat().st_mtime_ns for p in cache.rglob("*")} == before
    assert run("miss") == {"ready": 2, "from_cache": 1, "compiled": 1}  # writable: now saved
    assert len(list(cache.rglob("*.nbi"))) == 2
