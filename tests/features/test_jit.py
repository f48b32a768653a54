"""Kernel compilation: caching falls back to in-memory compilation when it cannot cache."""

from __future__ import annotations

from app.features._jit import get_threads, jit, max_threads, set_threads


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
