"""The rasterizer: sums the TILEs of a frame into an image that does not depend on their arrival order.

Floating-point addition is not associative, so the order of the sums is fixed: each tile rectangle adds its sample
ranges in ascending order, in float64, and a range that arrives early waits until the ranges before it are in.
The finished image is (even + odd) / n rounded once to float32, n the samples of the pixel's tile (the frame's spp,
unless adaptive sampling stopped the tile early: `extend` adds a round's units to the frame), bitwise the same for
any number of actors, any stealing, any re-issued unit; so are the denoising features' images (albedo, normal) and a
transparent film's alpha, summed the same way. The frame has alpha once a tile carries it (a transparent film's
tiles all do), so whoever makes the rasterizer need not say. It is the one accumulator of a frame: the engines'
results, a progressive display (`tile_preview`, `tile_alpha`) and the adaptive planner (`tile_sums`) all read it.
"""
from __future__ import annotations

import math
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
    alpha: np.ndarray | None = None  # (H, W) float32: a transparent film's (0 where the world shows), else None

    def error_estimate(self) -> float:
        """The estimated relative RMS error of `image`: the half-buffers are independent estimates, so
        ((even - odd) / 2)² estimates each pixel's variance of the mean. NaN when spp == 1."""
        if not self.odd.any() and self.even.any():
            return float("nan")
        variance = np.mean(((self.even.astype(np.float64) - self.odd) / 2.0) ** 2)
        mean = float(np.mean(self.image, dtype=np.float64))
        return float(np.sqrt(variance) / mean) if mean > 0 else float("nan")


class _TileSums:
    """One tile rectangle's ordered sums: the starts of its sample ranges in ascending order, the sums of the ranges
    added so far (even, odd and, with features, albedo and normal; float64, one contiguous block per tile, so that
    a tile is added in microseconds: this bounds how many tiles a second one master takes in), and the ranges that
    arrived before one ahead of them."""

    __slots__ = ("starts", "next", "samples", "rays", "sums", "alpha", "waiting", "units")

    def __init__(self, starts: list[int], height: int, width: int, layers: int):
        self.starts = sorted(starts)
        self.next = 0  # index of the next sample range to add
        self.samples = 0  # samples included in `sums`
        self.rays = 0  # rays traced for them
        self.sums = np.zeros((layers, height, width, 3), np.float64)
        self.alpha: np.ndarray | None = None  # (h, w) float64, from the first tile with alpha on
        self.waiting: dict[int, tuple[int, list[np.ndarray], np.ndarray | None]] = {}  # s0 -> (samples, layers, alpha)
        self.units: list[WorkUnit] = []  # the units issued for this rectangle


class Rasterizer:
    """Collects the tiles of one frame's units. `add` drops duplicates and units outside the frame."""

    def __init__(self, width: int, height: int, spp: int, units: list[WorkUnit], features: bool = False):
        """`features`: sum the tiles' denoising features too (a tile without them counts as zero)."""
        self.width, self.height, self.spp = width, height, spp
        self.features = features
        self._tiles: dict[tuple[int, int, int, int], _TileSums] = {}
        self._issued: dict[int, tuple[WorkUnit, _TileSums]] = {}
        self._received: set[int] = set()
        self.nonfinite = 0  # non-finite radiance values zeroed, a tracer bug made visible in the statistics
        self.alpha = False  # whether a tile carried alpha: the frame's film is transparent
        self.extend(units)

    def extend(self, units: list[WorkUnit]) -> None:
        """Add units to the frame (an adaptive round): each one's sample range must lie after every range issued
        before for its tile, so that the tile's sums stay in ascending sample order."""
        layers = 4 if self.features else 2
        for unit in sorted(units, key=lambda u: u.s0):
            rect = (unit.x0, unit.y0, unit.x1, unit.y1)
            if unit.unit_id in self._issued:
                raise ValueError(f"work unit {unit.unit_id} is already in the frame")
            sums = self._tiles.get(rect)
            if sums is None:
                sums = self._tiles[rect] = _TileSums([], rect[3] - rect[1], rect[2] - rect[0], layers)
            elif sums.starts and unit.s0 <= sums.starts[-1]:
                raise ValueError(f"work unit {unit.unit_id} starts at sample {unit.s0}, not after the tile's "
                                 f"ranges so far (the last starts at {sums.starts[-1]})")
            sums.starts.append(unit.s0)
            sums.units.append(unit)
            self._issued[unit.unit_id] = (unit, sums)

    @property
    def complete(self) -> bool:
        return len(self._received) == len(self._issued)

    @property
    def issued(self) -> int:
        """How many units the frame has."""
        return len(self._issued)

    @property
    def received(self) -> int:
        """How many of the frame's units have their tile in."""
        return len(self._received)

    def unit(self, unit_id: int) -> WorkUnit | None:
        """The frame's unit of that id, None for an id it never issued."""
        issued = self._issued.get(unit_id)
        return None if issued is None else issued[0]

    def has(self, unit_id: int) -> bool:
        """Whether `unit_id`'s tile is in."""
        return unit_id in self._received

    def finished_tiles(self) -> list[tuple[tuple[int, int, int, int], np.ndarray, int, int, np.ndarray | None]]:
        """Every tile rectangle whose sample ranges are all in: (rect, its float64 sums (layers, h, w, 3), its
        samples, its rays, its alpha sums or None), what a rasterizer owner hands the master (`install`)."""
        return [(rect, sums.sums, sums.samples, sums.rays, sums.alpha) for rect, sums in self._tiles.items()
                if sums.next == len(sums.starts)]

    def install(self, rect: tuple[int, int, int, int], sums: np.ndarray, samples: int, rays: int,
                alpha: np.ndarray | None) -> None:
        """Take a finished tile's ordered sums as another rasterizer summed them (a rasterizer owner's): its
        units count as received, and `result()` gives the bits it would have given had the tiles come here.
        Raises ValueError for a rectangle the frame does not have, one already summed here, or sums of another
        shape or sample count."""
        tile = self._tiles.get(rect)
        if tile is None or tile.next or tile.waiting:
            raise ValueError(f"tile {rect} is not a tile of this frame still to be summed")
        expected = sum(unit.samples for unit in tile.units)
        if sums.shape != tile.sums.shape or sums.dtype != np.float64 or samples != expected:
            raise ValueError(f"tile {rect}: sums of {sums.dtype}{sums.shape} over {samples} samples, not float64"
                             f"{tile.sums.shape} over {expected}")
        if alpha is not None and (alpha.shape != tile.sums.shape[1:3] or alpha.dtype != np.float64):
            raise ValueError(f"tile {rect}: alpha sums of {alpha.dtype}{alpha.shape}, not float64"
                             f"{tile.sums.shape[1:3]}")
        tile.sums[...] = sums
        tile.alpha = None if alpha is None else alpha.copy()
        self.alpha = self.alpha or alpha is not None
        tile.samples, tile.rays, tile.next = samples, rays, len(tile.starts)
        self._received.update(unit.unit_id for unit in tile.units)

    def missing(self) -> list[WorkUnit]:
        return [unit for uid, (unit, _) in self._issued.items() if uid not in self._received]

    def add(self, tile: TileResult) -> bool:
        """Include a tile; False (and nothing changes) for a duplicate or a unit this frame never issued."""
        unit = tile.unit
        issued = self._issued.get(unit.unit_id)
        if issued is None or unit.unit_id in self._received or issued[0] != unit:
            return False
        self._received.add(unit.unit_id)
        layers = [self._finite(tile.even), self._finite(tile.odd)]
        if self.features:
            layers += [np.zeros_like(tile.even) if v is None else self._finite(v) for v in (tile.albedo, tile.normal)]
        alpha = None if tile.alpha is None else self._finite(tile.alpha)
        self.alpha = self.alpha or alpha is not None
        sums = issued[1]
        sums.waiting[unit.s0] = (unit.samples, layers, alpha)
        sums.rays += int(tile.rays)
        while sums.next < len(sums.starts) and sums.starts[sums.next] in sums.waiting:
            samples, ready, ready_alpha = sums.waiting.pop(sums.starts[sums.next])
            for layer, values in zip(sums.sums, ready):
                layer += values
            if ready_alpha is not None:
                if sums.alpha is None:
                    sums.alpha = np.zeros(ready_alpha.shape, np.float64)
                sums.alpha += ready_alpha
            sums.samples += samples
            sums.next += 1
        return True

    def tile_sums(self, rect: tuple[int, int, int, int]) -> tuple[np.ndarray, np.ndarray, int, int]:
        """A tile's ordered float64 sums over its samples in so far (even and odd half, (h, w, 3) each), how many
        samples that is and the rays traced for them (read-only views: the adaptive planner's view of a tile)."""
        sums = self._tiles[rect]
        even, odd = sums.sums[0], sums.sums[1]
        even.flags.writeable = odd.flags.writeable = False
        return even, odd, sums.samples, sums.rays

    def samples(self) -> np.ndarray:
        """(H, W) int64: the samples summed into each pixel so far."""
        counts = np.zeros((self.height, self.width), np.int64)
        for (x0, y0, x1, y1), sums in self._tiles.items():
            counts[y0:y1, x0:x1] = sums.samples
        return counts

    @property
    def progress(self) -> float:
        """The fraction of the frame's units whose tiles are in."""
        return len(self._received) / len(self._issued) if self._issued else 1.0

    def preview(self) -> np.ndarray:
        """The image so far, for progressive display: every tile received, each pixel over its own sample count.
        Not bitwise stable (waiting tiles are added in arrival order); `result()` is."""
        image = np.zeros((self.height, self.width, 3), np.float32)
        for (x0, y0, x1, y1), sums in self._tiles.items():
            image[y0:y1, x0:x1] = self._mean(sums)[0]
        return image

    def tile_preview(self, unit: WorkUnit) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """The mean so far over the samples in of `unit`'s tile rectangle: radiance, and albedo and normal when
        the frame gathers features (else None), as float32 (h, w, 3) arrays (what a progressive display shows of
        the tile a new TILE changed)."""
        layers = self._mean(self._tiles[(unit.x0, unit.y0, unit.x1, unit.y1)])
        return layers[0], *(layers[1:] if self.features else (None, None))

    def tile_alpha(self, unit: WorkUnit) -> np.ndarray | None:
        """The mean alpha so far of `unit`'s tile rectangle, float32 (h, w); None unless the frame has alpha."""
        if not self.alpha:
            return None
        sums = self._tiles[(unit.x0, unit.y0, unit.x1, unit.y1)]
        total = np.zeros(sums.sums.shape[1:3]) if sums.alpha is None else sums.alpha.copy()
        count = sums.samples
        for samples, _, alpha in sums.waiting.values():
            total += samples if alpha is None else alpha
            count += samples
        return (total / max(count, 1)).astype(np.float32)

    @staticmethod
    def _mean(sums: _TileSums) -> list[np.ndarray]:
        total = sums.sums.copy()
        count = sums.samples
        for samples, layers, _ in sums.waiting.values():
            for layer, values in zip(total, layers):
                layer += values
            count += samples
        total /= max(count, 1)
        return [(total[0] + total[1]).astype(np.float32), *total[2:].astype(np.float32)]

    def result(self) -> FrameImage:
        """The finished frame. Raises RuntimeError while units are missing."""
        if not self.complete:
            raise RuntimeError(f"{len(self._issued) - len(self._received)} units of the frame are missing")
        acc = np.zeros((4 if self.features else 2, self.height, self.width, 3), np.float64)
        for (x0, y0, x1, y1), sums in self._tiles.items():
            acc[:, y0:y1, x0:x1] = sums.sums
        # Each pixel over its own tile's samples; a pixel no unit covers stays 0.
        count = np.maximum(self.samples(), 1)[..., None]
        n_odd = count // 2
        image = ((acc[0] + acc[1]) / count).astype(np.float32)
        even = (acc[0] / ((count + 1) // 2)).astype(np.float32)
        odd = np.where(n_odd > 0, acc[1] / np.maximum(n_odd, 1), 0.0).astype(np.float32)
        alpha = self._alpha(count[..., 0]) if self.alpha else None
        if not self.features:
            return FrameImage(image, even, odd, alpha=alpha)
        albedo, normal = (acc[2:] / count).astype(np.float32)
        return FrameImage(image, even, odd, albedo, normal, alpha)

    def _alpha(self, count: np.ndarray) -> np.ndarray:
        # A tile without alpha in a frame with it is opaque; a pixel no unit covers is transparent black.
        acc = np.zeros((self.height, self.width), np.float64)
        for (x0, y0, x1, y1), sums in self._tiles.items():
            acc[y0:y1, x0:x1] = sums.samples if sums.alpha is None else sums.alpha
        return (acc / count).astype(np.float32)

    def _finite(self, values: np.ndarray) -> np.ndarray:
        # One float64 sum is finite exactly when every float32 value is (it cannot overflow), and costs less than
        # an elementwise test; only a tile with a bad value pays for the second look.
        with np.errstate(invalid="ignore", over="ignore"):  # +inf and -inf sum to NaN: the case looked for
            total = values.sum(dtype=np.float64)
        if math.isfinite(total):
            return values
        bad = ~np.isfinite(values)
        self.nonfinite += int(bad.sum())
        return np.where(bad, np.float32(0.0), values)
