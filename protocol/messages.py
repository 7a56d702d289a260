"""Message types, their priorities and the message itself: the paper's `message(identifier, type, priority)`."""
from __future__ import annotations

from dataclasses import dataclass
from enum import IntEnum


class MessageType(IntEnum):
    """The kinds of message. The values are the ids on the wire: never renumber one, only add new ones."""

    TRANSFER = 1  # stolen RAY units arriving from a neighbour
    STEAL = 2  # a starved neighbour asks for work
    SCENE = 3
    RAY = 4  # one work unit: (frame, tile rectangle, sample range)
    END_OF_FRAME = 5  # the master's low-priority barrier: no RAY of this frame is left to hand out
    TILE = 6
    TERMINATE_REQUEST = 7
    TERMINATE_ACK = 8
    FRAME_DONE = 9
    HELLO = 10
    SHUTDOWN = 11
    ERROR = 12
    STATS = 13
    COMPILING = 14  # an actor compiles the tracer before it reads its mail: wait for it
    OWNERSHIP = 15  # the master tells a rasterizer owner the frame's units whose tiles it owns
    TILE_DONE = 16  # an owner tells the master which units' tiles it has taken in
    REGION = 17  # an owner hands the master its finished tiles' sums at the end of the frame


# Larger runs first. TRANSFER outranks RAY so that stolen work lands between two ray batches; END_OF_FRAME ranks
# below RAY so that an actor only sees it once its own RAY units are done; SHUTDOWN preempts everything.
PRIORITY: dict[MessageType, int] = {
    MessageType.SHUTDOWN: 100,
    MessageType.TRANSFER: 50,
    MessageType.STEAL: 40,
    MessageType.SCENE: 30,
    MessageType.RAY: 20,
    MessageType.END_OF_FRAME: 10,
    MessageType.TILE: 0,
    MessageType.TERMINATE_REQUEST: 0,
    MessageType.TERMINATE_ACK: 0,
    MessageType.FRAME_DONE: 0,
    MessageType.HELLO: 0,
    MessageType.STATS: 0,
    MessageType.ERROR: 0,
    MessageType.COMPILING: 0,
    MessageType.OWNERSHIP: 0,  # before any TILE: the master hands out RAYs only once every owner has it
    MessageType.TILE_DONE: 0,
    MessageType.REGION: 0,
}

DEFAULT_PRIORITY = -1  # reserved: "use PRIORITY[type]"


@dataclass
class Message:
    """One message between actors.

    `payload` holds plain values — None, bool, int, float, str, bytes, lists, tuples and dicts of them — and numpy
    arrays of any numeric or bool dtype and shape, nested. `priority` left at -1 becomes `PRIORITY[type]` on
    construction; a sender may give another value (any i16 except the reserved -1). `seq` is set by `Actor.send`.
    """

    type: MessageType
    sender: str
    payload: object = None
    seq: int = 0
    priority: int = DEFAULT_PRIORITY

    def __post_init__(self) -> None:
        self.type = MessageType(self.type)
        if self.priority == DEFAULT_PRIORITY:
            self.priority = PRIORITY[self.type]
