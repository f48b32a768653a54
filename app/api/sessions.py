"""Robot sessions: each frame of a session moves that session's track one step.

The filter itself is ``app.localize.tracking.filter`` (no web code); this module keeps one track per
session id in a ``SessionStore`` and shapes what the routes answer. A session's track
belongs to one map generation: a frame that arrives after the map changed starts the track
over, and its answer says so (``restarted``, ``reason``).
"""

from __future__ import annotations

import hashlib
import logging
import re
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from app.api.schemas import BeliefOut, MapRef, PlaceOut, Position, SessionOut, TrackOut
from app.api.schemas.sessions import SESSION_ID
from app.api.session_sqlite import SqliteStore
from app.api.session_store import MemoryStore, SessionRecord, SessionStore, touched
from app.errors import NotFound, StorageUnavailable
from app.localize.evidence import Evidence
from app.localize.place.prior import Prior, prior_radius, session_prior
from app.localize.tracking.filter import TrackConfig, TrackEstimate, estimate, update
from app.localize.tracking.motion import route_of
from app.maps.model import ReferenceMap
from app.settings import Settings

log = logging.getLogger("app.api")

_SESSION_RE = re.compile(SESSION_ID)


def check_session_id(session_id: str) -> str:
    """The id itself; ValueError (422) when it is not 1-64 of [A-Za-z0-9_-]."""
    if not _SESSION_RE.fullmatch(session_id):
        raise ValueError(
            f"session id {session_id[:80]!r} is not 1-64 characters of A-Z, a-z, 0-9, '_', '-'"
        )
    return session_id


@dataclass(frozen=True)
class TrackAnswer:
    """A frame's tracked answer: the estimate and how the session's track got there."""

    estimate: TrackEstimate
    frames: int
    restarted: bool
    reason: str | None
    state_bytes: int


@dataclass(frozen=True)
class TrackFailed:
    """A frame localized, but its session's track could not be moved (the session store
    failed); ``reason`` says what failed. The answer carries no ``track`` and this reason."""

    reason: str


def references_key(ref_map: ReferenceMap) -> str:
    """What a track's state is over: the map, its base generation and its references in row
    order. A write that changes none of them (a calibration stored in the map's meta) keeps
    the key, and the tracks go on; any other map change starts them over."""
    h = hashlib.blake2b(digest_size=12)
    base = getattr(ref_map, "manifest", {}).get("base", "")
    h.update(f"{ref_map.name}\x1f{base}\x1f".encode())
    h.update(np.asarray(ref_map.image_ids, np.int64).tobytes())
    return h.hexdigest()


def make_store(settings: Settings, folder: Path | None = None) -> SessionStore:
    """SQLite in VPR_SESSION_DIR (or ``folder``, one map's among several) when set (shared
    by workers), else this process's memory."""
    folder = settings.session_dir if folder is None else folder
    if folder is not None:
        return SqliteStore(Path(folder), settings.session_ttl_s, settings.max_sessions)
    return MemoryStore(settings.session_ttl_s, settings.max_sessions)


def _summary(ref_map: ReferenceMap, est: TrackEstimate) -> dict[str, Any]:
    ids = np.asarray(ref_map.image_ids)
    return {
        "localized": est.localized,
        "image_id": int(ids[est.row]) if est.row >= 0 else None,
        "confidence": est.confidence,
        "on_map": est.on_map,
    }


class Sessions:
    """The service's sessions: a store and the filter's settings."""

    def __init__(self, store: SessionStore, config: TrackConfig | None = None) -> None:
        self.store = store
        self.config = config or TrackConfig()

    def prior(
        self, session_id: str, ref_map: ReferenceMap, now: float | None = None
    ) -> Prior | None:
        """Where the session's track is sure the robot is, as a prior for its next frame
        (``app.localize.place.prior``): the track's position and 10 reference spacings about
        it (a robot two references a frame for a few frames, and the place radius), None
        unless the track says ``localized`` on this map. A frame answered with the prior that
        did not localize drops it for the next one: a kidnapped robot is searched for again
        over the whole map. A session store that fails gives no prior (the frame is searched
        over the whole map)."""
        now = time.time() if now is None else now
        try:
            rec = self.store.get(check_session_id(session_id), now)
        except StorageUnavailable:
            return None
        if rec is None or rec.state is None or rec.last.get("prior_missed"):
            return None
        if rec.map_name != ref_map.name or rec.references != references_key(ref_map):
            return None
        route = route_of(ref_map, self.config.motion)
        if rec.state.n_refs != route.n or route.n == 0:
            return None
        est = estimate(route, rec.state, self.config)
        return session_prior(est.position, est.confidence, prior_radius(route.spacing),
                             self.config.threshold)  # fmt: skip

    def track(
        self,
        session_id: str,
        ref_map: ReferenceMap,
        evidence: Evidence | None,
        odometry: np.ndarray | None = None,
        now: float | None = None,
        prior_missed: bool = False,
    ) -> TrackAnswer | TrackFailed:
        """One frame of ``session_id`` on ``ref_map``: the session's track one step on, by
        the frame's ``evidence`` (a localize result's; None: the frame gave none); a
        ``TrackFailed`` saying why when the session store failed. ``prior_missed``: the
        frame was answered with the session's prior and did not localize (``prior``)."""
        check_session_id(session_id)
        try:
            return self._track(session_id, ref_map, evidence, odometry, now, prior_missed)
        except StorageUnavailable as exc:
            log.warning("session %s: frame answered without its track (%s)", session_id, exc)
            return TrackFailed(f"the track was not moved: {exc}")

    def _track(
        self,
        session_id: str,
        ref_map: ReferenceMap,
        evidence: Evidence | None,
        odometry: np.ndarray | None,
        now: float | None,
        prior_missed: bool = False,
    ) -> TrackAnswer:
        now = time.time() if now is None else now
        frame = evidence
        route = route_of(ref_map, self.config.motion)
        key = references_key(ref_map)
        out: dict[str, Any] = {}

        def change(rec: SessionRecord | None) -> SessionRecord:
            restarted, reason, state = False, None, None
            if (
                rec is not None
                and rec.map_name == ref_map.name
                and (rec.generation == int(ref_map.generation) or rec.references == key)
            ):
                state = rec.state  # the same map, or only its meta changed
            elif rec is not None:
                restarted = True
                reason = (
                    f"the map changed ({rec.map_name} generation {rec.generation} -> "
                    f"{ref_map.name} generation {int(ref_map.generation)}); the track "
                    "starts over"
                )
            if state is not None and state.n_refs != route.n:  # a damaged or foreign state
                state, restarted = None, True
                reason = "the track did not fit the map; it starts over"
            frames = 0 if state is None else state.frames
            new_state, est = update(route, state, frame, self.config, odometry)
            out["answer"] = TrackAnswer(est, frames + 1, restarted, reason, new_state.nbytes)
            last = _summary(ref_map, est) | {"prior_missed": prior_missed}
            if rec is None:
                return SessionRecord(
                    session_id,
                    now,
                    now,
                    ref_map.name,
                    int(ref_map.generation),
                    1,
                    1,
                    new_state,
                    last,
                    key,
                )
            return touched(
                rec,
                now,
                map_name=ref_map.name,
                generation=int(ref_map.generation),
                frames=frames + 1,
                total_frames=rec.total_frames + 1,
                state=new_state,
                last=last,
                references=key,
            )

        self.store.step(session_id, now, change)
        answer: TrackAnswer = out["answer"]
        return answer

    def describe(
        self, session_id: str, ref_map: ReferenceMap | None, now: float | None = None
    ) -> SessionOut:
        """GET /sessions/{id}: frames, times, the belief now; NotFound when unknown/expired."""
        now = time.time() if now is None else now
        rec = self.store.get(check_session_id(session_id), now)
        if rec is None:
            raise NotFound(f"no session {session_id!r} (never started, deleted or expired)")
        current = (
            ref_map is not None
            and rec.map_name == ref_map.name
            and (
                rec.generation == int(ref_map.generation)
                or rec.references == references_key(ref_map)
            )
            and rec.state is not None
        )
        belief = None
        if current and ref_map is not None and rec.state is not None:
            route = route_of(ref_map, self.config.motion)
            if rec.state.n_refs == route.n:
                belief = self._belief(ref_map, estimate(route, rec.state, self.config, top=5))
        return SessionOut(
            id=rec.id,
            frames=rec.frames,
            total_frames=rec.total_frames,
            created=rec.created,
            last_seen=rec.last_seen,
            expires_in_s=max(0.0, rec.last_seen + self.store.ttl_s - now),
            map=MapRef(name=rec.map_name, generation=rec.generation),
            current=belief is not None,
            belief=belief,
            state_bytes=rec.state.nbytes if rec.state is not None else 0,
        )

    def _belief(self, ref_map: ReferenceMap, est: TrackEstimate) -> BeliefOut:
        return BeliefOut(
            track=track_out(ref_map, TrackAnswer(est, est.frames, False, None, 0)),
            on_map=est.on_map,
            velocity=est.velocity,
            top=[place_out(ref_map, row, mass) for row, mass in est.top],
        )

    def forget(self, session_id: str) -> None:
        """DELETE /sessions/{id}; NotFound when there is no such session."""
        if not self.store.delete(check_session_id(session_id)):
            raise NotFound(f"no session {session_id!r} (never started, deleted or expired)")


def _position(p: np.ndarray) -> Position:
    return Position(x=float(p[0]), y=float(p[1]), z=float(p[2]))


def place_out(ref_map: ReferenceMap, row: int, mass: float) -> PlaceOut:
    rec = ref_map.image(int(np.asarray(ref_map.image_ids)[row]))
    return PlaceOut(
        image_id=rec.id, name=rec.name, position=_position(rec.position), probability=float(mass)
    )


def track_out(ref_map: ReferenceMap, answer: TrackAnswer) -> TrackOut:
    """The ``track`` object of a localize answer."""
    est = answer.estimate
    rec = ref_map.image(int(np.asarray(ref_map.image_ids)[est.row])) if est.row >= 0 else None
    return TrackOut(
        localized=est.localized,
        image_id=rec.id if rec is not None else None,
        name=rec.name if rec is not None else None,
        position=_position(est.position) if rec is not None else None,
        covariance=(
            [float(v) for v in np.asarray(est.covariance, np.float64).reshape(-1)]
            if rec is not None
            else None
        ),
        confidence=est.confidence,
        frames=answer.frames,
        on_map=est.on_map,
        velocity=est.velocity,
        restarted=answer.restarted,
        reason=answer.reason,
    )


def odometry_of(
    dx: float | None, dy: float | None, dz: float | None, session: str | None, limit: float
) -> np.ndarray | None:
    """(3,) odometry from the query, None when not sent; ValueError (422) when only some
    of dx, dy, dz are given, when there is no session to apply it to, or when a step is
    longer than the map's coordinate bound."""
    given = [v is not None for v in (dx, dy, dz)]
    if not any(given):
        return None
    if not all(given):
        raise ValueError("odometry needs all three of dx, dy, dz (map units since the last frame)")
    if session is None:
        raise ValueError("odometry (dx, dy, dz) moves a session's track: add ?session=ID")
    step = np.array([dx, dy, dz], dtype=np.float64)
    if np.abs(step).max() > limit:
        raise ValueError(f"odometry step beyond {limit:g} map units (VPR_MAX_COORDINATE)")
    return step
