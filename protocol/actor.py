"""The actor: handlers bound to message types, named channels, and the paper's eventLoop.

An Actor knows nothing of processes, pipes or Ray. Its host hands it outgoing channels and an inbox function and
calls `event_loop`; the same actor runs unchanged on any engine.
"""
from __future__ import annotations

import heapq
import itertools
import logging
import time
import traceback
from collections import Counter
from typing import Callable, Protocol, runtime_checkable

from .mailbox import Mailbox
from .messages import DEFAULT_PRIORITY, PRIORITY, Message, MessageType
from .wire import WireError, decode, encode

log = logging.getLogger(__name__)

RESERVED_CHANNELS = ("self", "sender")


@runtime_checkable
class Channel(Protocol):
    """A transport endpoint that delivers bytes to one actor's inbox."""

    def send_bytes(self, data: bytes) -> None: ...


class ChannelError(LookupError):
    """`Actor.send` named a channel the actor does not have."""


def method(type: MessageType) -> Callable:
    """Bind the decorated Actor method to messages of `type`. Stack it to bind one function to several types.

    A subclass inherits its bases' bindings; it rebinds a type with its own @method, or overrides the bound
    function by defining one of the same name.
    """
    message_type = MessageType(type)

    def bind(function: Callable) -> Callable:
        function._troupe_handles = getattr(function, "_troupe_handles", ()) + (message_type,)
        return function

    return bind


class _OwnMailbox:
    """The "self" channel: bytes sent to it go through the actor's own receive path into its mailbox."""

    def __init__(self, actor: Actor) -> None:
        self._actor = actor

    def send_bytes(self, data: bytes) -> None:
        self._actor._accept(data, own=True)


class Actor:
    """A plain class. Subclasses define handlers with `@method(MessageType.X) def on_x(self, msg): ...`.

    `channels` are the named outgoing channels ("master", neighbours such as "left"/"right" or "n0".."nk", any
    others). "self" is added here: a message to it goes into this actor's own mailbox. "sender" means the channel
    of whoever sent the message being handled, found by sender name in `peers` (a name -> Channel map the engine
    fills), else among `channels` under that name. `inbox(timeout_seconds)` returns the next raw message bytes,
    or None if none came in time.

    `counters` counts "received.<TYPE>", "sent.<TYPE>", "bad_messages", "unhandled.<TYPE>" and "handler_errors".
    """

    _handler_names: dict[MessageType, str] = {}

    def __init_subclass__(cls, **kwargs) -> None:
        super().__init_subclass__(**kwargs)
        names: dict[MessageType, str] = {}
        for klass in reversed(cls.__mro__):
            own: dict[MessageType, str] = {}
            for attribute, value in vars(klass).items():
                for message_type in getattr(value, "_troupe_handles", ()):
                    if message_type in own:
                        raise TypeError(
                            f"{klass.__qualname__} binds two handlers to {message_type.name}: "
                            f"{own[message_type]} and {attribute}"
                        )
                    own[message_type] = attribute
            names.update(own)
        cls._handler_names = names

    def __init__(self, name: str, channels: dict[str, Channel], inbox: Callable[[float], bytes | None], *,
                 clock: Callable[[], float] = time.monotonic) -> None:
        for reserved in RESERVED_CHANNELS:
            if reserved in channels:
                raise ValueError(f"{name}: the channel name {reserved!r} is reserved; the actor provides it")
        self.name = name
        self.channels: dict[str, Channel] = {**channels, "self": _OwnMailbox(self)}
        self.peers: dict[str, Channel] = {}
        self.mailbox = Mailbox()
        self.counters: Counter[str] = Counter()
        self.stopped = False
        self._inbox = inbox
        self._clock = clock
        self._timers: list[tuple[float, int, bytes]] = []  # (due, order, wire bytes) of send_later's messages
        self._timer_order = itertools.count()
        self._seq = 0
        self._handling: Message | None = None
        self._handlers = {t: getattr(self, n) for t, n in type(self)._handler_names.items()}

    def send(self, channel: str, type: MessageType, payload: object = None, priority: int | None = None) -> None:
        """Send a message of `type` on the named channel, numbered with this actor's next sequence number.

        `priority` overrides PRIORITY[type] for this message. Raises ChannelError for an unknown channel and
        WireError for a payload that cannot travel.
        """
        target = self._channel(channel)
        seq = self._seq + 1
        msg = Message(type, self.name, payload, seq, DEFAULT_PRIORITY if priority is None else priority)
        data = encode(msg)
        self._seq = seq
        target.send_bytes(data)
        self.counters[f"sent.{msg.type.name}"] += 1

    def send_later(self, delay: float, type: MessageType, payload: object = None) -> int:
        """Send a message to this actor itself once `delay` seconds have passed on its clock (a retry after a
        back-off). It is encoded now, and queued by the first `receive` at or after its time. Returns a token for
        `cancel_later`."""
        self._seq += 1
        data = encode(Message(type, self.name, payload, self._seq))
        token = next(self._timer_order)
        heapq.heappush(self._timers, (self._clock() + delay, token, data))
        return token

    def cancel_later(self, token: int) -> None:
        """Forget a `send_later` message that is not queued yet (what it would have checked has happened)."""
        self._timers = [timer for timer in self._timers if timer[1] != token]
        heapq.heapify(self._timers)

    @property
    def next_timer(self) -> float | None:
        """When the earliest `send_later` message is due, on the actor's clock; None when none waits."""
        return self._timers[0][0] if self._timers else None

    def receive(self, timeout: float = 0.0) -> int:
        """Drain the inbox into the mailbox, waiting up to `timeout` seconds for the first message (no longer
        than until the next `send_later` message is due), then queue the `send_later` messages that are due.

        A message that does not decode is logged and counted in counters["bad_messages"]; the actor carries on.
        Returns how many messages were queued. An error of the inbox itself (a closed transport) propagates: it is
        the host's to handle.
        """
        queued = 0
        if self._timers:
            timeout = min(timeout, max(0.0, self._timers[0][0] - self._clock()))
        data = self._inbox(timeout)
        while data is not None:
            queued += self._accept(data)
            data = self._inbox(0.0)
        now = self._clock() if self._timers else 0.0
        while self._timers and self._timers[0][0] <= now:
            queued += self._accept(heapq.heappop(self._timers)[2], own=True)
        return queued

    def event_loop(self, counter: int | None = None, idle_timeout: float = 0.05) -> None:
        """Handle messages, highest priority first, until `counter` messages are handled (None: until stopped).

        The inbox is drained again before every message, so a TRANSFER that arrived while a RAY handler ran is
        handled before the next queued RAY. Every message taken from the mailbox counts towards `counter`, also
        one with no handler (counted and logged) or whose handler raised (logged, counted, and reported to
        "master" as an ERROR {"actor", "type", "error", "traceback"}). `idle_timeout` is how long one wait for
        the inbox lasts when the mailbox is empty, so `stop()` from another thread is seen that often.
        """
        handled = 0
        while not self.stopped and (counter is None or handled < counter):
            self.receive(0.0 if len(self.mailbox) else idle_timeout)
            msg = self.mailbox.pop()
            if msg is None:
                continue
            self._dispatch(msg)
            handled += 1

    def stop(self) -> None:
        """Make event_loop return once the current handler is done."""
        self.stopped = True

    def _accept(self, data: bytes, own: bool = False) -> bool:
        try:
            msg = decode(data)
        except WireError as err:
            self.counters["bad_messages"] += 1
            origin = f" from {err.sender}" if err.sender else ""
            log.warning("%s dropped a bad message%s: %s", self.name, origin, err)
            return False
        if not own:  # the frame protocol's order (RAY before END_OF_FRAME) is not another sender's to change
            msg.priority = PRIORITY[msg.type]
        self.mailbox.push(msg)
        self.counters[f"received.{msg.type.name}"] += 1
        return True

    def _dispatch(self, msg: Message) -> None:
        handler = self._handlers.get(msg.type)
        if handler is None:
            key = f"unhandled.{msg.type.name}"
            self.counters[key] += 1
            # One warning per type is enough to spot a wiring mistake; a stream of them would drown the log.
            level = logging.WARNING if self.counters[key] == 1 else logging.DEBUG
            log.log(level, "%s has no handler for %s (from %s); dropped", self.name, msg.type.name, msg.sender)
            return
        self._handling = msg
        try:
            handler(msg)
        except Exception as err:
            self.counters["handler_errors"] += 1
            log.exception("%s failed to handle %s from %s", self.name, msg.type.name, msg.sender)
            self._report_error(msg, err)
        finally:
            self._handling = None

    def _report_error(self, msg: Message, err: Exception) -> None:
        # An error while handling an ERROR is not reported back: that could circle between two actors forever.
        if "master" not in self.channels or msg.type == MessageType.ERROR:
            return
        report = {
            "actor": self.name,
            "type": msg.type.name,
            "error": f"{type(err).__name__}: {err}",
            "traceback": traceback.format_exc(),
        }
        try:
            self.send("master", MessageType.ERROR, report)
        except Exception:
            log.exception("%s could not report an error to the master", self.name)

    def _channel(self, name: str) -> Channel:
        if name == "sender":
            if self._handling is None:
                raise ChannelError(
                    f"{self.name}: 'sender' means the sender of the message being handled; there is none"
                )
            return self._sender_channel(self._handling)
        try:
            return self.channels[name]
        except KeyError:
            raise ChannelError(f"{self.name} has no channel {name!r}; it has {sorted(self.channels)}") from None

    def _sender_channel(self, msg: Message) -> Channel:
        if msg.sender == self.name:
            return self.channels["self"]
        channel = self.peers.get(msg.sender)
        if channel is None:
            channel = self.channels.get(msg.sender)
        if channel is None:
            raise ChannelError(
                f"{self.name} has no channel to {msg.sender!r}, the sender of the {msg.type.name} being handled; "
                f"the engine adds it to peers"
            )
        return channel
