"""Work stealing as one rendering actor sees it: a thief that keeps trying after a round found nothing, a victim
that shares its queue evenly between every thief waiting, and a slow victim that gives away its last unit. One
actor in-process with a clock the test moves; its messages are caught as they are sent."""
from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from engine_doubles import PatternTracer, tiny_scene
from test_simulated_engine import INSTANT, PATTERN, SETTINGS as SIMULATED, UNITS, calibration
from troupe.backend.engines.simulated import SimulatedEngine
from troupe.backend.frame.master import plan_frame
from troupe.backend.frame.payloads import scene_digest, settings_to_wire, unit_to_wire
from troupe.backend.frame.rendering_actor import STEAL_RETRY_CAP, STEAL_RETRY_FIRST, RenderingActor
from troupe.backend.render.work import RenderSettings
from troupe.protocol import Actor, Message, MessageType, decode, encode, method

M = MessageType
SETTINGS = RenderSettings(16, 16, spp=8)
LONG = dataclasses.replace(SIMULATED, spp=32)
EOF_PAYLOAD = {"frame": 0, "round": 0, "steal": True, "hops": 1, "lost": []}


class Clock:
    def __init__(self):
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


class Caught:
    """Every message sent on a channel, decoded."""

    def __init__(self, sent: list, name: str):
        self.sent, self.name = sent, name

    def send_bytes(self, data: bytes) -> None:
        self.sent.append((self.name, decode(data)))


class TracerThatTakes:
    """PatternTracer's tiles, each taking `seconds_per_path` of the test's clock per path."""

    def __init__(self, clock: Clock, seconds_per_path: float):
        self.clock, self.seconds_per_path = clock, seconds_per_path

    def __call__(self, scene, settings, bvh=None):
        inner = PatternTracer(scene, settings)
        outer = self

        class Timed:
            def trace(self, unit):
                outer.clock.now += outer.seconds_per_path * unit.paths
                return inner.trace(unit)

        return Timed()


def actor(neighbours=("left", "right"), seconds_per_path=1e-6):
    clock, sent, inbox = Clock(), [], []
    channels = {name: Caught(sent, name) for name in ("master", *neighbours, "thief-a", "thief-b", "thief-c")}
    a = RenderingActor("me", channels, lambda timeout: inbox.pop(0) if inbox else None, neighbours=list(neighbours),
                       tracer_factory=TracerThatTakes(clock, seconds_per_path), clock=clock)
    a.peers.update(channels)
    return a, clock, sent, inbox


def deliver(a, inbox, sender, type, payload):
    inbox.append(encode(Message(type, sender, payload, 1)))
    a.receive(0.0)
    a.event_loop(counter=len(a.mailbox))


def load_scene(a, inbox):
    arrays, meta = tiny_scene().to_arrays()
    deliver(a, inbox, "master", M.SCENE, {"render": 1, "frame": 0, "hash": scene_digest(arrays, meta),
                                          "settings": settings_to_wire(SETTINGS),
                                          "scene": {"arrays": arrays, "meta": meta}})


def of_type(sent, type):
    return [(to, m.payload) for to, m in sent if m.type == type]


def answer_every_steal(a, inbox, sent, units=()):
    """The first STEAL is answered with `units`, the others with none."""
    steals = of_type(sent, M.STEAL)
    sent.clear()
    for i, (to, p) in enumerate(steals):
        deliver(a, inbox, to, M.TRANSFER, {"frame": p["frame"], "ticket": p["ticket"],
                                           "units": list(units) if i == 0 else []})
    return steals


def test_send_later_queues_a_message_once_its_time_has_come_and_bounds_the_wait_for_the_inbox():
    clock, handled, waits = Clock(), [], []

    class Echo(Actor):
        @method(M.STEAL)
        def on_steal(self, msg):
            handled.append(msg.payload)

    echo = Echo("echo", {}, lambda timeout: waits.append(timeout), clock=clock)
    echo.send_later(0.5, M.STEAL, {"n": 1})
    assert echo.next_timer == 100.5
    echo.receive(10.0)
    assert waits == [0.5] and not len(echo.mailbox)
    clock.now = 100.5
    echo.event_loop(counter=1, idle_timeout=10.0)
    assert handled == [{"n": 1}] and echo.next_timer is None


def test_a_thief_asks_to_terminate_once_then_retries_with_a_doubling_back_off_until_it_finds_work():
    a, clock, sent, inbox = actor()
    load_scene(a, inbox)
    deliver(a, inbox, "master", M.END_OF_FRAME, EOF_PAYLOAD)
    assert len(answer_every_steal(a, inbox, sent)) == 2
    assert of_type(sent, M.TERMINATE_REQUEST) == [("master", {"frame": 0, "round": 0})]
    delays = []
    for _ in range(8):
        delays.append(a.next_timer - clock.now)
        clock.now = a.next_timer
        sent.clear()
        a.receive(0.0)
        a.event_loop(counter=len(a.mailbox))
        answer_every_steal(a, inbox, sent)
        assert not of_type(sent, M.TERMINATE_REQUEST)  # asked once in this round
    assert delays[:3] == pytest.approx([STEAL_RETRY_FIRST, 2 * STEAL_RETRY_FIRST, 4 * STEAL_RETRY_FIRST])
    assert max(delays) == pytest.approx(STEAL_RETRY_CAP)
    unit = plan_frame(SETTINGS, 0, tile=8, samples_per_unit=2)[0]
    clock.now = a.next_timer
    a.receive(0.0)
    a.event_loop(counter=len(a.mailbox))
    answer_every_steal(a, inbox, sent, units=[unit_to_wire(unit)])  # the first answer brings work
    a.event_loop(counter=len(a.mailbox))
    assert [p["unit"][0] for _, p in of_type(sent, M.TILE)] == [unit.unit_id]


def test_a_retry_after_the_frame_has_ended_sends_nothing():
    a, clock, sent, inbox = actor()
    load_scene(a, inbox)
    deliver(a, inbox, "master", M.END_OF_FRAME, EOF_PAYLOAD)
    answer_every_steal(a, inbox, sent)
    deliver(a, inbox, "master", M.TERMINATE_ACK, {"frame": 0})
    sent.clear()
    clock.now = a.next_timer
    a.receive(0.0)
    a.event_loop(counter=len(a.mailbox))
    assert sent == []


def queue_units(a, inbox, n):
    units = plan_frame(SETTINGS, 0, tile=4, samples_per_unit=8)[:n]
    for unit in units:
        inbox.append(encode(Message(M.RAY, "master", unit_to_wire(unit), 1)))
    a.receive(0.0)
    return units


def steal(thief, path_seconds=None):
    payload = {"thief": thief, "frame": 0, "ticket": 1, "hops": 0, "direction": 0, "lost": []}
    if path_seconds is not None:
        payload["path_seconds"] = path_seconds
    return encode(Message(M.STEAL, thief, payload, 1))


def test_a_victim_shares_its_queue_evenly_between_itself_and_every_thief_waiting():
    a, clock, sent, inbox = actor()
    load_scene(a, inbox)
    queue_units(a, inbox, 9)
    inbox.extend(steal(t) for t in ("thief-a", "thief-b", "thief-c"))
    a.receive(0.0)
    a.event_loop(counter=3)  # the STEALs outrank the queued RAYs
    given = {to: len(p["units"]) for to, p in of_type(sent, M.TRANSFER)}
    assert given == {"thief-a": 2, "thief-b": 2, "thief-c": 3}  # 9 among 4, 7 among 3, 5 among 2, rounded
    assert a.mailbox.count(M.RAY) == 2


def test_only_a_victim_much_slower_than_its_thief_gives_away_its_last_queued_unit():
    a, clock, sent, inbox = actor(neighbours=("left",), seconds_per_path=1e-6)
    load_scene(a, inbox)
    queue_units(a, inbox, 2)
    a.event_loop(counter=1)  # one unit traced: 1 µs a path here
    sent.clear()
    for thief, path_seconds in (("thief-a", 0.8e-6), ("thief-b", 0.2e-6)):
        inbox.append(steal(thief, path_seconds))
        a.receive(0.0)
        a.event_loop(counter=1)
    assert [(to, len(p["units"])) for to, p in of_type(sent, M.TRANSFER)] == [("thief-a", 0), ("thief-b", 1)]


def straggling(speeds=None, steal=True, **options):
    """9 actors, 16 units each of 16² × 2 samples at 10 ms."""
    with SimulatedEngine(9, calibration(), network=INSTANT, tracer=PATTERN, speeds=speeds, **options) as engine:
        return engine.render(tiny_scene(), LONG, steal=steal, **UNITS)


def test_thieves_share_a_stragglers_queue_by_speed():
    """One actor at a quarter of the speed: every other actor finishes its block at the same time, and the STEALs
    that wait at the straggler's next unit boundary share its queue, leaving it the least."""
    even = straggling()
    slow = straggling({"actor-4": 0.25})
    fixed = straggling({"actor-4": 0.25}, steal=False)
    assert fixed.trace_seconds == pytest.approx(4 * even.trace_seconds, rel=0.01)
    # The others finish at 160 ms, the straggler's fifth unit at 200 ms, when the thieves waiting there share its
    # queue.
    assert slow.trace_seconds <= 0.24 + 1e-9 < fixed.trace_seconds / 2
    assert slow.actor_stats["actor-4"]["units"] <= 6  # of the 16 it was dealt
    assert np.array_equal(slow.image, even.image)


def test_thieves_that_found_nothing_come_back_for_what_other_thieves_took():
    """On a ring with one hop, only the straggler's two neighbours reach it; the others find work only by coming
    back to those two after their own first round found nothing."""
    ring = {"topology": "ring", "hops": 1}
    with_retries = straggling({"actor-4": 0.25}, **ring)
    assert sum(s["steal_retries"] for s in with_retries.actor_stats.values()) > 0
    took = {a: s["units_in"] for a, s in with_retries.actor_stats.items() if s["units_in"]}
    assert set(took) - {"actor-3", "actor-5"}, f"only the neighbours took work: {took}"
    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(RenderingActor, "send_later", lambda self, *args: None)
        without = straggling({"actor-4": 0.25}, **ring)
    assert with_retries.trace_seconds <= without.trace_seconds
    assert np.array_equal(with_retries.image, without.image)
