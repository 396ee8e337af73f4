"""City track ids: one id per object in the city picture, kept when two shards' tracks of it are linked.

The shards hand a track over with its global id, but a shard may also start its own track
of an object another shard already tracks (its sensors see into the margin), and the
picture then fuses the two (:func:`services.city.merge.merge_tracks`). Without memory the
fused track would take whichever id the merge rule picks in that list, and the id would
flip when one copy drops out. :class:`CityIds` remembers, for every shard track id it has
seen, the city id it was shown under (a system track number, as multi-radar trackers keep
one per object over their local tracks):

* a merged track whose members already have city ids takes the one shown first (the
  operator keeps the id they saw first); one without takes its own track id;
* two tracks of one list never share a city id (the later-shown one gets its own id);
* a shard track id unseen for ``forget_s`` is forgotten.

Pure; ids are ints, times capture or arrival ns.
"""

from __future__ import annotations

from common.messages import FusedTrack

__all__ = ["CityIds"]


class CityIds:
    """Shard track id -> city id, with the time each city id was first shown and each shard id last seen."""

    def __init__(self, forget_s: float = 5.0):
        self.forget_ns = int(forget_s * 1e9)
        self.city_of: dict[int, int] = {}        # shard track id -> city id
        self.seen_ns: dict[int, int] = {}        # shard track id -> last list it was in
        self.first_ns: dict[int, int] = {}       # city id -> first shown
        self.relinked = 0                        # shard track ids shown under another track's id

    def apply(self, tracks: list[FusedTrack], members: dict[int, set[int]], now_ns: int) -> list[FusedTrack]:
        """``tracks`` (a merged list) under their city ids; ``members``: {track id: shard ids fused into it}."""
        def shown_since(tr: FusedTrack) -> int:
            ids = [self.city_of[m] for m in members.get(tr.track_id, ()) if m in self.city_of]
            return min((self.first_ns.get(c, now_ns) for c in ids), default=now_ns)

        used: set[int] = set()
        chosen: dict[int, int] = {}
        for tr in sorted(tracks, key=lambda t: (shown_since(t), t.track_id)):
            group = members.get(tr.track_id, {tr.track_id})
            olds = sorted({self.city_of[m] for m in group if m in self.city_of},
                          key=lambda c: (self.first_ns.get(c, now_ns), c))
            city = next((c for c in olds if c not in used), tr.track_id)
            if city in used:  # its own id is another object's city id now: the first free shard id of it
                city = next((m for m in sorted(group) if m not in used), tr.track_id)
            used.add(city)
            chosen[tr.track_id] = city
            self.first_ns.setdefault(city, now_ns)
            for m in group:
                if self.city_of.get(m, m) != city and m != city:
                    self.relinked += 1
                self.city_of[m] = city
                self.seen_ns[m] = now_ns
        self._forget(now_ns)
        return [tr if chosen[tr.track_id] == tr.track_id else tr.model_copy(update={"track_id": chosen[tr.track_id]})
                for tr in sorted(tracks, key=lambda t: chosen[t.track_id])]

    def city_id(self, track_id: int) -> int:
        """The city id a shard track id is shown under (itself if never shown)."""
        return self.city_of.get(track_id, track_id)

    def _forget(self, now_ns: int) -> None:
        old = [m for m, t in self.seen_ns.items() if now_ns - t > self.forget_ns]
        for m in old:
            del self.seen_ns[m]
            self.city_of.pop(m, None)
        if old:
            live = set(self.city_of.values())
            for c in [c for c in self.first_ns if c not in live]:
                del self.first_ns[c]
