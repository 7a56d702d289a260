"""Adaptive sampling: the master renders in sampling rounds and stops sampling the tiles that have enough samples.

    result = render_adaptive(engine, scene, settings, noise_threshold=0.03, min_spp=16).adaptive
    result.image, result.samples  # (H, W, 3) float32; (H, W) samples each pixel received

`noise_threshold` t is the relative RMS error the whole image should reach (so its relative MSE is about t²);
`settings.spp` caps the samples of any pixel. Round 0 gives every tile `min_spp` samples. The rounds run in one
frame session: the next round is planned only when every TILE of this one is in the frame's rasterizer (the one
accumulator of the frame), and the master then reopens the barrier with the new round's units. Then
each tile's error is estimated from its two half-buffers (`relative_error`) and the master sets how many samples
each tile should end with; a tile that has them (its error is below its tolerance) receives no more work, every
other tile gets its next sample range, at most doubling its samples per round.

**The estimator.** The even and the odd samples of a pixel are two independent estimates of its value, so with n_e
even and n_o odd samples and means e and o, (e − o)² n_e n_o / n² estimates the variance of the pixel's mean (((e
− o) / 2)² when n_e = n_o). With the Sobol sampler the two halves are still unbiased but not independent: samples
2k and 2k + 1 are a stratified pair, whose errors partly cancel in the full mean, so the estimate errs high,
towards more samples; the decisions remain a pure function of the sums. A tile's error e is the root mean, over
its pixels and channels, of that variance divided by (mean² + floor²): a relative error, so a bright and a dim
region are judged alike, with a floor for dark pixels, where a relative error means nothing. The floor is the mean
value of the whole image after round 0, so a threshold means the same at any exposure; on the Cornell box it is
about 0.1, close to the √1e-2 by which `relative_mse` (benchmarks/anchors.py) floors its denominator, so e²
estimates the tile's share of that metric. The pixel's own noisy mean in the denominator makes e high by about 1.5
δ² (δ: the relative noise of a pixel's mean; 2 % at δ = 12 %), which errs towards more samples.

**The allocation.** With σ = e √n (the tile's error per sample) and c its rays per path (its cost; rays, unlike
seconds, are a pure function of the samples), the image's relative MSE mean(σ² / n) for a given cost Σ c n is
least when n ∝ σ / √c. So each tile's target is n* = σ / √c · mean(σ √c) / t², which brings the image to t²; its
tolerance, the error it stops at, is t · √(σ √c / mean(σ √c)). Tiles with no noise stop after round 0; noisy or
cheap ones get more samples. Equal tolerances for every tile (what a per-pixel threshold does) would spend the
same samples for the same mean error as uniform sampling, n ∝ σ², and gain nothing on the mean.

**Against Cycles.** Cycles also compares the full mean with a half-buffer of every other sample, but per pixel
and against one threshold: its error is the summed |difference| over RGB divided by the square root of the summed
value (an error in units of √intensity, not a relative one), checked every few samples after its minimum, with the
converged mask dilated so that a pixel next to an unconverged one keeps sampling. That evens out the noise across
the image; Troupe's allocation instead minimises the image's mean error for the time spent, and decides per tile,
because a tile is its unit of work and messages: a thousand pixels also make the estimate far less noisy than one
pixel's, so no tile stops on a few lucky samples (a decision made on the samples it stops is slightly biased; over
a tile that bias is negligible, over one pixel it is not).

**Determinism.** The rounds depend only on the tiles' sums and ray counts, pure functions of (seed, frame, pixel,
sample), and each pixel's sums are added in ascending sample order in float64, so an adaptive image is bitwise
the same for any number of actors and any stealing. Sample ranges are cut on the same grid as `plan_frame`'s
(multiples of `samples_per_unit`), so with noise_threshold 0 no tile ever stops and the image is bitwise the
uniform render's.

**A region** (`region`, a rectangle of the frame: Blender's Render Region) is sampled alone: the frame's tiles
clipped to it (`region_tiles`), so a pixel's sample ranges, and with them its bits, are those of the whole frame's
render (`plan_region` is the uniform plan of a region); the pixels outside stay 0.

**A time limit** (`time_limit` seconds, 0: none) ends the sampling when it is spent: each round is cut, on the
unit grid, to what the rays per second of the round before can trace in the time left, and none is planned once
too little is left for a unit's samples. Round 0 is never cut. The time counts from when the first unit began to
be traced (`tile_in`, which `render_adaptive` calls for each TILE), so the actors' loading of the scene is not in
the limit, nor in round 0's rate. Only the time limit makes the image depend on time; without it the clock is
never read.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Callable

import numpy as np

from .master import SAMPLES_PER_UNIT, TILE_SIZE, plan_frame
from .rasterizer import Rasterizer
from ..render.work import RenderSettings, TileResult, WorkUnit


Region = tuple[int, int, int, int]  # x0, y0, x1, y1: pixels [x0, x1) × [y0, y1), rows from the top


def region_tiles(settings: RenderSettings, region: Region | None = None, tile: int = TILE_SIZE) -> list[Region]:
    """The frame's tile rectangles (rows of tiles from the top, as `plan_frame`'s), clipped to `region` (None:
    the whole frame); tiles outside it are left out."""
    x0, y0, x1, y1 = _checked_region(settings, region)
    return [(max(tx, x0), max(ty, y0), min(tx + tile, x1), min(ty + tile, y1))
            for ty in range(y0 - y0 % tile, y1, tile) for tx in range(x0 - x0 % tile, x1, tile)]


def plan_region(settings: RenderSettings, frame: int, region: Region | None = None, tile: int = TILE_SIZE,
                samples_per_unit: int = SAMPLES_PER_UNIT) -> list[WorkUnit]:
    """`plan_frame`'s units clipped to `region`: the uniform render of the region's pixels alone, bitwise the
    whole frame's there (a pixel's sums depend on its sample ranges, not on its tile's rectangle)."""
    rx0, ry0, rx1, ry1 = _checked_region(settings, region)
    units = [replace(u, x0=max(u.x0, rx0), y0=max(u.y0, ry0), x1=min(u.x1, rx1), y1=min(u.y1, ry1))
             for u in plan_frame(settings, frame, 0, tile, samples_per_unit)
             if u.x0 < rx1 and rx0 < u.x1 and u.y0 < ry1 and ry0 < u.y1]
    return _numbered(units, 0)


def _checked_region(settings: RenderSettings, region: Region | None) -> Region:
    if region is None:
        return 0, 0, settings.width, settings.height
    x0, y0, x1, y1 = region
    if not (0 <= x0 < x1 <= settings.width and 0 <= y0 < y1 <= settings.height):
        raise ValueError(f"region {region} is not a rectangle of pixels in the {settings.width}×{settings.height} "
                         "frame")
    return x0, y0, x1, y1


def relative_error(even_sum: np.ndarray, odd_sum: np.ndarray, samples: int, floor: float) -> float:
    """The estimated relative RMS error of a block of pixels' means, from its half-buffer sums (h, w, 3) over
    `samples` samples per pixel (even samples: ⌈n/2⌉, odd: ⌊n/2⌋). `floor` is the value below which a pixel's
    error counts as absolute rather than relative. NaN with fewer than 2 samples (no odd half)."""
    n_even, n_odd = (samples + 1) // 2, samples // 2
    if n_odd == 0:
        return float("nan")
    even, odd = even_sum.astype(np.float64) / n_even, odd_sum.astype(np.float64) / n_odd
    mean = (even_sum.astype(np.float64) + odd_sum) / samples
    variance = (even - odd) ** 2 * (n_even * n_odd / samples ** 2)
    return float(np.sqrt(np.mean(variance / (mean ** 2 + floor ** 2))))


@dataclass
class AdaptiveResult:
    """An adaptive render: the image, its half-buffers and how the samples were spent."""

    image: np.ndarray  # (H, W, 3) float32, each pixel its sums over its own samples
    even: np.ndarray  # (H, W, 3) float32, mean over the pixel's even samples
    odd: np.ndarray  # (H, W, 3) float32, mean over its odd samples
    samples: np.ndarray  # (H, W) int, samples each pixel received
    tile_errors: dict[tuple[int, int], float]  # (x0, y0) -> the tile's last error estimate
    rounds: list[int] = field(default_factory=list)  # work units issued in each round
    floor: float = 0.0
    # The denoising features, means over each pixel's samples as the image is (None unless settings.features).
    albedo: np.ndarray | None = None  # (H, W, 3) float32
    normal: np.ndarray | None = None  # (H, W, 3) float32
    alpha: np.ndarray | None = None  # (H, W) float32, a transparent film's (None unless settings.film_transparent)

    @property
    def paths(self) -> int:
        return int(self.samples.sum())


class AdaptiveSampler:
    """The planner of an adaptive render: which tiles sample next and how far, decided from the frame's
    rasterizer (which holds the ordered sums; the planner sums nothing itself).

    `first_round()` gives round 0's units; `next_round(rasterizer)`, once every unit issued so far is in the
    rasterizer, those of the next round (none when every tile has stopped): the master calls it within one frame
    session (`Master.start(planner=...)`), `trace_adaptive` between rounds traced here. `result(rasterizer)` is the
    image and how the samples were spent. `region` and `time_limit`: see the module's docstring; `clock` is what
    the time limit reads."""

    def __init__(self, settings: RenderSettings, noise_threshold: float, min_spp: int = SAMPLES_PER_UNIT, *,
                 frame: int = 0, tile: int = TILE_SIZE, samples_per_unit: int = SAMPLES_PER_UNIT,
                 region: Region | None = None, time_limit: float = 0.0,
                 clock: Callable[[], float] = time.perf_counter):
        if noise_threshold < 0 or not math.isfinite(noise_threshold):
            raise ValueError(f"--noise-threshold must be a finite number ≥ 0, not {noise_threshold}")
        if min_spp < 1 or tile < 1 or samples_per_unit < 1:
            raise ValueError(f"--min-spp ({min_spp}), tile ({tile}) and samples per unit ({samples_per_unit}) "
                             "must be positive")
        if time_limit < 0 or not math.isfinite(time_limit):
            raise ValueError(f"the time limit must be a finite number of seconds ≥ 0, not {time_limit}")
        self.settings, self.threshold, self.frame = settings, noise_threshold, frame
        self.tile, self.step = tile, samples_per_unit
        # Round 0 ends on the unit grid (so that ranges match the uniform plan's) and has both halves.
        self.min_spp = min(settings.spp, max(2, _round_up(min_spp, samples_per_unit)))
        self.tiles = region_tiles(settings, region, tile)
        self.time_limit, self._clock = time_limit, clock
        self._started: float | None = None  # when round 0 was planned, then when its first unit began tracing
        self._round_started = 0.0  # when the latest round was planned (round 0: began tracing)
        self._tracing = False  # whether a TILE has come
        self._rays_before = 0  # rays traced in the rounds before the latest
        self._planned = dict.fromkeys(self.tiles, 0)  # samples issued so far
        self._target = dict.fromkeys(self.tiles, self.min_spp)  # samples it will have after this round
        self.errors: dict[tuple[int, int], float] = {}
        self.floor: float | None = None
        self.rounds: list[int] = []

    def first_round(self) -> list[WorkUnit]:
        """Round 0: every tile's first `min_spp` samples."""
        if self.rounds:
            raise RuntimeError("round 0 was planned already")
        return self._issue()

    def next_round(self, rasterizer: Rasterizer) -> list[WorkUnit]:
        """The next round's units, planned from every tile's sums in `rasterizer` (which must hold every unit
        issued so far); empty when the render is done."""
        if not rasterizer.complete:
            raise ValueError(f"{len(rasterizer.missing())} of the frame's units are missing: a round is planned "
                             "only from a whole one")
        sums = {rect: rasterizer.tile_sums(rect) for rect in self.tiles}
        if {rect: n for rect, (_, _, n, _) in sums.items()} != self._planned:
            raise ValueError("the rasterizer does not hold the rounds this sampler planned")
        self._plan(sums)
        if self.time_limit > 0:
            self._fit_to_time_left(sums)
        return self._issue()

    def tile_in(self, tile: TileResult) -> None:
        """A TILE came (the engine's `on_tile`): the first one says when tracing began, its arrival less its
        seconds, from which the time limit counts."""
        if self.time_limit > 0 and not self._tracing:
            self._tracing = True
            self._started = self._round_started = self._clock() - tile.seconds

    def _issue(self) -> list[WorkUnit]:
        units = []
        for rect in self.tiles:
            x0, y0, x1, y1 = rect
            s = self._planned[rect]
            while s < self._target[rect]:
                end = min(_round_up(s + 1, self.step), self._target[rect])
                units.append(WorkUnit(len(units), self.frame, x0, y0, x1, y1, s, end))
                s = end
            self._planned[rect] = s
        if units:
            self.rounds.append(len(units))
            if self.time_limit > 0:
                self._round_started = self._clock()
                if self._started is None:
                    self._started = self._round_started
        return units

    def _plan(self, sums: dict) -> None:
        if self.floor is None:  # after round 0, every pixel has min_spp samples
            total = sum(float(even.sum() + odd.sum()) for even, odd, _, _ in sums.values())
            pixels = sum((x1 - x0) * (y1 - y0) for x0, y0, x1, y1 in self.tiles) * 3
            self.floor = total / pixels / self.min_spp
        floor = max(self.floor, np.finfo(np.float64).tiny)
        sigma, cost = {}, {}
        for rect, (even, odd, n, rays) in sums.items():
            x0, y0, x1, y1 = rect
            if n >= 2:
                self.errors[(x0, y0)] = relative_error(even, odd, n, floor)
            sigma[rect] = self.errors.get((x0, y0), 0.0) * math.sqrt(n)
            cost[rect] = max(1.0, rays / ((x1 - x0) * (y1 - y0) * max(n, 1)))
        mean_weight = float(np.mean([sigma[r] * math.sqrt(cost[r]) for r in self.tiles]))
        for rect in self.tiles:
            n = self._planned[rect]
            if n >= self.settings.spp or self._target[rect] != n:
                continue  # at the cap, or stopped in an earlier round
            if self.threshold > 0:
                wanted = sigma[rect] / math.sqrt(cost[rect]) * mean_weight / self.threshold ** 2
            else:
                wanted = math.inf
            if n >= wanted:
                continue  # below its tolerance: it stops
            total = math.ceil(min(2 * n, max(n + 1, wanted)))
            self._target[rect] = min(self.settings.spp, _round_up(total, self.step))

    def _fit_to_time_left(self, sums: dict) -> None:
        """Cut the planned round to what the time left can trace at the latest round's seconds per ray, each
        tile's share by the same factor and down to the unit grid; no tile gets more once the limit is spent."""
        now = self._clock()
        left = self._started + self.time_limit - now
        rays = sum(tile_rays for _, _, _, tile_rays in sums.values())
        per_ray = (now - self._round_started) / max(rays - self._rays_before, 1)
        self._rays_before = rays
        more = {rect: self._target[rect] - self._planned[rect] for rect in self.tiles}
        # A tile's rays per sample so far are its cost per sample in this round.
        needed = per_ray * sum(more[rect] * sums[rect][3] / max(sums[rect][2], 1) for rect in self.tiles)
        if needed <= left:
            return
        share = max(left, 0.0) / needed
        for rect in self.tiles:
            n = self._planned[rect]
            self._target[rect] = n + int(share * more[rect]) // self.step * self.step

    def result(self, rasterizer: Rasterizer) -> AdaptiveResult:
        """The finished adaptive render, from the frame's rasterizer."""
        frame_image = rasterizer.result()
        return AdaptiveResult(frame_image.image, frame_image.even, frame_image.odd, rasterizer.samples(),
                              dict(self.errors), list(self.rounds), self.floor or 0.0, frame_image.albedo,
                              frame_image.normal, frame_image.alpha)


def trace_adaptive(tracer, settings: RenderSettings, noise_threshold: float, min_spp: int = SAMPLES_PER_UNIT, *,
                   frame: int = 0, tile: int = TILE_SIZE, samples_per_unit: int = SAMPLES_PER_UNIT) -> AdaptiveResult:
    """An adaptive render traced one unit after another in this process (no actors), by a PathTracer or anything
    with `trace(unit) -> TileResult`. `settings.spp` is the most samples any pixel gets."""
    sampler = AdaptiveSampler(settings, noise_threshold, min_spp, frame=frame, tile=tile,
                              samples_per_unit=samples_per_unit)
    units = _numbered(sampler.first_round(), 0)
    rasterizer = Rasterizer(settings.width, settings.height, settings.spp, units, settings.features)
    while units:
        for unit in units:
            rasterizer.add(tracer.trace(unit))
        units = _numbered(sampler.next_round(rasterizer), units[-1].unit_id + 1)
        rasterizer.extend(units)
    return sampler.result(rasterizer)


def render_adaptive(engine, scene, settings: RenderSettings, noise_threshold: float,
                    min_spp: int = SAMPLES_PER_UNIT, *, frame: int = 0, steal: bool = True,
                    on_tile: Callable[[TileResult, Rasterizer], None] | None = None, tile: int = TILE_SIZE,
                    samples_per_unit: int = SAMPLES_PER_UNIT, region: Region | None = None,
                    time_limit: float = 0.0):
    """An adaptive render on an engine's actors: every round within one frame session (one SCENE, one barrier
    that each round reopens). Returns the engine's RenderResult, whose `adaptive` is the AdaptiveResult.
    `region`: sample only its pixels; `time_limit`: seconds after which no more rounds are planned (0: none)."""
    sampler = AdaptiveSampler(settings, noise_threshold, min_spp, frame=frame, tile=tile,
                              samples_per_unit=samples_per_unit, region=region, time_limit=time_limit)

    def tile_in(tile: TileResult, rasterizer: Rasterizer) -> None:
        sampler.tile_in(tile)
        if on_tile is not None:
            on_tile(tile, rasterizer)

    return engine.render(scene, settings, steal=steal, frame=frame, on_tile=tile_in, planner=sampler)


def render_sampled(engine, scene, settings: RenderSettings, *, noise_threshold: float | None = None,
                   min_spp: int = SAMPLES_PER_UNIT, time_limit: float = 0.0, region: Region | None = None,
                   frame: int = 0, steal: bool = True,
                   on_tile: Callable[[TileResult, Rasterizer], None] | None = None, tile: int = TILE_SIZE,
                   samples_per_unit: int = SAMPLES_PER_UNIT, on_progress: Callable | None = None):
    """One frame as `troupe render` and F12 sample it: uniformly in one round (only `region`'s pixels, if given),
    or, with a noise threshold or a time limit, in `render_adaptive`'s rounds (a time limit alone plans them with
    threshold 0, so that no tile stops early: the rounds are there for the clock). `on_progress(master)`: as in
    `Engine.render`, for an engine whose rasterizer owners take in the tiles (uniform sampling only)."""
    if noise_threshold is None and not time_limit:
        units = None if region is None else plan_region(settings, frame, region, tile, samples_per_unit)
        return engine.render(scene, settings, steal=steal, frame=frame, on_tile=on_tile, tile=tile,
                             samples_per_unit=samples_per_unit, units=units, on_progress=on_progress)
    if noise_threshold is None:
        noise_threshold, min_spp = 0.0, samples_per_unit
    return render_adaptive(engine, scene, settings, noise_threshold, min_spp, frame=frame, steal=steal,
                           on_tile=on_tile, tile=tile, samples_per_unit=samples_per_unit, region=region,
                           time_limit=time_limit)


def _numbered(units: list[WorkUnit], first_id: int) -> list[WorkUnit]:
    return [replace(u, unit_id=first_id + i) for i, u in enumerate(units)]


def _round_up(value: int, step: int) -> int:
    return -(-value // step) * step
