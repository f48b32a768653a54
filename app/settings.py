"""Service settings, read from ``VPR_*`` environment variables (and an optional ``.env``).

Nothing is read at import time: call ``get_settings()`` (cached) or build ``Settings(...)``
explicitly (tests and ``create_app(settings=...)`` do).

| variable              | default | meaning                                                    |
|-----------------------|---------|------------------------------------------------------------|
| VPR_MAP               | (none)  | map directory to serve; none = the embedded default map    |
| VPR_MAPS              | (none)  | several maps: name=dir,name2=dir2, or a folder whose       |
|                       |         | subfolders are maps (``app.api.map_set``); not with VPR_MAP|
| VPR_MAPS_READ_ONLY    | (none)  | names of VPR_MAPS served read-only (comma-separated)       |
| VPR_ADMIN_TOKEN       | (none)  | Bearer token of the admin API; none = admin disabled (403) |
| VPR_MAX_UPLOAD_MB     | 10      | largest accepted request body, in MiB (413 above)          |
| VPR_MAX_PIXELS        | 25e6    | largest accepted image, width x height (413 above)         |
| VPR_WORKERS           | 1       | uvicorn worker processes                                   |
| VPR_MIN_MATCHES       | 12      | ratio-test matches the best reference needs to localize    |
| VPR_MIN_FEATURES      | 20      | SURF features a query needs to be localized                |
| VPR_JOBS_DIR          | (none)  | where job files (comparison reports) go; none = a temp dir |
| VPR_SEARCH_THREADS    | (none)  | FAISS threads per search; none = all cores when the request|
|                       |         | runs alone, 1 while other localize requests are running    |
| VPR_SURF_THREADS      | (none)  | SURF threads per request; none = as VPR_SEARCH_THREADS     |
| VPR_LOG_LEVEL         | info    | log level of the JSON request log                          |
| VPR_MAX_SIDE          | 1600    | working size: longer side a photo is reduced to before SURF|
| VPR_MAX_INFLIGHT      | cores   | localize requests decoding/extracting/searching at once    |
| VPR_MAX_QUEUE         | 4       | localize requests waiting for a turn; beyond: 503          |
| VPR_READ_TIMEOUT_S    | 30      | deadline for a request's headers, and again for its body   |
| VPR_MAX_COORDINATE    | 1e6     | largest accepted absolute x, y, z of an added reference    |
| VPR_SESSION_TTL_S     | 300     | a robot session idle this long (seconds) is forgotten      |
| VPR_MAX_SESSIONS      | 64      | sessions kept; the least recently seen goes first          |
| VPR_SESSION_DIR       | (none)  | sessions in DIR/sessions.sqlite, shared by all workers;    |
|                       |         | none = in memory (`serve` makes a temp dir for >1 worker)  |
| VPR_MAP_READ_ONLY     | false   | serve the map read-only (also when its folder is not       |
|                       |         | writable): SQLite opened immutable, admin writes 409;      |
|                       |         | with VPR_MAPS, every map                                   |
| VPR_HOST, VPR_PORT    | 127.0.0.1, 8000 | address `serve` binds (its --host/--port win)      |
"""

from __future__ import annotations

import os
from functools import lru_cache
from pathlib import Path

from pydantic import Field, SecretStr
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Settings of the localization service (environment prefix ``VPR_``)."""

    model_config = SettingsConfigDict(env_prefix="VPR_", env_file=".env", extra="ignore")

    map: Path | None = Field(default=None, description="map directory; none = default map")
    maps: str | None = Field(
        default=None, description="several maps: name=dir,name2=dir2 or a folder of maps"
    )
    maps_read_only: str | None = Field(
        default=None, description="names of VPR_MAPS served read-only, comma-separated"
    )
    admin_token: SecretStr | None = Field(default=None, description="admin Bearer token")
    max_upload_mb: float = Field(default=10.0, gt=0, description="largest request body, MiB")
    max_pixels: int = Field(default=25_000_000, gt=0, description="largest image, pixels")
    workers: int = Field(default=1, ge=1, description="uvicorn worker processes")
    min_matches: int = Field(default=12, ge=1, description="matches needed to localize")
    min_features: int = Field(default=20, ge=1, description="query features needed")
    jobs_dir: Path | None = Field(default=None, description="job files; none = temp dir")
    search_threads: int | None = Field(
        default=None, ge=1, description="FAISS threads per search; none = adaptive"
    )
    surf_threads: int | None = Field(
        default=None, ge=1, description="SURF threads per request; none = adaptive"
    )
    log_level: str = Field(default="info", description="log level")
    max_side: int = Field(
        default=1600, ge=64, description="longer side of the working size (pixels)"
    )
    max_inflight: int | None = Field(
        default=None, ge=1, description="localize requests at work at once; none = cores"
    )
    max_queue: int = Field(default=4, ge=0, description="localize requests waiting; then 503")
    read_timeout_s: float = Field(
        default=30.0, gt=0, description="deadline for headers, then for the body (seconds)"
    )
    max_coordinate: float = Field(
        default=1e6, gt=0, description="largest absolute reference coordinate (map units)"
    )
    session_ttl_s: float = Field(default=300.0, gt=0, description="idle session lifetime (s)")
    max_sessions: int = Field(default=64, ge=1, description="sessions kept (LRU beyond)")
    session_prior: bool = Field(
        default=True,
        description="a session sure of where it is searches its next frame near there only",
    )
    session_dir: Path | None = Field(
        default=None, description="shared session store folder; none = in memory"
    )
    map_read_only: bool = Field(
        default=False, description="serve the map read-only (also when it is not writable)"
    )
    host: str = Field(default="127.0.0.1", description="address `serve` binds")
    port: int = Field(default=8000, ge=0, le=65535, description="port `serve` binds")

    @property
    def max_upload_bytes(self) -> int:
        return int(self.max_upload_mb * 1024 * 1024)

    @property
    def inflight_limit(self) -> int:
        """VPR_MAX_INFLIGHT, or the number of cores this process may run on."""
        if self.max_inflight is not None:
            return self.max_inflight
        try:
            return max(1, len(os.sched_getaffinity(0)))
        except AttributeError:  # not Linux
            return max(1, os.cpu_count() or 1)

    @property
    def admin_enabled(self) -> bool:
        return self.admin_token is not None and self.admin_token.get_secret_value() != ""


@lru_cache(maxsize=1)
def get_settings() -> Settings:
    """The process-wide settings, read from the environment once on first call."""
    return Settings()
