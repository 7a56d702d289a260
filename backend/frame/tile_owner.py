"""The rasterizer owner: an actor that sums the TILEs of its band of the image, so the master no longer has to.

One frame at an owner, as the master drives it (see `Master` and `ownership`):
- OWNERSHIP gives it the frame's units whose tiles it owns, and the rendering actors' names; it answers HELLO, so
  that the master hands out no RAY before every owner is ready.
- TILE (from any rendering actor) goes into its own `Rasterizer`, which sums each tile's sample ranges in order:
  the tile's bits are those the master would have summed. A duplicate is dropped by unit id. Which units it took
  in goes to the master as TILE_DONE, several at a time: whenever no other TILE waits in its mailbox, or a batch
  is full, so a busy owner sends one small message for many tiles.
- The barrier reaches it: a rendering actor that asks the master to terminate asks every owner first, on the
  channel its TILEs took, so the request arrives after them. Once every live actor has asked in the master's
  current round (END_OF_FRAME says which round and who is lost), the owner sends what it has taken in and asks
  the master too; the master ends the frame only when the actors and the owners have asked. A reminder
  (END_OF_FRAME with "remind") makes it send and ask at once, whoever it has heard from.
- TERMINATE_ACK: it answers with REGION, its finished tiles' sums, which the master installs in its rasterizer.
"""
from __future__ import annotations

import logging
import time
from typing import Callable

from troupe.protocol import Actor, MessageType, method

from .ownership import region_to_wire, ownership_from_wire
from .payloads import PayloadError, is_int, require, tile_from_wire
from .rasterizer import Rasterizer

log = logging.getLogger(__name__)

M = MessageType

# Completions sent in one TILE_DONE at most: a bound on the message, and on how long the master waits to hear of
# a tile from an owner that never finds its mailbox empty.
TILE_DONE_BATCH = 64


class TileOwner(Actor):
    def __init__(self, name: str, channels: dict, inbox: Callable[[float], bytes | None], *,
                 clock: Callable[[], float] = time.perf_counter):
        super().__init__(name, channels, inbox, clock=clock)
        self.frame: int | None = None
        self.rasterizer: Rasterizer | None = None
        self._actors: list[str] = []
        self._round: dict | None = None  # the master's latest END_OF_FRAME of this frame
        self._asked: dict[int, set[str]] = {}  # round -> the actors that asked in it
        self._asked_master: int | None = None  # the round this owner has asked the master in
        self._done: list[tuple[int, float, str]] = []  # (unit id, seconds, tracer) not yet told to the master
        self.duplicates = self.rejected = 0

    @method(M.OWNERSHIP)
    def on_ownership(self, msg) -> None:
        try:
            render, frame, features, units, actors = ownership_from_wire(msg.payload)
        except PayloadError as err:
            self.rejected += 1
            return log.warning("%s: rejected an OWNERSHIP: %s", self.name, err)
        width = max((u.x1 for u in units), default=0)
        height = max((u.y1 for u in units), default=0)
        spp = max((u.s1 for u in units), default=0)
        self.frame, self._actors = frame, actors
        self.rasterizer = Rasterizer(width, height, spp, units, features)
        self._round, self._asked, self._asked_master, self._done = None, {}, None, []
        self.send("master", M.HELLO, {"render": render, "owner": True})

    @method(M.TILE)
    def on_tile(self, msg) -> None:
        try:
            tile = tile_from_wire(msg.payload)
        except PayloadError as err:
            self.rejected += 1
            return log.warning("%s: rejected a TILE from %s: %s", self.name, msg.sender, err)
        if self.rasterizer is None or tile.unit.frame != self.frame or not self.rasterizer.add(tile):
            self.duplicates += 1
        else:
            self._done.append((tile.unit.unit_id, float(tile.seconds), msg.sender))
        if len(self._done) >= TILE_DONE_BATCH or not self.mailbox.count(M.TILE):
            self._tell_master()

    @method(M.END_OF_FRAME)
    def on_end_of_frame(self, msg) -> None:
        try:
            p = require(msg.payload, ("frame", "round", "lost"), "END_OF_FRAME")
            if not is_int(p["frame"]) or not is_int(p["round"]) or not isinstance(p["lost"], list):
                raise PayloadError(f"END_OF_FRAME needs an integer frame and round and a list of lost names")
        except PayloadError as err:
            self.rejected += 1
            return log.warning("%s: rejected an END_OF_FRAME: %s", self.name, err)
        if p["frame"] != self.frame or (self._round is not None and p["round"] < self._round["round"]):
            return  # another frame's, or a round that a newer one has replaced
        self._round = p
        if p.get("remind"):
            self._ask_master(force=True)
        else:
            self._maybe_ask_master()

    @method(M.TERMINATE_REQUEST)
    def on_terminate_request(self, msg) -> None:
        p = msg.payload
        if isinstance(p, dict) and p.get("frame") == self.frame and is_int(p.get("round")):
            self._asked.setdefault(int(p["round"]), set()).add(msg.sender)
            self._maybe_ask_master()

    @method(M.TERMINATE_ACK)
    def on_terminate_ack(self, msg) -> None:
        p = msg.payload
        if self.rasterizer is None or not isinstance(p, dict) or p.get("frame") != self.frame:
            return
        self._tell_master()
        self.send("master", M.REGION, region_to_wire(self.frame, self.rasterizer.finished_tiles(),
                                                     self.rasterizer.nonfinite))

    @method(M.SHUTDOWN)
    def on_shutdown(self, msg) -> None:
        self.stop()

    def _maybe_ask_master(self) -> None:
        if self._round is None:
            return
        waited_for = set(self._actors) - set(self._round["lost"])
        if waited_for <= self._asked.get(self._round["round"], set()):
            self._ask_master()

    def _ask_master(self, force: bool = False) -> None:
        """Send what this owner has taken in, then ask the master to terminate, once per round (again on a
        reminder: the master has not had the request)."""
        round_ = self._round["round"]
        if self._asked_master == round_ and not force:
            return
        self._asked_master = round_
        self._tell_master()
        self.send("master", M.TERMINATE_REQUEST, {"frame": self.frame, "round": round_})

    def _tell_master(self) -> None:
        if not self._done:
            return
        units, seconds, tracers = (list(column) for column in zip(*self._done))
        self._done = []
        self.send("master", M.TILE_DONE, {"frame": self.frame, "units": units, "seconds": seconds,
                                          "tracers": tracers})
