"""Virtual time for the simulated engine: the event queue, the network between hosts, and the host of one actor.

A host is one simulated process: it holds one unchanged actor (the master or a rendering actor), the wire bytes
that have reached it, and a clock of its own. When it has mail, it runs one handler of its actor at a time, as the
actor's own event loop would; every CPU cost of that handler (decoding, tracing, encoding, the transport) is
charged to the host's clock, so a handler lasts as long as it would on the machine that was measured, and what it
sends leaves when it has been encoded. Messages cross a network of per-host links (`Network`): each one costs its
latency plus its size over the sender's and the receiver's link, and queues behind the others on a busy link.
"""
from __future__ import annotations

import heapq
import itertools
import time
from collections import Counter, deque
from dataclasses import dataclass
from typing import Callable

from troupe.protocol import MessageType
from troupe.protocol.wire import HEADER

from .simulated_costs import MessageCosts


@dataclass(frozen=True)
class Network:
    """Every host's link: one-way `latency` in seconds and `bandwidth` in bytes per second in each direction."""

    latency: float
    bandwidth: float

    def __post_init__(self) -> None:
        if self.latency < 0 or self.bandwidth <= 0:
            raise ValueError(f"a network needs latency >= 0 and bandwidth > 0, not {self.latency}, {self.bandwidth}")

    @classmethod
    def of(cls, latency_us: float, bandwidth_gbps: float) -> Network:
        return cls(latency_us * 1e-6, bandwidth_gbps * 1e9 / 8)


LAN = Network.of(50.0, 10.0)


class EventQueue:
    """Actions ordered by virtual time; equal times run in the order they were scheduled, so a run is
    deterministic. `running` is the host whose handler runs now: the sender of whatever is sent."""

    def __init__(self) -> None:
        self.now = 0.0
        self.running: Host | None = None
        self._heap: list[tuple[float, int, Callable[[], None]]] = []
        self._order = itertools.count()

    def at(self, time: float, action: Callable[[], None]) -> None:
        if time < self.now:
            raise ValueError(f"cannot schedule at {time} s: the clock is already at {self.now} s")
        heapq.heappush(self._heap, (time, next(self._order), action))

    @property
    def pending(self) -> int:
        return len(self._heap)

    def run_next(self) -> bool:
        """Run the earliest action; False when there is none."""
        if not self._heap:
            return False
        self.now, _, action = heapq.heappop(self._heap)
        action()
        return True


def message_type(data: bytes) -> MessageType | None:
    """The type in a message's header, without decoding it (None for bytes that are no message)."""
    try:
        return MessageType(HEADER.unpack_from(data)[2])
    except Exception:  # noqa: BLE001 - anything that is not a header: the receiving actor rejects it itself
        return None


class Host:
    """One simulated process. The engine sets `actor` once the actor is built with this host's `clock` and
    `inbox`. `spent` is CPU seconds by what they were spent on ("trace", or a message type's name);
    `real_seconds` is what its handlers really took in this process, to check the charged costs against."""

    def __init__(self, name: str, events: EventQueue, costs: MessageCosts, speed: float = 1.0):
        if speed <= 0:
            raise ValueError(f"{name}: a host's relative speed must be positive, not {speed}")
        self.name, self.events, self.costs, self.speed = name, events, costs, speed
        self.actor = None
        self.t = 0.0
        self.alive = True
        self.arrived: deque[bytes] = deque()
        self.spent: Counter[str] = Counter()
        self.first_ray: float | None = None  # when the first RAY reached this host
        self.last_tile: float | None = None  # when this host's last TILE left
        self.real_seconds = 0.0
        self._stepping = False
        self._timer_wake: float | None = None

    def clock(self) -> float:
        return self.t

    def charge(self, seconds: float, what: str) -> None:
        """Spend `seconds` of CPU of the measured machine, slower or faster by this host's speed."""
        cost = seconds / self.speed
        self.t += cost
        self.spent[what] += cost

    def inbox(self, timeout: float) -> bytes | None:
        # The actor drains its inbox before every handler; decoding is the first thing a message costs.
        if not self.arrived:
            return None
        data = self.arrived.popleft()
        kind = message_type(data)
        self.charge(self.costs.receive_seconds(kind, len(data)), kind.name if kind else "bad")
        return data

    def deliver(self, data: bytes) -> None:
        if not self.alive:
            return
        if self.first_ray is None and message_type(data) == MessageType.RAY:
            self.first_ray = self.events.now
        self.arrived.append(data)
        self._wake()

    def step(self) -> None:
        """Run one handler, at the later of now and the end of the previous one."""
        self._stepping = False
        if not self.alive or self.actor.stopped:
            return
        self.t = max(self.t, self.events.now)
        self.events.running = self
        started = time.perf_counter()
        self.actor.receive(0.0)
        if len(self.actor.mailbox):
            self.actor.event_loop(counter=1)
        self.real_seconds += time.perf_counter() - started
        if self.arrived or len(self.actor.mailbox):
            self._wake()
        due = self.actor.next_timer
        if due is not None and due != self._timer_wake:
            # A message the actor sends itself later (a thief's retry): the host steps again when it is due.
            self._timer_wake = due
            self.events.at(max(due, self.events.now), self.step)

    def kill(self) -> None:
        self.alive = False
        self.arrived.clear()

    def _wake(self) -> None:
        if not self._stepping and self.alive:
            self._stepping = True
            self.events.at(max(self.t, self.events.now), self.step)


class Links:
    """The hosts' network links. A message leaves the sender's link in the order sent, then queues on the
    receiver's link behind whatever else arrives there first; unloaded, it takes latency + size / bandwidth."""

    def __init__(self, events: EventQueue, network: Network):
        self.events, self.network = events, network
        self._egress_free: dict[str, float] = {}
        self._ingress_free: dict[str, float] = {}

    def carry(self, sender: str, receiver: Host, data: bytes, depart: float) -> None:
        transmit = len(data) / self.network.bandwidth
        # A host's own messages leave in its own clock's order, so its link is reserved at once ...
        start = max(depart, self._egress_free.get(sender, 0.0))
        self._egress_free[sender] = start + transmit
        sent = start + transmit
        # ... but several senders share a receiver's link, which is taken in virtual-time order.
        self.events.at(start + self.network.latency, lambda: self._arrive(receiver, data, transmit, sent))

    def _arrive(self, receiver: Host, data: bytes, transmit: float, sent: float) -> None:
        begin = max(self.events.now, self._ingress_free.get(receiver.name, 0.0))
        done = max(begin + transmit, sent + self.network.latency)
        self._ingress_free[receiver.name] = done
        self.events.at(done, lambda: receiver.deliver(data))


class NetworkChannel:
    """A Channel to one host over the links. One channel per receiver serves every sender (at 1024 actors a
    channel per pair would be a million objects): the sender is the host whose handler is running."""

    def __init__(self, receiver: Host, links: Links):
        self.receiver, self._links = receiver, links

    def send_bytes(self, data: bytes) -> None:
        sender = self._links.events.running
        kind = message_type(data)
        sender.charge(sender.costs.send_seconds(len(data)), kind.name if kind else "bad")
        if kind == MessageType.TILE:
            sender.last_tile = sender.t
        self._links.carry(sender.name, self.receiver, data, sender.t)
