"""What things cost on the measured machine: the simulated engine's inputs, measured by `simulated_calibration`.

- `UnitCosts`: the seconds one actor takes to trace a work unit, from the units of a real render of the scene: a
  map of each pixel's cost per sample, plus a fixed cost per unit (the tracer's own overhead). A unit of any
  rectangle and sample range costs its fixed part plus its pixels' costs times its samples, so units calibrated at
  a low sample count scale linearly to any other.
- `MessageCosts`: a host's CPU per message: receiving one (decoding it and running its handler, less what the
  handler sends), by message type, and sending one (encoding it and the transport); each a fixed part plus a part
  per byte.
- `SetupCosts`: the scene's size on the wire, the seconds to load it and to build its BVH.

`Calibration` holds all three for one scene and machine, as plain values (`to_json` / `from_json`).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Iterable

import numpy as np

from troupe.protocol import MessageType

from ..render.work import WorkUnit


@dataclass(frozen=True)
class LinearCost:
    """`fixed` seconds plus `per_byte` seconds per byte."""

    fixed: float
    per_byte: float = 0.0

    def __call__(self, nbytes: int) -> float:
        return self.fixed + self.per_byte * nbytes

    def __add__(self, other: LinearCost) -> LinearCost:
        return LinearCost(self.fixed + other.fixed, self.per_byte + other.per_byte)


FREE = LinearCost(0.0)


@dataclass
class MessageCosts:
    """A host's CPU seconds per message. `receive` maps a MessageType name to its cost; a type never measured
    costs `send` (the same decode-sized work the other way round)."""

    receive: dict[str, LinearCost] = field(default_factory=dict)
    send: LinearCost = FREE

    def receive_seconds(self, kind: MessageType | None, nbytes: int) -> float:
        cost = self.receive.get(kind.name) if kind is not None else None
        return (cost or self.send)(nbytes)

    def send_seconds(self, nbytes: int) -> float:
        return self.send(nbytes)

    def with_transport(self, send: LinearCost, receive: LinearCost) -> MessageCosts:
        """These costs plus a transport's own CPU for each message sent and each received."""
        return MessageCosts({k: v + receive for k, v in self.receive.items()}, self.send + send)

    def to_json(self) -> dict:
        return {"receive": {k: [v.fixed, v.per_byte] for k, v in self.receive.items()},
                "send": [self.send.fixed, self.send.per_byte]}

    @classmethod
    def from_json(cls, value: dict) -> MessageCosts:
        return cls({k: LinearCost(*v) for k, v in value["receive"].items()}, LinearCost(*value["send"]))


NO_COSTS = MessageCosts()


class UnitCosts:
    """Seconds to trace a work unit: `per_unit` plus Σ over its pixels of `per_sample` × its samples."""

    def __init__(self, per_sample: np.ndarray, per_unit: float = 0.0):
        if per_sample.ndim != 2 or not np.isfinite(per_sample).all() or (per_sample < 0).any():
            raise ValueError("per_sample must be a finite, non-negative (height, width) map of seconds")
        self.per_sample, self.per_unit = per_sample.astype(np.float64), float(per_unit)
        self._rects: dict[tuple[int, int, int, int], float] = {}

    @classmethod
    def from_records(cls, records: Iterable[tuple[WorkUnit, float]], width: int, height: int,
                     per_unit: float = 0.0) -> UnitCosts:
        """The map from (unit, seconds) pairs of a render that covered every pixel: each unit's cost less
        `per_unit`, spread evenly over its pixels and samples (units over the same pixels are averaged)."""
        cost = np.zeros((height, width))
        covered = np.zeros((height, width))
        for unit, seconds in records:
            per_path = max(0.0, seconds - per_unit) / unit.paths
            cost[unit.y0:unit.y1, unit.x0:unit.x1] += per_path * unit.samples
            covered[unit.y0:unit.y1, unit.x0:unit.x1] += unit.samples
        if not covered.all():
            raise ValueError(f"the records cover {int((covered > 0).sum())} of the {width * height} pixels")
        return cls(cost / covered, per_unit)

    @property
    def width(self) -> int:
        return self.per_sample.shape[1]

    @property
    def height(self) -> int:
        return self.per_sample.shape[0]

    def seconds(self, unit: WorkUnit) -> float:
        if unit.x1 > self.width or unit.y1 > self.height:
            raise ValueError(f"unit {unit.unit_id} lies outside the {self.width}×{self.height} cost map")
        rect = (unit.x0, unit.y0, unit.x1, unit.y1)
        per_sample = self._rects.get(rect)
        if per_sample is None:
            per_sample = self._rects[rect] = float(self.per_sample[unit.y0:unit.y1, unit.x0:unit.x1].sum())
        return self.per_unit + per_sample * unit.samples


@dataclass(frozen=True)
class SetupCosts:
    """Per actor: the scene's bytes to fetch, the seconds to load them and to build the BVH."""

    scene_bytes: int = 0
    load_seconds: float = 0.0
    bvh_seconds: float = 0.0


@dataclass
class Calibration:
    """One scene on one machine: the records behind its unit costs and what messages and set-up cost."""

    records: list[tuple[WorkUnit, float]]
    width: int
    height: int
    per_unit: float
    master: MessageCosts
    actor: MessageCosts
    setup: SetupCosts
    notes: dict = field(default_factory=dict)

    def unit_costs(self) -> UnitCosts:
        return UnitCosts.from_records(self.records, self.width, self.height, self.per_unit)

    def to_json(self) -> dict:
        return {"width": self.width, "height": self.height, "per_unit": self.per_unit,
                "records": [[u.x0, u.y0, u.x1, u.y1, u.s0, u.s1, s] for u, s in self.records],
                "master": self.master.to_json(), "actor": self.actor.to_json(),
                "setup": {"scene_bytes": self.setup.scene_bytes, "load_seconds": self.setup.load_seconds,
                          "bvh_seconds": self.setup.bvh_seconds}, "notes": self.notes}

    @classmethod
    def from_json(cls, value: dict) -> Calibration:
        records = [(WorkUnit(i, 0, *r[:6]), float(r[6])) for i, r in enumerate(value["records"])]
        return cls(records, value["width"], value["height"], value["per_unit"],
                   MessageCosts.from_json(value["master"]), MessageCosts.from_json(value["actor"]),
                   SetupCosts(**value["setup"]), value.get("notes", {}))
