"""Measuring what the simulated engine charges, on this machine.

- `measure_message_costs`: the real master and rendering actors run frames of the protocol in this process, on one
  core, in a random interleaving, with tracers that return zero tiles at once; every decode, every handler and
  every send is timed, and each message type's cost is fitted as a fixed part plus a part per byte.
- `measure_local_transport`: the CPU the local engine's queues and pipes cost per message at each end.
- `measure_setup`: the scene's wire size, the time to decode and load it, and to build its tracer (the BVH).
- `measure_unit_overhead`: a unit's fixed cost, from units of the same pixels traced at two sample counts, and
  how well that line predicts a third.
- `record_units`: a real engine's render with each unit's (unit, seconds) and tile, as the calibration records.
"""
from __future__ import annotations

import contextlib
import multiprocessing as mp
import os
import random
import statistics
import struct
import time
from collections import defaultdict, deque
from dataclasses import dataclass

import numpy as np

from troupe.protocol import PRIORITY, Actor, Message, MessageType, decode, encode

from ..frame.master import Master, plan_frame
from ..frame.payloads import tile_to_wire
from ..frame.rendering_actor import RenderingActor, neighbour_table
from ..render.work import RenderSettings, TileResult, WorkUnit
from ..scene.scene_data import SceneData
from .pipes import PipeReader, PipeWriter, Post
from .simulated_costs import LinearCost, MessageCosts, SetupCosts
from .simulated_tracer import ZeroTileTracer, tile_key

M = MessageType
_TYPE_BY_PRIORITY = {PRIORITY[t]: t for t in (M.TRANSFER, M.STEAL, M.SCENE, M.RAY, M.END_OF_FRAME,
                                              M.TERMINATE_ACK)}


@contextlib.contextmanager
def one_core(core: int | None = None):
    """Pin this process to one core while measuring (the last one unless given), then let it go again."""
    before = os.sched_getaffinity(0)
    os.sched_setaffinity(0, {max(before) if core is None else core})
    try:
        yield
    finally:
        os.sched_setaffinity(0, before)


def fit_linear(samples: list[tuple[int, float]]) -> LinearCost:
    """A fixed cost plus a cost per byte through the median time of each message size (medians: a collection
    or a scheduler tick inside one sample must not move the fit)."""
    by_size: dict[int, list[float]] = defaultdict(list)
    for nbytes, seconds in samples:
        by_size[nbytes].append(seconds)
    sizes = np.array(sorted(by_size), float)
    medians = np.array([statistics.median(by_size[int(s)]) for s in sizes])
    if len(sizes) < 2 or sizes.max() < 1.5 * sizes.min():
        return LinearCost(statistics.median(s for _, s in samples))
    weights = np.sqrt([len(by_size[int(s)]) for s in sizes])
    per_byte, fixed = np.polyfit(sizes, medians, 1, w=weights)
    per_byte = max(0.0, float(per_byte))
    return LinearCost(max(0.0, float(np.average(medians - per_byte * sizes, weights=weights))), per_byte)


def measure_send_cost(repeats: int = 400) -> LinearCost:
    """`Actor.send` of a RAY and of TILEs of three sizes to a channel that drops the bytes: encoding."""

    class Drop:
        def send_bytes(self, data: bytes) -> None:
            self.last = len(data)

    drop = Drop()
    actor = Actor("probe", {"drop": drop}, lambda timeout: None)
    payloads = [(M.RAY, [0, 0, 0, 0, 32, 32, 0, 16])]
    for side in (8, 16, 32):
        zero = np.zeros((side, side, 3), np.float32)
        payloads.append((M.TILE, tile_to_wire(TileResult(WorkUnit(0, 0, 0, 0, side, side, 0, 16), zero, zero))))
    samples = []
    for kind, payload in payloads:
        for _ in range(repeats):
            t0 = time.perf_counter()
            actor.send("drop", kind, payload)
            samples.append((drop.last, time.perf_counter() - t0))
    return fit_linear(samples)


class _Harness:
    """A master and rendering actors in this process whose messages wait in per-receiver queues until the
    harness delivers them, one at a time, in a random order; it times each decode and each handler."""

    def __init__(self, actors: int, settings: RenderSettings, send: LinearCost, seed: int):
        self.queues: dict[str, deque[bytes]] = defaultdict(deque)
        self.armed: dict[str, bytes | None] = defaultdict(lambda: None)
        self.sent: list[int] = []
        self.send_cost, self.random, self.settings = send, random.Random(seed), settings
        names = [f"actor-{i}" for i in range(actors)]
        channels = {n: self._channel(n) for n in ["master", *names]}
        table = neighbour_table(names)
        self.actors = {n: RenderingActor(n, {k: c for k, c in channels.items() if k != n}, self._inbox(n),
                                         neighbours=table[n], tracer_factory=ZeroTileTracer,
                                         open_scene=lambda payload: (None, lambda: None)) for n in names}
        for actor in self.actors.values():
            actor.peers.update(channels)
        self.master = Master({n: channels[n] for n in names}, self._inbox("master"))
        self.decode: dict[str, list] = defaultdict(list)  # type -> [(bytes, seconds)]
        self.handle: dict[tuple[str, str], list] = defaultdict(list)  # (master|actor, type) -> [(bytes, s)]

    def _channel(self, name: str):
        harness = self

        class Channel:
            def send_bytes(self, data: bytes) -> None:
                harness.sent.append(len(data))
                harness.queues[name].append(data)

        return Channel()

    def _inbox(self, name: str):
        def inbox(timeout: float) -> bytes | None:
            data, self.armed[name] = self.armed[name], None
            return data

        return inbox

    def frame(self, render_id: int, units: list[WorkUnit]) -> None:
        self.master.start(render_id=render_id, frame=0, actors=list(self.actors), settings=self.settings,
                          scene_hash=f"probe-{render_id}", scene={}, units=units)
        while self.master.phase not in ("done", "failed"):
            self._one()
        if self.master.failure:
            raise RuntimeError(f"the calibration frame failed: {self.master.failure}")

    def _one(self) -> None:
        waiting = [n for n, q in self.queues.items() if q]
        busy = [a for a in self.actors.values() if len(a.mailbox)]
        if not waiting and not busy:
            raise RuntimeError("the calibration frame stalled")
        if busy and (not waiting or self.random.random() < 0.5):
            return self._handle(self.random.choice(busy), None)
        name = self.random.choice(waiting)
        data = self.queues[name].popleft()
        kind = decode(data).type
        actor = self.master if name == "master" else self.actors[name]
        self.armed[name] = data
        t0 = time.perf_counter()
        actor.receive(0.0)
        self.decode[kind.name].append((len(data), time.perf_counter() - t0))
        # The message just delivered is the one handled next when it is alone on top of the mailbox: then its
        # handler's cost can be tied to its size. The master handles every message as it comes.
        if actor is self.master or (actor.mailbox.count(kind) == 1 and actor.mailbox.peek_priority() == PRIORITY[kind]):
            self._handle(actor, (kind, len(data)))

    def _handle(self, actor: Actor, known: tuple[MessageType, int] | None) -> None:
        kind, nbytes = known if known else (_TYPE_BY_PRIORITY[actor.mailbox.peek_priority()], None)
        self.sent.clear()
        t0 = time.perf_counter()
        actor.event_loop(counter=1)
        seconds = time.perf_counter() - t0 - sum(self.send_cost(n) for n in self.sent)
        role = "master" if actor is self.master else "actor"
        self.handle[role, kind.name].append((nbytes, seconds))


def measure_message_costs(actors: int = 6, frames: int = 6, seed: int = 0) -> tuple[MessageCosts, MessageCosts]:
    """The master's and a rendering actor's CPU per message on one core of this machine, without the
    transport. The frames use tiles of several sizes (a frame whose sides are no multiple of 32) and enough units
    for the actors to steal from one another."""
    settings = RenderSettings(200, 136, spp=32)
    units = plan_frame(settings, 0, tile=32, samples_per_unit=4)
    with one_core():
        send = measure_send_cost()
        harness = _Harness(actors, settings, send, seed)
        for render_id in range(1, frames + 1):
            harness.frame(render_id, units)
    costs = {}
    for role in ("master", "actor"):
        receive = {}
        for (who, kind), handled in harness.handle.items():
            if who != role:
                continue
            sized = [(n, s) for n, s in handled if n is not None]
            handler = fit_linear(sized) if sized else LinearCost(statistics.median(s for _, s in handled))
            receive[kind] = fit_linear(harness.decode[kind]) + handler
        costs[role] = MessageCosts(receive, send)
    return costs["master"], costs["actor"]


@dataclass(frozen=True)
class Transport:
    """A transport's CPU per message at each end: the master sending and receiving, an actor doing the same."""

    master_send: LinearCost
    master_receive: LinearCost
    actor_send: LinearCost
    actor_receive: LinearCost

    def to_json(self) -> dict:
        return {k: [v.fixed, v.per_byte] for k, v in vars(self).items()}


TRANSPORT_SIZES = (64, 24_730)  # a RAY, a 32² TILE


def _transport_peer(from_master, to_master, count: int) -> None:
    """The actor's end of `measure_local_transport`: take `count` messages of each size from its pipe, send as many
    back, and report the CPU of each."""
    writer = PipeWriter(to_master)
    post = Post([PipeReader(from_master, "master")], [writer])
    for size in TRANSPORT_SIZES:
        c0 = time.process_time()
        for _ in range(count):
            post.wait(60.0)
        c1 = time.process_time()
        writer.send_bytes(struct.pack("<d", (c1 - c0) / count))
        data = bytes(size)
        c0 = time.process_time()
        for _ in range(count):
            writer.send_bytes(data)
        cpu = (time.process_time() - c0) / count
        post.flush(time.monotonic() + 60.0)
        writer.send_bytes(struct.pack("<d", cpu))
    post.flush(time.monotonic() + 60.0)


def measure_local_transport(count: int = 1000) -> Transport:
    """The local engine's transport, as it uses it (`pipes.py`): the master writes wire bytes into an actor's pipe
    and waits on the actors' pipes for theirs, and the actor likewise. CPU seconds per message at each end, for a
    RAY's size and a TILE's."""
    context = mp.get_context("spawn")
    peer_reader, master_writer = context.Pipe(duplex=False)
    master_reader, peer_writer = context.Pipe(duplex=False)
    peer = context.Process(target=_transport_peer, args=(peer_reader, peer_writer, count), daemon=True)
    peer.start()
    peer_reader.close()
    peer_writer.close()
    writer = PipeWriter(master_writer)
    post = Post([PipeReader(master_reader, "actor")], [writer])
    sends, receives, actor_sends, actor_receives = [], [], [], []
    try:
        for size in TRANSPORT_SIZES:
            data = bytes(size)
            c0 = time.process_time()
            for _ in range(count):
                writer.send_bytes(data)
            post.flush(time.monotonic() + 60.0)
            sends.append((size, (time.process_time() - c0) / count))
            actor_receive = struct.unpack("<d", post.wait(60.0))[0]  # once the peer has them all
            c0 = time.process_time()
            for _ in range(count):
                post.wait(60.0)
            receives.append((size, (time.process_time() - c0) / count))
            actor_receives.append((size, actor_receive))
            actor_sends.append((size, struct.unpack("<d", post.wait(60.0))[0]))
        peer.join(10)
    finally:
        if peer.is_alive():
            peer.kill()
        post.close()
    return Transport(*(fit_linear(s) for s in (sends, receives, actor_sends, actor_receives)))


def measure_setup(scene: SceneData, settings: RenderSettings, tracer_factory, repeats: int = 2) -> SetupCosts:
    """The scene as wire bytes (the Ray engine's form), the fastest decode and load of them, the fastest tracer
    build (its BVH)."""
    arrays, meta = scene.to_arrays()
    wire = encode(Message(M.SCENE, "master", {"arrays": arrays}))
    load = bvh = float("inf")
    with one_core():
        for _ in range(repeats):
            t0 = time.perf_counter()
            loaded = SceneData.from_arrays(decode(wire).payload["arrays"], meta)
            t1 = time.perf_counter()
            tracer_factory(loaded, settings)
            t2 = time.perf_counter()
            load, bvh = min(load, t1 - t0), min(bvh, t2 - t1)
    return SetupCosts(len(wire), load, bvh)


@dataclass(frozen=True)
class UnitOverhead:
    """A unit's fixed cost, and how far the line through two sample counts misses a unit of `check` samples
    (relative error of the predicted cost: what scaling linearly by samples is worth)."""

    fixed: float
    check: int
    error: float


def measure_unit_overhead(tracer, settings: RenderSettings, samples: tuple[int, int, int] = (4, 16, 64),
                          rects: int = 6, tile: int = 32) -> UnitOverhead:
    """The intercept of cost against samples through units of the same pixels at the first two sample counts,
    and the line's error at the third; medians over `rects` rectangles spread across the image."""
    small, large, check = samples
    starts = [(x, y) for y in range(0, settings.height - tile + 1, tile) for x in range(0, settings.width - tile + 1,
                                                                                     tile)]
    chosen = starts[:: max(1, len(starts) // rects)][:rects]
    intercepts, errors = [], []
    with one_core():
        for x, y in chosen:
            cost = {}
            for n in (small, large, check) * 2:  # each the faster of two: the first pays for cold caches
                unit = WorkUnit(0, 0, x, y, x + tile, y + tile, 0, n)
                t0 = time.perf_counter()
                tracer.trace(unit)
                cost[n] = min(cost.get(n, float("inf")), time.perf_counter() - t0)
            slope = (cost[large] - cost[small]) / (large - small)
            intercepts.append(cost[small] - slope * small)
            errors.append((cost[small] + slope * (check - small)) / cost[check] - 1.0)
    return UnitOverhead(max(0.0, statistics.median(intercepts)), check, statistics.median(errors))


def record_units(engine, scene: SceneData, settings: RenderSettings, **render_options):
    """Render on a real engine, keeping each unit's (unit, seconds traced) and its tile: (result, records,
    tiles by `tile_key`)."""
    records, tiles = [], {}

    def keep(tile: TileResult, rasterizer) -> None:
        records.append((tile.unit, tile.seconds))
        tiles[tile_key(tile.unit)] = tile

    result = engine.render(scene, settings, on_tile=keep, **render_options)
    return result, records, tiles


def describe(costs: MessageCosts) -> dict[str, str]:
    """Each cost in µs (and ns per byte), for printing."""
    line = {k: f"{v.fixed * 1e6:.1f} µs + {v.per_byte * 1e9:.2f} ns/B" for k, v in sorted(costs.receive.items())}
    line["send"] = f"{costs.send.fixed * 1e6:.1f} µs + {costs.send.per_byte * 1e9:.2f} ns/B"
    return line

