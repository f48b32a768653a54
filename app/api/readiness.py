"""What the server runs before ``/ready`` turns 200, so that ready means fast.

``warm_up(map)`` makes every SURF kernel ready (loaded from numba's on-disk cache, or
compiled when the cache is cold) and localizes one of the map's own photos as a request
would be, which also touches the FAISS index. ``python -m app warm`` (``app.api.fill_caches``) runs
it once at install or image build time, so that the caches are filled before any user.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Any

import numpy as np

from app.errors import MapError
from app.maps.model import ReferenceMap

log = logging.getLogger("app.api")

WARM_UP_PHOTOS = 3  # map photos tried, in map order, before a synthetic picture


def warm_up(ref_map: ReferenceMap, max_side: int | None = None) -> dict[str, Any]:
    """Make every SURF kernel ready, then localize one of the map's own photos against it, as
    a request would (decoded from its file at working size), so that a map that loads but
    cannot answer, or answers slowly at first, is never served.

    Falls back to a seeded synthetic picture when no photo file of the map can be read (the
    pipeline still runs end to end). Returns {"photo", "localized", "ms", "kernels_ms",
    "kernels": ``app.features.kernel_stats()``}; raises MapError naming the map and the
    photo when the localize fails.
    """
    from app.api.uploads import decode_image
    from app.features import kernel_stats
    from app.features import warm_up as warm_kernels
    from app.localize import localize

    kernels_s = warm_kernels()
    gray, photo = None, "(synthetic picture)"
    for image_id in np.asarray(ref_map.image_ids)[:WARM_UP_PHOTOS]:
        rec = ref_map.image(int(image_id))
        path = Path(ref_map.path) / "images" / rec.name
        try:
            gray = decode_image(path.read_bytes(), 1 << 62, max_side)
        except (OSError, ValueError) as exc:
            log.warning("warm-up: map photo %s unreadable (%s)", path, exc)
            continue
        photo = rec.name
        break
    if gray is None:
        rng = np.random.default_rng(0)
        gray = (rng.random((480, 640)) * 255).astype(np.uint8)
    t0 = time.perf_counter()
    try:
        result = localize(ref_map, gray, k=1)
    except Exception as exc:
        raise MapError(
            f"{ref_map.path}: the map loaded but localizing its photo {photo} failed: {exc}"
        ) from exc
    ms = (time.perf_counter() - t0) * 1e3
    if not result.localized and photo != "(synthetic picture)":
        log.warning("warm-up: map photo %s did not localize on its own map (%s)", photo,
                    result.reason)  # fmt: skip
    kernels = kernel_stats()
    if kernels["compiled"]:
        log.warning("warm-up: %d SURF kernels were compiled (%.1f s): the kernel cache was cold "
                    "or made on another CPU; `python -m app warm` fills it at install time",
                    kernels["compiled"], kernels_s)  # fmt: skip
    return {
        "photo": photo,
        "localized": bool(result.localized),
        "ms": round(ms, 1),
        "kernels_ms": round(kernels_s * 1e3, 1),
        "kernels": kernels,
    }
