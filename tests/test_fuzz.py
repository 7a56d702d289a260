"""10⁶ random and mutated messages at a live rendering actor, and 10⁶ at a live master, in this process and
through the path the engines use (an inbox that `Actor.receive` drains, then `event_loop`): no exception escapes,
no handler fails on what it is sent, and both work afterwards — the actor traces a real unit, the master completes
a frame that is bitwise the clean one.

test_protocol.py shows that the wire format turns bad bytes into WireError; here most mutants carry a valid
checksum, so they reach the handlers: every type's real messages, recorded from a frame, with a field dropped,
added, swapped with another or replaced by a value of another type, lists and arrays reshaped, payloads put under
another type, header fields changed; and, fewer, random bytes, flipped, truncated and extended messages.
"""
from __future__ import annotations

import collections
import logging
import random
import traceback
from pathlib import Path
from typing import Callable

import numpy as np
import pytest

from engine_doubles import PatternTracer, tiny_scene
from test_frame_protocol import SETTINGS, Troupe, render
from test_protocol import frame
from troupe.backend.frame.master import Master, plan_frame
from troupe.backend.frame.ownership import region_to_wire, units_to_array
from troupe.backend.frame.payloads import scene_digest, settings_to_wire, unit_to_wire
from troupe.backend.frame.rendering_actor import RenderingActor
from troupe.backend.render.work import WorkUnit
from troupe.protocol import Message, MessageType, WireError, decode, encode
from troupe.protocol import wire

M = MessageType
MESSAGES = 1_000_000
BATCH = 500  # mutants queued in the inbox before the event loop handles them
LOOP_LIMIT = 50  # handlings per mutant beyond which a batch is taken as a loop
# Values a mutant's field may take. The integers stop short of the largest a frame may ask for (2^16 pixels a side,
# 2^31 samples), or just pass it: a valid frame that large is legitimate work, not a malformed message, and would
# keep the actor tracing for hours.
INTEGERS = (-2**63, -1, 0, 1, 2, 7, 255, (1 << 16) + 1, (1 << 31) + 1, 2**64 - 1)
FLOATS = (-1.5, 0.0, 0.25, 1e308, float("inf"), float("-inf"), float("nan"))
OTHERS = (None, True, False, "", "actor-1", "master", "rogue", "x" * 300, b"", b"\x89TRP", [], {}, [1, 2, 3],
          ["actor-1", 2], [[1]], {"frame": 0}, {1: 2})
NAMES = ("actor-0", "actor-1", "actor-2", "master", "host", "rogue", "", "actor-0\x00")


def recorded_messages() -> list[Message]:
    """Every message of one clean three-actor frame (so steals too), and the types a frame does not send: errors,
    and the rasterizer owners' (a three-actor frame has none), made here as an owner's frame would send them."""
    troupe = Troupe(3, seed=2)
    troupe.start()
    troupe.run()
    recorded = [msg for _, msg in troupe.log]
    owners = {M.OWNERSHIP, M.TILE_DONE, M.REGION}
    assert {m.type for m in recorded} >= set(MessageType) - {M.ERROR, M.FRAME_DONE, M.SHUTDOWN, M.COMPILING} - owners
    units = plan_frame(SETTINGS, 0, 0)[:3]
    tile = ((units[0].x0, units[0].y0, units[0].x1, units[0].y1),
            np.zeros((2, units[0].y1 - units[0].y0, units[0].x1 - units[0].x0, 3)), 4, 300, None)
    return recorded + [
        Message(M.OWNERSHIP, "master", {"render": 1, "frame": 0, "features": False, "units": units_to_array(units),
                                        "actors": ["actor-0", "actor-1", "actor-2"]}),
        Message(M.TILE_DONE, "owner-0", {"frame": 0, "units": [u.unit_id for u in units], "seconds": [0.01] * 3,
                                         "tracers": ["actor-0", "actor-1", "actor-2"]}),
        Message(M.REGION, "owner-1", region_to_wire(0, [tile], 0)),
        Message(M.COMPILING, "actor-1", {}),
        Message(M.ERROR, "actor-1", {"actor": "actor-1", "type": "RAY", "error": "bad unit", "fatal": False}),
        Message(M.ERROR, "actor-2", {"actor": "actor-2", "type": "RAY", "error": "it broke", "fatal": True,
                                     "frame": 0}),
        Message(M.ERROR, "host", {"actor": "actor-1", "lost": True, "error": "killed"}),
        Message(M.FRAME_DONE, "master", {"frame": 0}),
    ]


class Mutator:
    """Mutants of recorded messages, and random bytes, from one seeded generator."""

    def __init__(self, corpus: list[Message], seed: int):
        self.random = random.Random(seed)
        self.corpus = corpus
        self.encoded = [encode(m) for m in corpus]
        # SHUTDOWN stops an actor whoever sends it (that is how an engine stops one), so a valid one is not a
        # malformed message: it travels only as corrupted bytes.
        self.shutdown = encode(Message(M.SHUTDOWN, "master"))

    def __call__(self) -> bytes:
        r = self.random.random()
        if r < 0.6:
            return self.payload_mutant()
        if r < 0.75:
            return self.header_mutant()
        if r < 0.85:
            return self.body_mutant()
        return self.byte_mutant()

    def value(self):
        r = self.random.random()
        if r < 0.4:
            return self.random.choice(INTEGERS)
        if r < 0.55:
            return self.random.choice(FLOATS)
        if r < 0.65:
            shape = tuple(self.random.choice((0, 1, 3, 8)) for _ in range(self.random.randrange(4)))
            dtype = self.random.choice(("<f4", "<f8", "<i8", "|u1", "|b1", "<c8"))
            return np.zeros(shape, dtype)
        return self.random.choice(OTHERS)

    def mutate(self, value, depth: int = 0):
        """`value` with one part changed; only the path to that part is copied."""
        rng = self.random
        if depth < 4 and isinstance(value, dict) and value and rng.random() < 0.8:
            out = dict(value)
            key = rng.choice(list(out))
            r = rng.random()
            if r < 0.15:
                del out[key]
            elif r < 0.25:
                out[rng.choice(("extra", "frame", "units", "lost", 0))] = self.value()
            elif r < 0.4 and len(out) > 1:
                other = rng.choice(list(out))
                out[key], out[other] = out[other], out[key]
            else:
                out[key] = self.mutate(out[key], depth + 1)
            return out
        if depth < 4 and isinstance(value, list) and value and rng.random() < 0.8:
            out = list(value)
            i = rng.randrange(len(out))
            r = rng.random()
            if r < 0.15:
                del out[i]
            elif r < 0.25:
                out.insert(i, self.value())
            elif r < 0.4:
                j = rng.randrange(len(out))
                out[i], out[j] = out[j], out[i]
            elif r < 0.5:
                out = out[:i]
            else:
                out[i] = self.mutate(out[i], depth + 1)
            return out
        if isinstance(value, np.ndarray) and rng.random() < 0.7:
            r = rng.random()
            if r < 0.3:
                return value.reshape(-1)
            if r < 0.5:
                return value.astype(rng.choice(("<f8", "<i4", "|b1", "<c8")))
            if r < 0.7 and value.size:
                out = value.astype(np.float32)
                out.flat[rng.randrange(out.size)] = rng.choice((np.nan, np.inf, -1e30))
                return out
            return value[: max(0, value.shape[0] - 1)] if value.ndim else value
        if isinstance(value, int) and not isinstance(value, bool) and rng.random() < 0.5:
            return value + rng.choice((-1, 1, -value - 1, 1 << 20))
        return self.value()

    def payload_mutant(self) -> bytes:
        rng = self.random
        msg = rng.choice(self.corpus)
        type, payload = msg.type, msg.payload
        r = rng.random()
        if r < 0.15:  # the payload of one type under another
            type = rng.choice([t for t in MessageType if t != M.SHUTDOWN])
        elif r < 0.2:
            payload = rng.choice(self.corpus).payload
        else:
            payload = self.mutate(payload)
        sender = msg.sender if rng.random() < 0.9 else rng.choice(NAMES)
        try:
            return encode(Message(type, sender, payload, rng.randrange(1 << 64), rng.randrange(-0x8000, 0x8000)))
        except WireError:  # a mutant msgpack cannot carry (an integer past 64 bits): send the original
            return encode(msg)

    def header_mutant(self) -> bytes:
        """A valid message whose type, priority or sender was changed (the checksum made to fit)."""
        rng = self.random
        msg = rng.choice(self.corpus)
        body = encode(msg)[wire.HEADER.size + len(msg.sender.encode()):-wire.CHECKSUM.size]
        type_id = rng.choice((*range(0, 16), 0xFFFF)) if rng.random() < 0.5 else int(msg.type)
        if type_id == M.SHUTDOWN:
            type_id = M.TILE
        sender = rng.choice(NAMES) if rng.random() < 0.5 else msg.sender
        return frame(type_id, sender, body, priority=rng.randrange(-0x8000, 0x8000))

    def body_mutant(self) -> bytes:
        """Bytes of a message's msgpack body flipped, truncated or extended, with a checksum that fits."""
        rng = self.random
        msg = rng.choice(self.corpus)
        body = bytearray(encode(msg)[wire.HEADER.size + len(msg.sender.encode()):-wire.CHECKSUM.size])
        r = rng.random()
        if r < 0.5 and body:
            for _ in range(rng.randrange(1, 4)):
                body[rng.randrange(len(body))] = rng.randrange(256)
        elif r < 0.75:
            del body[rng.randrange(len(body) + 1):]
        else:
            body += rng.randbytes(rng.randrange(1, 16))
        return frame(msg.type if msg.type != M.SHUTDOWN else M.TILE, msg.sender, bytes(body))

    def byte_mutant(self) -> bytes:
        """Random bytes, or a message (SHUTDOWN too) flipped, truncated or extended: its checksum no longer fits."""
        rng = self.random
        r = rng.random()
        if r < 0.2:
            return rng.randbytes(rng.randrange(64))
        if r < 0.3:
            return wire.MAGIC + rng.randbytes(rng.randrange(40))
        data = bytearray(self.shutdown if r < 0.35 else rng.choice(self.encoded))
        if r < 0.7:
            position = rng.randrange(len(data))
            data[position] ^= 1 << rng.randrange(8)
        elif r < 0.85:
            del data[rng.randrange(len(data)):]
        else:
            data += rng.randbytes(rng.randrange(1, 8))
        return bytes(data)


class Sink:
    """A channel that keeps the last messages sent on it."""

    def __init__(self):
        self.sent: collections.deque[bytes] = collections.deque(maxlen=64)
        self.count = 0

    def send_bytes(self, data: bytes) -> None:
        self.sent.append(data)
        self.count += 1


def fuzz(target, inbox: collections.deque, mutants: Callable[[], bytes], messages: int,
         between: Callable[[], None]) -> None:
    """Send `messages` mutants at `target` through its inbox, a batch at a time, and handle what its mailbox takes
    in (and what its handlers send it) before the next batch. `between` runs before each batch, and whenever the
    target stopped (a master whose frame ended)."""
    for _ in range(messages // BATCH):
        between()
        inbox.extend(mutants() for _ in range(BATCH))
        target.receive(0.0)
        # A mutant makes a handler send a bounded number of messages (a TRANSFER queues its units as RAYs); far
        # more than that is a loop, which must fail the test, not hang it.
        for _ in range(LOOP_LIMIT * BATCH):
            if not len(target.mailbox):
                break
            if target.stopped:
                between()
            target.event_loop(counter=1)
        else:
            pending = {t.name: target.mailbox.count(t) for t in MessageType if target.mailbox.count(t)}
            raise AssertionError(f"{target.name} keeps handling messages it sends itself (a loop); its mailbox "
                                 f"holds {pending}")


class HandlerErrors:
    """The handler errors of an actor, by message type, exception and where it was raised (for the test's
    message: the actor itself only logs and counts them)."""

    def __init__(self, actor):
        self.seen: collections.Counter[str] = collections.Counter()
        self.examples: dict[str, str] = {}
        actor._report_error = self.record  # where the event loop hands every handler error, with its exception

    def record(self, msg, err: Exception) -> None:
        where = traceback.extract_tb(err.__traceback__)[-1]
        key = f"{msg.type.name}: {type(err).__name__} at {Path(where.filename).name}:{where.lineno}"
        self.seen[key] += 1
        self.examples.setdefault(key, f"{err} (payload {msg.payload!r:.200})")

    def __str__(self) -> str:
        return "; ".join(f"{key} ×{n}, e.g. {self.examples[key]}" for key, n in self.seen.most_common())


@pytest.fixture
def quiet_logs():
    """A million rejected messages are each logged; that is right in a render, but here only slow."""
    logging.disable(logging.CRITICAL)
    try:
        yield
    finally:
        logging.disable(logging.NOTSET)


def scene_message(render_id: int) -> Message:
    arrays, meta = tiny_scene().to_arrays()
    return Message(M.SCENE, "master", {"render": render_id, "frame": 0, "hash": scene_digest(arrays, meta),
                                       "settings": settings_to_wire(SETTINGS),
                                       "scene": {"arrays": arrays, "meta": meta}})


@pytest.mark.slow
def test_a_rendering_actor_survives_a_million_mutated_messages_and_then_traces_a_unit(monkeypatch, quiet_logs):
    monkeypatch.setenv("TROUPE_TEST_DELAY", "0")
    corpus = recorded_messages()
    inbox: collections.deque[bytes] = collections.deque()
    channels = {name: Sink() for name in ("master", "actor-1", "actor-2")}
    actor = RenderingActor("actor-0", channels, lambda timeout: inbox.popleft() if inbox else None,
                           neighbours=["actor-2", "actor-1"], tracer_factory=PatternTracer)
    actor.peers.update(channels)
    errors = HandlerErrors(actor)

    def running() -> None:
        assert not actor.stopped

    fuzz(actor, inbox, Mutator(corpus, seed=11), MESSAGES, between=running)
    assert not actor.stopped and not inbox and len(actor.mailbox) == 0
    handled = sum(v for k, v in actor.counters.items() if k.startswith("received."))
    assert actor.counters["bad_messages"] + handled >= MESSAGES  # every mutant was taken in (and its own RAYs)
    assert actor.counters["handler_errors"] == 0, f"handlers raised on malformed messages: {errors}"
    assert handled > MESSAGES // 2 and channels["master"].count > 0  # most reached a handler, which answered

    # Afterwards: a real scene and a real unit, traced as a fresh actor traces it.
    unit = WorkUnit(10**6, 0, 8, 8, 16, 16, 0, 2)
    inbox.extend([encode(scene_message(10**6)), encode(Message(M.RAY, "master", unit_to_wire(unit)))])
    actor.event_loop(counter=2)
    hello, tile = (decode(d) for d in list(channels["master"].sent)[-2:])
    assert hello.type == M.HELLO and hello.payload["render"] == 10**6
    assert tile.type == M.TILE and tile.payload["unit"] == unit_to_wire(unit)
    expected = PatternTracer(tiny_scene(), SETTINGS).trace(unit)
    assert np.array_equal(tile.payload["even"], expected.even) and np.array_equal(tile.payload["odd"], expected.odd)


class Switch:
    """A channel to the sink while fuzzing, to a real actor's inbox afterwards."""

    def __init__(self, sink: Sink):
        self.target = sink

    def send_bytes(self, data: bytes) -> None:
        self.target.send_bytes(data)


@pytest.mark.slow
def test_the_master_survives_a_million_mutated_messages_and_then_completes_a_frame(quiet_logs):
    corpus = recorded_messages()
    names = ["actor-0", "actor-1", "actor-2"]
    sink = Sink()
    switches = {name: Switch(sink) for name in names}
    inbox: collections.deque[bytes] = collections.deque()
    source = [inbox]  # the master's inbox: the fuzz's, then the real actors'
    now = [0.0]
    master = Master(switches, lambda timeout: source[0].popleft() if source[0] else None, clock=lambda: now[0])
    arrays, meta = tiny_scene().to_arrays()
    scene = {"arrays": arrays, "meta": meta}
    renders = iter(range(1, 10**9))
    errors = HandlerErrors(master)

    def tracing() -> None:
        """A frame in its tracing phase, the one the fuzz reaches most handlers in; a new one whenever the fuzz
        ended the last (a fatal ERROR, a claim that every actor was lost, or its tiles all in)."""
        if master.phase == "tracing" and not master.stopped:
            now[0] += 1.0  # a second between batches: the master's grace periods run out now and then
            master.tick()
            master.silent(floor=10.0)  # the engines ask it between messages; whatever came in, it must answer
            return
        render_id = next(renders)
        master.start(render_id=render_id, frame=0, actors=names, settings=SETTINGS, scene_hash="fuzz",
                     scene=scene, units=plan_frame(SETTINGS, 0, tile=8, samples_per_unit=2))
        for name in names:
            master.on_hello(Message(M.HELLO, name, {"render": render_id, "hash": "fuzz", "load": 0.0, "bvh": 0.0,
                                                    "bvh_built": True}))
        assert master.phase == "tracing"

    fuzz(master, inbox, Mutator(corpus, seed=12), MESSAGES, between=tracing)
    assert not inbox and len(master.mailbox) == 0
    assert master.counters["handler_errors"] == 0, f"handlers raised on malformed messages: {errors}"

    # Afterwards: a frame with real actors (fresh unit ids, as an engine numbers them) is the clean frame's image.
    troupe = Troupe(3, seed=4)
    troupe.master = master
    source[0] = troupe.inboxes["master"]
    for name in names:
        switches[name].target = troupe._channel(name)
    master.start(render_id=next(renders), frame=0, actors=names, settings=SETTINGS,
                 scene_hash=scene_digest(arrays, meta), scene=scene,
                 units=plan_frame(SETTINGS, 0, first_id=10**6, tile=8, samples_per_unit=2))
    troupe.run()
    assert master.phase == "done", master.failure
    assert np.array_equal(master.image().image, render(3, seed=4).master.image().image)
