"""Fault injection: messages lost, repeated, corrupted or late, and actors killed, on demand.

    TROUPE_FAULTS="drop:0.01,duplicate:0.01,corrupt:0.01,delay:0.05,kill:0.001" TROUPE_FAULTS_SEED=7 troupe render ...

Both engines wrap every channel that carries messages between the master and the actors, and between actors, in
the faults that `TROUPE_FAULTS` names, and announce them on stderr ("faults injected: ...") each time they start
their actors. A render under faults must give the fault-free image bit for bit, or fail with a clear error in
bounded time; it is how the tests, and a user checking a cluster, see that the frame protocol survives a bad
network. Each message sent meets at most one of these (their probabilities may add up to at most 1):

- drop: it is never delivered.
- duplicate: it is delivered twice.
- corrupt: it is delivered with one bit flipped; the receiver's checksum rejects it (counted as a bad message), so
  it is lost too, but noticed.
- delay: it is delivered up to DELAY_MAX seconds late (uniformly); messages sent after it may overtake it.

- kill: each time an actor has traced a work unit, its process exits with this probability (os._exit, exit code
  KILLED_EXIT_CODE) instead of sending the unit's TILE: with u units in a frame, about kill × u actors die in it.

Given TROUPE_FAULTS_SEED (default 0), the fate of the n-th message on each link (sender → receiver), and whether an
actor dies after its n-th unit, are fixed; which message is the n-th one still depends on timing where actors
steal. The engine's own messages (SHUTDOWN, its reports of a lost actor) and an actor's messages to itself are
never faulty.
"""
from __future__ import annotations

import heapq
import itertools
import math
import os
import random
import sys
import time
from dataclasses import dataclass
from typing import Callable

from troupe.protocol import Channel, MessageType
from troupe.protocol.wire import HEADER

ENV, SEED_ENV = "TROUPE_FAULTS", "TROUPE_FAULTS_SEED"
MESSAGE_FAULTS = ("drop", "duplicate", "corrupt", "delay")
KINDS = MESSAGE_FAULTS + ("kill",)
DELAY_MAX = 1.0
KILLED_EXIT_CODE = 86  # what the local engine reports as a lost worker's exit code


class FaultSpecError(ValueError):
    """TROUPE_FAULTS or TROUPE_FAULTS_SEED does not say what faults to inject."""


@dataclass(frozen=True)
class Faults:
    """Parsed TROUPE_FAULTS: (kind, probability) in the order given, and the seed."""

    rates: tuple[tuple[str, float], ...]
    seed: int = 0

    @classmethod
    def parse(cls, text: str | None, seed: int = 0) -> Faults | None:
        """The faults `text` names ("kind:probability,..."), or None for none (unset or blank). Raises
        FaultSpecError naming the variable and the bad item."""
        if text is None or not text.strip():
            return None
        rates: dict[str, float] = {}
        for item in text.split(","):
            kind, colon, value = (part.strip() for part in item.partition(":"))
            why = None
            if not colon:
                why = "it is not kind:probability"
            elif kind not in KINDS:
                why = f"unknown kind {kind!r}; the kinds are {', '.join(KINDS)}"
            elif kind in rates:
                why = f"{kind} is given twice"
            else:
                try:
                    rate = float(value)
                except ValueError:
                    rate = math.nan
                if not 0.0 <= rate <= 1.0:  # also NaN
                    why = f"the probability {value!r} is not a number from 0 to 1"
            if why is not None:
                raise FaultSpecError(f"{ENV}: bad item {item.strip()!r} in {text!r}: {why}")
            rates[kind] = rate
        total = sum(r for k, r in rates.items() if k in MESSAGE_FAULTS)
        if total > 1.0:
            raise FaultSpecError(f"{ENV}: the probabilities of {', '.join(MESSAGE_FAULTS)} in {text!r} add up to "
                                 f"{total:g}; a message meets at most one of them, so they may add up to 1 at most")
        return cls(tuple(rates.items()), seed)

    @classmethod
    def from_environment(cls, environ=os.environ) -> Faults | None:
        """The faults TROUPE_FAULTS and TROUPE_FAULTS_SEED ask for, or None."""
        seed_text = environ.get(SEED_ENV, "").strip() or "0"
        try:
            seed = int(seed_text)
        except ValueError:
            raise FaultSpecError(f"{SEED_ENV}: {seed_text!r} is not an integer") from None
        return cls.parse(environ.get(ENV), seed)

    @property
    def spec(self) -> str:
        """The faults as TROUPE_FAULTS text (parse(spec, seed) gives them back): how they travel to a host."""
        return ",".join(f"{kind}:{rate!r}" for kind, rate in self.rates)

    def rate(self, kind: str) -> float:
        return dict(self.rates).get(kind, 0.0)

    def __str__(self) -> str:
        return f"{', '.join(f'{kind}:{rate:g}' for kind, rate in self.rates)} (seed {self.seed})"

    def announce(self, stream=None) -> None:
        print(f"faults injected: {self}", file=stream or sys.stderr, flush=True)

    def endpoint(self, sender: str, *, clock: Callable[[], float] = time.monotonic,
                 exit: Callable[[int], None] = os._exit) -> Endpoint:
        """The faults on what `sender` sends. `clock` and `exit` are there for tests."""
        return Endpoint(self, sender, clock, exit)


class Endpoint:
    """Everything one actor (or the master) sends: `wrap` its channels, and its inbox with `inbox`, through which
    the messages held back by a delay leave once they are due. Owned by the thread that runs that actor."""

    def __init__(self, faults: Faults, sender: str, clock: Callable[[], float], exit: Callable[[int], None]):
        self.faults, self.sender = faults, sender
        self._clock, self._exit = clock, exit
        self._kill = faults.rate("kill")
        self._units = random.Random(f"{faults.seed}:kill:{sender}")
        self._held: list[tuple[float, int, Channel, bytes]] = []  # (due, order, channel, bytes): a heap
        self._order = itertools.count()

    def wrap(self, channels: dict[str, Channel]) -> dict[str, Channel]:
        return {name: FaultyChannel(self, name, channel) for name, channel in channels.items()}

    def inbox(self, inbox: Callable[[float], bytes | None]) -> Callable[[float], bytes | None]:
        """`inbox`, waiting no longer than until the next held message is due, and sending those that are."""

        def faulty_inbox(timeout: float) -> bytes | None:
            self.release()
            if self._held and timeout > 0:
                timeout = min(timeout, max(0.0, self._held[0][0] - self._clock()))
            return inbox(timeout)

        return faulty_inbox

    def release(self) -> None:
        """Send the held messages that are due."""
        while self._held and self._held[0][0] <= self._clock():
            _, _, channel, data = heapq.heappop(self._held)
            channel.send_bytes(data)

    def hold(self, channel: Channel, data: bytes, seconds: float) -> None:
        heapq.heappush(self._held, (self._clock() + seconds, next(self._order), channel, data))

    def unit_done(self) -> None:
        """An actor is about to send a TILE: it may die instead."""
        if self._kill and self._units.random() < self._kill:
            print(f"faults: {self.sender} killed by fault injection ({ENV} kill:{self._kill:g})", file=sys.stderr,
                  flush=True)
            self._exit(KILLED_EXIT_CODE)


class FaultyChannel:
    """A channel whose messages meet the endpoint's faults on their way into `inner`."""

    def __init__(self, endpoint: Endpoint, receiver: str, inner: Channel):
        self.endpoint, self.receiver, self.inner = endpoint, receiver, inner
        faults = endpoint.faults
        self._random = random.Random(f"{faults.seed}:{endpoint.sender}->{receiver}")
        # The message faults as cumulative thresholds of one draw, so that each message meets at most one.
        bounds, total = [], 0.0
        for kind in MESSAGE_FAULTS:
            total += faults.rate(kind)
            bounds.append((total, kind))
        self._bounds = [(bound, kind) for bound, kind in bounds if faults.rate(kind) > 0]

    def send_bytes(self, data: bytes) -> None:
        self.endpoint.release()
        if _type_id(data) == MessageType.TILE:
            self.endpoint.unit_done()
        draw = self._random.random()
        fate = next((kind for bound, kind in self._bounds if draw < bound), None)
        if fate == "drop":
            return
        if fate == "corrupt":
            flipped = bytearray(data)
            bit = self._random.randrange(8 * len(flipped))
            flipped[bit // 8] ^= 1 << (bit % 8)
            data = bytes(flipped)
        elif fate == "delay":
            return self.endpoint.hold(self.inner, data, self._random.uniform(0.0, DELAY_MAX))
        self.inner.send_bytes(data)
        if fate == "duplicate":
            self.inner.send_bytes(data)


def _type_id(data: bytes) -> int | None:
    """The message type in a header, read without decoding the message."""
    return HEADER.unpack_from(data)[2] if len(data) >= HEADER.size else None
