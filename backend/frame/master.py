"""The master actor: hands out a frame's RAY work, collects its TILEs, and holds the frame barrier.

One frame at the master (Heirich & Arvo 1997, §2.2 and §3), in phases:
1. loading: SCENE to every actor; each answers HELLO once it holds the scene and its BVH. Messages left over from
   an earlier render are dropped here (their render id or unit ids are not this frame's).
2. tracing: each actor gets a contiguous block of the frame's units as RAY messages, then END_OF_FRAME. TILEs go
   to the rasterizer (a unit id seen twice is dropped); actors whose work and steals ran out send
   TERMINATE_REQUEST. The frame ends only when every live actor has asked, in the current round, AND every unit's
   TILE is in; then TERMINATE_ACK goes to all.
3. stats: each actor answers the ACK with its STATS; with all of them in, the master stops, and the next frame may
   start.

Lost actors (the host tells the master of a dead process by `lose`, never by a message): the master opens a new round,
an END_OF_FRAME naming the lost actors to everyone alive, so that no actor waits for a steal answer that will never
come. When every live actor has asked in the new round and units are still missing, those units were on the lost actors
(an actor only asks once it holds no work, and every TILE precedes its sender's request on the same channel), so they
are re-issued in blocks to the live actors, with one more round. A unit traced twice is dropped by id, so the image is
bitwise that of a fault-free frame. `silent()` names an actor that holds work but has sent nothing for far longer than a
unit takes, for the host to stop and report lost the same way.

Rasterizer owners (`owners`, issue 24): with k > 1 owner actors, each tile goes to the owner of its band of the image
(`ownership`), which sums it and tells the master only which units it took in (TILE_DONE). The owners are in every
barrier: their HELLO to OWNERSHIP before any RAY, their TERMINATE_REQUEST in each round (sent once every live actor
has asked them), and their REGION, the finished tiles' sums, answering TERMINATE_ACK; the frame's image is complete
once every REGION is installed. A lost owner's tiles fall to the master: its reported units count as missing again,
the new round names it lost, so the actors send those tiles here, and the units are re-issued as a lost actor's are.
"""
from __future__ import annotations

import itertools
import math
import logging
import time
from dataclasses import replace
from typing import Callable, Protocol

from troupe.protocol import Actor, MessageType, method

from .ownership import MASTER, owner_of, region_from_wire, tile_done_from_wire, units_to_array
from .payloads import PayloadError, check_unit_within, settings_to_wire, tile_from_wire, unit_to_wire
from .rasterizer import FrameImage, Rasterizer
from ..render.work import RenderSettings, TileResult, WorkUnit

log = logging.getLogger(__name__)

M = MessageType

TILE_SIZE = 32
SAMPLES_PER_UNIT = 16
DEFAULT_HOPS = 3
# A unit whose TILE never came although every live actor has asked to terminate (a RAY, TRANSFER or TILE lost or
# refused in transport) is handed out again after max(floor, factor × the slowest unit) seconds in which no TILE
# came, at most MISSING_RETRIES times per frame; then the frame fails, naming the units.
MISSING_GRACE_FLOOR, MISSING_GRACE_FACTOR, MISSING_RETRIES = 1.0, 4.0, 3
# An actor that holds work sends a TILE at least once per unit. One silent for longer than this many times the
# slowest unit of the frame so far, and never less than SILENCE_FLOOR seconds, is taken as hung: a unit's cost
# varies with the paths' lengths, but not by more than a factor of a few between units of the same size.
SILENCE_FACTOR = 20.0
SILENCE_FLOOR = 60.0
# A unit is a fixed amount of work, and the units of one frame differ in cost by the scene's variance (sky against
# glossy interreflections), rarely by more than a few times. An actor that a host sees busy in one message for ten
# times the slowest unit so far, and never less than a minute (so a first, slow unit or a large BVH build is not
# mistaken for a hang), is broken rather than unlucky; its units are then worth re-issuing elsewhere.
STALL_FACTOR = 10.0
STALL_FLOOR = 60.0
# Before its HELLO an actor may still be starting (a new process imports and loads its compiled kernels) and loads
# the scene and builds its BVH: it is given at least this long.
LOADING_SILENCE_FLOOR = 10.0
# An actor that said COMPILING is given this long before it is taken as silent: the slowest cold compile measured
# (a busy 2-core host, before the kernels were made to compile in seconds) took under three minutes.
COMPILE_SILENCE_LIMIT = 600.0


def plan_frame(settings: RenderSettings, frame: int, first_id: int = 0, tile: int = TILE_SIZE,
               samples_per_unit: int = SAMPLES_PER_UNIT) -> list[WorkUnit]:
    """The frame's work units, tile by tile (rows of tiles from the top), each tile's samples in ranges.

    The defaults, 32 × 32 pixels × 16 samples = 16384 paths per unit, are large enough that the tracer's numpy
    wavefront and the per-message cost amortise, and small enough that a 256² frame at 256 spp has 1024 units:
    over a hundred per actor on eight cores, so the tail that stealing balances is a small part of the frame.
    The plan must not depend on the number of actors: each unit's float32 sums are part of the image's bits.
    """
    if tile < 1 or samples_per_unit < 1:
        raise ValueError(f"tile ({tile}) and samples per unit ({samples_per_unit}) must be positive")
    units = []
    for y0 in range(0, settings.height, tile):
        for x0 in range(0, settings.width, tile):
            for s0 in range(0, settings.spp, samples_per_unit):
                units.append(WorkUnit(first_id + len(units), frame, x0, y0, min(x0 + tile, settings.width),
                                      min(y0 + tile, settings.height), s0, min(s0 + samples_per_unit, settings.spp)))
    return units


def frame_units(settings: RenderSettings, frame: int, first_id: int, tile: int, samples_per_unit: int,
                units: list[WorkUnit] | None = None) -> list[WorkUnit]:
    """The units an engine hands out for a frame, numbered from `first_id`: `plan_frame`'s, or the given ones (an
    adaptive sampling round), which must lie in the frame."""
    if units is None:
        return plan_frame(settings, frame, first_id, tile, samples_per_unit)
    if not units:
        raise ValueError("a frame needs at least one work unit")
    for u in units:
        if u.frame != frame or u.x1 > settings.width or u.y1 > settings.height or u.s1 > settings.spp:
            raise ValueError(f"work unit {u} is not in frame {frame} of {settings}")
    return [replace(u, unit_id=first_id + i) for i, u in enumerate(units)]


def blocks(units: list[WorkUnit], actors: list[str]) -> dict[str, list[WorkUnit]]:
    """Contiguous, near-equal blocks of units, one per actor: each actor's region of the image, so that the
    imbalance between cheap and expensive regions is real and stealing has something to do."""
    n = len(actors)
    return {a: units[i * len(units) // n:(i + 1) * len(units) // n] for i, a in enumerate(actors)}


def spread_over_image(units: list[WorkUnit], actors: int) -> list[WorkUnit]:
    """`units` with each tile's first sample range first, then each tile's second, ..., when there are at least as
    many actors as sample ranges per tile: a block then spans a wide band of the image instead of one or two
    neighbouring tiles, so its cost is near the average and little is left for neighbours to steal. With fewer
    actors the order is kept: a block holds whole tiles, and the rasterizer (which sums a tile's ranges in
    order) holds back no tile for long. The order never changes the image."""
    index: dict[tuple[int, int, int, int], int] = {}
    ranks = []
    for u in units:
        rect = (u.x0, u.y0, u.x1, u.y1)
        ranks.append(index.get(rect, 0))
        index[rect] = ranks[-1] + 1
    if actors < max(index.values(), default=1):
        return units
    return [u for _, u in sorted(zip(ranks, units), key=lambda pair: pair[0])]


def _is(value: object, expected: int | str) -> bool:
    """A payload's field is `expected`, whatever type it arrived as (an array's == is no truth value)."""
    return type(value) is type(expected) and value == expected


class RoundPlanner(Protocol):
    """Plans a frame's sampling rounds from what the frame's rasterizer holds (adaptive.AdaptiveSampler)."""

    def next_round(self, rasterizer: Rasterizer) -> list[WorkUnit]: ...


class RenderFailed(RuntimeError):
    """A frame that cannot finish: an actor failed to load the scene or trace a unit, or every actor was lost."""


class RenderCancelled(RenderFailed):
    """The host stopped the master before the frame finished."""


class Master(Actor):
    """Runs one frame at a time: `start(...)`, then the host runs `event_loop()` until it stops."""

    def __init__(self, channels: dict, inbox: Callable[[float], bytes | None], *, name: str = "master",
                 clock: Callable[[], float] = time.perf_counter):
        super().__init__(name, channels, inbox, clock=clock)
        self.phase = "idle"
        self.compiling: set[str] = set()  # actors that said COMPILING and have said nothing since

    def start(self, *, render_id: int, frame: int, actors: list[str], settings: RenderSettings, scene_hash: str,
              scene: dict, units: list[WorkUnit], steal: bool = True, hops: int = DEFAULT_HOPS,
              on_tile: Callable[[TileResult, Rasterizer], None] | None = None,
              groups: dict[str, str] | None = None, spread: bool = True, planner: RoundPlanner | None = None,
              owners: list[str] = (), on_progress: Callable[[Master], None] | None = None) -> None:
        """Begin a frame: SCENE to every actor. `scene` is the SCENE payload's "scene" (inline arrays or a host's
        handle); `groups`, the digest of each of its array groups, lets an actor keep its BVH while the geometry
        is unchanged. `on_tile(tile, rasterizer)` is called for each new tile; `rasterizer.preview()` is the image
        so far. `spread`: deal the blocks in `spread_over_image` order (False: in plan order, for the study of
        what spreading gains). `planner`: sampling rounds within this frame (adaptive sampling): once every unit's
        TILE is in, `planner.next_round(rasterizer)` gives the next round's units (numbered on from the frame's),
        handed out as a new round of the barrier, until it gives none. `owners`: the rasterizer owner actors
        (none: the master sums every tile itself); the master then sees no tile, and calls `on_progress(master)`
        instead as owners report units in (`progress`)."""
        if not actors:
            raise ValueError("a frame needs at least one actor")
        if owners and planner is not None:
            raise ValueError("adaptive sampling reads every tile's sums between rounds: it needs the master to own "
                             "the tiles (one rasterizer)")
        self.render_id, self.frame, self.settings, self.units = render_id, frame, settings, units
        self.steal, self.hops, self.on_tile, self.spread = steal, hops, on_tile, spread
        self.planner = planner
        self.next_unit_id = max((u.unit_id for u in units), default=-1) + 1  # for a planner's next round
        self.live = list(actors)
        self.lost: list[str] = []
        self.rasterizer = Rasterizer(settings.width, settings.height, settings.spp, units, settings.features)
        # `bands` name the owners of the image's bands for the whole frame; `owners` are those still live.
        self.bands, self.owners, self.on_progress = list(owners), list(owners), on_progress
        self.reported: dict[str, set[int]] = {o: set() for o in self.owners}  # owner -> units it took in
        self.reported_count = 0
        self.regions: set[str] = set()  # the owners whose finished tiles are installed
        self.round = 0
        self.asked: set[str] = set()
        self.ready: dict[str, dict] = {}
        self.holder: dict[int, str] = {}  # unit id -> the actor it was last issued to, while its TILE is out
        self.stats: dict[str, dict] = {}
        self.duplicates = self.reissued = self.rejected = 0
        self.failure: str | None = None
        self.callback_error: BaseException | None = None
        self.trace_started = self.trace_ended = None
        self.heard = {a: self._clock() for a in self.members}  # actor -> when the master last heard from it
        self.reminded: dict[str, float] = {}  # actor -> when the master last sent it a reminder (see `_remind`)
        self.reminders = 0
        self.slowest_unit = 0.0
        self.idle_since: float | None = None  # when every live actor had asked to terminate with units missing
        self.retries = 0
        self.stopped = False
        self.phase = "loading"
        payload = {"render": render_id, "frame": frame, "hash": scene_hash, "settings": settings_to_wire(settings),
                   "scene": scene}
        if groups is not None:
            payload["groups"] = groups
        if self.bands:
            payload["owners"] = self.bands
        for actor in self.live:
            self.send(actor, M.SCENE, payload)
        for owner in self.owners:
            owned = [u for u in units if self._owner(u) == owner]
            self.send(owner, M.OWNERSHIP, {"render": render_id, "frame": frame, "features": settings.features,
                                           "units": units_to_array(owned), "actors": self.live})

    @property
    def members(self) -> list[str]:
        """The live rendering actors and owners: everyone the frame's barriers wait on."""
        return self.live + self.owners

    @property
    def progress(self) -> float:
        """The fraction of the frame's units whose tiles are in, here or at an owner."""
        issued = self.rasterizer.issued
        return (self.rasterizer.received + self.reported_count) / issued if issued else 1.0

    def _complete(self) -> bool:
        return self.rasterizer.received + self.reported_count == self.rasterizer.issued

    def missing(self) -> list[WorkUnit]:
        """The units whose tiles are neither here nor at a live owner."""
        reported = set().union(*self.reported.values())
        return [u for u in self.rasterizer.missing() if u.unit_id not in reported]

    def outstanding(self) -> dict[str, list[int]]:
        """Unit ids whose TILE is not in yet, by the actor they were last issued to (a stolen unit stays under its
        first holder until its TILE names who traced it)."""
        by_actor: dict[str, list[int]] = {}
        for unit_id, actor in self.holder.items():
            by_actor.setdefault(actor, []).append(unit_id)
        return by_actor

    def silent(self, floor: float = SILENCE_FLOOR) -> list[str]:
        """The actor taken as hung, if any, for the host to stop and report lost: of the live actors that the
        frame waits on (for a HELLO, a request to terminate or STATS) and have sent nothing for longer than
        max(floor, SILENCE_FACTOR × the slowest unit so far) — while loading, max(floor, LOADING_SILENCE_FLOOR); for an
        actor that said COMPILING and nothing since, COMPILE_SILENCE_LIMIT —
        the longest silent one that was issued outstanding units, else the longest silent one. One at a time,
        because a thief waiting for a hung victim's answer is silent too; the new round that the loss opens frees
        it."""
        waited_for = {"loading": self.ready, "tracing": self.asked,
                      "stats": set(self.stats) | self.regions}.get(self.phase)
        if waited_for is None:
            return []
        limit = self.silence_limit(floor)
        now = self._clock()
        quiet = {a: now - self.heard.get(a, now) for a in self.members if a not in waited_for}
        quiet = {a: q for a, q in quiet.items() if q > (COMPILE_SILENCE_LIMIT if a in self.compiling else limit)}
        holders = set(self.holder.values())
        suspects = [a for a in quiet if a in holders] or list(quiet)
        return [max(suspects, key=quiet.get)] if suspects else []

    def silence_limit(self, floor: float = SILENCE_FLOOR) -> float:
        """How long an actor the frame waits on may stay silent now before `silent` names it."""
        return max(floor, LOADING_SILENCE_FLOOR if self.phase == "loading" else SILENCE_FACTOR * self.slowest_unit)

    def stall_limit(self, limit: float | None = None) -> float:
        """How long one message may keep an actor busy before its host should stop it and report it lost (a host
        that can see inside its actors, as the Ray engine's poll does); `limit` overrides it."""
        return limit or max(STALL_FLOOR, STALL_FACTOR * self.slowest_unit)

    @property
    def missing_grace(self) -> float:
        """How long every actor must have been idle, with no TILE coming, before `tick` re-issues missing units."""
        return max(MISSING_GRACE_FLOOR, MISSING_GRACE_FACTOR * self.slowest_unit)

    def tick(self) -> None:
        """Called by the hosting engine between messages. Re-issues the units whose TILE never came back once
        every live actor has been idle for the grace period (duplicates of a late TILE are dropped by unit id, so
        handing a unit out twice changes no pixel); after MISSING_RETRIES re-issues the frame fails."""
        self._remind()
        if self.phase != "tracing" or self.idle_since is None:
            return
        if self._clock() - self.idle_since < self.missing_grace:
            return
        missing = self.missing()
        if self.retries >= MISSING_RETRIES:
            return self._fail(f"{len(missing)} work unit(s) never came back although every actor was idle, after "
                              f"{MISSING_RETRIES} re-issues (units {', '.join(str(u.unit_id) for u in missing[:8])}"
                              f"{' …' if len(missing) > 8 else ''}): messages are being lost between the actors "
                              "and the master")
        self.retries += 1
        log.warning("master: frame %d: %d unit(s) never came back although every actor is idle; re-issuing them "
                    "(%d of %d)", self.frame, len(missing), self.retries, MISSING_RETRIES)
        self.reissued += len(missing)
        self.round += 1
        self.idle_since = None
        self._hand_out(missing)

    def _remind(self) -> None:
        """Send again what an actor must answer for the frame to go on, once it has been quiet for the missing
        grace: the round's END_OF_FRAME (marked as a reminder, so that it asks to terminate
        again), or TERMINATE_ACK. A lost END_OF_FRAME, TERMINATE_REQUEST, TERMINATE_ACK or STATS then costs the
        frame a few units' time instead of the silence limit, which stays for actors that are truly silent."""
        if self.phase == "tracing":
            # Holders too: one whose TILE was lost is as idle as one whose END_OF_FRAME was, and one still busy
            # with a unit takes the reminder after its units, as it takes the END_OF_FRAME it answers.
            waiting = [a for a in self.members if a not in self.asked]
            message, payload = M.END_OF_FRAME, {**self._end_of_frame, "remind": True}
        elif self.phase == "stats":
            waiting = [a for a in self.live if a not in self.stats] + [o for o in self.owners if o not in self.regions]
            message, payload = M.TERMINATE_ACK, {"frame": self.frame}
        else:
            return
        now, grace = self._clock(), self.missing_grace
        for actor in waiting:
            if now - max(self.heard.get(actor, now), self.reminded.get(actor, -math.inf)) > grace:
                self.reminded[actor] = now
                self.reminders += 1
                self.send(actor, message, payload)

    def image(self) -> FrameImage:
        return self.rasterizer.result()

    @property
    def bvh_built(self) -> list[str]:
        """The actors that built their BVH anew for this frame (the others kept theirs)."""
        return sorted(a for a, hello in self.ready.items() if hello.get("bvh_built"))

    @property
    def trace_seconds(self) -> float:
        """Wall time of the tracing phase: from the first RAY sent to the frame's last TILE and request."""
        if self.trace_started is None or self.trace_ended is None:
            return 0.0
        return self.trace_ended - self.trace_started

    # --- loading ---
    @method(M.COMPILING)
    def on_compiling(self, msg) -> None:
        self.compiling.add(msg.sender)
        if self.phase != "idle":
            self.heard[msg.sender] = self._clock()

    @method(M.HELLO)
    def on_hello(self, msg) -> None:
        self.compiling.discard(msg.sender)
        p = msg.payload
        if self.phase != "loading" or not isinstance(p, dict) or not _is(p.get("render"), self.render_id):
            return  # a reply to an earlier render's SCENE
        self.ready[msg.sender] = p
        self._maybe_issue()

    def _maybe_issue(self) -> None:
        if self.phase != "loading" or any(a not in self.ready for a in self.members):
            return
        self.phase = "tracing"
        self.trace_started = self._clock()
        self._hand_out(self.units)

    def _hand_out(self, units: list[WorkUnit]) -> None:
        # The blocks are sent one unit of each in turn, so that every actor starts at once on a large frame.
        assigned = blocks(spread_over_image(units, len(self.live)) if self.spread else units, self.live)
        for turn in itertools.zip_longest(*([(actor, u) for u in block] for actor, block in assigned.items())):
            for actor, unit in filter(None, turn):
                self.holder[unit.unit_id] = actor
                self.send(actor, M.RAY, unit_to_wire(unit))
        self._broadcast_end_of_frame()

    def _broadcast_end_of_frame(self) -> None:
        self.asked.clear()
        self.idle_since = None
        now = self._clock()
        self.heard = {a: now for a in self.members}  # every round gives each actor a fresh silence limit
        payload = self._end_of_frame = {"frame": self.frame, "round": self.round, "steal": self.steal,
                                        "hops": self.hops, "lost": list(self.lost)}
        for actor in self.members:
            self.send(actor, M.END_OF_FRAME, payload)

    # --- tracing ---
    @method(M.TILE)
    def on_tile_message(self, msg) -> None:
        try:
            tile = tile_from_wire(msg.payload)
        except PayloadError as err:
            self.rejected += 1
            log.warning("master: rejected a TILE from %s: %s", msg.sender, err)
            return
        self.heard[msg.sender] = self._clock()
        if self.phase not in ("tracing", "stats") or self._owner(tile.unit) != MASTER or \
                not self.rasterizer.add(tile):
            self.duplicates += 1  # or a tile a live owner sums: its owner has it, or will have it re-issued
            return
        self._unit_in(tile.unit.unit_id, tile.seconds)
        if self.on_tile is not None:
            try:
                self.on_tile(tile, self.rasterizer)
            except Exception as err:  # noqa: BLE001 - the caller's callback failed: the render ends with its error
                self.callback_error = err
                return self._fail(f"the tile callback raised {err!r}")
        self._maybe_finish()

    @method(M.TILE_DONE)
    def on_tile_done(self, msg) -> None:
        try:
            frame, unit_ids, seconds, tracers = tile_done_from_wire(msg.payload)
        except PayloadError as err:
            self.rejected += 1
            log.warning("master: rejected a TILE_DONE from %s: %s", msg.sender, err)
            return
        if msg.sender not in self.owners or frame != self.frame or self.phase not in ("tracing", "stats"):
            return  # a lost owner's (its tiles are the master's now), or another frame's
        reported = self.reported[msg.sender]
        now = self._clock()
        self.heard[msg.sender] = now
        for unit_id, unit_seconds, tracer in zip(unit_ids, seconds, tracers):
            unit = self.rasterizer.unit(unit_id)
            if unit is None or unit_id in reported:
                self.duplicates += 1
                continue
            if self._owner(unit) != msg.sender or self.rasterizer.has(unit_id):
                self.rejected += 1  # not its tile, or the master's own since an owner was lost
                continue
            reported.add(unit_id)
            self.reported_count += 1
            if tracer in self.heard:
                self.heard[tracer] = now
            self._unit_in(unit_id, unit_seconds)
        if self.on_progress is not None:
            try:
                self.on_progress(self)
            except Exception as err:  # noqa: BLE001 - the caller's callback failed: the render ends with its error
                self.callback_error = err
                return self._fail(f"the progress callback raised {err!r}")
        self._maybe_finish()

    def _owner(self, unit: WorkUnit) -> str:
        return owner_of(unit, self.settings.width, self.settings.height, self.bands, self.lost)

    def _unit_in(self, unit_id: int, seconds: float) -> None:
        self.slowest_unit = max(self.slowest_unit, seconds)
        self.holder.pop(unit_id, None)
        if self.idle_since is not None:
            # Every actor has asked to terminate, yet tiles still come: one that asked has stolen work since.
            # Missing units are re-issued only after a grace period in which none came.
            self.idle_since = self._clock()

    @method(M.TERMINATE_REQUEST)
    def on_terminate_request(self, msg) -> None:
        p = msg.payload
        if (self.phase == "tracing" and isinstance(p, dict) and _is(p.get("frame"), self.frame)
                and _is(p.get("round"), self.round) and msg.sender in self.members):
            self.asked.add(msg.sender)
            self.heard[msg.sender] = self._clock()
            self._maybe_finish()

    def _maybe_finish(self) -> None:
        if self.phase != "tracing" or any(a not in self.asked for a in self.members):
            return
        if not self._complete():
            if not self.lost:
                # A TILE is still on its way (a transport that does not keep one sender's order), or was lost:
                # `tick` hands the missing units out again if nothing comes within the grace period.
                if self.idle_since is None:
                    self.idle_since = self._clock()
                return
            missing = self.missing()
            log.warning("master: frame %d: %d units were on lost actors %s; re-issuing them", self.frame,
                        len(missing), ", ".join(self.lost))
            self.reissued += len(missing)
            self.round += 1
            return self._hand_out(missing)
        if self.planner is not None and self._next_sampling_round():
            return
        self.trace_ended = self._clock()
        self.phase = "stats"
        self.heard = {a: self.trace_ended for a in self.members}
        for actor in self.members:
            self.send(actor, M.TERMINATE_ACK, {"frame": self.frame})

    def _next_sampling_round(self) -> bool:
        """Hand out the planner's next round, if it has one; False when the frame's sampling is done."""
        try:
            units = [replace(u, unit_id=self.next_unit_id + i, frame=self.frame)
                     for i, u in enumerate(self.planner.next_round(self.rasterizer))]
            for unit in units:
                check_unit_within(unit, self.settings)
            self.rasterizer.extend(units)
        except Exception as err:  # noqa: BLE001 - the planner failed: the render ends with its error
            self.callback_error = err
            self._fail(f"the sampling planner raised {err!r}")
            return True
        if not units:
            return False
        self.next_unit_id += len(units)
        self.units = self.units + units
        self.round += 1
        self._hand_out(units)
        return True

    # --- stats ---
    @method(M.STATS)
    def on_stats(self, msg) -> None:
        if self.phase == "stats" and isinstance(msg.payload, dict) and _is(msg.payload.get("frame"), self.frame):
            self.stats[msg.sender] = msg.payload
            self._maybe_done()

    @method(M.REGION)
    def on_region(self, msg) -> None:
        if self.phase != "stats" or msg.sender not in self.owners or msg.sender in self.regions:
            return
        try:
            frame, tiles, nonfinite = region_from_wire(msg.payload)
            if frame != self.frame:
                return
            for rect, sums, samples, rays, alpha in tiles:
                self.rasterizer.install(rect, sums, samples, rays, alpha)
        except (PayloadError, ValueError) as err:
            return self._fail(f"{msg.sender} handed in a region that does not fit the frame: {err}")
        self.rasterizer.nonfinite += nonfinite
        self.regions.add(msg.sender)
        self.heard[msg.sender] = self._clock()
        if len(self.regions) == len(self.owners):
            self.trace_ended = self._clock()  # the image is whole only now
        self._maybe_done()

    def _maybe_done(self) -> None:
        if self.phase == "stats" and all(a in self.stats for a in self.live) and \
                all(o in self.regions for o in self.owners):
            self.phase = "done"
            self.stop()

    # --- failures ---
    @method(M.ERROR)
    def on_error(self, msg) -> None:
        p = msg.payload if isinstance(msg.payload, dict) else {"error": repr(msg.payload)}
        actor = msg.sender  # a report speaks for its sender only: no message can have another actor taken as lost
        active = self.phase in ("loading", "tracing")
        # An error report without "fatal" comes from the event loop itself: a handler raised unexpectedly, so the
        # actor's state is unknown and the frame may never finish.
        if active and p.get("fatal", True) is not False and _is(p.get("frame", self.frame), self.frame):
            return self._fail(f"{actor}: {p.get('error')}")
        log.warning("master: %s reported (%s): %s", actor, p.get("type"), p.get("error"))

    def lose(self, actor: str, why: str) -> None:
        """The hosting engine saw `actor` gone (its process exited, its host stopped answering, or it stopped an
        actor that `silent` named): its outstanding units will be re-issued. Called by the host between two
        messages, never by a message: a verdict that an actor is lost is the master's and its host's own."""
        if self.phase in ("idle", "done", "failed") or actor not in self.members:
            return
        log.warning("master: frame %d: lost %s (%s)", self.frame, actor, why)
        self.lost.append(actor)
        if actor in self.owners:
            return self._lose_owner(actor)
        self.live.remove(actor)
        if not self.live:
            return self._fail(f"every actor was lost (the last, {actor}: {why})")
        if self.phase == "loading":
            return self._maybe_issue()
        if self.phase == "tracing":
            # A new round tells the others which actor is gone; their requests of the old round no longer count.
            self.round += 1
            self._broadcast_end_of_frame()
        self._maybe_done()

    def _lose_owner(self, owner: str) -> None:
        """The owner's tiles are the master's from here on: what it took in is missing again, unless its region is
        installed already."""
        self.owners.remove(owner)
        reported = self.reported.pop(owner)
        if owner in self.regions:
            self.regions.discard(owner)
            return self._maybe_done()
        self.reported_count -= len(reported)
        if self.phase == "loading":
            return self._maybe_issue()
        if self.phase == "stats":
            # Its region is gone with it: trace its tiles again, in a new round of the same frame.
            self.phase, self.trace_ended = "tracing", None
            self.stats.clear()
        self.round += 1
        self._broadcast_end_of_frame()

    def _fail(self, why: str) -> None:
        self.failure = why
        self.phase = "failed"
        self.stop()
