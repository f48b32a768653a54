"""SURF features of our own (Bay et al. 2008), compatible with OpenCV's conventions.

Public API: ``SurfConfig``, ``detect_and_describe``, ``describe``, ``Features``, ``to_gray``,
``warm_up`` (compile the kernels once at start-up) and ``kernel_stats`` (how many came from
the on-disk cache).
"""

from app.features._jit import kernel_stats
from app.features.config import SurfConfig
from app.features.image import to_gray
from app.features.surf import describe, detect_and_describe, warm_up
from app.features.types import Features

__all__ = [
    "Features",
    "SurfConfig",
    "describe",
    "detect_and_describe",
    "kernel_stats",
    "to_gray",
    "warm_up",
]
