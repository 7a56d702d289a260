"""What every engine is to its callers (the CLI, the add-on, the benchmarks), and the frame runner they share.

An engine hosts the rendering actors somewhere and the master in the calling process:

    with SomeEngine(...) as engine:            # a session: actors, scene and BVH stay warm between frames
        engine.start()                         # optional: render starts the actors on first use
        result = engine.render(scene, settings, frame=f, on_tile=callback)   # a RenderResult
        engine.cancel()                        # from any thread: render raises RenderCancelled soon after
    # close(): every actor process stopped, every resource freed

`on_tile(tile, rasterizer)` runs in the render's thread for each new tile; `rasterizer.progress` is the frame's
fraction done and `rasterizer.preview()` the image so far. The process priority of the actors is a constructor
option (`niceness`) of the engines whose actors run beside the caller.

`HostedEngine.render` is the one frame runner: it restarts a troupe that lost an actor earlier, places the scene,
numbers the units, runs the master's event loop and turns its outcome into a result or an exception. Engines
supply the hosting: `start`, `close`, `_place` (where the scene's arrays go), `_master_inbox` (the master's mail
and the engine's observations of its actors) and `_troupe_broken`. Liveness verdicts are the master's (see
`Master.silent`, `Master.tick`, `Master.lose`); engines report what they observe.
"""
from __future__ import annotations

import importlib
import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Callable, Protocol, runtime_checkable

from ..frame.master import (SAMPLES_PER_UNIT, TILE_SIZE, Master, RenderCancelled, RenderFailed, RoundPlanner,
                            frame_units)
from ..frame.rasterizer import Rasterizer
from ..frame.result import RenderResult, frame_result
from ..render.work import RenderSettings, TileResult, WorkUnit

log = logging.getLogger(__name__)
from ..scene.scene_data import SceneData

DEFAULT_TRACER = "troupe.backend.render.tracer:PathTracer"

TileCallback = Callable[[TileResult, Rasterizer], None]


@runtime_checkable
class Engine(Protocol):
    """The interface of every engine (local, Ray, simulated)."""

    actors: int

    def start(self) -> None: ...

    def render(self, scene: SceneData, settings: RenderSettings, *, steal: bool = True, frame: int = 0,
               on_tile: TileCallback | None = None, tile: int = TILE_SIZE, samples_per_unit: int = SAMPLES_PER_UNIT,
               units: list[WorkUnit] | None = None, planner: RoundPlanner | None = None,
               on_progress: Callable[[Master], None] | None = None) -> RenderResult: ...

    def cancel(self) -> None: ...

    def close(self) -> None: ...

    def __enter__(self) -> Engine: ...

    def __exit__(self, *exc) -> None: ...


@dataclass
class Placement:
    """Where a frame's scene went: its digest, the SCENE payload's "scene" handle, each array group's digest
    (None: the engine sends the scene whole), and the bytes placed by group for this frame."""

    digest: str
    handle: dict
    groups: dict[str, str] | None = None
    placed: dict[str, int] = field(default_factory=dict)


class HostedEngine:
    """The frame runner shared by the engines whose master runs on a real clock in this process."""

    _master: Master | None
    idle_timeout = 0.05  # seconds the master's event loop waits for mail before it looks at `stop()` again

    def __init__(self):
        self._renders = 0
        self._next_unit = 0
        self._cancel = threading.Event()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def render(self, scene: SceneData, settings: RenderSettings, *, steal: bool = True, frame: int = 0,
               on_tile: TileCallback | None = None, tile: int = TILE_SIZE, samples_per_unit: int = SAMPLES_PER_UNIT,
               units: list[WorkUnit] | None = None, planner: RoundPlanner | None = None,
               on_progress: Callable[[Master], None] | None = None) -> RenderResult:
        """Render one frame and return it. `on_tile(tile, rasterizer)` runs in this thread for each new tile.
        Raises RenderFailed when an actor cannot load the scene or trace a unit, every actor is lost or units keep
        going missing, and RenderCancelled after `cancel()`; the actors are then stopped (the next render restarts
        them), as they are on any other exception or interruption. `units`: this frame's work units instead of
        `plan_frame`'s (they are renumbered, and the result's `image` is then only meaningful through `on_tile`'s
        tiles). `planner`: sample the frame in rounds (adaptive.AdaptiveSampler): its first round instead of
        `plan_frame`'s units, its next ones within the same frame session; the result's `adaptive` is its
        AdaptiveResult. `on_progress(master)`: with rasterizer owners, which take in the tiles instead of the
        master, runs as they report units in (`master.progress`)."""
        t0 = time.perf_counter()
        self._cancel.clear()
        master = None
        try:
            if self._troupe_broken():
                self.close()  # an actor was lost earlier: start a whole troupe again, with its neighbours
            self.start()
            placement = self._place(scene)
            if planner is not None:
                units = planner.first_round()
            units = frame_units(settings, frame, self._next_unit, tile, samples_per_unit, units)
            self._next_unit += len(units)
            self._renders += 1
            master = self._master
            live = self.names()
            master.start(render_id=self._renders, frame=frame, actors=live, settings=settings,
                         scene_hash=placement.digest, scene=placement.handle, units=units, steal=steal,
                         hops=self.hops, on_tile=on_tile, groups=placement.groups, planner=planner,
                         owners=self.owner_names(), on_progress=on_progress)
            if self._cancel.is_set():  # cancelled while starting
                master.stop()
            master.event_loop(idle_timeout=self.idle_timeout)
            if master.failure is not None:
                if master.callback_error is not None:
                    raise master.callback_error
                raise RenderFailed(f"frame {frame} failed: {master.failure}")
            if master.phase != "done":
                raise RenderCancelled(f"frame {frame} was cancelled")
            frame_image = master.image()
            adaptive = planner.result(master.rasterizer) if planner is not None else None
        except BaseException:
            self.close()
            raise
        finally:
            # Unit ids are never reused within a session, a planner's later rounds' included: a late TILE of an
            # earlier frame is then no unit of this one.
            self._next_unit = max(self._next_unit, getattr(master, "next_unit_id", 0))
        reused = sorted(set(placement.groups or ()) - set(placement.placed))
        return frame_result(master, frame_image, settings, len(live), t0, placed=placement.placed, reused=reused,
                            bvh_built=master.bvh_built, adaptive=adaptive)

    def cancel(self) -> None:
        """Stop the render in progress, from any thread: `render` raises RenderCancelled within the master's idle
        timeout and stops the actors."""
        self._cancel.set()
        master = self._master
        if master is not None:
            master.stop()

    # --- what each engine supplies ---
    def owner_names(self) -> list[str]:
        """The rasterizer owner actors this engine hosts; none where the master sums the tiles itself."""
        return []

    def start(self) -> None:
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def _troupe_broken(self) -> bool:
        """An actor of the current troupe was lost in an earlier frame."""
        raise NotImplementedError

    def _place(self, scene: SceneData) -> Placement:
        raise NotImplementedError


def load_object(spec: str):
    """"package.module:attribute" -> the attribute (how a worker finds its tracer factory)."""
    module, _, attribute = spec.partition(":")
    return getattr(importlib.import_module(module), attribute)


def warm_tracer(factory, kernels: bytes | None = None, on_compile: Callable[[], None] | None = None) -> str | None:
    """Lets a tracer that compiles (see PathTracer.warm) do so as its worker starts, not in its first unit: from
    `kernels` (another host's bundle) where they fit this host, else compiled here after `on_compile()`. Returns
    where the kernels came from (None for a tracer that does not compile)."""
    warm = getattr(factory, "warm", None)
    if warm is None:
        return None
    start = time.perf_counter()
    source = warm(kernels=kernels, on_compile=on_compile)
    log.info("kernels %s in %.2f s", KERNEL_SOURCES.get(source, source), time.perf_counter() - start)
    return source


KERNEL_SOURCES = {"cache": "loaded from this host's cache", "bundle": "installed from another host's bundle",
                  "compiled": "compiled on this host", "loaded": "already loaded"}
