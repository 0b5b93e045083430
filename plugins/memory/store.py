"""The spatial memory itself: a dictionary of people keyed by track id, queryable by any property.

It is plain data and functions (no bus, no clock) so the controller, the actions and the tests can use the same
object; the ``memory`` module feeds it observations at 2 Hz and offers it to other modules as the ``memory``
service (``ctx.service("memory")``).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

from robot_runtime.topics import Remembered, Side

from .geometry import in_view, side_of

Role = str  # "speaker" | "addressee" | "listener"


@dataclass(frozen=True)
class Observation:
    """One person seen in one frame, already in robot-centric angles."""

    track_id: int
    azimuth: float
    elevation: float
    time: float


@dataclass(frozen=True)
class MemorySettings:
    bin_edges: tuple[float, float] = (-15.0, 15.0)
    forget_s: float = 20.0  # out of view this long -> forgotten
    in_view_s: float = 1.0  # seen within this long -> in view
    vanish_s: float = 3.0  # where the camera looks but not seen this long -> left the scene, forgotten
    merge_deg: float = 8.0  # a new track this close to an unseen remembered person replaces it (SORT lost the id)
    min_separation_deg: float = 5.0  # "to the left of the speaker" means at least this much more azimuth
    hfov_deg: float = 60.0


class SpatialMemory:
    """People around the robot. All angles are robot-centric degrees, azimuth positive to the left."""

    def __init__(self, settings: MemorySettings | None = None) -> None:
        self.settings = settings or MemorySettings()
        self._people: dict[int, Remembered] = {}
        self._speaker: int | None = None
        self._addressee: int | None = None
        self._missing: dict[int, float] = {}  # track -> first frame that should have shown them but did not
        self.now = 0.0
        self.events: list[tuple[str, int, int | None]] = []  # (what, track, other) since the last drain: for logs

    # -- updating --------------------------------------------------------------------------------------------------
    def update(self, now: float, seen: Iterable[Observation], head_azimuth: float, last_frame: float | None) -> None:
        """Fold in the people seen since the last update, then forget the stale ones.

        ``last_frame`` is the time of the newest frame perception processed (None: no camera yet) and
        ``head_azimuth`` where the head looked then: a person who should have been in view of the frames for
        ``vanish_s`` but was not seen in them has left.
        """
        s = self.settings
        self.now = now
        fresh = {o.track_id: o for o in sorted(seen, key=lambda o: o.time)}  # newest observation per track wins
        for o in fresh.values():
            if o.track_id not in self._people:
                self._merge_into(o, set(fresh))
            old = self._people.get(o.track_id)
            if old is not None and old.last_seen > o.time:
                continue
            self._people[o.track_id] = Remembered(
                track_id=o.track_id, azimuth=o.azimuth, elevation=o.elevation,
                side=side_of(o.azimuth, s.bin_edges), last_seen=o.time, in_view=True,
            )
            if old is None:
                self.events.append(("added", o.track_id, None))
        for tid, p in list(self._people.items()):
            unseen = now - p.last_seen
            # missing: where the camera looked at the newest frame, yet not seen since then
            if (last_frame is not None and tid not in fresh and p.last_seen < last_frame
                    and in_view(p.azimuth, head_azimuth, s.hfov_deg, margin_deg=5.0)):
                since = self._missing.setdefault(tid, last_frame)
            else:
                self._missing.pop(tid, None)
                since = None
            gone = unseen > s.forget_s or (since is not None and last_frame - since > s.vanish_s)
            if gone:
                del self._people[tid]
                self._missing.pop(tid, None)
                self.events.append(("forgotten", tid, None))
            else:
                self._people[tid] = replace(p, in_view=unseen <= s.in_view_s)

    def _merge_into(self, o: Observation, seen_now: set[int]) -> None:
        """A new id next to someone remembered but not seen now is most likely the same person re-tracked."""
        best: Remembered | None = None
        for p in self._people.values():
            if p.track_id in seen_now or abs(p.azimuth - o.azimuth) > self.settings.merge_deg:
                continue
            if best is None or abs(p.azimuth - o.azimuth) < abs(best.azimuth - o.azimuth):
                best = p
        if best is None:
            return
        del self._people[best.track_id]
        if self._speaker == best.track_id:
            self._speaker = o.track_id
        if self._addressee == best.track_id:
            self._addressee = o.track_id
        self._people[o.track_id] = replace(best, track_id=o.track_id)
        self.events.append(("merged", o.track_id, best.track_id))

    def set_speaker(self, track_id: int | None) -> None:
        self._speaker = track_id
        if track_id is not None and track_id == self._addressee:
            self._addressee = None

    def set_addressee(self, track_id: int | None) -> None:
        self._addressee = track_id

    def drain_events(self) -> list[tuple[str, int, int | None]]:
        out, self.events = self.events, []
        return out

    # -- queries ---------------------------------------------------------------------------------------------------
    def _role(self, tid: int) -> Role:
        if tid == self._speaker:
            return "speaker"
        if tid == self._addressee:
            return "addressee"
        return "listener"

    def _view(self, p: Remembered) -> Remembered:
        role = self._role(p.track_id)
        return p if p.role == role else replace(p, role=role)  # type: ignore[arg-type]

    def people(
        self,
        side: Side | None = None,
        role: Role | None = None,
        in_view: bool | None = None,
        track_id: int | None = None,
    ) -> list[Remembered]:
        """Everyone matching every given property, from the robot's left to its right."""
        out = []
        for p in self._people.values():
            q = self._view(p)
            if side is not None and q.side != side:
                continue
            if role is not None and q.role != role:
                continue
            if in_view is not None and q.in_view != in_view:
                continue
            if track_id is not None and q.track_id != track_id:
                continue
            out.append(q)
        return sorted(out, key=lambda r: (-r.azimuth, r.track_id))

    def where(self, track_id: int) -> Remembered | None:
        p = self._people.get(track_id)
        return None if p is None else self._view(p)

    def speaker(self) -> Remembered | None:
        return None if self._speaker is None else self.where(self._speaker)

    def addressee(self) -> Remembered | None:
        return None if self._addressee is None else self.where(self._addressee)

    @property
    def speaker_id(self) -> int | None:
        return self._speaker

    def snapshot(self) -> tuple[Remembered, ...]:
        return tuple(self.people())

    def toward(self, label: str, speaker_track: int | None = None) -> list[Remembered]:
        """Who could an estimate of ``LEFT`` / ``RIGHT`` mean? Nearest to the speaker first.

        When the speaker is remembered, the candidates are the *other* people at least ``min_separation_deg`` to
        the speaker's left (larger azimuth) or right; otherwise, the people in the robot's left or right bin.
        ``ROBOT`` (or anything else) has no candidates.
        """
        if label not in ("LEFT", "RIGHT"):
            return []
        sign = 1.0 if label == "LEFT" else -1.0
        tid = self._speaker if speaker_track is None else speaker_track
        ref = self.where(tid) if tid is not None else None
        others = [p for p in self.people() if p.track_id != tid]
        if ref is not None:
            sep = self.settings.min_separation_deg
            out = [p for p in others if sign * (p.azimuth - ref.azimuth) >= sep]
            return sorted(out, key=lambda p: abs(p.azimuth - ref.azimuth))
        side = "left" if label == "LEFT" else "right"
        return sorted([p for p in others if p.side == side], key=lambda p: sign * p.azimuth)

    def __len__(self) -> int:
        return len(self._people)
