"""The local engine: rendering actors as OS processes on this machine, the master in the calling process.

embreex holds the GIL while it traverses, so actors are processes, not threads. Every message between them travels
as the wire bytes of `troupe.protocol.encode` (the same bytes a remote host would receive; nothing is pickled but
those bytes): into each actor through its own multiprocessing queue, and to the master through one pipe per
worker. The scene's arrays are placed in shared memory (the paper's relaxed encapsulation), one block per array
group (geometry, materials, lights, camera; see `payloads.array_group`); each worker maps them read-only and builds
its own BVH.

    with LocalEngine(actors=4) as engine:
        result = engine.render(scene, RenderSettings(256, 256, spp=64), steal=True, on_tile=callback)
        result.image  # (H, W, 3) float32

The engine is a session: workers, their scene and their BVH stay warm between renders. A group whose content hash
is unchanged is not placed again, and a worker maps only the groups new to it and keeps its BVH while the geometry
is unchanged: an animation frame where only the camera, lights or materials moved sends only those
(`RenderResult.placed`, `reused` and `bvh_built` say what each frame sent). Shutdown is explicit (`close`, or
leaving the `with`) and also runs on an exception, KeyboardInterrupt, SIGTERM (inside `with`, in the main thread)
and interpreter exit: every worker is stopped and joined (terminated, then killed, if it does not stop in time),
the shared memory unlinked. A worker that dies mid-frame, or stays silent too long while it holds work (then it is
killed), is reported to the master, which re-issues its units. `TROUPE_FAULTS` injects faults into every message
between the master and the workers and between workers (`faults.py`).
"""
from __future__ import annotations

import collections
import importlib
import logging
import multiprocessing as mp
import os
import queue
import signal
import threading
import time
import weakref
from dataclasses import dataclass, field
from multiprocessing import connection as mp_connection
from multiprocessing import shared_memory
from typing import Callable

import numpy as np

from troupe.protocol import Message, MessageType, encode

from .faults import KILLED_EXIT_CODE, Faults
from ..frame.master import (DEFAULT_HOPS, SAMPLES_PER_UNIT, SILENCE_FACTOR, SILENCE_FLOOR, TILE_SIZE, Master,
                            RenderCancelled, RenderFailed, frame_units)
from ..frame.payloads import group_arrays, group_digests, scene_digest
from ..frame.rasterizer import FrameImage, Rasterizer
from ..frame.rendering_actor import PHASES, RenderingActor, neighbour_table
from ..scene.scene_data import SceneData
from ..render.work import RenderSettings, TileResult, WorkUnit

log = logging.getLogger(__name__)

DEFAULT_TRACER = "troupe.backend.render.tracer:PathTracer"
_ALIGN = 64
_LIVENESS_INTERVAL = 0.2  # seconds between checks that every worker process is still alive
_STOP_GRACE = 3.0  # seconds a worker gets to stop after SHUTDOWN before it is terminated


@dataclass
class RenderResult:
    """One rendered frame and how it went."""

    image: np.ndarray  # (H, W, 3) float32
    even: np.ndarray  # half-buffer: mean over even samples
    odd: np.ndarray  # half-buffer: mean over odd samples
    settings: RenderSettings
    actors: int
    seconds: float  # wall time of render(), scene placement and loading included
    trace_seconds: float  # wall time of the tracing phase: first RAY sent to last TILE and request in
    actor_stats: dict[str, dict] = field(default_factory=dict)
    duplicates: int = 0  # TILEs dropped because their unit was already in
    reissued: int = 0  # units handed out again because their actor was lost
    lost: list[str] = field(default_factory=list)
    nonfinite: int = 0  # non-finite radiance values zeroed
    albedo: np.ndarray | None = None  # (H, W, 3) float32, denoising albedo: mean of the first hits' albedo
    normal: np.ndarray | None = None  # (H, W, 3) float32, denoising normal: mean world-space shading normal
    placed: dict[str, int] = field(default_factory=dict)  # array group -> bytes placed for this frame
    reused: list[str] = field(default_factory=list)  # array groups already in place from an earlier frame
    bvh_built: list[str] = field(default_factory=list)  # actors that built their BVH anew (the others kept theirs)

    @property
    def paths(self) -> int:
        return self.settings.width * self.settings.height * self.settings.spp

    @property
    def overhead(self) -> float:
        """The actor runtime's share of the tracing phase: 1 − Σ trace time / (actors × its wall time)."""
        traced = sum(s["time"]["trace"] for s in self.actor_stats.values())
        return 1.0 - traced / (self.actors * self.trace_seconds) if self.trace_seconds > 0 else float("nan")

    @property
    def cpu_overhead(self) -> float:
        """The same share in the actors' CPU time: 1 − Σ trace CPU / Σ CPU of the frame. Unlike `overhead` it
        does not count waiting, so it holds on a machine that other processes share."""
        total = sum(s["cpu"]["total"] for s in self.actor_stats.values())
        return 1.0 - sum(s["cpu"]["trace"] for s in self.actor_stats.values()) / total if total > 0 else float("nan")

    def error_estimate(self) -> float:
        return FrameImage(self.image, self.even, self.odd).error_estimate()


def frame_result(master: Master, frame_image, settings: RenderSettings, actors: int, started: float,
                 **engine_stats) -> RenderResult:
    """The RenderResult of a frame the master finished; `engine_stats` are the hosting engine's own fields."""
    return RenderResult(frame_image.image, frame_image.even, frame_image.odd, settings, actors,
                        time.perf_counter() - started, master.trace_seconds, dict(master.stats), master.duplicates,
                        master.reissued, list(master.lost), master.rasterizer.nonfinite, frame_image.albedo,
                        frame_image.normal, **engine_stats)


class QueueChannel:
    """A Channel into one actor's multiprocessing queue. Picklable, so it can be handed to a worker."""

    def __init__(self, q: mp.Queue):
        self.queue = q

    def send_bytes(self, data: bytes) -> None:
        self.queue.put(data)


class PipeChannel:
    """A worker's own pipe to the master. One writer per pipe: a worker killed in the middle of a TILE can only
    cut its own pipe short (the master sees the end of it), never lock the others' way to the master, as a
    shared queue's write lock would. The write blocks only while the master is busy: it never blocks itself."""

    def __init__(self, connection):
        self.connection = connection

    def send_bytes(self, data: bytes) -> None:
        self.connection.send_bytes(data)


class SharedGroup:
    """One group of a scene's arrays in one shared-memory block, with the manifest a worker needs to map them."""

    def __init__(self, arrays: dict[str, np.ndarray], digest: str):
        self.digest = digest
        self.manifest, offset = [], 0
        for name, array in arrays.items():
            array = np.ascontiguousarray(array)
            self.manifest.append([name, array.dtype.str, list(array.shape), offset])
            offset += -(-array.nbytes // _ALIGN) * _ALIGN
        self.nbytes = offset
        self._shm = shared_memory.SharedMemory(create=True, size=max(offset, 1))
        for (name, dtype, shape, start), array in zip(self.manifest, arrays.values()):
            view = np.ndarray(shape, dtype, buffer=self._shm.buf, offset=start)
            view[...] = array
            del view
        self.name = self._shm.name

    def handle(self) -> dict:
        return {"digest": self.digest, "shm": self.name, "manifest": self.manifest}

    def unlink(self) -> None:
        if self._shm is None:
            return
        self._shm.close()
        try:
            self._shm.unlink()
        except FileNotFoundError:
            pass
        self._shm = None


class SharedSceneOpener:
    """The worker's scene opener: maps each group's block read-only and views its arrays (no copy). A block stays
    mapped while an open scene uses it, so a scene that shares groups with the one before maps only its new ones
    (the actor opens the new scene before it releases the old)."""

    def __init__(self):
        self._mapped: dict[str, list] = {}  # digest -> [SharedMemory, {name: view}, number of open scenes using it]

    def __call__(self, handle: dict) -> tuple[SceneData, Callable[[], None]]:
        digests, arrays = [], {}
        try:
            for group in handle["groups"].values():
                entry = self._mapped.get(group["digest"]) or self._map(group)
                entry[2] += 1
                digests.append(group["digest"])
                arrays.update(entry[1])
            scene = SceneData.from_arrays(arrays, handle["meta"])
        except BaseException:
            self._release(digests)
            raise
        del arrays
        released = []

        def release() -> None:
            if not released:
                released.append(True)
                self._release(digests)

        return scene, release

    def _map(self, group: dict) -> list:
        shm = shared_memory.SharedMemory(name=group["shm"])
        views = {}
        for name, dtype, shape, offset in group["manifest"]:
            view = np.ndarray(tuple(shape), np.dtype(dtype), buffer=shm.buf, offset=offset)
            view.flags.writeable = False
            views[name] = view
        entry = self._mapped[group["digest"]] = [shm, views, 0]
        return entry

    def _release(self, digests: list[str]) -> None:
        for digest in digests:
            entry = self._mapped[digest]
            entry[2] -= 1
            if entry[2] == 0:
                del self._mapped[digest]
                shm = entry[0]
                entry.clear()
                try:
                    shm.close()
                except BufferError:
                    pass  # a view is still referenced somewhere; the mapping goes with the process


def load_object(spec: str):
    """"package.module:attribute" -> the attribute (how a worker finds its tracer factory)."""
    module, _, attribute = spec.partition(":")
    return getattr(importlib.import_module(module), attribute)


def warm_tracer(factory) -> None:
    """Lets a tracer that compiles (see PathTracer.warm) do so as its worker starts, not in its first unit."""
    warm = getattr(factory, "warm", None)
    if warm is not None:
        warm()


def _worker_main(name: str, queues: dict[str, mp.Queue], to_master, neighbours: list[str], tracer: str,
                 parent: int, faults: Faults | None) -> None:
    # Ctrl-C reaches the whole process group; the parent decides how the workers stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    own = queues[name]
    actor: RenderingActor | None = None

    def inbox(timeout: float) -> bytes | None:
        try:
            return own.get(timeout=timeout) if timeout > 0 else own.get_nowait()
        except queue.Empty:
            if os.getppid() != parent:  # orphaned: the parent died without shutting us down
                actor.stop()
            return None

    channels = {n: QueueChannel(q) for n, q in queues.items() if n != name}
    channels["master"] = PipeChannel(to_master)
    if faults is not None:
        endpoint = faults.endpoint(name)
        channels, inbox = endpoint.wrap(channels), endpoint.inbox(inbox)
    factory = load_object(tracer)
    warm_tracer(factory)
    actor = RenderingActor(name, channels, inbox, neighbours=neighbours, tracer_factory=factory,
                           open_scene=SharedSceneOpener())
    actor.peers.update(channels)
    actor.event_loop()


def _shutdown(processes: list, queues: dict, readers: dict, shared: list) -> None:
    """Stop every worker and free every resource; safe to call twice, and from a finalizer."""
    stop = encode(Message(MessageType.SHUTDOWN, "master"))
    for p in processes:
        if p.is_alive():
            try:
                queues[p.name].put(stop)
            except (OSError, ValueError):
                pass
    deadline = time.monotonic() + _STOP_GRACE
    for p in processes:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in processes:
        if p.is_alive():
            p.terminate()
            p.join(1.0)
        if p.is_alive():
            p.kill()
            p.join()
    for q in queues.values():
        q.close()
        q.cancel_join_thread()  # the readers are gone; never block on unread bytes
    for reader in readers.values():
        reader.close()
    for s in shared:
        s.unlink()
    processes.clear()
    queues.clear()
    readers.clear()
    shared.clear()


class LocalEngine:
    """Rendering actors as processes on this machine. See the module docstring."""

    def __init__(self, actors: int | None = None, *, tracer: str = DEFAULT_TRACER, topology: str = "auto",
                 hops: int = DEFAULT_HOPS, silence_floor: float = SILENCE_FLOOR, start_method: str = "spawn"):
        """`silence_floor`: the least time a worker holding work may stay silent before it is taken as hung,
        stopped, and its units re-issued (see Master.silent)."""
        self.actors = actors or os.cpu_count() or 1
        if self.actors < 1:
            raise ValueError(f"--actors must be at least 1, not {self.actors}")
        self.tracer, self.topology, self.hops, self.silence_floor = tracer, topology, hops, silence_floor
        self._context = mp.get_context(start_method)
        self._processes: list = []
        self._queues: dict[str, mp.Queue] = {}  # each actor's inbox
        self._readers: dict = {}  # actor name -> the master's end of that actor's pipe
        self._pending: collections.deque[bytes] = collections.deque()  # read from the pipes, not yet handled
        self._shared: list[SharedGroup] = []  # the blocks of the scene last placed
        self._renders = 0
        self._next_unit = 0
        self._master: Master | None = None
        self._faults: Faults | None = None  # what TROUPE_FAULTS asked for when the workers started
        self._previous_sigterm = None
        self._finalizer = weakref.finalize(self, _shutdown, self._processes, self._queues, self._readers,
                                           self._shared)

    # --- session ---
    def __enter__(self) -> LocalEngine:
        if threading.current_thread() is threading.main_thread() and \
                signal.getsignal(signal.SIGTERM) is signal.SIG_DFL:
            self._previous_sigterm = signal.signal(signal.SIGTERM, _raise_system_exit)
        return self

    def __exit__(self, *exc) -> None:
        self.close()
        if self._previous_sigterm is not None:
            signal.signal(signal.SIGTERM, self._previous_sigterm)
            self._previous_sigterm = None

    def close(self) -> None:
        """Stop the workers and unlink the shared memory. The engine may be used again (it restarts)."""
        _shutdown(self._processes, self._queues, self._readers, self._shared)
        self._pending.clear()
        self._master = None

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._processes]

    @property
    def shared_memory_names(self) -> list[str]:
        return [s.name for s in self._shared]

    def names(self) -> list[str]:
        return [f"actor-{i}" for i in range(self.actors)]

    def start(self) -> None:
        """Start the worker processes (render does this on first use)."""
        if self._processes:
            return
        faults = self._faults = Faults.from_environment()
        if faults is not None:
            faults.announce()
        names = self.names()
        self._queues.update({n: self._context.Queue() for n in names})
        table = neighbour_table(names, self.topology)
        try:
            for name in names:
                self._readers[name], writer = self._context.Pipe(duplex=False)
                p = self._context.Process(target=_worker_main, name=name, daemon=True,
                                          args=(name, self._queues, writer, table[name], self.tracer, os.getpid(),
                                                faults))
                p.start()
                writer.close()  # the worker holds the only write end: its death ends the pipe
                self._processes.append(p)
        except BaseException:
            self.close()
            raise
        master_channels = {n: QueueChannel(self._queues[n]) for n in names}
        inbox = self._master_inbox
        if faults is not None:
            endpoint = faults.endpoint("master")
            master_channels, inbox = endpoint.wrap(master_channels), endpoint.inbox(inbox)
        self._master = Master(master_channels, inbox)
        self._reported_dead: set[str] = set()
        self._silenced: set[str] = set()  # the workers this engine stopped because the master found them silent
        self._next_check = 0.0

    def send_raw(self, actor: str, data: bytes) -> None:
        """Put raw bytes into an actor's inbox (for tests of a worker's robustness)."""
        self._queues[actor].put(data)

    # --- rendering ---
    def render(self, scene: SceneData, settings: RenderSettings, *, steal: bool = True, frame: int = 0,
               on_tile: Callable[[TileResult, Rasterizer], None] | None = None, tile: int = TILE_SIZE,
               samples_per_unit: int = SAMPLES_PER_UNIT, units: list[WorkUnit] | None = None) -> RenderResult:
        """Render one frame and return it. `on_tile(tile, rasterizer)` runs in this process for each new tile
        (`rasterizer.preview()` is the image so far). Raises RenderFailed when an actor cannot load the scene or
        trace a unit, or every actor is lost, and RenderCancelled after `cancel()`; the workers are then stopped (the
        next render restarts them). Any other exception or interruption during the render also stops them.
        `units`: this frame's work units instead of `plan_frame`'s (an adaptive sampling round; they are
        renumbered, and the result's `image` is then only meaningful through `on_tile`'s tiles)."""
        t0 = time.perf_counter()
        try:
            if any(p.exitcode is not None for p in self._processes):
                self.close()  # a worker was lost earlier: start a whole troupe again, with its neighbours
            self.start()
            digest, handle, groups, placed = self._place(scene)
            units = frame_units(settings, frame, self._next_unit, tile, samples_per_unit, units)
            self._next_unit += len(units)
            self._renders += 1
            live = [p.name for p in self._processes]
            master = self._master
            master.start(render_id=self._renders, frame=frame, actors=live, settings=settings,
                         scene_hash=digest, scene=handle, units=units, steal=steal, hops=self.hops,
                         on_tile=on_tile, groups=groups)
            master.event_loop()
            if master.failure is not None:
                if master.callback_error is not None:
                    raise master.callback_error
                raise RenderFailed(f"frame {frame} failed: {master.failure}")
            if master.phase != "done":
                raise RenderCancelled(f"frame {frame} was cancelled")
            frame_image = master.image()
        except BaseException:
            self.close()
            raise
        return frame_result(master, frame_image, settings, len(live), t0, placed=placed,
                            reused=sorted(set(groups) - set(placed)), bvh_built=master.bvh_built)

    def cancel(self) -> None:
        """Stop the render in progress, from any thread: `render` raises RenderCancelled within the master's idle
        timeout (50 ms) and stops the workers."""
        if self._master is not None:
            self._master.stop()

    def _place(self, scene: SceneData) -> tuple[str, dict, dict[str, str], dict[str, int]]:
        """Place the groups of the scene's arrays that are not in shared memory yet, and unlink those that it no
        longer uses. Returns the scene's digest, its SCENE handle, its group digests, and the bytes placed by
        group."""
        arrays, meta = scene.to_arrays()
        digests = group_digests(arrays)
        held = {block.digest: block for block in self._shared}
        blocks, placed = {}, {}
        for group, members in group_arrays(arrays).items():
            block = held.get(digests[group])
            if block is None:
                block = SharedGroup(members, digests[group])
                self._shared.append(block)  # from here on, close() unlinks it whatever happens
                placed[group] = block.nbytes
            blocks[group] = block
        # The workers that map an old block keep it until they load the new scene; the name can go now.
        current = set(blocks.values())
        for old in [b for b in self._shared if b not in current]:
            old.unlink()
            self._shared.remove(old)
        handle = {"groups": {g: b.handle() for g, b in blocks.items()}, "meta": meta}
        return scene_digest(arrays, meta, digests), handle, digests, placed

    def _master_inbox(self, timeout: float) -> bytes | None:
        now = time.monotonic()
        if now >= self._next_check:
            self._next_check = now + _LIVENESS_INTERVAL
            self._master.tick()
            hung = self._master.silent(self.silence_floor)
            for p in self._processes:
                if p.name in hung and p.exitcode is None:
                    log.warning("%s has been silent too long while the frame waits on it; stopping it", p.name)
                    self._silenced.add(p.name)
                    p.kill()
                    p.join(1.0)
            for p in self._processes:
                if p.name not in self._reported_dead and p.exitcode is not None:
                    self._reported_dead.add(p.name)
                    why = f"process {p.pid} exited with code {p.exitcode}"
                    if p.name in self._silenced:
                        why = (f"silent for longer than max({self.silence_floor:g} s, {SILENCE_FACTOR:g} × the "
                               f"slowest unit) while the frame waited on it; process {p.pid} stopped")
                    elif p.exitcode == KILLED_EXIT_CODE and self._faults is not None and self._faults.rate("kill"):
                        why += " (killed by fault injection, TROUPE_FAULTS)"
                    return encode(Message(MessageType.ERROR, "host", {"actor": p.name, "lost": True, "error": why}))
        if not self._pending:
            for reader in mp_connection.wait(list(self._readers.values()), timeout):
                try:
                    self._pending.append(reader.recv_bytes())
                except (EOFError, OSError):  # the worker is gone; the liveness check reports it
                    del self._readers[next(n for n, r in self._readers.items() if r is reader)]
                    reader.close()
        return self._pending.popleft() if self._pending else None


def _raise_system_exit(signum, frame) -> None:
    raise SystemExit(128 + signum)


def phase_totals(stats: dict[str, dict]) -> dict[str, float]:
    """Seconds by phase summed over actors."""
    return {phase: sum(s["time"].get(phase, 0.0) for s in stats.values()) for phase in PHASES}
