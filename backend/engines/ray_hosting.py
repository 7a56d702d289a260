"""What runs inside Ray's worker processes: the host of one rendering actor or rasterizer owner.

`ActorHost` is a thin wrapper: it runs our own `RenderingActor` (or `TileOwner`), unchanged, with our own mailbox
and event loop, on a lane (a Ray concurrency group) of its own, while the other lanes keep receiving:

- "loop": `run()` (`run_owner()`), the actor's event loop; it returns only after SHUTDOWN (or when the actor is
  killed).
- "mail": `deliver(data)` and `deliver_all(batch)`, one thread, so the wire bytes from one sender arrive in the
  order they were sent; each call only puts the bytes into the inbox that the event loop drains between two
  handlers. This is what lets a TRANSFER that arrives while a RAY unit is being traced run before the next queued
  RAY, exactly as on the local engine. `hold_groups` goes through this lane too, so it is always in place before
  the SCENE that names it.
- "control": `versions()`, for the master's connect-time version check, and `collect(wait)`, the master's long
  poll for the messages this actor sent it, which is also its heartbeat; both are answered even while the event
  loop is busy tracing.

Every message between actors is the wire bytes of `troupe.protocol.encode`; Ray only carries `bytes`. The scene's
arrays are the one exception: they live in Ray's object store (each array group put once per content hash by the
engine; processes of one host map the same copy), and the SCENE message names the groups by hash.

The master is not a Ray actor (it runs in the caller's process, possibly a Ray Client far from the cluster), so
messages to it wait in the sending host's outbox until the master collects them: a message to the master costs the
actor no Ray call of its own, and one poll brings everything that queued up while the last one was on its way.
"""
from __future__ import annotations

import importlib.metadata
import os
import platform
import queue
import socket
import threading
import time
from pathlib import Path
from typing import Callable

import numpy as np
import ray

from troupe.protocol import PROTOCOL_VERSION, decode

from .faults import Faults
from .engine import load_object, warm_tracer
from ..frame.rendering_actor import RenderingActor
from ..frame.tile_owner import TileOwner
from ..render.kernel_files import host_key
from ..scene.scene_data import SceneData

# How long the master's poll, once it has a message, waits for more while the event loop still has queued work (a
# poll costs the master about half a millisecond of CPU, and one core of it serves the whole troupe). The master's
# preview and its record of finished units lag by at most this; an event loop that runs out of work answers at
# once, so the end of a frame is not held up.
_LINGER = 0.2


def host_versions() -> dict:
    """What a host runs. Python, Ray, troupe and its wire protocol must match the master's; numpy, numba, Embree
    and the CPU's instruction-set class decide the last bits of a traced value, so where they differ an image may
    differ in its last bits too (see ray.check_versions)."""
    import embreex
    import numba

    try:
        troupe_version = importlib.metadata.version("troupe")
    except importlib.metadata.PackageNotFoundError:
        troupe_version = "unknown"
    return {"python": platform.python_version(), "ray": ray.__version__, "troupe": troupe_version,
            "protocol": PROTOCOL_VERSION, "numpy": np.__version__, "numba": numba.__version__,
            "embree": getattr(embreex, "__version__", None) or importlib.metadata.version("embreex"),
            "cpu": instruction_set_class()}


def instruction_set_class() -> str:
    """The CPU's x86-64 microarchitecture level (v1 … v4: SSE2, SSE4.2, AVX2 with FMA, AVX-512), which decides
    the vector code numba and Embree run and glibc's maths routines; elsewhere the machine's name."""
    machine = platform.machine().lower()
    if machine not in ("x86_64", "amd64"):
        return machine
    try:
        flags = next((line.split(":", 1)[1].split() for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("flags")), [])
    except OSError:
        return machine
    levels = [("x86-64-v4", {"avx512f", "avx512bw", "avx512cd", "avx512dq", "avx512vl"}),
              ("x86-64-v3", {"avx2", "fma", "bmi2", "movbe"}), ("x86-64-v2", {"sse4_2", "popcnt", "ssse3"})]
    return next((name for name, needed in levels if needed <= set(flags)), "x86-64")


class RayChannel:
    """A Channel to an ActorHost."""

    def __init__(self, handle):
        self.handle = handle

    def send_bytes(self, data: bytes) -> None:
        # Fire and forget, like a queue put: a message to an actor that died is lost, and the master, which
        # watches every actor, re-issues whatever that actor held.
        self.handle.deliver.remote(data)


class Outbox:
    """An ActorHost's messages for the master until the master's next `collect`; the actor's "master" channel."""

    def __init__(self):
        self._messages: list[bytes] = []
        self._idle = False  # the event loop has no queued work and waits for mail
        self._changed = threading.Condition()  # guards both

    def send_bytes(self, data: bytes) -> None:
        with self._changed:
            self._messages.append(data)
            self._changed.notify()

    def set_idle(self, idle: bool) -> None:
        with self._changed:
            self._idle = idle
            if idle and self._messages:  # only a poll that holds messages waits for this
                self._changed.notify()

    def take(self, wait: float) -> list[bytes]:
        """The messages queued, as soon as there are any and the event loop is idle (or `_LINGER` later); none if
        none came within `wait` seconds."""
        with self._changed:
            if self._changed.wait_for(lambda: self._messages, timeout=wait):
                self._changed.wait_for(lambda: self._idle, timeout=_LINGER)
            messages, self._messages = self._messages, []
        return messages


# No task events: Ray would otherwise record every message as a task in the GCS (which keeps the last 100,000),
# at a cost on each call and crowding the cluster's other work out of `ray list tasks` and the dashboard.
@ray.remote(concurrency_groups={"loop": 1, "mail": 1, "control": 1}, enable_task_events=False)
class ActorHost:
    """Hosts one RenderingActor, or one rasterizer owner (TileOwner). The engine calls `run` (`run_owner`) once;
    everything else arrives through `deliver` and `deliver_all`, and the master fetches what the actor sends it
    with `collect`."""

    def __init__(self, name: str, tracer: str):
        self.name = name
        self._tracer = tracer
        self._inbox: queue.SimpleQueue[bytes] = queue.SimpleQueue()
        self._outbox = Outbox()
        self._groups: dict[str, list] = {}  # group digest -> [ObjectRef] of its arrays' wire bytes
        self._decoded: dict[str, dict] = {}  # group digest -> its arrays, decoded once
        self._actor: RenderingActor | None = None
        # The heartbeat's view of the event loop: when the handler now running started (None while the loop
        # waits for mail or has not started).
        self._busy_since: float | None = None
        self.kernels: dict | None = None

    @ray.method(concurrency_group="mail")
    def deliver(self, data: bytes) -> None:
        self._put(data)

    @ray.method(concurrency_group="mail")
    def deliver_all(self, batch: list) -> None:
        """Several messages from one sender in one call, in their order."""
        for data in batch:
            self._put(data)

    @ray.method(concurrency_group="mail")
    def hold_groups(self, refs: dict) -> None:
        """Keep the object-store references of the current scene's array groups by digest (each wrapped in a
        list, so that Ray passes the reference instead of fetching the arrays here and now); groups no longer
        used are let go."""
        self._groups = dict(refs)

    @ray.method(concurrency_group="control")
    def collect(self, wait: float) -> dict:
        """The master's long poll: {"messages": `Outbox.take(wait)`, "busy": seconds inside the current handler
        (0 while the event loop waits for mail)}."""
        messages = self._outbox.take(wait)
        since = self._busy_since
        return {"messages": messages, "busy": time.monotonic() - since if since is not None else 0.0}

    @ray.method(concurrency_group="control")
    def versions(self) -> dict:
        return {**host_versions(), "host": socket.gethostname(), "ip": ray.util.get_node_ip_address(),
                "node": ray.get_runtime_context().get_node_id(), "pid": os.getpid(), "kernels": host_key()}

    @ray.method(concurrency_group="control")
    def kernel_source(self) -> dict | None:
        """Where this actor's kernels came from and how long they took: {"source", "seconds"} once it has them."""
        return self.kernels

    @ray.method(concurrency_group="loop")
    def run(self, peers: dict, neighbours: list[str], faults_spec: str | None = None, faults_seed: int = 0,
            kernels: bytes | None = None) -> dict:
        """Run the actor's event loop until SHUTDOWN. `peers` maps actor names to ActorHost handles; the faults
        that the master's TROUPE_FAULTS asked for (as its text and seed: nothing of ours crosses a host pickled)
        are injected into what this actor sends; `kernels`, the master's bundle of compiled kernels (see
        render/kernel_files.py), is installed if this host has none of its own and the bundle fits it. Returns the
        actor's counters."""
        faults = Faults.parse(faults_spec, faults_seed)
        channels = {name: RayChannel(handle) for name, handle in peers.items() if name != self.name}
        channels["master"] = self._outbox
        inbox = self._receive
        if faults is not None:
            endpoint = faults.endpoint(self.name)
            channels, inbox = endpoint.wrap(channels), endpoint.inbox(inbox)
        factory = load_object(self._tracer)
        self._actor = RenderingActor(self.name, channels, inbox, neighbours=neighbours,
                                     tracer_factory=factory, open_scene=self._open_scene)
        self._actor.peers.update(channels)
        start = time.perf_counter()
        # While the mail already queues up; a host that must compile tells the master, which then waits for it.
        source = warm_tracer(factory, kernels, on_compile=self._actor.announce_compiling)
        self.kernels = {"source": source, "seconds": time.perf_counter() - start}
        self._actor.event_loop()
        return dict(self._actor.counters)

    @ray.method(concurrency_group="loop")
    def run_owner(self, faults_spec: str | None = None, faults_seed: int = 0) -> dict:
        """Run a rasterizer owner's event loop until SHUTDOWN: it takes in the TILEs that the rendering actors send
        it and speaks only to the master, so its one channel is the outbox. Returns its counters."""
        faults = Faults.parse(faults_spec, faults_seed)
        channels, inbox = {"master": self._outbox}, self._receive
        if faults is not None:
            endpoint = faults.endpoint(self.name)
            channels, inbox = endpoint.wrap(channels), endpoint.inbox(inbox)
        owner = TileOwner(self.name, channels, inbox)
        owner.event_loop()
        return {"duplicates": owner.duplicates, "rejected": owner.rejected}

    def _put(self, data) -> None:
        if not isinstance(data, (bytes, bytearray)):
            # Only wire bytes may reach the actor; anything else is dropped here, and counted there as bad.
            data = b""
        self._inbox.put(bytes(data))

    def _receive(self, timeout: float) -> bytes | None:
        # The event loop calls its inbox before every handler, so the time since the last call returned is the
        # time spent in the handler now running. It waits (timeout > 0) only when its mailbox is empty.
        self._busy_since = None
        if timeout > 0:
            self._outbox.set_idle(True)
        try:
            data = self._inbox.get(timeout=timeout) if timeout > 0 else self._inbox.get_nowait()
        except queue.Empty:
            data = None
        if timeout > 0:
            self._outbox.set_idle(False)
        self._busy_since = time.monotonic()
        return data

    def _open_scene(self, handle: dict) -> tuple[SceneData, Callable[[], None]]:
        groups = handle.get("groups")
        if not isinstance(groups, dict):
            raise LookupError(f"a SCENE handle names its array groups by digest, not {groups!r:.80}")
        held = {digest: self._decoded.get(digest) for digest in groups.values()}
        for digest in [d for d, arrays in held.items() if arrays is None]:
            refs = self._groups.get(digest)
            if refs is None:
                raise LookupError(f"array group {str(digest)[:12]} was never placed on {self.name}'s host")
            # Decoding checks the bytes like any message's and copies the arrays out.
            group = decode(ray.get(refs[0])).payload
            if group.get("digest") != digest:
                raise LookupError(f"the bytes held on {self.name}'s host are not array group {digest}")
            held[digest] = group["arrays"]
        self._decoded = held  # only the groups of the scene now open are kept
        arrays = {name: array for members in held.values() for name, array in members.items()}
        return SceneData.from_arrays(arrays, handle["meta"]), lambda: None
