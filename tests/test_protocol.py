"""troupe.protocol: mailbox order, handler binding, the event loop, and the wire format under corruption."""
from __future__ import annotations

import ast
import logging
import pickle
import random
import struct
import sys
import zlib
from collections import deque
from pathlib import Path

import msgpack
import numpy as np
import pytest

from troupe.protocol import (
    PRIORITY,
    PROTOCOL_VERSION,
    Actor,
    Channel,
    ChannelError,
    Mailbox,
    Message,
    MessageType,
    WireError,
    decode,
    encode,
    method,
)
from troupe.protocol import wire

T = MessageType
BOOKKEEPING = [T.TILE, T.TERMINATE_REQUEST, T.TERMINATE_ACK, T.FRAME_DONE, T.HELLO, T.STATS, T.ERROR, T.COMPILING,
               T.OWNERSHIP, T.TILE_DONE, T.REGION]


class DequeChannel:
    """An in-memory transport: bytes sent on it wait in a deque that serves as another actor's inbox."""

    def __init__(self) -> None:
        self.queue: deque[bytes] = deque()

    def send_bytes(self, data: bytes) -> None:
        self.queue.append(data)

    def inbox(self, timeout: float) -> bytes | None:
        return self.queue.popleft() if self.queue else None

    def messages(self) -> list[Message]:
        return [decode(data) for data in self.queue]


def frame(type_id: int, sender: str, body: bytes, version: int = PROTOCOL_VERSION, priority: int = 0) -> bytes:
    """Hand-built bytes in the documented layout, with a valid checksum, for cases encode() refuses to make."""
    name = sender.encode()
    unsigned = wire.HEADER.pack(wire.MAGIC, version, type_id, priority, 0, len(name), len(body)) + name + body
    return unsigned + wire.CHECKSUM.pack(zlib.crc32(unsigned))


def assert_same(a: object, b: object) -> None:
    """Deep equality that also compares arrays' dtype and shape; tuples are expected back as lists."""
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray) and b.dtype == a.dtype and b.shape == a.shape
        np.testing.assert_array_equal(a, b)
    elif isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys()
        for key in a:
            assert_same(a[key], b[key])
    elif isinstance(a, (list, tuple)):
        assert isinstance(b, list) and len(a) == len(b)
        for x, y in zip(a, b):
            assert_same(x, y)
    else:
        assert type(a) is type(b) and a == b


# --- Mailbox ---------------------------------------------------------------------------------------------------


def test_every_type_has_a_priority_in_the_papers_order():
    assert set(PRIORITY) == set(MessageType)
    chain = [T.SHUTDOWN, T.TRANSFER, T.STEAL, T.SCENE, T.RAY, T.END_OF_FRAME]
    for higher, lower in zip(chain, chain[1:]):
        assert PRIORITY[higher] > PRIORITY[lower]
    assert all(PRIORITY[t] < PRIORITY[T.END_OF_FRAME] for t in BOOKKEEPING)


def test_mailbox_pops_all_types_in_priority_order():
    types = list(MessageType)
    random.Random(1).shuffle(types)
    box = Mailbox()
    for t in types:
        box.push(Message(t, "a"))
    popped = [box.pop().type for _ in range(len(types))]
    assert popped[:6] == [T.SHUTDOWN, T.TRANSFER, T.STEAL, T.SCENE, T.RAY, T.END_OF_FRAME]
    assert popped[6:] == [t for t in types if t in BOOKKEEPING]  # equal priority: arrival order
    assert box.pop() is None and box.peek_priority() is None and len(box) == 0


def test_mailbox_is_fifo_within_a_priority_and_honours_overrides():
    box = Mailbox()
    for i in range(20):
        box.push(Message(T.RAY if i % 2 else T.TILE, "a", payload=i))
    box.push(Message(T.TILE, "a", payload="urgent", priority=PRIORITY[T.TRANSFER] + 1))
    assert box.peek_priority() == PRIORITY[T.TRANSFER] + 1
    assert box.pop().payload == "urgent"
    assert [box.pop().payload for _ in range(20)] == list(range(1, 20, 2)) + list(range(0, 20, 2))


def test_mailbox_take_removes_the_newest_of_a_type_and_keeps_the_rest_in_order():
    box = Mailbox()
    for i in range(6):
        box.push(Message(T.RAY, "a", payload=i))
        box.push(Message(T.END_OF_FRAME, "a", payload=f"eof{i}"))
    assert box.count(T.RAY) == 6 and box.count(T.END_OF_FRAME) == 6
    assert [m.payload for m in box.take(T.RAY, 4)] == [5, 4, 3, 2]
    assert box.count(T.RAY) == 2 and len(box) == 8
    assert [m.payload for m in box.take(T.RAY, 10)] == [1, 0]
    assert box.take(T.RAY, 1) == [] and box.take(T.END_OF_FRAME, 0) == []
    assert [box.pop().payload for _ in range(6)] == [f"eof{i}" for i in range(6)]


# --- Actor -----------------------------------------------------------------------------------------------------


class Recorder(Actor):
    def __init__(self, name="actor-1", channels=None, inbox=None):
        self.link = DequeChannel()
        super().__init__(name, channels or {}, inbox or self.link.inbox)
        self.log: list[tuple[str, object]] = []

    @method(T.RAY)
    def on_ray(self, msg):
        self.log.append(("RAY", msg.payload))

    @method(T.TRANSFER)
    @method(T.STEAL)
    def on_balance(self, msg):
        self.log.append((msg.type.name, msg.payload))


def feed(actor: Recorder, *messages: Message) -> None:
    for msg in messages:
        actor.link.send_bytes(encode(msg))


def test_a_transfer_arriving_during_a_ray_stream_runs_before_the_next_ray():
    class Worker(Recorder):
        @method(T.RAY)
        def on_ray(self, msg):
            super().on_ray(msg)
            if msg.payload == 0:  # stolen work arrives while the first batch is being traced
                feed(self, Message(T.TRANSFER, "actor-2", payload="stolen"))

    worker = Worker()
    feed(worker, *(Message(T.RAY, "master", payload=i) for i in range(50)))
    worker.event_loop(counter=51)
    assert worker.log[:3] == [("RAY", 0), ("TRANSFER", "stolen"), ("RAY", 1)]
    assert worker.log[3:] == [("RAY", i) for i in range(2, 50)]


def test_event_loop_stops_after_counter_messages():
    actor = Recorder()
    feed(actor, *(Message(T.RAY, "master", payload=i) for i in range(10)))
    actor.event_loop(counter=4)
    assert actor.log == [("RAY", i) for i in range(4)]
    assert len(actor.mailbox) == 6
    actor.event_loop(counter=6)
    assert len(actor.log) == 10 and len(actor.mailbox) == 0


def test_stop_ends_the_loop_after_the_current_handler():
    class Stopper(Recorder):
        @method(T.SHUTDOWN)
        def on_shutdown(self, msg):
            self.stop()

    actor = Stopper()
    feed(actor, Message(T.RAY, "master", payload=1), Message(T.SHUTDOWN, "master"))
    actor.event_loop()
    assert actor.stopped and actor.log == [] and len(actor.mailbox) == 1  # SHUTDOWN outranks the RAY


def test_handlers_bind_through_inheritance_and_overrides():
    class Base(Actor):
        @method(T.RAY)
        def on_ray(self, msg):
            return "base ray"

        @method(T.TILE)
        def on_tile(self, msg):
            return "base tile"

    class ByName(Base):
        def on_ray(self, msg):  # plain override of the bound function
            return "subclass ray"

    class Rebound(Base):
        @method(T.TILE)
        def collect(self, msg):
            return "rebound tile"

    by_name, rebound = ByName("a", {}, lambda t: None), Rebound("b", {}, lambda t: None)
    assert by_name._handlers[T.RAY](None) == "subclass ray" and by_name._handlers[T.TILE](None) == "base tile"
    assert rebound._handlers[T.TILE](None) == "rebound tile" and rebound._handlers[T.RAY](None) == "base ray"
    assert T.STEAL in Recorder("c")._handlers and T.TRANSFER in Recorder("c")._handlers

    with pytest.raises(TypeError, match="two handlers to RAY"):

        class Twice(Actor):
            @method(T.RAY)
            def one(self, msg): ...

            @method(T.RAY)
            def two(self, msg): ...


def test_a_message_without_handler_is_counted_not_fatal(caplog):
    actor = Recorder()
    feed(actor, Message(T.SCENE, "master"), Message(T.SCENE, "master"), Message(T.RAY, "master", payload=7))
    with caplog.at_level(logging.WARNING, logger="troupe.protocol"):
        actor.event_loop(counter=3)
    assert actor.counters["unhandled.SCENE"] == 2 and actor.log == [("RAY", 7)]
    assert sum("no handler for SCENE" in r.getMessage() for r in caplog.records) == 1


def test_a_handler_error_is_reported_to_master_and_the_loop_goes_on(caplog):
    class Fragile(Recorder):
        @method(T.SCENE)
        def on_scene(self, msg):
            raise RuntimeError("no triangles")

    master = DequeChannel()
    actor = Fragile(channels={"master": master})
    feed(actor, Message(T.SCENE, "master"), Message(T.RAY, "master", payload=1))
    with caplog.at_level(logging.ERROR, logger="troupe.protocol"):
        actor.event_loop(counter=2)
    assert actor.log == [("RAY", 1)] and actor.counters["handler_errors"] == 1
    (report,) = master.messages()
    assert report.type == T.ERROR and report.sender == "actor-1"
    assert report.payload["actor"] == "actor-1" and report.payload["type"] == "SCENE"
    assert report.payload["error"] == "RuntimeError: no triangles" and "on_scene" in report.payload["traceback"]
    assert any("failed to handle SCENE" in r.getMessage() for r in caplog.records)


def test_a_handler_error_without_master_channel_is_only_counted():
    class Fragile(Recorder):
        @method(T.RAY)
        def on_ray(self, msg):
            raise KeyError(msg.payload)

    actor = Fragile()
    feed(actor, *(Message(T.RAY, "master", payload=i) for i in range(3)))
    actor.event_loop(counter=3)
    assert actor.counters["handler_errors"] == 3 and len(actor.mailbox) == 0


def test_send_numbers_messages_and_resolves_self_sender_and_peers():
    class Echo(Recorder):
        @method(T.STEAL)
        def on_steal(self, msg):
            self.send("sender", T.TRANSFER, {"units": [msg.payload]})

    right, peer = DequeChannel(), DequeChannel()
    actor = Echo(channels={"right": right})
    actor.peers["actor-7"] = peer
    actor.send("right", T.STEAL, 1)
    actor.send("right", T.RAY, 2, priority=5)
    assert [(m.type, m.seq, m.priority, m.sender) for m in right.messages()] == [
        (T.STEAL, 1, PRIORITY[T.STEAL], "actor-1"),
        (T.RAY, 2, 5, "actor-1"),
    ]
    feed(actor, Message(T.STEAL, "actor-7", payload=9))
    actor.event_loop(counter=1)
    (reply,) = peer.messages()
    assert reply.type == T.TRANSFER and reply.payload == {"units": [9]} and reply.seq == 3

    actor.send("self", T.RAY, "to myself")
    assert actor.mailbox.pop().payload == "to myself"
    assert actor.counters["sent.RAY"] == 2 and actor.counters["received.RAY"] == 1
    with pytest.raises(ChannelError, match="no channel 'left'"):
        actor.send("left", T.RAY)
    with pytest.raises(ChannelError, match="none"):
        actor.send("sender", T.RAY)
    with pytest.raises(ValueError, match="reserved"):
        Recorder(channels={"self": DequeChannel()})
    assert isinstance(right, Channel)


def test_an_actor_survives_bad_bytes_and_then_handles_a_good_message(caplog):
    good = encode(Message(T.RAY, "master", payload="after"))
    flipped = bytearray(good)
    flipped[-6] ^= 0x10
    garbage = [
        b"",
        b"hello",
        pickle.dumps({"x": 1}),
        good[:-1],
        bytes(flipped),
        frame(999, "actor-3", msgpack.packb(None)),
        frame(T.RAY, "actor-4", b"", version=PROTOCOL_VERSION + 6),
        "not bytes",
    ]
    actor = Recorder()
    for data in garbage:
        actor.link.queue.append(data)
    actor.link.queue.append(good)
    with caplog.at_level(logging.WARNING, logger="troupe.protocol"):
        assert actor.receive() == 1
        actor.event_loop(counter=1)
    assert actor.counters["bad_messages"] == len(garbage)
    assert actor.log == [("RAY", "after")]
    assert any("from actor-4" in r.getMessage() and f"protocol version {PROTOCOL_VERSION + 6}" in r.getMessage()
               for r in caplog.records)


# --- Wire format ----------------------------------------------------------------------------------------------


ARRAYS = [
    np.arange(12, dtype=np.float32).reshape(3, 4),
    np.array(3.5, dtype=np.float32),  # 0-d
    np.zeros((0, 3), dtype=np.float32),  # empty
    np.arange(-5, 5, dtype=np.int32),
    np.arange(2 * 3 * 4, dtype=np.uint8).reshape(2, 3, 4),
    np.array([[True, False], [False, True]]),
    np.zeros((), dtype=bool),
    np.zeros((4, 0, 2), dtype=np.int32),
    np.arange(60, dtype=np.float32).reshape(3, 4, 5)[:, ::2, 1:],  # non-contiguous
    np.arange(10, dtype=np.int32)[::-3],  # negative stride
    np.asfortranarray(np.arange(6, dtype=np.uint8).reshape(2, 3)),
    np.arange(4, dtype=">f8"),  # foreign byte order
    np.array([1 + 2j], dtype=np.complex64),
]


@pytest.mark.parametrize("array", ARRAYS, ids=lambda a: f"{a.dtype}{a.shape}")
def test_arrays_round_trip(array):
    back = decode(encode(Message(T.TILE, "actor-1", array))).payload
    assert_same(array, back)
    assert back.flags.writeable and back.flags.c_contiguous


def test_nested_payloads_round_trip_with_header_fields():
    payload = {
        "unit": {"unit_id": 12, "frame": 0, "rect": (0, 0, 16, 16), "samples": [0, 64]},
        "even": np.ones((16, 16, 3), np.float32),
        "halves": [np.zeros((2, 2), np.float32), {"odd": np.full((1,), 7, np.int32)}],
        "blob": b"\x00\xff" * 10,
        "flags": [True, False, None],
        "ratio": 0.25,
        "big": 2**63 + 5,
        "negative": -(2**40),
        "name": "Cornell box ✓",
        "numpy scalars": [np.float32(1.5), np.int64(3), np.bool_(True)],
        7: "int key",
    }
    msg = Message(T.TILE, "actor-12", payload, seq=2**64 - 1, priority=-300)
    back = decode(encode(msg))
    assert (back.type, back.sender, back.seq, back.priority) == (T.TILE, "actor-12", 2**64 - 1, -300)
    expected = dict(payload, **{"numpy scalars": [1.5, 3, True]})
    assert_same(expected, back.payload)
    for empty in (None, {}, [], b"", "", 0):
        assert_same(empty, decode(encode(Message(T.HELLO, "m", empty))).payload)


def test_every_type_round_trips_with_its_default_priority():
    for t in MessageType:
        back = decode(encode(Message(t, "master", seq=int(t))))
        assert (back.type, back.priority, back.seq) == (t, PRIORITY[t], int(t))


def test_unencodable_payloads_give_wire_errors():
    for payload in (np.array(["a", "b"]), np.array([object()]), {"x": {1, 2}}, object(), 2**70, 1j):
        with pytest.raises(WireError, match="cannot encode the payload"):
            encode(Message(T.TILE, "a", payload))
    with pytest.raises(WireError, match="priority"):
        encode(Message(T.TILE, "a", priority=40000))


def test_a_version_mismatch_names_both_versions_and_the_sender():
    with pytest.raises(WireError) as caught:
        decode(frame(T.RAY, "actor-2", msgpack.packb(None), version=7))
    assert str(caught.value) == f"protocol version 7 from actor-2, this side speaks {PROTOCOL_VERSION}"
    assert caught.value.sender == "actor-2"
    # A future version may change everything after the version field: still recognised as a mismatch.
    future = wire.MAGIC + struct.pack("<H", PROTOCOL_VERSION + 1) + b"\xff" * 3
    with pytest.raises(WireError, match=f"protocol version {PROTOCOL_VERSION + 1} from an unknown sender"):
        decode(future)


def real_message() -> bytes:
    return encode(
        Message(T.TILE, "actor-3", {"unit": 5, "even": np.arange(24, dtype=np.float32).reshape(2, 4, 3)}, seq=9)
    )


def test_truncation_at_every_length_gives_wire_error():
    data = real_message()
    for length in range(len(data)):
        with pytest.raises(WireError, match="truncated|protocol version"):
            decode(data[:length])


def test_random_bit_flips_give_wire_error():
    data = real_message()
    rng = random.Random(7)
    for trial in range(2000):
        corrupt = bytearray(data)
        for _ in range(1 + trial % 4):
            corrupt[rng.randrange(len(corrupt))] ^= 1 << rng.randrange(8)
        if corrupt == data:
            continue
        with pytest.raises(WireError):
            decode(bytes(corrupt))
    for position in range(len(data)):  # every single byte, every single bit
        for bit in range(8):
            corrupt = bytearray(data)
            corrupt[position] ^= 1 << bit
            with pytest.raises(WireError):
                decode(bytes(corrupt))


def test_foreign_bytes_give_wire_error():
    foreign = [
        pickle.dumps(Message(T.RAY, "x")),
        pickle.dumps([1, 2, 3], protocol=0),
        msgpack.packb({"type": 4, "sender": "actor-1"}),
        b'{"type": "RAY"}',
        bytes(random.Random(3).randrange(256) for _ in range(200)),
        b"\x89TR",
        b"\x89TRP",
        bytearray(real_message()),
    ]
    for data in foreign[:-1]:
        with pytest.raises(WireError, match="not a Troupe message|truncated"):
            decode(data)
    assert decode(foreign[-1]).payload["unit"] == 5  # a bytearray of a real message is fine
    with pytest.raises(WireError, match="looks like a pickle"):
        decode(foreign[0])
    with pytest.raises(WireError, match="expected the bytes"):
        decode("a string")


def test_an_unknown_type_id_gives_wire_error():
    with pytest.raises(WireError, match="unknown message type id 999 from actor-5"):
        decode(frame(999, "actor-5", msgpack.packb(None)))


@pytest.mark.parametrize(
    "body, reason",
    [
        (b"\xc1", "malformed payload"),  # a byte msgpack never uses
        (msgpack.packb([1, 2]) + b"\x00", "malformed payload"),  # extra data after the payload
        (msgpack.packb(msgpack.ExtType(42, b"abc")), "unknown msgpack extension type 42"),
        (msgpack.packb(msgpack.ExtType(wire.NDARRAY_EXT, b"\x03|O8\x01" + struct.pack("<Q", 1) + b"\0" * 8)),
         "not a numeric or bool dtype"),
        (msgpack.packb(msgpack.ExtType(wire.NDARRAY_EXT, b"\x03<f4\x01" + struct.pack("<Q", 5) + b"\0" * 8)),
         "needs 20 bytes"),
        (msgpack.packb(msgpack.ExtType(wire.NDARRAY_EXT, b"\x03<f4\x02" + struct.pack("<Q", 2**62) * 2)),
         "needs"),
        (msgpack.packb(msgpack.ExtType(wire.NDARRAY_EXT, b"\x03<f4\x05")), "ends inside its shape"),
        (msgpack.packb({(1, 2): 3}), "malformed payload"),
    ],
)
def test_malformed_payloads_give_wire_error(body, reason):
    with pytest.raises(WireError, match=reason):
        decode(frame(T.TILE, "actor-6", body))


EXECUTED: list[str] = []


def _record_execution(text: str) -> None:
    EXECUTED.append(text)


class _Booby:
    def __reduce__(self):
        return (_record_execution, ("pickle ran",))


def test_decode_never_executes_code():
    trap = pickle.dumps(_Booby())
    pickle.loads(trap)
    assert EXECUTED == ["pickle ran"]  # the trap works when unpickled
    EXECUTED.clear()
    with pytest.raises(WireError):
        decode(trap)
    with pytest.raises(WireError):
        decode(frame(T.SCENE, "actor-1", trap))  # a valid frame whose body is a pickle
    assert decode(encode(Message(T.SCENE, "actor-1", trap))).payload == trap  # bytes stay bytes
    assert EXECUTED == []


def test_protocol_imports_only_stdlib_numpy_and_msgpack():
    allowed = set(sys.stdlib_module_names) | {"numpy", "msgpack"}
    folder = Path(__import__("troupe.protocol").protocol.__file__).parent
    for source in folder.glob("*.py"):
        for node in ast.walk(ast.parse(source.read_text())):
            if isinstance(node, ast.Import):
                roots = [alias.name.split(".")[0] for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0:
                roots = [node.module.split(".")[0]]
            else:
                continue
            assert set(roots) <= allowed, f"{source.name} imports {roots}"
