"""The rasterizer: sums the TILEs of a frame into an image that does not depend on their arrival order.

Floating-point addition is not associative, so the order of the sums is fixed: each tile rectangle adds its sample
ranges in ascending order, in float64, and a range that arrives early waits until the ranges before it are in.
The finished image is (even + odd) / spp rounded once to float32, bitwise the same for any number of actors, any
stealing, any re-issued unit; so are the denoising features' images (albedo, normal), summed the same way.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..render.work import TileResult, WorkUnit


@dataclass
class FrameImage:
    """A finished frame: the image, the two half-buffers (means over even and over odd samples) and the denoising
    features (means over all samples of the first hit's albedo and world-space shading normal; None unless the
    frame's settings asked for them)."""

    image: np.ndarray  # (H, W, 3) float32
    even: np.ndarray  # (H, W, 3) float32
    odd: np.ndarray  # (H, W, 3) float32, all zero when spp == 1
    albedo: np.ndarray | None = None  # (H, W, 3) float32
    normal: np.ndarray | None = None  # (H, W, 3) float32

    def error_estimate(self) -> float:
        """The estimated relative RMS error of `image`: the half-buffers are independent estimates, so
        ((even - odd) / 2)² estimates each pixel's variance of the mean. NaN when spp == 1."""
        if not self.odd.any() and self.even.any():
            return float("nan")
        variance = np.mean(((self.even.astype(np.float64) - self.odd) / 2.0) ** 2)
        mean = float(np.mean(self.image, dtype=np.float64))
        return float(np.sqrt(variance) / mean) if mean > 0 else float("nan")


class Rasterizer:
    """Collects the tiles of one frame's units. `add` drops duplicates and units outside the frame."""

    def __init__(self, width: int, height: int, spp: int, units: list[WorkUnit], features: bool = False):
        """`features`: sum the tiles' denoising features too (a tile without them counts as zero)."""
        self.width, self.height, self.spp = width, height, spp
        self._acc = np.zeros((2, height, width, 3), np.float64)  # even, odd: the ordered, finished sums
        # albedo, normal: summed in the same order
        self._features = np.zeros((2, height, width, 3), np.float64) if features else None
        self._done = np.zeros((height, width), np.int64)  # samples included in _acc, per pixel
        self._rects: dict[tuple[int, int, int, int], list[int]] = {}  # rectangle -> its s0 values, ascending
        self._unit_rect: dict[int, WorkUnit] = {}
        for unit in units:
            rect = (unit.x0, unit.y0, unit.x1, unit.y1)
            self._rects.setdefault(rect, []).append(unit.s0)
            self._unit_rect[unit.unit_id] = unit
        for starts in self._rects.values():
            starts.sort()
        self._next = {rect: 0 for rect in self._rects}  # index of the next sample range to add
        self._waiting: dict[tuple, dict[int, TileResult]] = {rect: {} for rect in self._rects}
        self._received: set[int] = set()
        self.nonfinite = 0  # non-finite radiance values zeroed, a tracer bug made visible in the statistics

    @property
    def complete(self) -> bool:
        return len(self._received) == len(self._unit_rect)

    def missing(self) -> list[WorkUnit]:
        return [u for uid, u in self._unit_rect.items() if uid not in self._received]

    def add(self, tile: TileResult) -> bool:
        """Include a tile; False (and nothing changes) for a duplicate or a unit this frame never issued."""
        unit = self._unit_rect.get(tile.unit.unit_id)
        if unit is None or unit != tile.unit or unit.unit_id in self._received:
            return False
        self._received.add(unit.unit_id)
        even, odd = self._finite(tile.even), self._finite(tile.odd)
        rect = (unit.x0, unit.y0, unit.x1, unit.y1)
        kept = TileResult(unit, even, odd)
        if self._features is not None:
            kept.albedo, kept.normal = (np.zeros_like(even) if v is None else self._finite(v)
                                        for v in (tile.albedo, tile.normal))
        self._waiting[rect][unit.s0] = kept
        starts, waiting = self._rects[rect], self._waiting[rect]
        while self._next[rect] < len(starts) and starts[self._next[rect]] in waiting:
            ready = waiting.pop(starts[self._next[rect]])
            self._acc[0, unit.y0:unit.y1, unit.x0:unit.x1] += ready.even
            self._acc[1, unit.y0:unit.y1, unit.x0:unit.x1] += ready.odd
            if self._features is not None:
                self._features[0, unit.y0:unit.y1, unit.x0:unit.x1] += ready.albedo
                self._features[1, unit.y0:unit.y1, unit.x0:unit.x1] += ready.normal
            self._done[unit.y0:unit.y1, unit.x0:unit.x1] += ready.unit.samples
            self._next[rect] += 1
        return True

    def preview(self) -> np.ndarray:
        """The image so far, for progressive display: every tile received, each pixel over its own sample count.
        Not bitwise stable (waiting tiles are added in arrival order); `result()` is."""
        total = self._acc.sum(axis=0)
        count = self._done.astype(np.float64)
        for waiting in self._waiting.values():
            for tile in waiting.values():
                u = tile.unit
                total[u.y0:u.y1, u.x0:u.x1] += tile.even + tile.odd
                count[u.y0:u.y1, u.x0:u.x1] += u.samples
        return (total / np.maximum(count, 1.0)[..., None]).astype(np.float32)

    def result(self) -> FrameImage:
        """The finished frame. Raises RuntimeError while units are missing."""
        if not self.complete:
            raise RuntimeError(f"{len(self._unit_rect) - len(self._received)} units of the frame are missing")
        n_even, n_odd = (self.spp + 1) // 2, self.spp // 2
        image = ((self._acc[0] + self._acc[1]) / self.spp).astype(np.float32)
        even = (self._acc[0] / n_even).astype(np.float32)
        odd = (self._acc[1] / n_odd).astype(np.float32) if n_odd else np.zeros_like(even)
        if self._features is None:
            return FrameImage(image, even, odd)
        albedo, normal = (self._features / self.spp).astype(np.float32)
        return FrameImage(image, even, odd, albedo, normal)

    def _finite(self, values: np.ndarray) -> np.ndarray:
        bad = ~np.isfinite(values)
        if bad.any():
            self.nonfinite += int(bad.sum())
            values = np.where(bad, np.float32(0.0), values)
        return values
