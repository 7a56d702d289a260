"""What every engine promises, checked on each (local processes, a Ray cluster, the simulated engine) by the same
tests: a frame bitwise the reference, cancel, a lost actor, a lost message, a bad message, animation deltas.

The actors trace with PatternTracer (engine_doubles), a pure function of (seed, frame, pixel, sample), so the
reference is the units traced here one after another into a rasterizer: no engine is its own yardstick.
"""
from __future__ import annotations

import os
import signal
import threading

import numpy as np
import pytest
import ray

from engine_doubles import PatternTracer, tiny_scene
from test_engine import render_within
from test_engine_frames import camera_moved
from test_ray_engine import DOUBLES_ENV
from test_simulated_engine import INSTANT, calibration
from troupe.backend.engines.engine import Engine
from troupe.backend.engines.local import LocalEngine
from troupe.backend.engines.ray import RayEngine
from troupe.backend.engines.simulated import SimulatedEngine
from troupe.backend.frame.master import RenderCancelled, plan_frame
from troupe.backend.frame.rasterizer import Rasterizer
from troupe.backend.render.work import RenderSettings
from troupe.protocol import Message, MessageType, encode

M = MessageType
PATTERN = "engine_doubles:PatternTracer"
SETTINGS = RenderSettings(48, 48, spp=8, max_depth=4, seed=3, features=True)
UNITS = {"tile": 16, "samples_per_unit": 2}  # 36 units
ACTORS = 3
SILENCE_FLOOR = 2.0  # how soon an actor that waits for a lost message is taken as hung
BOUND = 60.0  # seconds within which every render here ends, whatever happens to it


class Local:
    name = "local"

    def make(self) -> LocalEngine:
        return LocalEngine(actors=ACTORS, tracer=PATTERN, silence_floor=SILENCE_FLOOR)

    def kill(self, engine: LocalEngine, actor: str) -> None:
        os.kill(engine.pids[engine.names().index(actor)], signal.SIGKILL)


class OnRay:
    name = "ray"

    def make(self) -> RayEngine:
        # A short heartbeat makes the master look at its actors twice a second.
        env = {**DOUBLES_ENV["env_vars"], "TROUPE_TEST_DELAY": os.environ["TROUPE_TEST_DELAY"]}
        return RayEngine(actors=ACTORS, tracer=PATTERN, heartbeat_timeout=5.0, silence_floor=SILENCE_FLOOR,
                         runtime_env={"env_vars": env})

    def kill(self, engine: RayEngine, actor: str) -> None:
        ray.kill(engine.handle(actor), no_restart=True)


class Simulated:
    name = "simulated"

    def make(self) -> SimulatedEngine:
        return SimulatedEngine(ACTORS, calibration(), network=INSTANT, tracer=PATTERN, loss_detection=0.05,
                               silence_floor=SILENCE_FLOOR)

    def kill(self, engine: SimulatedEngine, actor: str) -> None:
        engine.kill(actor)


ENGINES = [Local(), OnRay(), Simulated()]
# The simulated engine models one frame from a cold start (a fresh troupe on a zeroed clock for each render, as
# the scaling study needs), so it keeps no scene between frames for animation deltas to show.
SESSIONS = [e for e in ENGINES if e.name != "simulated"]


@pytest.fixture(scope="module", autouse=True)
def ray_session():
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", log_to_driver=False,
             object_store_memory=100 * 2**20)
    try:
        yield
    finally:
        ray.shutdown()


@pytest.fixture(autouse=True)
def short_units(monkeypatch):
    monkeypatch.setenv("TROUPE_TEST_DELAY", "0.002")
    monkeypatch.delenv("TROUPE_FAULTS", raising=False)


def reference(scene=None, frame: int = 0):
    scene = scene or tiny_scene()
    units = plan_frame(SETTINGS, frame, **UNITS)
    rasterizer = Rasterizer(SETTINGS.width, SETTINGS.height, SETTINGS.spp, units, SETTINGS.features)
    tracer = PatternTracer(scene, SETTINGS)
    for unit in units:
        rasterizer.add(tracer.trace(unit))
    return rasterizer.result()


def assert_bitwise(result, expected) -> None:
    for buffer in ("image", "even", "odd", "albedo", "normal"):
        assert np.array_equal(getattr(result, buffer), getattr(expected, buffer)), buffer


def render_within_bound(engine, **options):
    """engine.render of the tiny scene, failing the test (and cancelling) if it runs past BOUND."""
    return render_within(BOUND, engine, tiny_scene(), SETTINGS, **UNITS, **options)


@pytest.mark.parametrize("kind", ENGINES, ids=lambda e: e.name)
def test_every_engine_is_an_engine(kind):
    engine = kind.make()
    assert isinstance(engine, Engine)  # start, render, cancel, close, and the session's with
    for method in ("start", "render", "cancel", "close", "__enter__", "__exit__", "send_raw"):
        assert callable(getattr(engine, method))


@pytest.mark.parametrize("kind", ENGINES, ids=lambda e: e.name)
def test_frames_are_bitwise_the_reference_frame_after_frame(kind):
    with kind.make() as engine:
        first = render_within_bound(engine)
        second = render_within_bound(engine, steal=False)
        third = render_within_bound(engine, frame=1)
    for result in (first, second):
        assert_bitwise(result, reference())
        assert result.actors == ACTORS and result.lost == [] and result.reissued == 0
    assert_bitwise(third, reference(frame=1))
    assert not np.array_equal(third.image, first.image)


@pytest.mark.parametrize("kind", ENGINES, ids=lambda e: e.name)
def test_a_cancelled_render_raises_and_the_engine_renders_again(kind):
    with kind.make() as engine:
        tiles = []

        def cancel_after_three(tile, rasterizer):
            tiles.append(tile)
            if len(tiles) == 3:
                canceller = threading.Thread(target=engine.cancel)  # from another thread, as Blender's Esc
                canceller.start()
                canceller.join()

        with pytest.raises(RenderCancelled, match="cancelled"):
            render_within_bound(engine, on_tile=cancel_after_three)
        assert 3 <= len(tiles) < len(plan_frame(SETTINGS, 0, **UNITS))
        assert_bitwise(render_within_bound(engine), reference())


@pytest.mark.parametrize("kind", ENGINES, ids=lambda e: e.name)
def test_a_lost_actor_costs_nothing_but_time(kind, monkeypatch):
    monkeypatch.setenv("TROUPE_TEST_DELAY", "0.05")  # each actor's block takes 0.6 s: it dies holding work
    with kind.make() as engine:
        tiles = []

        def kill_after_four(tile, rasterizer):
            tiles.append(tile.unit.unit_id)
            if len(tiles) == 4:
                kind.kill(engine, "actor-1")

        result = render_within_bound(engine, on_tile=kill_after_four)
        assert result.lost == ["actor-1"] and result.reissued > 0
        assert len(tiles) == len(set(tiles)) == len(plan_frame(SETTINGS, 0, **UNITS))
        assert_bitwise(result, reference())
        again = render_within_bound(engine)  # a whole troupe again
        assert again.lost == [] and again.actors == ACTORS
        assert_bitwise(again, reference())


@pytest.mark.parametrize("kind", ENGINES, ids=lambda e: e.name)
def test_lost_messages_cost_nothing_but_time(kind, monkeypatch):
    monkeypatch.setenv("TROUPE_FAULTS", "drop:0.04")
    showed = False
    for seed in (1, 2):
        monkeypatch.setenv("TROUPE_FAULTS_SEED", str(seed))
        with kind.make() as engine:
            result = render_within_bound(engine)
        assert_bitwise(result, reference())
        showed |= bool(result.reissued or result.lost)
    assert showed, "no message was lost: the test tested nothing"


@pytest.mark.parametrize("kind", ENGINES, ids=lambda e: e.name)
def test_bad_messages_cost_nothing(kind):
    garbage = [b"", b"\x00" * 7, os.urandom(64), encode(Message(M.RAY, "master", [1, 2, 3]))[:-1],
               encode(Message(M.RAY, "master", [10**6, 0, 0, 0, 10**6, 10**6, 0, 10**6])),  # far outside the frame
               encode(Message(M.STEAL, "actor-9", {"thief": 7})), encode(Message(M.TILE, "actor-0", "not a tile"))]
    with kind.make() as engine:
        sent = []

        def send_garbage(tile, rasterizer):
            if not sent:
                sent.append(True)
                for actor in ("actor-0", "actor-2"):
                    for data in garbage:
                        engine.send_raw(actor, data)

        result = render_within_bound(engine, on_tile=send_garbage)
        assert sent and result.lost == []
        assert_bitwise(result, reference())
        # Of each actor's seven, four are no message at all, dropped by the wire's checks where they arrive; two
        # have bad payloads, rejected by whichever actor handles them (a queued RAY may be stolen first); the TILE
        # has no handler at an actor.
        for actor in ("actor-0", "actor-2"):
            assert result.actor_stats[actor]["messages"].get("bad_messages", 0) == 4
        assert sum(s["bad_messages"] for s in result.actor_stats.values()) == 2 * 2


@pytest.mark.parametrize("kind", SESSIONS, ids=lambda e: e.name)
def test_an_animation_frame_sends_only_what_changed(kind):
    with kind.make() as engine:
        first = render_within_bound(engine)
        moved = engine.render(camera_moved(), SETTINGS, frame=1, **UNITS)
        recoloured = tiny_scene()
        recoloured.base_color = np.full((1, 3), 0.3, np.float32)
        third = engine.render(recoloured, SETTINGS, frame=2, **UNITS)
    assert set(first.placed) == {"geometry", "materials", "lights", "camera"} and len(first.bvh_built) == ACTORS
    assert list(moved.placed) == ["camera"] and moved.bvh_built == []
    assert set(moved.reused) == {"geometry", "materials", "lights"}
    assert set(third.placed) == {"camera", "materials"}
    assert third.bvh_built == []
    assert_bitwise(moved, reference(camera_moved(), frame=1))
    assert_bitwise(third, reference(recoloured, frame=2))
