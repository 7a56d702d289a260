"""The Ray engine: the same rendering actors and master as the local engine, hosted on a Ray cluster.

    with RayEngine("ray://head:10001") as engine:     # or "auto" / None: the cluster this machine belongs to
        result = engine.render(scene, RenderSettings(256, 256, spp=64), steal=True, on_tile=callback)

Each rendering actor is a Ray actor (`ray_hosting.ActorHost`) running our own `RenderingActor` with our own mailbox and
event loop, unchanged; the `Master` runs unchanged in the calling process. Messages between them are our wire bytes; Ray
only carries `bytes`. The scene's arrays go into Ray's object store by group (geometry, materials, lights, camera), each
once per content hash (the hosts of the cluster each fetch one copy, which that host's processes map without copying),
and every actor builds its own BVH, which it keeps while the geometry is unchanged: an animation frame where only the
camera moved sends only the camera. Actors are spread over the cluster's nodes, one per CPU unless `actors` says
otherwise.

`RayEngine(owners=k)` adds k rasterizer owners (`tile_owner.TileOwner`), each a Ray actor of its own placed by the
scheduler like the rendering actors: every rendering actor sends its TILEs to its tile's owner instead of to the
master, and the master polls the owners as it polls the actors. A lost owner's tiles fall to the master and their
units are traced again, as on the local engine.

`TROUPE_FAULTS` injects faults into every message between them (`faults.py`); the master passes what it asks for
to each actor, so the variable needs to be set only where the master runs.

Connecting checks that the master and every host run the same Python, Ray, troupe and troupe wire protocol, and
raises `VersionMismatch` saying what differs where.

A Ray call costs a few hundred microseconds of CPU at each end, whatever it carries, so the engine makes few: the
master collects its mail from each actor with a long poll (`ActorHost.collect`) that brings everything queued up
and doubles as the heartbeat, and it holds what it sends an actor until the handler that sent it returns, so a
frame's RAY units travel in one call per actor.

Failures: the master knows every outstanding unit. The engine reports an actor as lost to the master when its
event loop ends (a killed actor, a dead process, a lost node: Ray raises `RayActorError`), when it stops answering
its poll (`heartbeat_timeout`), when one message keeps it busy far longer than any unit should take
(`stall_timeout`), or when the master has waited on it without a word for too long (`Master.silent`: a message
to or from it was lost, and it waits for an answer that will never come); the master re-issues the lost actor's
units, and duplicate tiles are dropped by unit id, so the frame is bitwise that of a fault-free render. A frame
whose actors are all lost raises `RenderFailed`. The next render starts a whole troupe again.

The engine is a session: actors, their scene and their BVH stay warm between renders. `close()` (or leaving the
`with`) stops every actor; actors are owned by this process, so Ray also ends them if it dies.
"""
from __future__ import annotations

import logging
import re
import time
from collections import deque
from dataclasses import dataclass

import ray
from ray.exceptions import RayError

from troupe.protocol import Message, MessageType, encode

from .engine import DEFAULT_TRACER, HostedEngine, Placement
from .faults import Faults
from ..frame.master import DEFAULT_HOPS, SILENCE_FACTOR, SILENCE_FLOOR, Master
from ..frame.ownership import owner_names
from ..frame.payloads import group_arrays, group_digests, scene_digest
from .ray_hosting import ActorHost, RayChannel, host_versions
from ..frame.rendering_actor import neighbour_table
from ..render import kernel_files
from ..render.kernel_files import host_key
from ..scene.scene_data import SceneData

log = logging.getLogger(__name__)

# Why these times:
# - The master's poll of an actor is answered on a lane of its own, so a busy actor answers within one call that
#   holds the GIL (an Embree query over one batch: milliseconds; a BVH build of a large scene: seconds). An actor
#   that cannot answer for 30 s is frozen, partitioned from us or hung in native code. Ray notices a dead node by
#   itself after about 15 s (3 s health checks × 5 failures), so this is the backstop for what Ray cannot see.
# - A poll with nothing to bring answers after a tenth of that, so a silent actor has missed ten heartbeats before
#   it is dropped, and an idle actor costs one round trip (about a millisecond of CPU) every 3 s.
# How long one message may keep an actor busy is the master's to say (Master.stall_limit); the poll reports it.
HEARTBEAT_TIMEOUT = 30.0
HEARTBEATS_PER_TIMEOUT = 10
_START_TIMEOUT = 120.0  # for every actor to be placed and answer (a fresh worker process imports numpy, embree)
_STOP_GRACE = 3.0  # seconds the actors get to leave their event loops after SHUTDOWN before they are killed
# The Ray Client server forks one process per client, and that process sometimes dies during the fork (a gRPC race,
# ray-project/ray#63202, a few per cent of connections); a new connection then usually succeeds.
_CLIENT_START_RETRIES = 2

VERSION_LABELS = {"python": "Python", "ray": "Ray", "troupe": "troupe", "protocol": "troupe wire protocol"}
# Differences here change no result but may change an image's last bits: a warning, or refused when strict.
FLOAT_LABELS = {"numpy": "numpy", "numba": "numba", "embree": "Embree (embreex)", "cpu": "CPU instruction set"}


class RayEngineError(RuntimeError):
    """The cluster cannot host a render: no connection, no CPUs, actors that do not start."""


class VersionMismatch(RayEngineError):
    """The master and the cluster's hosts run different Python, Ray, troupe or protocol versions.

    `master` holds this process's versions, `hosts` maps a host's description to its versions; the message lists
    every difference with both values."""

    def __init__(self, message: str, master: dict, hosts: dict[str, dict]):
        super().__init__(message)
        self.master, self.hosts = master, hosts


def version_differences(master: dict, hosts: dict[str, dict], labels: dict = VERSION_LABELS) -> list[str]:
    """One line per version that differs, naming the master's value and each differing host's."""
    lines = []
    for key, label in labels.items():
        by_value: dict[str, list[str]] = {}
        for where, versions in hosts.items():
            if str(versions.get(key)) != str(master.get(key)):
                by_value.setdefault(str(versions.get(key)), []).append(where)
        for value, where in by_value.items():
            lines.append(f"{label}: the master has {master.get(key)}, {', '.join(where)} {value}")
    return lines


def check_versions(master: dict, hosts: dict[str, dict], strict: bool = False) -> None:
    """Raise VersionMismatch if any host's Python, Ray, troupe or protocol differs from the master's. A different
    numpy, numba, Embree or CPU instruction set is logged as a warning (the image is then the same only to its last
    bits), or raises too when `strict`."""
    lines = version_differences(master, hosts)
    if lines:
        raise VersionMismatch("the Ray cluster does not run what this master runs (every host needs the same "
                              "Python, Ray and troupe): " + "; ".join(lines), master, hosts)
    floats = version_differences(master, hosts, FLOAT_LABELS)
    if floats and strict:
        raise VersionMismatch("the Ray cluster's hosts may compute different last bits (strict_versions asks for "
                              "the same numpy, numba, Embree and CPU instruction set): " + "; ".join(floats),
                              master, hosts)
    if floats:
        log.warning("the image may differ in its last bits between hosts: %s", "; ".join(floats))


def mismatch_from_ray(err: Exception, master: dict) -> VersionMismatch | None:
    """Ray's own connect-time check ("Version mismatch: The cluster was started with: Ray: … Python: …") as a
    VersionMismatch, or None for any other error."""
    text = str(err)
    if "Version mismatch" not in text:
        return None
    found = re.findall(r"Ray: (\S+)\s+Python: (\S+)", text)
    cluster = {"ray": found[0][0], "python": found[0][1]} if found else {}
    differing = {k: v for k, v in cluster.items() if v != master[k]}
    lines = [f"{VERSION_LABELS[k]}: the master has {master[k]}, the cluster {v}" for k, v in differing.items()]
    return VersionMismatch("the Ray cluster does not run what this master runs: "
                           + ("; ".join(lines) or text), master, {"cluster": {**master, **cluster}})


@dataclass
class _Poll:
    """The master's poll of one actor's outbox, in flight: its ObjectRef and when it was sent."""

    ref: object
    sent: float


class _BatchedChannel:
    """A channel from the master to one ActorHost that gathers the master's messages into a batch until `flush`
    sends it in one call: the master hands out a frame's units in one handler, and a Ray call costs about the same
    whether it carries one message or a hundred. `unsent` is the engine's list of channels with a batch waiting."""

    def __init__(self, handle, unsent: list[_BatchedChannel]):
        self.handle, self.batch, self._unsent = handle, [], unsent

    def send_bytes(self, data: bytes) -> None:
        if not self.batch:
            self._unsent.append(self)
        self.batch.append(data)

    def flush(self) -> None:
        self.handle.deliver_all.remote(self.batch)
        self.batch = []


class RayEngine(HostedEngine):
    """Rendering actors on a Ray cluster. See the module docstring.

    `address`: None joins the cluster this process is already connected to, or the one `ray.init()` finds
    (RAY_ADDRESS, a cluster started on this machine, else a new one-node cluster here); "auto" joins the cluster
    this machine belongs to (an error if there is none); "ray://HOST:PORT" connects as a Ray Client (the head's
    client server, port 10001 by default); "HOST:PORT" joins the cluster whose head is there. `actors`: how many
    rendering actors (default: one per CPU of the cluster). `runtime_env` is passed to every actor (e.g. env_vars).
    `heartbeat_timeout` and `stall_timeout` (None: max(60 s, 10 × the slowest unit so far)) bound how long a silent
    or stuck actor keeps its units; see the comment on HEARTBEAT_TIMEOUT and Master.stall_limit. `silence_floor` is the
    local engine's: the least time an actor that answers its polls but holds up the frame without sending anything
    is given before it is taken as lost (see Master.silent). `owners`: rasterizer owner actors (1: the master sums
    the tiles itself).
    """

    def __init__(self, address: str | None = None, actors: int | None = None, *, tracer: str = DEFAULT_TRACER,
                 topology: str = "auto", hops: int = DEFAULT_HOPS, heartbeat_timeout: float = HEARTBEAT_TIMEOUT,
                 stall_timeout: float | None = None, runtime_env: dict | None = None,
                 start_timeout: float = _START_TIMEOUT, strict_versions: bool = False,
                 silence_floor: float = SILENCE_FLOOR, ship_kernels: bool = True, owners: int = 1):
        """`strict_versions`: refuse hosts whose numpy, numba, Embree or CPU instruction set differ from this
        master's, instead of warning (see check_versions). `ship_kernels`: give the hosts whose kernel key is this
        host's its compiled kernels, so that they need not compile (see render/kernel_files.py)."""
        super().__init__()
        if actors is not None and actors < 1 or owners < 1:
            raise ValueError(f"actors and owners must be at least 1, not {actors} and {owners}")
        if heartbeat_timeout <= 0:
            raise ValueError(f"heartbeat_timeout must be positive, not {heartbeat_timeout}")
        self.address, self.requested_actors, self.owners = address, actors, owners
        self.tracer, self.topology, self.hops = tracer, topology, hops
        self.heartbeat_timeout, self.stall_timeout = heartbeat_timeout, stall_timeout
        self.silence_floor, self.ship_kernels = silence_floor, ship_kernels
        self._poll_wait = heartbeat_timeout / HEARTBEATS_PER_TIMEOUT
        # Between two messages the master waits in `_gather` for the actors' polls, which answer at least every
        # poll wait: waking up more often would find nothing new.
        self.idle_timeout = self._poll_wait
        self.runtime_env, self.start_timeout = runtime_env, start_timeout
        self.strict_versions = strict_versions
        self._owns_ray = False
        self._hosts: dict[str, object] = {}  # actor or owner name -> ActorHost handle
        self._runs: dict[str, object] = {}  # actor name -> the ObjectRef of its event loop
        self._where: dict[str, dict] = {}  # actor name -> its versions, host and node
        self._master: Master | None = None
        self._group_refs: dict[str, object] = {}  # group digest -> the object-store ref of its wire bytes
        self._held: dict[str, frozenset[str]] = {}  # actor name -> the group digests it was given
        self._pending: deque[bytes] = deque()  # collected from the actors, not yet handed to the master
        self._polls: dict[str, _Poll] = {}
        self._unsent: list[_BatchedChannel] = []
        self._reported: set[str] = set()
        self._faults: Faults | None = None  # what TROUPE_FAULTS asked for when the actors started

    # --- session ---
    def close(self) -> None:
        """Stop every actor and the post, let go of the scene, and disconnect if this engine connected. The
        engine may be used again (it reconnects)."""
        self._stop_actors()
        self._group_refs = {}
        if self._owns_ray and ray.is_initialized():
            ray.shutdown()
        self._owns_ray = False

    def names(self) -> list[str]:
        owners = set(self.owner_names())
        return [name for name in self._hosts if name not in owners]

    def owner_names(self) -> list[str]:
        return owner_names(self.owners)

    def handle(self, actor: str):
        """The Ray actor handle hosting `actor`, a rendering actor or an owner (for tests and tools:
        `ray.kill(engine.handle("actor-1"))`)."""
        return self._hosts[actor]

    def send_raw(self, actor: str, data: bytes) -> None:
        """Put raw bytes into an actor's inbox (for tests of an actor's robustness)."""
        self._hosts[actor].deliver.remote(data)

    def placement(self) -> dict[str, dict]:
        """Where each actor runs: {"host", "ip", "node", "pid"} and its versions."""
        return {name: dict(info) for name, info in self._where.items()}

    @property
    def actors(self) -> int:
        return len(self.names())

    def connect(self) -> None:
        """Connect to the cluster (render does this on first use); a connection this process already has is used as
        it is. Raises VersionMismatch if Ray's own check finds that the cluster runs another Python or Ray,
        RayEngineError if the cluster cannot be reached."""
        if ray.is_initialized():
            return
        for attempt in range(_CLIENT_START_RETRIES + 1):
            try:
                ray.init(address=self.address, logging_level=logging.WARNING, log_to_driver=False)
                break
            except Exception as err:  # noqa: BLE001 - whatever Ray raises, the user needs to know what failed
                if attempt < _CLIENT_START_RETRIES and _client_server_died(self.address, err):
                    log.warning("ray engine: the Ray Client server at %s failed to start a session; trying again",
                                self.address)
                    continue
                mismatch = mismatch_from_ray(err, host_versions())
                if mismatch is not None:
                    raise mismatch from err
                raise RayEngineError(f"cannot connect to the Ray cluster at {self.address or 'the default address'}"
                                     f": {type(err).__name__}: {_first_line(err)}") from err
        self._owns_ray = True

    def start(self) -> None:
        """Connect, start the actors and check that every host runs the master's versions."""
        if self._hosts:
            return
        faults = self._faults = Faults.from_environment()
        if faults is not None:
            faults.announce()
        self.connect()
        cpus = float(ray.cluster_resources().get("CPU", 0.0))
        count = self.requested_actors or int(cpus)
        if count < 1 or cpus <= 0:
            raise RayEngineError(f"the Ray cluster has {cpus:g} CPUs: no room for rendering actors")
        names, owners = [f"actor-{i}" for i in range(count)], self.owner_names()
        # One CPU each; more actors than CPUs share them, so that all can be placed. An owner asks for none: it
        # does the master's share of the work for its band (67–132 µs a TILE, BENCHMARKS.md), which the rendering
        # actors' CPUs can spare, and a cluster whose every CPU renders must still find room for it.
        per_actor = min(1.0, cpus / count)
        try:
            options = {"scheduling_strategy": "SPREAD", "max_restarts": 0}
            if self.runtime_env:
                options["runtime_env"] = self.runtime_env
            for name in names + owners:
                share = 0 if name in owners else per_actor
                self._hosts[name] = ActorHost.options(num_cpus=share, **options).remote(name, self.tracer)
            self._where = self._wait_for_actors(names + owners)
            check_versions(host_versions(), _by_node(self._where), self.strict_versions)
            # Neighbours on the ring are, as far as possible, on the same host: most steals stay local.
            ring = sorted(names, key=lambda n: (self._where[n]["node"], int(n.split("-")[1])))
            table = neighbour_table(ring, self.topology)
            bundle = self._kernel_bundle()
            now = time.monotonic()
            injected = (faults.spec, faults.seed) if faults else (None, 0)
            for name in names + owners:
                if name in owners:
                    self._runs[name] = self._hosts[name].run_owner.remote(*injected)
                else:
                    fits = bundle is not None and self._where[name].get("kernels") == host_key()
                    self._runs[name] = self._hosts[name].run.remote(self._hosts, table[name], *injected,
                                                                    bundle if fits else None)
                self._polls[name] = _Poll(self._hosts[name].collect.remote(self._poll_wait), now)
        except BaseException:
            self._stop_actors()
            raise
        channels, inbox = {n: _BatchedChannel(h, self._unsent) for n, h in self._hosts.items()}, self._master_inbox
        if faults is not None:
            endpoint = faults.endpoint("master")
            channels, inbox = endpoint.wrap(channels), endpoint.inbox(inbox)
        self._master = Master(channels, inbox)
        self._reported = set()
        self._held = {}

    def _kernel_bundle(self):
        """This host's compiled kernels in the object store, for the hosts of the same key (None if this host has
        none, or the engine was told not to ship them)."""
        if not self.ship_kernels:
            return None
        data = kernel_files.bundle()
        return None if data is None else ray.put(data)

    # --- rendering ---
    def _troupe_broken(self) -> bool:
        return bool(self._reported) or self._any_loop_ended()

    def _place(self, scene: SceneData) -> Placement:
        """Put each group of the scene's arrays (geometry, materials, lights, camera) into the object store once
        per content hash and give each actor the references of the current ones: a frame where only the camera
        moved sends only the camera, and the actors keep their BVH. Each group travels in our own wire format (a
        SCENE message's bytes), so nothing of the scene crosses a host as a pickle."""
        arrays, meta = scene.to_arrays()
        digests = group_digests(arrays)
        refs, placed = {}, {}
        for group, members in group_arrays(arrays).items():
            digest = digests[group]
            ref = self._group_refs.get(digest)
            if ref is None:
                wire = encode(Message(MessageType.SCENE, "master", {"digest": digest, "arrays": members}))
                ref = ray.put(wire)  # bytes: Ray stores them as msgpack, with no pickle
                placed[group] = len(wire)
            refs[digest] = ref
        self._group_refs = refs  # the groups no longer used are let go here
        current = frozenset(refs)
        for name in self.names():  # the owners open no scene
            host = self._hosts[name]
            if self._held.get(name) != current:
                host.hold_groups.remote({digest: [ref] for digest, ref in refs.items()})
                self._held[name] = current
        handle = {"groups": dict(digests), "meta": meta}
        return Placement(scene_digest(arrays, meta, digests), handle, digests, placed)

    # --- the master's inbox: the actors' polls, and their health ---
    def _master_inbox(self, timeout: float) -> bytes | None:
        self._master.tick()
        # The master calls its inbox between two handlers: what the last one sent goes out now.
        while self._unsent:
            self._unsent.pop().flush()
        # The master's handlers are short, so it only fetches mail once its mailbox is empty (timeout > 0).
        if not self._pending and timeout > 0:
            self._gather(timeout)
        return self._pending.popleft() if self._pending else None

    def _gather(self, timeout: float) -> None:
        """Wait up to `timeout` seconds for any actor's poll to answer or its event loop to end; take in the
        messages that came, poll again, and lose the actors that are gone, stalled or silent."""
        # An actor that answers its polls can still hold the frame up for good: one whose END_OF_FRAME, steal
        # answer or TERMINATE_REQUEST was lost waits for ever. The master names it, as on the local engine; only
        # here, where every message gathered before has been handled, is its view of who was heard up to date.
        for name in self._master.silent(self.silence_floor):
            if name not in self._reported:
                self._lose(name, "silent: the frame waits on it, and it has sent nothing for longer than "
                                 f"max({self.silence_floor:g} s, {SILENCE_FACTOR:g} × the slowest unit)")
        watched = [n for n in self._master.members if n not in self._reported]
        if not watched:
            return
        runs = {self._runs[n]: n for n in watched}
        polls = {self._polls[n].ref: n for n in watched}
        ready, _ = ray.wait([*runs, *polls], num_returns=1, timeout=timeout)
        if ready:  # and whatever else is in by now, in one go
            ready, _ = ray.wait([*runs, *polls], num_returns=len(runs) + len(polls), timeout=0)
        for ref in ready:  # first: how an actor's event loop ended tells best why it is gone
            if ref in runs:
                kill = self._faults.rate("kill") if self._faults is not None else 0.0
                self._lose(runs[ref], f"its event loop ended: {_outcome(ref)}"
                                      + (f" (TROUPE_FAULTS has kill:{kill:g}: fault injection may have killed it)"
                                         if kill else ""))
        now = time.monotonic()
        limit = self._master.stall_limit(self.stall_timeout)
        for ref in ready:
            name = polls.get(ref)
            if name is None:
                continue
            try:
                answer = ray.get(ref)
            except RayError as err:
                if name not in self._reported:
                    self._lose(name, f"its poll failed ({type(err).__name__}: {_first_line(err)})")
                continue
            self._pending.extend(answer["messages"])  # also from an actor just lost: its tiles are as good
            if name in self._reported:
                continue
            if answer["busy"] > limit:
                self._lose(name, f"stalled: one message has kept it busy for {answer['busy']:.1f} s (the limit "
                                 f"is {limit:.1f} s)")
                continue
            self._polls[name] = _Poll(self._hosts[name].collect.remote(self._poll_wait), now)
        for name in watched:
            late = now - self._polls[name].sent - self._poll_wait
            if name not in self._reported and late > self.heartbeat_timeout:
                self._lose(name, f"silent: no answer to a heartbeat for {late:.1f} s (the limit is "
                                 f"{self.heartbeat_timeout:.1f} s)")

    def _lose(self, name: str, why: str) -> None:
        """Tell the master that `name` is gone, and make sure it is: a silent actor that woke up later would
        only trace duplicates."""
        self._reported.add(name)
        where = self._where.get(name, {})
        why = f"{why} (on {where.get('ip', '?')}, node {str(where.get('node', '?'))[:8]})"
        log.warning("ray engine: lost %s: %s", name, why)
        try:
            ray.kill(self._hosts[name], no_restart=True)
        except RayError:
            pass  # already gone
        self._master.lose(name, why)

    # --- actors ---
    def _wait_for_actors(self, names: list[str]) -> dict[str, dict]:
        refs = {self._hosts[n].versions.remote(): n for n in names}
        ready, waiting = ray.wait(list(refs), num_returns=len(refs), timeout=self.start_timeout)
        if waiting:
            cpus = ray.cluster_resources().get("CPU", 0)
            raise RayEngineError(f"{len(waiting)} of {len(names)} rendering actors did not start within "
                                 f"{self.start_timeout:g} s ({', '.join(refs[r] for r in waiting)}); the cluster "
                                 f"has {cpus:g} CPUs")
        where = {}
        for ref in ready:
            try:
                where[refs[ref]] = ray.get(ref)
            except RayError as err:
                raise RayEngineError(f"{refs[ref]} could not start on the cluster: {_first_line(err)} (is troupe "
                                     f"installed on every host? pip install 'troupe[cluster]')") from err
        return where

    def _any_loop_ended(self) -> bool:
        if not self._runs:
            return False
        ended, _ = ray.wait(list(self._runs.values()), num_returns=len(self._runs), timeout=0)
        return bool(ended)

    def _stop_actors(self) -> None:
        """SHUTDOWN to every actor, a grace period for their event loops to end, then kill them all."""
        if ray.is_initialized():
            stop = encode(Message(MessageType.SHUTDOWN, "master"))
            for name, host in self._hosts.items():
                if name in self._runs and name not in self._reported:
                    RayChannel(host).send_bytes(stop)
            if self._runs and not self._cancel.is_set():  # a cancelled frame's actors hold nothing worth waiting for
                ray.wait(list(self._runs.values()), num_returns=len(self._runs), timeout=_STOP_GRACE)
            for host in self._hosts.values():
                try:
                    ray.kill(host, no_restart=True)
                except RayError:
                    pass  # already gone
        for bookkeeping in (self._hosts, self._runs, self._where, self._polls, self._unsent, self._pending):
            bookkeeping.clear()
        self._reported, self._held = set(), {}
        self._master = None


def _by_node(where: dict[str, dict]) -> dict[str, dict]:
    """The actors' reports, one per node, named "actor-0, actor-3 on 10.0.0.2 (node 5f2a01c3)"."""
    nodes: dict[str, list[str]] = {}
    for name, info in where.items():
        nodes.setdefault(info["node"], []).append(name)
    return {f"{', '.join(names)} on {where[names[0]]['ip']} (node {node[:8]})": where[names[0]]
            for node, names in nodes.items()}


# What Ray's client proxy says when the per-client server it starts dies or never comes up; both are Ray's own races
# under load (the server's shim exits before the proxy reads its command line), not a fault of the cluster.
_CLIENT_SERVER_START_FAILURES = ("Starting Ray client server failed", "in start_specific_server")


def _client_server_died(address: str | None, err: BaseException) -> bool:
    return (bool(address) and address.startswith("ray://")
            and any(failure in str(err) for failure in _CLIENT_SERVER_START_FAILURES))


def _first_line(err: BaseException) -> str:
    """The gist of a Ray error: its first line, and the line that says why an actor died if there is one."""
    lines = [line.strip() for line in str(err).splitlines() if line.strip()]
    if not lines:
        return type(err).__name__
    because = next((line for line in lines[1:] if "because" in line), None)
    return f"{lines[0]} {because}" if because else lines[0]


def _outcome(ref) -> str:
    """How an actor's event loop ended, in one line."""
    try:
        ray.get(ref, timeout=0)
    except RayError as err:
        return f"{type(err).__name__}: {_first_line(err)}"
    return "it returned (an unexpected SHUTDOWN?)"
