"""The simulated engine: the unchanged master and rendering actors on a virtual clock, at any number of actors.

    calibration = ...  # simulated_calibration: measured on this machine for one scene
    with SimulatedEngine(256, calibration, network=LAN, speeds={"actor-7": 0.25}) as engine:
        result = engine.render(scene, RenderSettings(640, 480, spp=1024))
        result.trace_seconds, result.losses  # virtual seconds; where the actors' time went

Every actor is a `simulated_events.Host` with its own clock; the hosts exchange the actors' real wire bytes over
a `Network` of per-host links. What a handler costs comes from measurements (`simulated_costs`): a unit's trace
takes that unit's measured cost divided by its actor's relative speed (`VirtualTracer`, which traces nothing), and
every message costs its receiver and its sender their measured CPU, so the master saturates as a real one does.
Scene set-up is modelled from measurements too: each actor fetches the scene's bytes (from the master, one copy
after the other, or, with `scene_distribution="tree"`, from the actor above it in a binary tree of copies), loads
it and builds its BVH.

Each render is a cold start (a fresh troupe, the clock at zero); a frame's `trace_seconds` run from the first RAY
to the last TILE and request in, as on the other engines, and `setup_seconds` before it. An actor can be lost
mid-frame with `kill()` (from an `on_tile` callback, say): it stops at once, and the master hears of it
`loss_detection` seconds later, as from a real engine's liveness check. `TROUPE_FAULTS` injects its faults as on
the other engines, on the virtual clock (a killed actor dies where its process would exit).

`owners=k` (k > 1) adds k rasterizer owners (`tile_owner.TileOwner`), each a host of its own that costs what the
master's handlers cost (taking in a TILE is the same work there); with one, the master sums the tiles, as before.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

from troupe.protocol import MessageType

from ..frame.master import (DEFAULT_HOPS, SAMPLES_PER_UNIT, SILENCE_FLOOR, TILE_SIZE, Master, RenderCancelled,
                            RenderFailed, RoundPlanner, frame_units)
from ..frame.ownership import owner_names
from ..frame.payloads import scene_digest
from ..frame.rasterizer import Rasterizer
from ..frame.rendering_actor import RenderingActor, neighbour_table
from ..frame.tile_owner import TileOwner
from ..render.work import RenderSettings, TileResult, WorkUnit
from ..scene.scene_data import SceneData
from .engine import load_object
from .faults import Faults
from ..frame.result import RenderResult
from .simulated_costs import Calibration
from .simulated_events import LAN, EventQueue, Host, Links, Network, NetworkChannel
from .simulated_tracer import TileKey, VirtualTracer

M = MessageType

SCENE_DISTRIBUTIONS = ("master", "tree")
# What an actor does while tracing, besides tracing: these types' CPU is its per-message overhead.
_TRACING_MESSAGES = ("RAY", "TILE", "STEAL", "TRANSFER", "END_OF_FRAME", "TERMINATE_REQUEST", "ERROR", "bad")
LOSSES = ("trace", "messages", "startup", "stealing", "barrier", "master_queue")
# How often, on the virtual clock, the master is ticked while events run (its reminders and re-issues).
TICK_INTERVAL = 0.1


@dataclass
class SimulatedResult(RenderResult):
    """A RenderResult in virtual seconds, with what only a simulation can see.

    `losses`: the actors' time in the tracing phase (actors × trace_seconds) as fractions that sum to 1: tracing
    ("trace"), their CPU for messages ("messages"), waiting for a first unit ("startup"), waiting mid-frame for
    stolen work ("stealing"), idle after their last tile, or with no unit at all, while others still trace
    ("barrier"), and idle while the master takes in the last tiles and requests ("master_queue")."""

    setup_seconds: float = 0.0  # the render's start to the first RAY: scene distribution, loading, BVH
    master_busy: float = 0.0  # the master's CPU seconds in the tracing phase
    owner_busy: float = 0.0  # the busiest rasterizer owner's CPU seconds over the render (0 without owners)
    # The master's CPU charged over the whole render, and what its handlers really took in this process (without
    # a transport's): where the second is much the larger, the measured costs miss something at this scale.
    master_charged: float = 0.0
    master_real: float = 0.0
    losses: dict[str, float] = field(default_factory=dict)
    traced_by: dict[int, str] = field(default_factory=dict)  # unit id -> an actor that traced it
    wall_seconds: float = 0.0  # real time the simulation took



class _KilledByFaults(BaseException):
    """TROUPE_FAULTS' kill of a simulated actor: raised where a real process would exit, and out of every handler
    (it is no error of the actor's), to the simulation's loop, which loses the actor."""

    def __init__(self, actor: str):
        super().__init__(actor)
        self.actor = actor


def _faulty(faults: Faults, host: Host, channels: dict, inbox):
    """The host's channels and inbox under TROUPE_FAULTS, on its virtual clock."""

    def exit_(code: int) -> None:
        raise _KilledByFaults(host.name)

    endpoint = faults.endpoint(host.name, clock=host.clock, exit=exit_)
    return endpoint.wrap(channels), endpoint.inbox(inbox)


def ring_of(names: list[str], count: int) -> dict[str, list[str]]:
    """Each actor's `count` neighbours on a ring, at offsets -1, +1, -2, +2, ...: direction d relays along the
    same offset, so a steal in that direction walks the ring in steps of that size."""
    if count < 2 or count % 2:
        raise ValueError(f"a ring has an even number of neighbours, at least 2, not {count}")
    n = len(names)
    offsets = [sign * step for step in range(1, count // 2 + 1) for sign in (-1, 1)]
    table = {}
    for i, name in enumerate(names):
        seen = []
        for offset in offsets:
            other = names[(i + offset) % n]
            if other != name and other not in seen:
                seen.append(other)
        table[name] = seen
    return table


def scene_arrivals(names: list[str], scene_bytes: int, network: Network, distribution: str) -> dict[str, float]:
    """When each actor holds the scene's bytes, from time 0: fetched from the master one copy after another, or
    down a binary tree where each actor sends on to its two children once it holds the scene."""
    copy = scene_bytes / network.bandwidth
    if distribution == "master":
        return {name: network.latency + (i + 1) * copy for i, name in enumerate(names)}
    if distribution != "tree":
        raise ValueError(f"unknown scene distribution {distribution!r}: {', '.join(SCENE_DISTRIBUTIONS)}")
    arrivals: dict[str, float] = {}
    for i, name in enumerate(names):
        # The master is the tree's root with the first actor its only child; actor i's parent is (i - 1) // 2.
        parent = arrivals[names[(i - 1) // 2]] if i else 0.0
        child = 1 if i == 0 or i % 2 else 2  # the second child's copy leaves after the first's
        arrivals[name] = parent + network.latency + child * copy
    return arrivals


class SimulatedEngine:
    """Rendering actors on a virtual clock. See the module docstring.

    `speeds`: an actor's relative speed (1 is the calibration machine; 0.25 is four times slower), by name.
    `topology`: "ring", "torus" or "auto" as on the other engines, or an even number of ring neighbours.
    `tracer`: a tracer spec ("module:Name") whose tiles the actors return for units the calibration did not
    record (a test double); by default those tiles are zero. `recorded`: tiles from a calibration run.
    `spread`: the master deals its blocks in `spread_over_image` order. `silence_floor`: as the local engine's,
    on the virtual clock.
    """

    def __init__(self, actors: int, calibration: Calibration, *, network: Network = LAN,
                 speeds: dict[str, float] | None = None, topology: str | int = "auto", hops: int = DEFAULT_HOPS,
                 tracer: str | None = None, recorded: dict[TileKey, TileResult] | None = None,
                 scene_distribution: str = "master", loss_detection: float = 1.0, spread: bool = True,
                 silence_floor: float = SILENCE_FLOOR, owners: int = 1):
        if actors < 1 or owners < 1:
            raise ValueError(f"actors and owners must be at least 1, not {actors} and {owners}")
        if scene_distribution not in SCENE_DISTRIBUTIONS:
            raise ValueError(f"unknown scene distribution {scene_distribution!r}: {', '.join(SCENE_DISTRIBUTIONS)}")
        self.actors, self.owners, self.calibration, self.network = actors, owners, calibration, network
        self.speeds = dict(speeds or {})
        unknown = set(self.speeds) - set(self.names())
        if unknown:
            raise ValueError(f"speeds name actors that do not exist: {', '.join(sorted(unknown))}")
        self.topology, self.hops, self.silence_floor = topology, hops, silence_floor
        self.tracer = load_object(tracer) if tracer else None
        self.recorded = recorded or {}
        self.scene_distribution, self.loss_detection, self.spread = scene_distribution, loss_detection, spread
        self.unit_costs = calibration.unit_costs()
        self._events: EventQueue | None = None
        self._hosts: dict[str, Host] = {}
        self._tracers: dict[str, VirtualTracer] = {}
        self._next_unit = 0
        self._renders = 0
        self._cancelled = False

    def __enter__(self) -> SimulatedEngine:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        """Drop the troupe of the last render (nothing runs outside a render)."""
        self._events, self._hosts, self._tracers = None, {}, {}

    def start(self) -> None:
        """Nothing to start ahead: each render builds a fresh troupe on its virtual clock."""

    def names(self) -> list[str]:
        return [f"actor-{i}" for i in range(self.actors)]

    def owner_names(self) -> list[str]:
        return owner_names(self.owners)

    def cancel(self) -> None:
        """Stop the render in progress (from an `on_tile` callback or another thread): it raises RenderCancelled
        before the next simulated event."""
        self._cancelled = True

    def send_raw(self, actor: str, data: bytes) -> None:
        """Put raw bytes into an actor's inbox now, during a render (for tests of an actor's robustness)."""
        self._hosts[actor].deliver(data)

    def kill(self, actor: str) -> None:
        """Lose `actor` now, during a render: it stops and drops its mail; the master hears of it
        `loss_detection` seconds later."""
        host = self._hosts[actor]
        if not host.alive:
            return
        host.kill()
        master_host = self._hosts["master"]

        def detected() -> None:  # as a real engine's liveness check, between two of the master's messages
            master_host.t = max(master_host.t, self._events.now)
            self._events.running = master_host
            master_host.actor.lose(actor, "killed in simulation")

        self._events.at(max(master_host.t, self._events.now) + self.loss_detection, detected)

    # --- rendering ---
    def render(self, scene: SceneData, settings: RenderSettings, *, steal: bool = True, frame: int = 0,
               on_tile: Callable[[TileResult, Rasterizer], None] | None = None, tile: int = TILE_SIZE,
               samples_per_unit: int = SAMPLES_PER_UNIT, units: list[WorkUnit] | None = None,
               planner: RoundPlanner | None = None,
               on_progress: Callable[[Master], None] | None = None) -> SimulatedResult:
        """Render one frame in virtual time, as `LocalEngine.render` does (`units` and `planner` too). Raises
        RenderFailed when the master fails the frame or the simulation runs out of events before the frame is done."""
        wall = time.perf_counter()
        self._cancelled = False
        arrays, meta = scene.to_arrays()
        digest = scene_digest(arrays, meta)
        if planner is not None:
            units = planner.first_round()
        units = frame_units(settings, frame, self._next_unit, tile, samples_per_unit, units)
        self._next_unit += len(units)
        self._renders += 1
        events = self._events = EventQueue()
        self._tracers = {}
        master = self._build_troupe(scene, settings)
        events.running = self._hosts["master"]
        master.start(render_id=self._renders, frame=frame, actors=self.names(), settings=settings,
                     scene_hash=digest, scene={"digest": digest}, units=units, steal=steal, hops=self.hops,
                     on_tile=on_tile, spread=self.spread, planner=planner, owners=self.owner_names(),
                     on_progress=on_progress)
        ticking, ticked = None, events.now
        while master.phase not in ("done", "failed"):
            if self._cancelled:
                raise RenderCancelled(f"frame {frame} was cancelled")
            try:
                if not events.run_next() and not self._wait_for_silence(master):
                    raise RenderFailed(f"frame {frame}: the simulation ran out of events in phase {master.phase}")
            except _KilledByFaults as killed:  # TROUPE_FAULTS' kill: the actor dies before its TILE leaves
                self.kill(killed.actor)
            if master.idle_since is not None and master.idle_since != ticking:
                ticking = master.idle_since
                self._tick_after_grace(master)
            if events.now - ticked >= TICK_INTERVAL:  # as the other engines tick it between messages
                ticked = events.now
                self._hosts["master"].t = max(self._hosts["master"].t, events.now)
                events.running = self._hosts["master"]
                master.tick()
        if master.failure is not None:
            if master.callback_error is not None:
                raise master.callback_error
            raise RenderFailed(f"frame {frame} failed: {master.failure}")
        self._next_unit = max(self._next_unit, master.next_unit_id)
        result = self._result(master, settings, time.perf_counter() - wall)
        result.adaptive = planner.result(master.rasterizer) if planner is not None else None
        return result

    def _wait_for_silence(self, master: Master) -> bool:
        """Nothing is left to happen, yet the frame is not done (a message was lost): let the silence limit pass
        on the master's clock and do what a real engine's liveness check then does, stopping the actor that the
        master names as silent. False when that changes nothing either."""
        host = self._hosts["master"]
        host.t = self._events.now = max(host.t, self._events.now) + master.silence_limit(self.silence_floor)
        self._events.running = host
        master.tick()
        for name in master.silent(self.silence_floor):
            self.kill(name)
        return self._events.pending > 0 or master.phase in ("done", "failed")

    def _tick_after_grace(self, master: Master) -> None:
        """Every actor has asked to terminate with units missing: tick the master, as the other engines do between
        messages, once its grace period is over (it re-issues them if no TILE came meanwhile)."""
        host = self._hosts["master"]

        def tick() -> None:
            host.t = max(host.t, self._events.now)
            self._events.running = host
            master.tick()

        self._events.at(max(self._events.now, master.idle_since + master.missing_grace), tick)

    def _build_troupe(self, scene: SceneData, settings: RenderSettings) -> Master:
        events, names = self._events, self.names()
        links = Links(events, self.network)
        self._hosts = {"master": Host("master", events, self.calibration.master)}
        for name in names:
            self._hosts[name] = Host(name, events, self.calibration.actor, self.speeds.get(name, 1.0))
        for name in self.owner_names():
            self._hosts[name] = Host(name, events, self.calibration.master)
        channels = {name: NetworkChannel(host, links) for name, host in self._hosts.items()}
        faults = Faults.from_environment()
        if faults is not None:
            faults.announce()
        if isinstance(self.topology, int):
            table = ring_of(names, self.topology)
        else:
            table = neighbour_table(names, self.topology)
        arrivals = scene_arrivals(names, self.calibration.setup.scene_bytes, self.network,
                                  self.scene_distribution)
        for name in names:
            host = self._hosts[name]
            own, inbox = {k: v for k, v in channels.items() if k != name}, host.inbox
            if faults is not None:
                own, inbox = _faulty(faults, host, own, inbox)
            actor = RenderingActor(name, own, inbox, neighbours=table[name],
                                   tracer_factory=self._tracer_factory(host),
                                   open_scene=self._scene_opener(host, scene, arrivals[name]), clock=host.clock)
            actor.peers.update(own)
            host.actor = actor
        for name in self.owner_names():
            host = self._hosts[name]
            own, inbox = {"master": channels["master"]}, host.inbox
            if faults is not None:
                own, inbox = _faulty(faults, host, own, inbox)
            host.actor = TileOwner(name, own, inbox, clock=host.clock)
        master_host = self._hosts["master"]
        master_channels = {n: channels[n] for n in names + self.owner_names()}
        master_inbox = master_host.inbox
        if faults is not None:
            master_channels, master_inbox = _faulty(faults, master_host, master_channels, master_inbox)
        master = Master(master_channels, master_inbox, clock=master_host.clock)
        master_host.actor = master
        return master

    def _scene_opener(self, host: Host, scene: SceneData, arrival: float):
        setup = self.calibration.setup

        def open_scene(handle: dict):
            host.t = max(host.t, arrival)  # waiting for the bytes: no CPU
            host.charge(setup.load_seconds, "load")
            return scene, lambda: None

        return open_scene

    def _tracer_factory(self, host: Host):
        def build(scene: SceneData, settings: RenderSettings, bvh=None) -> VirtualTracer:
            if bvh is None:
                host.charge(self.calibration.setup.bvh_seconds, "bvh")
            inner = self.tracer(scene, settings) if self.tracer is not None else None
            tracer = self._tracers[host.name] = VirtualTracer(host, self.unit_costs, settings, self.recorded, inner)
            return tracer

        return build

    def _result(self, master: Master, settings: RenderSettings, wall: float) -> SimulatedResult:
        frame_image = master.image()
        master_host = self._hosts["master"]
        tracing = ("TILE", "RAY", "END_OF_FRAME", "TERMINATE_REQUEST", "ERROR")
        return SimulatedResult(
            image=frame_image.image, even=frame_image.even, odd=frame_image.odd, settings=settings,
            actors=len(master.live), seconds=master_host.t, trace_seconds=master.trace_seconds,
            actor_stats=dict(master.stats), duplicates=master.duplicates, reissued=master.reissued,
            lost=list(master.lost), nonfinite=master.rasterizer.nonfinite, albedo=frame_image.albedo,
            normal=frame_image.normal, bvh_built=master.bvh_built, setup_seconds=master.trace_started,
            master_busy=sum(master_host.spent[k] for k in tracing), master_charged=sum(master_host.spent.values()),
            master_real=master_host.real_seconds, losses=self._losses(master),
            owner_busy=max((sum(self._hosts[o].spent.values()) for o in self.owner_names()), default=0.0),
            traced_by={u: name for name, tracer in self._tracers.items() for u in tracer.traced}, wall_seconds=wall)

    def _losses(self, master: Master) -> dict[str, float]:
        start, end = master.trace_started, master.trace_ended
        hosts = [self._hosts[name] for name in master.live]
        last_tile = max((h.last_tile for h in hosts if h.last_tile is not None), default=end)
        totals = dict.fromkeys(LOSSES, 0.0)
        for h in hosts:
            # An actor that never got a unit (more actors than units) idles the whole frame for want of work: that
            # is the barrier's loss in full, not a slow start.
            first = h.first_ray if h.first_ray is not None else start
            last = h.last_tile if h.last_tile is not None else first
            totals["trace"] += h.spent["trace"]
            totals["messages"] += sum(h.spent[k] for k in _TRACING_MESSAGES)
            totals["startup"] += first - start
            totals["barrier"] += max(0.0, last_tile - last)
            totals["master_queue"] += end - last_tile
        whole = len(hosts) * (end - start)
        totals["stealing"] = max(0.0, whole - sum(totals.values()))
        return {k: v / whole for k, v in totals.items()} if whole > 0 else totals
