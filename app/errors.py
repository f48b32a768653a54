"""Domain errors shared by the core modules; `app.api.errors` maps them to HTTP status codes.

Every message says what is wrong and, where it helps, what to try instead.
"""

from __future__ import annotations


class VprError(Exception):
    """Base class of every error this project raises on purpose."""


class InvalidImage(VprError, ValueError):
    """The bytes or array given as an image cannot be used (empty, not an image, truncated...)."""


class ImageTooLarge(InvalidImage):
    """The image declares more pixels than allowed."""


class NoFeaturesError(VprError):
    """An image gave too few features to be localized or added to a map."""


class MapError(VprError):
    """A map on disk is missing, damaged or does not match what the code expects."""


class MapNotReady(VprError):
    """The map is still being loaded or built."""


class NotFound(VprError, KeyError):
    """A referenced object (image id, job id...) does not exist."""

    def __str__(self) -> str:  # KeyError quotes its message; we want it plain
        return str(self.args[0]) if self.args else "not found"


class MapNotChosen(VprError):
    """A request that needs a map did not name one (``?map=``) while several are served."""


class InvalidSource(VprError, ValueError):
    """An import source (folder, poses file, model) is malformed; the message names the item."""


class BackendUnavailable(VprError):
    """A backend exists but cannot run (not built yet, or the map lacks what it needs)."""


class BackendNotImplemented(BackendUnavailable):
    """A backend name is known but its implementation is not available in this build."""


class Overloaded(VprError):
    """The service is at capacity; the client should retry after ``retry_after`` seconds."""

    def __init__(self, message: str, retry_after: int = 1) -> None:
        super().__init__(message)
        self.retry_after = int(retry_after)


class Conflict(VprError):
    """The operation collides with one already running (``job_id`` names it, when a job)."""

    def __init__(self, message: str, job_id: str | None = None) -> None:
        super().__init__(message)
        self.job_id = job_id


class MapReadOnly(Conflict):
    """A write was asked of a map served read-only (VPR_MAP_READ_ONLY, or a folder that
    cannot be written)."""


class StorageUnavailable(VprError):
    """A store the service writes (robot sessions, the map) cannot be used right now: locked
    by another process, read-only, damaged or gone; the client may retry after
    ``retry_after`` seconds (503)."""

    def __init__(self, message: str, retry_after: int = 1) -> None:
        super().__init__(message)
        self.retry_after = int(retry_after)


class StorageFull(VprError):
    """The disk under a store has no space left (507); nothing of the request was kept."""
