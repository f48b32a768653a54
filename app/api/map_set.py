"""The maps one process serves, each on its own: its holder (snapshot, writer, rebuild slot,
read-only flag, generation) and its robot sessions.

A request names its map with ``?map=NAME`` (``app.api.deps``). With one map (VPR_MAP, or the
embedded default map) the name may be left out, and the map's own name (its manifest's) also
names it. With several (VPR_MAPS), a request that needs a map and names none is refused (400,
listing the names): a photo localized on the wrong floor, or a reference added to the wrong
map, would be a wrong answer given without a word. A name that is not served is 404, naming
those that are.

Nothing is shared between two maps but the process: a rebuild of one holds only its own
holder's locks, and the other's readers never wait for it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from app.api.holder import MapHolder
from app.api.map_specs import MapSpec
from app.api.sessions import Sessions, make_store
from app.errors import MapNotChosen, NotFound
from app.maps.model import ReferenceMap
from app.settings import Settings


@dataclass(frozen=True)
class ServedMap:
    """One served map: ``name`` as in ``?map=`` (None for the single map until it is loaded:
    then its manifest's name), its holder and its sessions."""

    given_name: str | None
    holder: MapHolder
    sessions: Sessions

    @property
    def name(self) -> str | None:
        """The name requests use: VPR_MAPS's, else the loaded map's own."""
        if self.given_name is not None:
            return self.given_name
        snap = self.holder.snapshot
        return None if snap is None else snap.name


class MapSet:
    """The served maps in their order (the first is the single map when there is one)."""

    def __init__(self, served: list[ServedMap], several: bool) -> None:
        assert served, "a server serves at least one map"
        self.served = served
        self.several = several
        self._by_name = {s.given_name: s for s in served if s.given_name is not None}

    @classmethod
    def of(
        cls,
        specs: tuple[MapSpec, ...],
        several: bool,
        settings: Settings,
        ref_map: ReferenceMap | None = None,
    ) -> MapSet:
        """Holders and sessions for ``specs`` (``ref_map``: the single map, given in memory).
        With several maps, shared session files go to VPR_SESSION_DIR/maps/NAME."""
        served = []
        for spec in specs:
            holder = MapHolder(
                spec.path,
                ref_map if not several else None,
                max_side=settings.max_side,
                read_only=spec.read_only,
                name=spec.name,
            )
            folder = settings.session_dir
            if several and folder is not None:
                folder = Path(folder) / "maps" / str(spec.name)
            sessions = Sessions(make_store(settings, folder))
            served.append(ServedMap(spec.name, holder, sessions))
        return cls(served, several)

    def names(self) -> list[str]:
        """The served names (the single map's only once it is loaded)."""
        return [n for n in (s.name for s in self.served) if n is not None]

    def pick(self, name: str | None) -> ServedMap:
        """The map a request names; MapNotChosen (400) when it names none among several,
        NotFound (404, listing the served names) when it names one not served."""
        if not self.several:
            only = self.served[0]
            if name is None or only.name is None or name == only.name:
                return only  # a map still loading answers 503 itself
            raise NotFound(self._not_served(name))
        if name is None:
            raise MapNotChosen(
                f"{len(self.served)} maps are served: name one with ?map=NAME (one of "
                f"{', '.join(self.names())}); see GET /maps"
            )
        served = self._by_name.get(name)
        if served is None:
            raise NotFound(self._not_served(name))
        return served

    def _not_served(self, name: str) -> str:
        return (
            f"map {name[:80]!r} is not served; served maps: {', '.join(self.names())} (GET /maps)"
        )

    def start_loading(self) -> None:
        for s in self.served:
            s.holder.start_loading()

    def stop(self) -> None:
        for s in self.served:
            s.holder.stop()
