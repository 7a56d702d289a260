"""The frame protocol as pure actor logic: a master and rendering actors in one process, wired by in-memory
channels and run in a random interleaving (no processes, no Embree). The engines only add transport."""
from __future__ import annotations

import collections
import random

import numpy as np
import pytest

from engine_doubles import FailingTracer, PatternTracer, tiny_scene
from troupe.backend.frame.master import Master, blocks, frame_units, plan_frame
from troupe.backend.frame.payloads import scene_digest
from troupe.backend.frame.rendering_actor import RenderingActor, neighbour_table
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.protocol import Message, MessageType, decode, encode

M = MessageType
SETTINGS = RenderSettings(24, 24, spp=4, max_depth=3, seed=7)


class Troupe:
    """A master and n actors whose inboxes are deques; `step` runs one random actor's next message."""

    def __init__(self, n: int, seed: int, steal: bool = True, tracer=PatternTracer, duplicate_tiles=False,
                 hold: MessageType | None = None, clock=None):
        self.inboxes = collections.defaultdict(collections.deque)
        self.log: list[tuple[str, Message]] = []  # (receiver, message), in delivery order
        names = [f"actor-{i}" for i in range(n)]
        channels = {name: self._channel(name) for name in ["master", *names]}
        table = neighbour_table(names)
        self.actors = {name: RenderingActor(name, {k: v for k, v in channels.items() if k != name},
                                            self._inbox(name), neighbours=table[name],
                                            tracer_factory=tracer) for name in names}
        self.master = Master({k: v for k, v in channels.items() if k != "master"}, self._inbox("master"),
                             **({"clock": clock} if clock else {}))
        self.random = random.Random(seed)
        self.steal = steal
        self.duplicate_tiles = duplicate_tiles
        self.hold, self.held = hold, None

    def _channel(self, name):
        troupe = self

        class Channel:
            def send_bytes(self, data):
                msg = decode(data)
                troupe.log.append((name, msg))
                if name == "master" and msg.type == troupe.hold and troupe.held is None:
                    troupe.held = data
                    return
                copies = 2 if troupe.duplicate_tiles and msg.type == M.TILE else 1
                troupe.inboxes[name].extend([data] * copies)

        return Channel()

    def _inbox(self, name):
        return lambda timeout: self.inboxes[name].popleft() if self.inboxes[name] else None

    def start(self):
        """Frame 0 of SETTINGS, its scene inline in the SCENE message, in 8 × 8 × 2-sample units."""
        arrays, meta = tiny_scene().to_arrays()
        self.master.start(render_id=1, frame=0, actors=list(self.actors), settings=SETTINGS,
                          scene_hash=scene_digest(arrays, meta), scene={"arrays": arrays, "meta": meta},
                          units=plan_frame(SETTINGS, 0, tile=8, samples_per_unit=2), steal=self.steal)

    def ready(self):
        everyone = [self.master, *self.actors.values()]
        return [a for a in everyone if self.inboxes[a.name] or len(a.mailbox)]

    def step(self):
        ready = self.ready()
        assert ready, f"deadlock in phase {self.master.phase}"
        actor = self.random.choice(ready)
        actor.receive(0.0)
        actor.event_loop(counter=1)

    def run(self, limit=100_000):
        for _ in range(limit):
            if self.master.phase in ("done", "failed"):
                return
            self.step()
        raise AssertionError("the frame did not finish")


def render(n, seed, steal=True):
    troupe = Troupe(n, seed, steal)
    troupe.start()
    troupe.run()
    assert troupe.master.phase == "done", troupe.master.failure
    return troupe


def test_image_is_bitwise_identical_for_any_actors_and_interleaving():
    images = [render(n, seed, steal).master.image().image for n in (1, 2, 3, 7) for seed in (0, 1)
              for steal in (True, False)]
    assert images[0].std() > 0
    for image in images[1:]:
        assert np.array_equal(image, images[0])


def test_stealing_happens_only_when_enabled():
    served = sum(s["steals_served"] for s in render(4, 3, steal=True).master.stats.values())
    assert served > 0
    troupe = render(4, 3, steal=False)
    assert sum(s["steals_sent"] + s["steals_served"] for s in troupe.master.stats.values()) == 0


@pytest.mark.parametrize("held_type", [M.TILE, M.TERMINATE_REQUEST])
def test_the_frame_ends_only_with_every_tile_and_every_request(held_type):
    troupe = Troupe(3, seed=5, hold=held_type)  # the first such message to the master is held back
    troupe.start()
    while troupe.ready():
        troupe.step()
    assert troupe.held is not None and troupe.master.phase == "tracing"
    assert not any(m.type == M.TERMINATE_ACK for _, m in troupe.log)
    if held_type == M.TILE:
        assert troupe.master.asked == set(troupe.actors)  # everyone asked; one tile is still out
    else:
        assert troupe.master.rasterizer.complete and len(troupe.master.asked) == 2
    troupe.inboxes["master"].append(troupe.held)
    troupe.run()
    assert troupe.master.phase == "done"
    acks = [i for i, (_, m) in enumerate(troupe.log) if m.type == M.TERMINATE_ACK]
    rays = [i for i, (_, m) in enumerate(troupe.log) if m.type == M.RAY]
    assert len(acks) == 3 and min(acks) > max(rays)


def test_duplicate_tiles_are_dropped():
    reference = render(2, seed=2).master.image().image
    troupe = Troupe(2, seed=2, duplicate_tiles=True)
    troupe.start()
    troupe.run()
    assert troupe.master.duplicates == len(troupe.master.units)
    assert np.array_equal(troupe.master.image().image, reference)


def test_lost_actor_units_are_reissued_and_the_image_is_unchanged():
    reference = render(3, seed=4).master.image().image
    troupe = Troupe(3, seed=4)
    troupe.start()
    while troupe.master.phase != "tracing" or troupe.actors["actor-1"].frame_stats(0)["units"] < 2:
        troupe.step()  # until actor-1 is part-way through its block
    victim = troupe.actors.pop("actor-1")
    assert victim.mailbox.count(M.RAY) or troupe.inboxes["actor-1"]
    troupe.master.lose("actor-1", "killed")  # what the host does when it sees the process gone
    troupe.run()
    assert troupe.master.phase == "done", troupe.master.failure
    assert troupe.master.lost == ["actor-1"] and troupe.master.reissued > 0
    assert np.array_equal(troupe.master.image().image, reference)
    assert set(troupe.master.stats) == {"actor-0", "actor-2"}


def test_losing_every_actor_fails_the_frame():
    troupe = Troupe(2, seed=1)
    troupe.start()
    for name in list(troupe.actors):
        troupe.actors.pop(name)
        troupe.master.lose(name, "killed")
    troupe.run()
    assert troupe.master.phase == "failed" and "every actor was lost" in troupe.master.failure


def test_no_message_can_have_an_actor_taken_as_lost():
    reference = render(3, seed=4).master.image().image
    troupe = Troupe(3, seed=4)
    troupe.start()
    while troupe.master.phase != "tracing":
        troupe.step()
    # A claim by another actor, or by anyone calling itself the host, is only that sender's error report.
    troupe.inboxes["master"].append(encode(Message(M.ERROR, "actor-0", {"actor": "actor-1", "lost": True,
                                                                         "error": "killed", "fatal": False})))
    troupe.inboxes["master"].append(encode(Message(M.ERROR, "host", {"actor": "actor-2", "lost": True,
                                                                      "error": "killed", "fatal": False})))
    troupe.run()
    assert troupe.master.phase == "done" and troupe.master.lost == [] and troupe.master.reissued == 0
    assert np.array_equal(troupe.master.image().image, reference)


def test_a_unit_that_cannot_be_traced_fails_the_frame():
    troupe = Troupe(2, seed=1, tracer=FailingTracer)
    troupe.start()
    troupe.run()
    assert troupe.master.phase == "failed" and "deliberate failure" in troupe.master.failure


def test_malformed_payloads_are_rejected_and_the_frame_still_finishes():
    troupe = Troupe(2, seed=1)
    for bad in (Message(M.RAY, "rogue", "not a unit"), Message(M.STEAL, "rogue", {"thief": 3}),
                Message(M.TRANSFER, "rogue", {"frame": 0, "ticket": 1, "units": [[1, 2]]}),
                Message(M.END_OF_FRAME, "rogue", [])):
        troupe.inboxes["actor-0"].append(encode(bad))
    troupe.inboxes["actor-0"].append(b"\x89TRP garbage")
    troupe.start()
    troupe.run()
    assert troupe.master.phase == "done", troupe.master.failure
    stats = troupe.master.stats["actor-0"]
    assert stats["bad_messages"] == 4 and stats["messages"]["bad_messages"] == 1


def test_neighbour_tables():
    names = [f"a{i}" for i in range(9)]
    torus = neighbour_table(names)
    assert torus["a4"] == ["a3", "a5", "a1", "a7"] and torus["a0"] == ["a2", "a1", "a6", "a3"]
    ring = neighbour_table(names[:5])
    assert ring["a0"] == ["a4", "a1"]
    assert neighbour_table(names[:2]) == {"a0": ["a1"], "a1": ["a0"]}
    assert neighbour_table(names[:1]) == {"a0": []}
    with pytest.raises(ValueError):
        neighbour_table(names[:5], "torus")


def test_plan_covers_every_pixel_sample_once_and_blocks_are_contiguous():
    units = plan_frame(RenderSettings(70, 33, spp=5), frame=2, first_id=100, tile=32, samples_per_unit=2)
    cover = np.zeros((33, 70, 5), int)
    for u in units:
        cover[u.y0:u.y1, u.x0:u.x1, u.s0:u.s1] += 1
    assert (cover == 1).all() and [u.unit_id for u in units] == list(range(100, 100 + len(units)))
    split = blocks(units, ["a", "b", "c"])
    assert sum(split.values(), []) == units and max(map(len, split.values())) - min(map(len, split.values())) <= 1


def test_an_engine_numbers_given_units_on_and_refuses_units_outside_the_frame():
    settings = RenderSettings(64, 32, spp=8)
    assert frame_units(settings, 1, 40, 32, 4) == plan_frame(settings, 1, 40, 32, 4)
    given = [WorkUnit(7, 1, 0, 0, 16, 16, 4, 8), WorkUnit(3, 1, 48, 16, 64, 32, 0, 2)]
    numbered = frame_units(settings, 1, 40, 32, 4, given)
    assert [u.unit_id for u in numbered] == [40, 41] and [u.x0 for u in numbered] == [0, 48]
    for bad in ([], [WorkUnit(0, 2, 0, 0, 16, 16, 0, 4)], [WorkUnit(0, 1, 0, 0, 16, 40, 0, 4)],
                [WorkUnit(0, 1, 0, 0, 16, 16, 4, 12)]):
        with pytest.raises(ValueError, match="work unit"):
            frame_units(settings, 1, 0, 32, 4, bad)


def test_silence_names_one_actor_holding_work_once_it_is_far_longer_than_a_unit():
    now = [0.0]
    troupe = Troupe(3, seed=6, clock=lambda: now[0])
    troupe.start()
    while troupe.master.phase != "tracing":
        troupe.step()
    assert troupe.master.silent(floor=10.0) == []
    now[0] = 5.0
    assert troupe.master.silent(floor=10.0) == []
    now[0] = 11.0
    hung = troupe.master.silent(floor=10.0)
    assert len(hung) == 1 and hung[0] in troupe.master.outstanding()


def test_an_actor_that_says_it_compiles_is_waited_for_beyond_the_loading_limit_and_not_for_ever():
    from troupe.backend.frame.master import COMPILE_SILENCE_LIMIT

    now = [0.0]
    troupe = Troupe(2, seed=1, clock=lambda: now[0])
    troupe.actors["actor-0"].announce_compiling()  # as a worker whose host has no kernels does, before its loop
    troupe.start()
    troupe.master.receive(0.0)
    troupe.master.event_loop(counter=1)
    assert troupe.master.compiling == {"actor-0"}
    troupe.actors["actor-1"].receive(0.0)
    troupe.actors["actor-1"].event_loop(counter=1)  # its HELLO
    troupe.master.receive(0.0)
    troupe.master.event_loop(counter=1)
    now[0] = 120.0  # far past the loading limit: actor-1 is ready, actor-0 still compiling
    assert troupe.master.phase == "loading" and troupe.master.silent(floor=10.0) == []
    now[0] = COMPILE_SILENCE_LIMIT + 1.0
    assert troupe.master.silent(floor=10.0) == ["actor-0"]
    now[0] = 130.0
    troupe.actors["actor-0"].receive(0.0)
    troupe.actors["actor-0"].event_loop(counter=1)  # done compiling: its HELLO ends the wait
    troupe.run()
    assert troupe.master.phase == "done" and troupe.master.compiling == set()


def test_render_settings_cross_the_wire_with_their_sampler_and_features():
    from troupe.backend.frame.payloads import PayloadError, settings_from_wire, settings_to_wire

    for sampler, features in (("sobol", False), ("independent", True)):
        settings = RenderSettings(64, 32, spp=8, max_depth=4, seed=3, sampler=sampler, features=features)
        assert settings_from_wire(decode(encode(Message(M.SCENE, "master", settings_to_wire(settings)))).payload) \
            == settings
    wire = settings_to_wire(RenderSettings(64, 32))
    with pytest.raises(PayloadError, match="sampler"):
        settings_from_wire({**wire, "sampler": "halton"})
    with pytest.raises(PayloadError, match="sampler"):
        settings_from_wire({k: v for k, v in wire.items() if k != "sampler"})
    with pytest.raises(ValueError, match="unknown sampler 'halton'"):
        RenderSettings(64, 32, sampler="halton")
    for features in (1, "yes", None):
        with pytest.raises(PayloadError, match="features"):
            settings_from_wire({**wire, "features": features})
    with pytest.raises(ValueError, match="features must be True or False"):
        RenderSettings(64, 32, features=1)


def test_settings_are_bounded_and_a_unit_outside_its_frame_is_rejected_without_tracing():
    from troupe.backend.frame.payloads import PayloadError, settings_from_wire, settings_to_wire

    wire = settings_to_wire(RenderSettings(64, 32))
    for field, bad in (("width", 0), ("height", -4), ("spp", 0), ("width", 1 << 17), ("spp", 1 << 40),
                       ("max_depth", -2), ("seed", -1)):
        with pytest.raises(PayloadError, match=field):
            settings_from_wire({**wire, field: bad})
    # A well-formed RAY whose ranges run past the frame (which would make the actor allocate whatever it is told)
    # is rejected like any bad message, and the frame still finishes with every tile.
    troupe = Troupe(2, seed=1)
    huge = Message(M.RAY, "rogue", [999, 0, 0, 0, 1 << 15, 1 << 15, 0, 1 << 30])
    past = Message(M.RAY, "rogue", [998, 0, 0, 0, 8, 8, 0, 10 ** 6])
    troupe.start()  # the SCENE is in the inbox already: the rogue units come after it
    troupe.inboxes["actor-0"].extend([encode(huge), encode(past)])
    troupe.run()
    assert troupe.master.phase == "done", troupe.master.failure
    assert troupe.master.stats["actor-0"]["bad_messages"] == 2


def run_with_clock(troupe, now, drop_every_tile=False, limit=200_000):
    """Steps the troupe; whenever nothing is ready (a message was lost), time passes and the engine ticks."""
    for _ in range(limit):
        if troupe.master.phase in ("done", "failed"):
            return
        if drop_every_tile:
            troupe.held = None  # the channel then drops the next TILE too
        if troupe.ready():
            troupe.step()
        else:
            now[0] += 10.0
            troupe.master.tick()
    raise AssertionError("the frame neither finished nor failed")


def test_a_lost_tile_is_handed_out_again_after_the_grace_period_and_the_image_is_unchanged():
    now = [0.0]
    troupe = Troupe(2, seed=3, hold=M.TILE, clock=lambda: now[0])  # the first TILE to the master is lost
    troupe.start()
    run_with_clock(troupe, now)
    assert troupe.held is not None and troupe.master.phase == "done", troupe.master.failure
    assert troupe.master.reissued == 1 and troupe.master.retries == 1
    assert np.array_equal(troupe.master.image().image, render(2, 3).master.image().image)


@pytest.mark.parametrize("lost", [M.TERMINATE_REQUEST, M.STATS])
def test_a_lost_request_or_stats_is_recovered_by_a_reminder_within_the_grace_not_the_silence_limit(lost):
    from troupe.backend.frame.master import SILENCE_FLOOR

    now = [0.0]
    troupe = Troupe(3, seed=4, hold=lost, clock=lambda: now[0])  # the first such message to the master is lost
    troupe.start()
    run_with_clock(troupe, now)
    master = troupe.master
    assert troupe.held is not None and master.phase == "done", master.failure
    assert master.lost == [] and master.reminders >= 1 and now[0] < SILENCE_FLOOR
    assert np.array_equal(master.image().image, render(3, 4).master.image().image)
    if lost == M.STATS:  # the reminder's answer is the frame's own counters, not those of a reset actor
        held = decode(troupe.held)
        assert master.stats[held.sender] == held.payload and held.payload["units"] > 0


def test_units_that_never_come_back_fail_the_frame_after_the_retries_naming_them():
    now = [0.0]
    troupe = Troupe(2, seed=3, hold=M.TILE, clock=lambda: now[0])
    troupe.start()
    run_with_clock(troupe, now, drop_every_tile=True)
    assert troupe.master.phase == "failed" and troupe.master.retries == 3
    assert "never came back although every actor was idle, after 3 re-issues" in troupe.master.failure
