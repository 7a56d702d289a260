"""The tracers of the simulated engine: they cost a unit's measured time on the actor's virtual clock and trace
nothing, so a simulation of a thousand actors runs on one core.

`VirtualTracer` returns the tile a calibration run recorded for the unit (the simulated image is then that run's,
bit for bit), else the tile of an inner tracer where one is given (a test double), else a zero tile of the right
shape (the timing of a frame does not depend on its pixels). `ZeroTileTracer` is a real engine's tracer that
returns zero tiles at once: with it a real master is fed tiles as fast as its actors can send them, which is how
its saturation is measured and checked against the simulation.
"""
from __future__ import annotations

import numpy as np

from ..render.work import RenderSettings, TileResult, WorkUnit
from .simulated_costs import UnitCosts
from .simulated_events import Host

# A recorded tile is keyed by what determines its pixels; the unit id is only a number in one frame's plan.
TileKey = tuple[int, int, int, int, int, int, int]


def tile_key(unit: WorkUnit) -> TileKey:
    return (unit.frame, unit.x0, unit.y0, unit.x1, unit.y1, unit.s0, unit.s1)


class ZeroTiles:
    """Zero tiles, one read-only array per shape: what the master receives is its own decoded copy anyway."""

    def __init__(self) -> None:
        self._zeros: dict[tuple[int, int], np.ndarray] = {}

    def tile(self, unit: WorkUnit, settings: RenderSettings, seconds: float) -> TileResult:
        shape = (unit.height, unit.width)
        zero = self._zeros.get(shape)
        if zero is None:
            zero = self._zeros[shape] = np.zeros((*shape, 3), np.float32)
            zero.flags.writeable = False
        features = (zero, zero) if settings.features else (None, None)
        return TileResult(unit, zero, zero, seconds, unit.paths, *features)


class ZeroTileTracer:
    """A tracer for the real engines ("troupe.backend.engines.simulated_tracer:ZeroTileTracer"): zero tiles,
    no tracing."""

    def __init__(self, scene, settings: RenderSettings, bvh=None):
        self.settings, self._zeros = settings, ZeroTiles()

    def trace(self, unit: WorkUnit) -> TileResult:
        return self._zeros.tile(unit, self.settings, 0.0)


class VirtualTracer:
    """Traces on `host`'s clock: each unit costs `costs.seconds(unit)` at the host's speed. `traced` lists the
    ids of the units it traced, in order."""

    def __init__(self, host: Host, costs: UnitCosts, settings: RenderSettings,
                 recorded: dict[TileKey, TileResult] | None = None, inner=None):
        self.host, self.costs, self.settings = host, costs, settings
        self.recorded, self.inner, self._zeros = recorded or {}, inner, ZeroTiles()
        self.traced: list[int] = []

    def trace(self, unit: WorkUnit) -> TileResult:
        self.traced.append(unit.unit_id)
        self.host.charge(self.costs.seconds(unit), "trace")
        seconds = self.costs.seconds(unit) / self.host.speed
        recorded = self.recorded.get(tile_key(unit))
        if recorded is not None:
            return TileResult(unit, recorded.even, recorded.odd, seconds, recorded.rays, recorded.albedo,
                              recorded.normal)
        if self.inner is not None:
            tile = self.inner.trace(unit)
            tile.seconds = seconds
            return tile
        return self._zeros.tile(unit, self.settings, seconds)
