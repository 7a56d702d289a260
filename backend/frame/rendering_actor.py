"""The rendering actor: traces RAY work units, sends TILEs, and balances load by stealing from its neighbours.

A plain class on top of `troupe.protocol.Actor`; it knows nothing of processes or Ray. Its host passes the
channels (one per actor name, plus "master"), the inbox, the neighbour names, the tracer factory and, where the
scene travels out of band (shared memory, an object store), a scene opener.

The frame protocol as this actor sees it (Heirich & Arvo 1997, §2.2):
- SCENE loads the scene (if its hash is new) and builds the tracer (if the scene or the settings are new; its BVH is
  kept where the geometry is unchanged), then says HELLO.
- RAY traces one unit and sends its TILE to its tile's owner (`ownership.owner_of`: the master, unless the SCENE
  named rasterizer owners and that one is not lost).
- END_OF_FRAME ranks below RAY, so it only runs once this actor's own RAY units are done. It starts a steal
  round: one STEAL to each neighbour, each carrying a hop budget and a direction.
- STEAL: an actor with at least two RAY units queued (one, if the thief traces a path in less than half its time)
  answers the thief directly with a TRANSFER of an even share of them (the newest), shared between itself and
  every thief whose STEAL waits in its mailbox. Otherwise it relays the STEAL to its own neighbour in the same
  direction while hops remain, and when they run out it answers the thief with an empty TRANSFER.
- TRANSFER ranks above everything but SHUTDOWN, so stolen work lands between two ray batches; its units are queued
  here as RAY messages. Once every STEAL of the round is answered, the actor either has RAY work again (it
  re-arms with an END_OF_FRAME to itself, which runs after that work) or it asks the master to terminate — once
  per round, and every live owner first, so that each owner knows it has this actor's TILEs — and tries again after a back-off (one unit's trace time, doubling to STEAL_RETRY_CAP) until the
  frame ends: a victim that was slow (a straggler) or held more than its neighbours could take the first time
  still has units to give, and thieves that gave up at once would leave them to it.
- TERMINATE_ACK ends the frame here: the actor sends its STATS and resets its counters.
"""
from __future__ import annotations

import logging
import math
import time
from collections import Counter
from typing import Callable

from troupe.protocol import Actor, MessageType, method

from .ownership import owner_of
from .payloads import (PayloadError, check_unit_within, is_int, require, settings_from_wire, tile_to_wire,
                       unit_from_wire, unit_to_wire)
from ..scene.scene_data import SceneData
from ..render.work import RenderSettings, TileResult

log = logging.getLogger(__name__)

M = MessageType

# (scene payload) -> (scene, release): release frees what the scene's arrays live in once the actor drops them.
SceneOpener = Callable[[dict], tuple[SceneData, Callable[[], None]]]
# (scene, settings) -> tracer; called with bvh=previous_tracer where the geometry is unchanged, for a tracer that
# shares the previous one's BVH.
TracerFactory = Callable[..., object]

PHASES = ("load", "bvh", "trace", "transfer", "idle")
# A thief whose round found nothing tries again after its mean unit's trace time (STEAL_RETRY_FIRST before it has
# traced one), doubling each time that finds nothing, to at most STEAL_RETRY_CAP seconds: a few rounds while the
# frame's last units are traced, a few messages a second per idle actor if a frame waits longer.
STEAL_RETRY_FIRST, STEAL_RETRY_CAP = 0.005, 0.25
# A steal round whose answers have not all come after this many of the actor's mean units per hop (at least the
# floor, in seconds) is given up: a STEAL or TRANSFER was lost on the way.
STEAL_TIMEOUT_FACTOR, STEAL_TIMEOUT_FLOOR = 4.0, 0.5
# A victim whose paths take more than this many times the thief's gives away even its last queued unit.
SLOW_VICTIM_FACTOR = 2.0


def open_inline_scene(payload: dict) -> tuple[SceneData, Callable[[], None]]:
    """The scene opener for a scene that travels inside the SCENE message: {"arrays": {...}, "meta": {...}}."""
    require(payload, ("arrays", "meta"), "inline scene")
    return SceneData.from_arrays(payload["arrays"], payload["meta"]), lambda: None


def default_tracer_factory(scene: SceneData, settings: RenderSettings, bvh=None):
    from ..render.tracer import PathTracer  # imported here so that a host can choose another tracer without embreex

    return PathTracer(scene, settings, bvh=bvh)


def ring_neighbours(index: int, names: list[str]) -> list[str]:
    """[left, right] on a ring, without repeats (two actors are each other's only neighbour)."""
    n = len(names)
    if n < 2:
        return []
    left, right = names[(index - 1) % n], names[(index + 1) % n]
    return [left] if left == right else [left, right]


def torus_neighbours(index: int, names: list[str], columns: int) -> list[str]:
    """[left, right, up, down] on a 2-D torus of `columns` columns (len(names) must be a multiple of it)."""
    n = len(names)
    rows = n // columns
    if rows * columns != n or rows < 3 or columns < 3:
        raise ValueError(f"a torus of {n} actors needs at least 3 rows and 3 columns of {columns}")
    r, c = divmod(index, columns)
    return [names[r * columns + (c - 1) % columns], names[r * columns + (c + 1) % columns],
            names[((r - 1) % rows) * columns + c], names[((r + 1) % rows) * columns + c]]


def neighbour_table(names: list[str], topology: str = "auto") -> dict[str, list[str]]:
    """Each actor's neighbours, direction by direction. "auto" is a torus where the actors fill one with at least
    3 × 3 nodes as a near-square grid (4 neighbours: more victims within few hops), else a ring."""
    n = len(names)
    columns = 0
    if topology in ("auto", "torus"):
        columns = next((c for c in range(int(math.isqrt(n)), 2, -1) if n % c == 0 and n // c >= 3), 0)
        if topology == "torus" and not columns:
            raise ValueError(f"{n} actors do not fill a torus of at least 3 × 3")
    elif topology != "ring":
        raise ValueError(f"unknown topology {topology!r}: ring, torus or auto")
    if columns:
        return {name: torus_neighbours(i, names, columns) for i, name in enumerate(names)}
    return {name: ring_neighbours(i, names) for i, name in enumerate(names)}


class RenderingActor(Actor):
    def __init__(self, name: str, channels: dict, inbox: Callable[[float], bytes | None], *,
                 neighbours: list[str] = (), tracer_factory: TracerFactory = default_tracer_factory,
                 open_scene: SceneOpener = open_inline_scene, clock: Callable[[], float] = time.perf_counter):
        super().__init__(name, channels, inbox, clock=clock)
        self.neighbours = list(neighbours)
        self._tracer_factory = tracer_factory
        self._open_scene = open_scene
        self._scene: SceneData | None = None
        self._scene_hash: str | None = None
        self._geometry: str | None = None  # the digest of the geometry that the tracer's BVH was built for
        self._release_scene: Callable[[], None] = lambda: None
        self._settings: RenderSettings | None = None
        self._tracer = None
        self._tickets = 0
        self._sent_stats: tuple[int | None, dict] | None = None  # (frame, STATS) last sent, until the next SCENE
        self._owners: list[str] = []  # the frame's rasterizer owners, as its SCENE named them
        self._steal_deadline: int | None = None  # the timer that gives up the steal round in flight
        self._reset_frame()

    def announce_compiling(self) -> None:
        """Tell the master that this actor compiles the tracer before it reads its mail (see Master.on_compiling)."""
        self.send("master", M.COMPILING, {})

    # --- scene ---
    @method(M.SCENE)
    def on_scene(self, msg) -> None:
        self._start_clock()
        self._sent_stats = None
        try:
            p = require(msg.payload, ("render", "frame", "hash", "settings", "scene"), "SCENE")
            if not isinstance(p["hash"], str) or not is_int(p["frame"]):
                raise PayloadError("a SCENE needs a hash string and an integer frame")
            settings = settings_from_wire(p["settings"])
            groups = p.get("groups", {})
            if not isinstance(groups, dict):
                raise PayloadError(f"SCENE groups must map group names to digests, not {groups!r:.80}")
            owners = p.get("owners", [])
            if not isinstance(owners, list) or not all(isinstance(o, str) and o in self.channels for o in owners):
                raise PayloadError(f"SCENE owners must be names of actors this one has channels to: {owners!r:.80}")
        except PayloadError as err:
            return self._reject(msg, err)
        load = bvh = 0.0
        built = False
        geometry = groups.get("geometry")
        # The tracer whose BVH the new one may share: the scene is the same, or its geometry is.
        keep = self._tracer if p["hash"] == self._scene_hash or (
            geometry is not None and geometry == self._geometry) else None
        release_old = None
        try:
            if p["hash"] != self._scene_hash:
                t0 = self._clock()
                # Opened before the old scene is released, so that the host's opener keeps the parts both share.
                scene, release = self._open_scene(p["scene"])
                release_old, self._release_scene = self._release_scene, release
                self._scene, self._scene_hash, self._geometry = scene, p["hash"], geometry
                self._tracer = self._settings = None
                load = self._clock() - t0
            if self._tracer is None or settings != self._settings:
                self._tracer = None
                t0 = self._clock()
                if keep is None:
                    self._tracer = self._tracer_factory(self._scene, settings)
                else:
                    self._tracer = self._tracer_factory(self._scene, settings, bvh=keep)
                built = keep is None
                self._settings = settings
                bvh = self._clock() - t0
        except Exception as err:  # noqa: BLE001 - any failure to load is this frame's fatal error, reported
            keep = None
            self._drop_scene()
            return self._fatal(msg, p["frame"], f"cannot load scene {p['hash'][:12]}: {err!r}")
        finally:
            keep = None  # the old scene's arrays must have no user left when it is released
            if release_old is not None:
                release_old()
        self._owners = owners
        self._time["load"] += load
        self._time["bvh"] += bvh
        self.send("master", M.HELLO, {"render": p["render"], "hash": p["hash"], "load": load, "bvh": bvh,
                                      "bvh_built": built})

    def _drop_scene(self) -> None:
        self._tracer = self._scene = self._scene_hash = self._settings = self._geometry = None
        release, self._release_scene = self._release_scene, lambda: None
        release()

    # --- rays ---
    @method(M.RAY)
    def on_ray(self, msg) -> None:
        self._start_clock()
        try:
            unit = unit_from_wire(msg.payload)
        except PayloadError as err:
            return self._reject(msg, err)
        if self._tracer is None:
            return self._fatal(msg, unit.frame, f"RAY unit {unit.unit_id} arrived before any SCENE")
        try:
            check_unit_within(unit, self._settings)
        except PayloadError as err:
            return self._reject(msg, err)
        t0, cpu0 = self._clock(), time.process_time()
        try:
            tile: TileResult = self._tracer.trace(unit)
        except Exception as err:  # noqa: BLE001 - a unit that cannot be traced fails the frame, reported
            return self._fatal(msg, unit.frame, f"tracing unit {unit.unit_id} failed: {err!r}")
        self._time["trace"] += self._clock() - t0
        self._cpu_trace += time.process_time() - cpu0
        self._units += 1
        self._paths += unit.paths
        self._rays += int(tile.rays)
        owner = owner_of(unit, self._settings.width, self._settings.height, self._owners, self._lost)
        self.send(owner, M.TILE, tile_to_wire(tile))

    # --- load balancing ---
    @method(M.END_OF_FRAME)
    def on_end_of_frame(self, msg) -> None:
        self._start_clock()
        t0 = self._clock()
        try:
            p = require(msg.payload, ("frame", "round", "steal", "hops", "lost"), "END_OF_FRAME")
            if not isinstance(p["lost"], list) or not all(isinstance(n, str) for n in p["lost"]) or \
                    not isinstance(p["hops"], int) or not is_int(p["frame"]) or not is_int(p["round"]) or \
                    not isinstance(p["steal"], bool):
                raise PayloadError("END_OF_FRAME needs an integer hop budget and a list of lost actor names")
        except PayloadError as err:
            return self._reject(msg, err)
        current = None if self._eof is None else (self._eof["frame"], self._eof["round"])
        if current is not None and p["frame"] == current[0] and p["round"] < current[1]:
            return  # a round that a newer one has replaced (a re-arm or retry queued before it came)
        if p.get("abandon") is not None:
            if self._steal_pending and p["abandon"] == self._ticket and (p["frame"], p["round"]) == current:
                self._finish_steal_round()  # a STEAL or its answer was lost; a late answer is still honoured
            return
        if p.get("remind") and (p["frame"], p["round"]) == current:
            self._asked = None  # the master has not had this round's request: ask again once there is no work
        if p.get("retry"):
            if self._steal_pending or (p["frame"], p["round"]) != current:
                return  # a retry of a frame that has ended, or one overtaken by a round in flight
            self._steal_retries += 1
            p = self._eof
        elif (p["frame"], p["round"]) != current:
            self._retry_delay = 0.0
        self._eof = p
        self._lost.update(p["lost"])
        # A newer round (the master saw an actor die) abandons the steal round in flight: its STEAL may have gone
        # through the dead actor and will never be answered. Late answers are still honoured (see on_transfer).
        self._steal_pending = 0
        self._start_steal_round()
        self._time["transfer"] += self._clock() - t0

    def _start_steal_round(self) -> None:
        targets = [(d, n) for d, n in enumerate(self.neighbours) if n not in self._lost] if self._eof["steal"] else []
        if not targets:
            return self._finish_steal_round()
        self._tickets += 1
        self._ticket = self._tickets
        self._steal_pending = len(targets)
        # Every answer comes within a few units' time (a victim answers between two units, each relay adds one):
        # past that, a STEAL or TRANSFER was lost, and waiting on it would hold the frame up.
        mean_unit = self._time["trace"] / self._units if self._units else STEAL_RETRY_FIRST
        self._forget_steal_deadline()
        self._steal_deadline = self.send_later(
            max(STEAL_TIMEOUT_FLOOR, STEAL_TIMEOUT_FACTOR * (self._eof["hops"] + 1) * mean_unit), M.END_OF_FRAME,
            {**self._eof, "abandon": self._ticket})
        for direction, neighbour in targets:
            self.send(neighbour, M.STEAL, {"thief": self.name, "frame": self._eof["frame"], "ticket": self._ticket,
                                           "hops": self._eof["hops"], "direction": direction,
                                           "lost": sorted(self._lost), "path_seconds": self._path_seconds()})
            self._steals_sent += 1

    def _forget_steal_deadline(self) -> None:
        if self._steal_deadline is not None:
            self.cancel_later(self._steal_deadline)
            self._steal_deadline = None

    def _finish_steal_round(self) -> None:
        self._steal_pending = 0
        self._forget_steal_deadline()
        if self.mailbox.count(M.RAY):
            self._retry_delay = 0.0
            self.send("self", M.END_OF_FRAME, self._eof)  # runs after the stolen work: steal again then
            return
        frame_round = (self._eof["frame"], self._eof["round"])
        if self._asked != frame_round:
            self._asked = frame_round
            request = {"frame": frame_round[0], "round": frame_round[1]}
            for owner in self._owners:
                if owner not in self._lost:
                    self.send(owner, M.TERMINATE_REQUEST, request)
            self.send("master", M.TERMINATE_REQUEST, request)
        if self._eof["steal"] and any(n not in self._lost for n in self.neighbours):
            mean_unit = self._time["trace"] / self._units if self._units else STEAL_RETRY_FIRST
            self._retry_delay = min(STEAL_RETRY_CAP, 2.0 * self._retry_delay if self._retry_delay else mean_unit)
            self.send_later(self._retry_delay, M.END_OF_FRAME, {**self._eof, "retry": True})

    @method(M.STEAL)
    def on_steal(self, msg) -> None:
        self._start_clock()
        t0 = self._clock()
        try:
            p = require(msg.payload, ("thief", "frame", "ticket", "hops", "direction"), "STEAL")
            lost = p.get("lost", [])
            if not isinstance(p["thief"], str) or p["thief"] not in self.channels or not isinstance(p["hops"], int) \
                    or not isinstance(p["direction"], int) or not isinstance(lost, list) or \
                    not all(isinstance(n, str) for n in lost):
                raise PayloadError(f"STEAL from an unknown thief or with a malformed hop budget: {p!r:.120}")
        except PayloadError as err:
            return self._reject(msg, err)
        thief, direction = p["thief"], p["direction"]
        # STEAL outranks END_OF_FRAME, so the thief may know of a lost actor before this actor does.
        self._lost.update(p.get("lost", ()))
        spare = self.mailbox.count(M.RAY)
        # Shared evenly between this actor, this thief and every thief whose STEAL waits here too: halving for each
        # in turn would leave the first one most of a straggler's queue to trace alone.
        share = max(1, int(spare / (2 + self.mailbox.count(M.STEAL)) + 0.5)) if spare >= 2 else 0
        if spare == 1:
            # The last queued unit goes only to a thief whose paths take less than half this actor's time (this
            # actor is a slower or busier host), which will finish it sooner.
            theirs, mine = p.get("path_seconds"), self._path_seconds()
            share = int(isinstance(theirs, float) and mine is not None and 0 < SLOW_VICTIM_FACTOR * theirs < mine)
        if share:
            units = [m.payload for m in self.mailbox.take(M.RAY, share)]
            self.send(thief, M.TRANSFER, {"frame": p["frame"], "ticket": p["ticket"], "units": units})
            self._steals_served += 1
            self._units_out += len(units)
        else:
            onward = self.neighbours[direction] if 0 <= direction < len(self.neighbours) else None
            if p["hops"] > 0 and onward not in (None, thief, self.name) and onward not in self._lost:
                self.send(onward, M.STEAL, {**p, "hops": p["hops"] - 1})
                self._steals_relayed += 1
            else:
                self.send(thief, M.TRANSFER, {"frame": p["frame"], "ticket": p["ticket"], "units": []})
        self._time["transfer"] += self._clock() - t0

    @method(M.TRANSFER)
    def on_transfer(self, msg) -> None:
        self._start_clock()
        t0 = self._clock()
        try:
            p = require(msg.payload, ("frame", "ticket", "units"), "TRANSFER")
            if not isinstance(p["units"], list) or not is_int(p["ticket"]):
                raise PayloadError(f"TRANSFER units must be a list, not {type(p['units']).__name__}")
            units = [unit_from_wire(u) for u in p["units"]]
        except PayloadError as err:
            return self._reject(msg, err)
        for unit in units:
            self.send("self", M.RAY, unit_to_wire(unit))
        self._units_in += len(units)
        if p["ticket"] == self._ticket and self._steal_pending:
            self._steal_pending -= 1
            if not self._steal_pending:
                self._finish_steal_round()
        elif units and self._eof is not None and not self._steal_pending:
            # An answer to an abandoned round brought work after this actor had asked to terminate: ask again
            # once that work is done.
            self.send("self", M.END_OF_FRAME, self._eof)
        self._time["transfer"] += self._clock() - t0

    # --- end of frame ---
    @method(M.TERMINATE_ACK)
    def on_terminate_ack(self, msg) -> None:
        frame = msg.payload.get("frame") if isinstance(msg.payload, dict) else None
        if self._sent_stats is None or not is_int(frame) or self._sent_stats[0] != frame:
            self._sent_stats = (frame if is_int(frame) else None, self.frame_stats(frame))
            self._reset_frame()
        # Again for a repeated TERMINATE_ACK (the master had not got them): the frame's counters, not the reset ones.
        self.send("master", M.STATS, self._sent_stats[1])

    @method(M.SHUTDOWN)
    def on_shutdown(self, msg) -> None:
        self._drop_scene()
        self.stop()

    def frame_stats(self, frame: int | None) -> dict:
        """This frame's counters: units done, steals, messages by type, seconds by phase (load, bvh, trace,
        transfer, idle; idle is the frame's wall time here less the other phases), and CPU seconds of this process
        (all threads) in tracing and in all, which stay meaningful on a machine that other work shares."""
        wall = self._clock() - self._started if self._started is not None else 0.0
        cpu = time.process_time() - self._cpu_started if self._started is not None else 0.0
        times = dict(self._time)
        times["idle"] = max(0.0, wall - sum(times.values()))
        messages = {str(k): int(v) for k, v in (self.counters - self._counters_at_start).items()}
        return {"actor": self.name, "frame": frame, "units": self._units, "rays": self._rays,
                "steals_sent": self._steals_sent, "steals_served": self._steals_served,
                "steals_relayed": self._steals_relayed, "steal_retries": self._steal_retries,
                "units_in": self._units_in, "units_out": self._units_out,
                "bad_messages": self._bad, "messages": messages, "time": times, "wall": wall,
                "cpu": {"trace": self._cpu_trace, "total": cpu}}

    # --- helpers ---
    def _reset_frame(self) -> None:
        self._started: float | None = None
        self._time = {phase: 0.0 for phase in PHASES if phase != "idle"}
        self._units = self._rays = self._bad = self._paths = 0
        self._cpu_trace = 0.0
        self._steals_sent = self._steals_served = self._steals_relayed = self._units_in = self._units_out = 0
        self._steal_retries = 0
        self._retry_delay = 0.0
        self._asked: tuple[int, int] | None = None  # the (frame, round) this actor has asked to terminate in
        self._eof: dict | None = None
        self._lost: set[str] = set()
        self._ticket = 0
        self._steal_pending = 0
        self._forget_steal_deadline()
        self._counters_at_start = Counter(self.counters)

    def _path_seconds(self) -> float | None:
        """This frame's mean trace time per path (pixel sample) here, None before the first unit."""
        return self._time["trace"] / self._paths if self._paths else None

    def _start_clock(self) -> None:
        if self._started is None:
            self._started = self._clock()
            self._cpu_started = time.process_time()

    def _reject(self, msg, err: Exception) -> None:
        """A malformed message: logged, counted and reported; the actor carries on."""
        self._bad += 1
        log.warning("%s: rejected a %s from %s: %s", self.name, msg.type.name, msg.sender, err)
        self.send("master", M.ERROR, {"actor": self.name, "type": msg.type.name, "error": str(err), "fatal": False})

    def _fatal(self, msg, frame: int, error: str) -> None:
        """A failure that the frame cannot survive (it would hang or lose a unit): the master fails the render."""
        log.error("%s: %s", self.name, error)
        self.send("master", M.ERROR, {"actor": self.name, "type": msg.type.name, "error": error, "fatal": True,
                                      "frame": frame})
