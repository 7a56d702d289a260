"""What a frame's render returns, whichever engine hosted it: the image, and how the frame went."""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .adaptive import AdaptiveResult
from .master import Master
from .rasterizer import FrameImage
from .rendering_actor import PHASES
from ..render.work import RenderSettings


@dataclass
class RenderResult:
    """One rendered frame and how it went."""

    image: np.ndarray  # (H, W, 3) float32
    even: np.ndarray  # half-buffer: mean over even samples
    odd: np.ndarray  # half-buffer: mean over odd samples
    settings: RenderSettings
    actors: int
    seconds: float  # wall time of render(), scene placement and loading included
    trace_seconds: float  # wall time of the tracing phase: first RAY sent to last TILE and request in
    actor_stats: dict[str, dict] = field(default_factory=dict)
    duplicates: int = 0  # TILEs dropped because their unit was already in
    reissued: int = 0  # units handed out again because their actor was lost
    lost: list[str] = field(default_factory=list)
    nonfinite: int = 0  # non-finite radiance values zeroed
    albedo: np.ndarray | None = None  # (H, W, 3) float32, denoising albedo: mean of the first hits' albedo
    normal: np.ndarray | None = None  # (H, W, 3) float32, denoising normal: mean world-space shading normal
    placed: dict[str, int] = field(default_factory=dict)  # array group -> bytes placed for this frame
    reused: list[str] = field(default_factory=list)  # array groups already in place from an earlier frame
    bvh_built: list[str] = field(default_factory=list)  # actors that built their BVH anew (the others kept theirs)
    adaptive: AdaptiveResult | None = None  # how an adaptive render spent its samples (None: a uniform frame)
    alpha: np.ndarray | None = None  # (H, W) float32, a transparent film's alpha (the image is premultiplied by it)

    @property
    def paths(self) -> int:
        return self.settings.width * self.settings.height * self.settings.spp

    @property
    def overhead(self) -> float:
        """The actor runtime's share of the tracing phase: 1 − Σ trace time / (actors × its wall time)."""
        traced = sum(s["time"]["trace"] for s in self.actor_stats.values())
        return 1.0 - traced / (self.actors * self.trace_seconds) if self.trace_seconds > 0 else float("nan")

    @property
    def cpu_overhead(self) -> float:
        """The same share in the actors' CPU time: 1 − Σ trace CPU / Σ CPU of the frame. Unlike `overhead` it
        does not count waiting, so it holds on a machine that other processes share."""
        total = sum(s["cpu"]["total"] for s in self.actor_stats.values())
        return 1.0 - sum(s["cpu"]["trace"] for s in self.actor_stats.values()) / total if total > 0 else float("nan")

    def error_estimate(self) -> float:
        return FrameImage(self.image, self.even, self.odd).error_estimate()


def frame_result(master: Master, frame_image: FrameImage, settings: RenderSettings, actors: int, started: float,
                 **engine_stats) -> RenderResult:
    """The RenderResult of a frame the master finished; `engine_stats` are the hosting engine's own fields."""
    return RenderResult(frame_image.image, frame_image.even, frame_image.odd, settings, actors,
                        time.perf_counter() - started, master.trace_seconds, dict(master.stats), master.duplicates,
                        master.reissued, list(master.lost), master.rasterizer.nonfinite, frame_image.albedo,
                        frame_image.normal, alpha=frame_image.alpha, **engine_stats)


def phase_totals(stats: dict[str, dict]) -> dict[str, float]:
    """Seconds by phase summed over actors."""
    return {phase: sum(s["time"].get(phase, 0.0) for s in stats.values()) for phase in PHASES}
