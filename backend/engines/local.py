"""The local engine: rendering actors as OS processes on this machine, the master in the calling process.

embreex holds the GIL while it traverses, so actors are processes, not threads. Every message between them travels as
the wire bytes of `troupe.protocol.encode` (the same bytes a remote host would receive; nothing is pickled), on one pipe
per sender and receiver (`pipes.py`): the master to each worker and back, and each worker to the peers it may steal from
or send stolen work to. The scene's arrays are placed in shared memory (the paper's relaxed encapsulation), one block
per array group (geometry, materials, lights, camera; see `payloads.array_group`); each worker maps them read-only and
builds its own BVH.

    with LocalEngine(actors=4) as engine:
        result = engine.render(scene, RenderSettings(256, 256, spp=64), steal=True, on_tile=callback)
        result.image  # (H, W, 3) float32

The engine is a session: workers, their scene and their BVH stay warm between renders. A group whose content hash is
unchanged is not placed again, and a worker maps only the groups new to it and keeps its BVH while the geometry is
unchanged: an animation frame where only the camera, lights or materials moved sends only those (`RenderResult.placed`,
`reused` and `bvh_built` say what each frame sent). Shutdown is explicit (`close`, or leaving the `with`) and also runs
on an exception, KeyboardInterrupt, SIGTERM (inside `with`, in the main thread) and interpreter exit: every worker is
stopped and joined (terminated, then killed, if it does not stop in time), the shared memory unlinked. A worker that
dies mid-frame, or stays silent too long while it holds work (then it is killed), is reported to the master, which
re-issues its units. `cancel()` stops a render from any thread. `TROUPE_FAULTS` injects faults into every message
between the master and the workers and between workers (`faults.py`).

`LocalEngine(actors=4, owners=2)` adds two rasterizer owner processes (`tile_owner.TileOwner`): every worker has a
pipe to each, and sends its TILEs there instead of to the master. A lost owner is reported to the master as a lost
worker is; its tiles fall to the master and their units are traced again.
"""
from __future__ import annotations

import contextlib
import logging
import multiprocessing as mp
import multiprocessing.spawn
import os
import resource
import signal
import threading
import time
import weakref
from multiprocessing import shared_memory
from typing import Callable

import numpy as np

from troupe.protocol import Message, MessageType, encode

from .engine import DEFAULT_TRACER, HostedEngine, Placement, load_object, warm_tracer
from .faults import KILLED_EXIT_CODE, Faults
from .pipes import PipeReader, PipeWriter, Post
from ..frame.master import DEFAULT_HOPS, SILENCE_FACTOR, SILENCE_FLOOR, Master
from ..frame.ownership import owner_names
from ..frame.payloads import group_arrays, group_digests, scene_digest
from ..frame.rendering_actor import RenderingActor, neighbour_table
from ..frame.tile_owner import TileOwner
from ..render.jit import KERNEL_CACHE
from ..scene.scene_data import SceneData

log = logging.getLogger(__name__)

_ALIGN = 64
_LIVENESS_INTERVAL = 0.2  # seconds between checks that every worker process is still alive
_STOP_GRACE = 3.0  # seconds a worker gets to stop after SHUTDOWN before it is terminated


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


def _open_post(name: str, readers: dict, writers: dict, parent: int, faults: Faults | None,
               orphaned: Callable[[], None]):
    """A worker process's channels, its Post and its inbox, under TROUPE_FAULTS where they are asked for. The
    inbox calls `orphaned()` once the master is gone without shutting the process down."""
    # Ctrl-C reaches the whole process group; the parent decides how the workers stop.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    channels = {peer: PipeWriter(connection) for peer, connection in writers.items()}
    post = Post([PipeReader(connection, peer) for peer, connection in readers.items()], list(channels.values()))

    def inbox(timeout: float) -> bytes | None:
        data = post.wait(timeout)
        if data is None and (post.ended("master") or os.getppid() != parent):
            orphaned()
        return data

    if faults is not None:
        endpoint = faults.endpoint(name)
        channels, inbox = endpoint.wrap(channels), endpoint.inbox(inbox)
    return channels, post, inbox


def _worker_main(name: str, readers: dict, writers: dict, neighbours: list[str], tracer: str, parent: int,
                 faults: Faults | None) -> None:
    channels, post, inbox = _open_post(name, readers, writers, parent, faults, lambda: actor.stop())
    factory = load_object(tracer)
    actor = RenderingActor(name, channels, inbox, neighbours=neighbours, tracer_factory=factory,
                           open_scene=SharedSceneOpener())
    actor.peers.update(channels)
    # The engine compiled the kernels before it started the workers; should they still be missing (a cache
    # folder cleared meanwhile), the master hears that this worker compiles instead of taking it as silent.
    warm_tracer(factory, on_compile=actor.announce_compiling)
    actor.event_loop()
    post.flush(time.monotonic() + _STOP_GRACE)  # what the last handlers sent (STATS, say) is still on its way


def _owner_main(name: str, readers: dict, writers: dict, parent: int, faults: Faults | None) -> None:
    channels, post, inbox = _open_post(name, readers, writers, parent, faults, lambda: owner.stop())
    owner = TileOwner(name, channels, inbox)
    owner.event_loop()
    post.flush(time.monotonic() + _STOP_GRACE)  # its last REGION may still be on its way


def _say_compiling() -> None:
    log.warning("compiling the tracer for this host, once (its kernels are not in %s yet)", KERNEL_CACHE)


def peer_pairs(table: dict[str, list[str]], hops: int) -> set[tuple[str, str]]:
    """The (sender, receiver) pairs of workers that may message each other: a STEAL goes to a neighbour and is
    relayed neighbour to neighbour, at most `hops` times; the TRANSFER that answers it goes straight back to the
    thief from wherever the steal ended."""
    pairs = {(a, n) for a, neighbours in table.items() for n in neighbours if n != a}
    for thief in table:
        frontier, seen = {thief}, {thief}
        for _ in range(hops):
            frontier = {n for f in frontier for n in table[f]} - seen
            seen |= frontier
        pairs |= {(victim, thief) for victim in seen if victim != thief}
    return pairs


def _allow_open_files(needed: int) -> None:
    """Every pipe is two descriptors in this process until its workers hold them: raise the soft limit if the
    troupe needs more than it allows (up to the hard limit; beyond that, opening a pipe says so)."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft != resource.RLIM_INFINITY and soft < needed:
        resource.setrlimit(resource.RLIMIT_NOFILE, (needed if hard == resource.RLIM_INFINITY else min(needed, hard),
                                                    hard))


@contextlib.contextmanager
def _spawn_executable(python: str | None):
    """Start workers with `python` (an embedding application's own interpreter), for this engine only."""
    if python is None:
        yield
        return
    previous = multiprocessing.spawn.get_executable()
    multiprocessing.spawn.set_executable(python)
    try:
        yield
    finally:
        multiprocessing.spawn.set_executable(previous)


def _shutdown(processes: list, transport: dict, shared: list) -> None:
    """Stop every worker and free every resource; safe to call twice, and from a finalizer."""
    post: Post | None = transport.pop("post", None)
    writers: dict[str, PipeWriter] = transport.pop("writers", {})
    stop = encode(Message(MessageType.SHUTDOWN, "master"))
    for p in processes:
        if p.is_alive() and p.name in writers:
            writers[p.name].send_bytes(stop)
    deadline = time.monotonic() + _STOP_GRACE
    if post is not None:
        post.flush(deadline)
    for p in processes:
        p.join(max(0.0, deadline - time.monotonic()))
    for p in processes:
        if p.is_alive():
            p.terminate()
            p.join(1.0)
        if p.is_alive():
            p.kill()
            p.join()
    if post is not None:
        post.close()
    for s in shared:
        s.unlink()
    processes.clear()
    shared.clear()


class LocalEngine(HostedEngine):
    """Rendering actors as processes on this machine. See the module docstring."""

    def __init__(self, actors: int | None = None, *, tracer: str = DEFAULT_TRACER, topology: str = "auto",
                 hops: int = DEFAULT_HOPS, silence_floor: float = SILENCE_FLOOR, start_method: str = "spawn",
                 niceness: int = 0, python: str | None = None, owners: int = 1):
        """`silence_floor`: the least time a worker holding work may stay silent before it is taken as hung,
        stopped, and its units re-issued (see Master.silent). `niceness`: run the workers at least this nice (an
        interface beside them stays responsive while they take every core). `python`: the interpreter the
        workers run (default: this one's), for an application that embeds Python. `owners`: rasterizer owner
        processes that sum the tiles (1: the master does)."""
        super().__init__()
        self.actors = actors or os.cpu_count() or 1
        if self.actors < 1 or owners < 1:
            raise ValueError(f"--actors and owners must be at least 1, not {self.actors} and {owners}")
        self.owners = owners
        self.tracer, self.topology, self.hops, self.silence_floor = tracer, topology, hops, silence_floor
        self.niceness, self.python = niceness, python
        self._context = mp.get_context(start_method)
        self._processes: list = []
        self._transport: dict = {}  # "post": the master's pipes; "writers": actor name -> the pipe to it
        self._shared: list[SharedGroup] = []  # the blocks of the scene last placed
        self._master: Master | None = None
        self._faults: Faults | None = None  # what TROUPE_FAULTS asked for when the workers started
        self.kernels: str | None = None  # where this host's kernels came from (see warm_tracer)
        self._previous_sigterm = None
        self._finalizer = weakref.finalize(self, _shutdown, self._processes, self._transport, self._shared)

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
        _shutdown(self._processes, self._transport, self._shared)
        self._master = None

    def cancel(self) -> None:
        """Stop the render in progress, from any thread, at once: the workers are terminated too, since a polite
        SHUTDOWN would wait in their mail behind the frame's RAY backlog, and they hold nothing worth saving."""
        super().cancel()
        for p in list(self._processes):
            with contextlib.suppress(ProcessLookupError, ValueError, AttributeError):
                p.terminate()

    @property
    def pids(self) -> list[int]:
        return [p.pid for p in self._processes]

    @property
    def shared_memory_names(self) -> list[str]:
        return [s.name for s in self._shared]

    def names(self) -> list[str]:
        return [f"actor-{i}" for i in range(self.actors)]

    def owner_names(self) -> list[str]:
        return owner_names(self.owners)

    @property
    def owner_pids(self) -> dict[str, int]:
        owners = set(self.owner_names())
        return {p.name: p.pid for p in self._processes if p.name in owners}

    def start(self) -> None:
        """Start the worker processes (render does this on first use)."""
        if self._processes:
            return
        faults = self._faults = Faults.from_environment()
        if faults is not None:
            faults.announce()
        names, owners = self.names(), self.owner_names()
        table = neighbour_table(names, self.topology)
        pairs = peer_pairs(table, self.hops) | {(actor, owner) for actor in names for owner in owners}
        members = names + owners
        _allow_open_files(4 * (len(pairs) + 2 * len(members)) + 256)
        opened: list = []  # every connection made here, closed here once its worker holds its copy

        def pipe():
            reader, writer = self._context.Pipe(duplex=False)
            opened.extend((reader, writer))
            return reader, writer

        try:
            to_actor = {n: pipe() for n in members}
            to_master = {n: pipe() for n in members}
            between = {pair: pipe() for pair in sorted(pairs)}
            for name in members:
                readers = {"master": to_actor[name][0],
                           **{a: ends[0] for (a, b), ends in between.items() if b == name}}
                writers = {"master": to_master[name][1],
                           **{b: ends[1] for (a, b), ends in between.items() if a == name}}
                if name in owners:
                    target, args = _owner_main, (name, readers, writers, os.getpid(), faults)
                else:
                    target, args = _worker_main, (name, readers, writers, table[name], self.tracer, os.getpid(),
                                                  faults)
                p = self._context.Process(target=target, name=name, daemon=True, args=args)
                with _spawn_executable(self.python):
                    p.start()
                self._processes.append(p)
                self._lower_priority(p.pid)
            master_writers = {n: PipeWriter(to_actor[n][1]) for n in members}
            master_readers = [PipeReader(to_master[n][0], n) for n in members]
            kept = {id(w.connection) for w in master_writers.values()} | {id(r.connection) for r in master_readers}
            for connection in opened:
                if id(connection) not in kept:
                    connection.close()  # the workers' ends: a worker's death now ends its pipes
            self._transport.update(post=Post(master_readers, list(master_writers.values())), writers=master_writers)
        except BaseException:
            for connection in opened:
                connection.close()
            self.close()
            raise
        master_channels, inbox = dict(master_writers), self._master_inbox
        if faults is not None:
            endpoint = faults.endpoint("master")
            master_channels, inbox = endpoint.wrap(master_channels), endpoint.inbox(inbox)
        self._master = Master(master_channels, inbox)
        # A host that has never run this version of the tracer compiles it here, while the workers start: in them,
        # one would compile and the rest wait on the compile lock, all silent for longer than a frame's loading may
        # take (a minute or more on a slow or busy host). Once compiled, this only loads the cached kernels.
        self.kernels = warm_tracer(load_object(self.tracer), on_compile=_say_compiling)
        self._reported_dead: set[str] = set()
        self._silenced: set[str] = set()  # the workers this engine stopped because the master found them silent
        self._next_check = 0.0

    def send_raw(self, actor: str, data: bytes) -> None:
        """Put raw bytes into an actor's inbox (for tests of a worker's robustness)."""
        self._transport["writers"][actor].send_bytes(data)

    def _lower_priority(self, pid: int) -> None:
        with contextlib.suppress(ProcessLookupError, PermissionError):
            if self.niceness > os.getpriority(os.PRIO_PROCESS, pid):
                os.setpriority(os.PRIO_PROCESS, pid, self.niceness)

    # --- rendering ---
    def _troupe_broken(self) -> bool:
        return any(p.exitcode is not None for p in self._processes)

    def _place(self, scene: SceneData) -> Placement:
        """Place the groups of the scene's arrays that are not in shared memory yet, and unlink those that it no
        longer uses."""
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
        return Placement(scene_digest(arrays, meta, digests), handle, digests, placed)

    def _master_inbox(self, timeout: float) -> bytes | None:
        now = time.monotonic()
        if now >= self._next_check:
            self._next_check = now + _LIVENESS_INTERVAL
            self._watch_workers()
        return self._transport["post"].wait(timeout)

    def _watch_workers(self) -> None:
        """Tell the master what became of the workers: stop the one it finds silent, report each that exited."""
        master = self._master
        master.tick()
        hung = master.silent(self.silence_floor)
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
                master.lose(p.name, why)


def _raise_system_exit(signum, frame) -> None:
    raise SystemExit(128 + signum)
