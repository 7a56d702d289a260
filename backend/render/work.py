"""Work units and their results: what a RAY message names and what a TILE message carries."""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


# What draws a path's random numbers: "sobol" stratifies each dimension pair across a pixel's samples (less noise
# per sample, as Cycles' default); "independent" draws every number independently (error exactly ∝ 1/N, as
# Mitsuba's default).
SAMPLERS = ("sobol", "independent")
# Bounds of what a frame may ask for, so that no message makes an actor allocate without limit: an image side of
# 65536 pixels, 2^31 samples a pixel (a sample index fits the 32 bits the samplers take), and 2^20 bounces.
MAX_SIZE, MAX_SPP, MAX_DEPTH = 1 << 16, 1 << 31, 1 << 20
BOUNCE_KINDS = ("diffuse", "glossy", "transmission", "transparent")  # RenderSettings' limits, as Cycles names them


@dataclass(frozen=True)
class RenderSettings:
    width: int
    height: int
    spp: int = 16
    max_depth: int = 6  # Mitsuba's meaning: 1 renders only directly visible emitters, 2 direct lighting, ...
    seed: int = 0
    sampler: str = "sobol"  # one of SAMPLERS
    # Whether tiles carry the first hit's denoising features (albedo, normal), which Blender's Denoising Data passes
    # and `troupe render --passes` ask for; without them a TILE is half the bytes and a unit traces a little faster.
    features: bool = False
    # Cycles' Light Paths › Max Bounces by type (-1: no limit of its own, only max_depth's): a path ends at its next
    # surface once it has made more bounces of a kind than its limit (see kernel.py).
    diffuse_bounces: int = -1
    glossy_bounces: int = -1
    transmission_bounces: int = -1
    transparent_bounces: int = -1  # sheets crossed and cut-outs' masked parts passed
    # Cycles' Light Paths › Clamping (0: off): the most each direct and indirect contribution's channels may
    # average (Cycles compares their sum with 3 × the setting); a brighter one is scaled down, its colour kept.
    clamp_direct: float = 0.0
    clamp_indirect: float = 0.0
    # Cycles' Film › Transparent: camera rays that reach the world give alpha 0; the tiles carry alpha sums.
    film_transparent: bool = False

    def __post_init__(self):
        for name, low, high in (("width", 1, MAX_SIZE), ("height", 1, MAX_SIZE), ("spp", 1, MAX_SPP),
                                ("max_depth", -1, MAX_DEPTH), ("seed", 0, 2 ** 64 - 1),
                                *((f"{kind}_bounces", -1, MAX_DEPTH) for kind in BOUNCE_KINDS)):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
                raise ValueError(f"{name} must be an integer from {low} to {high}, not {value!r}")
        if self.sampler not in SAMPLERS:
            raise ValueError(f"unknown sampler {self.sampler!r}; choose one of {', '.join(SAMPLERS)}")
        for name in ("features", "film_transparent"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name} must be True or False, not {getattr(self, name)!r}")
        for name in ("clamp_direct", "clamp_indirect"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float, np.number)) or \
                    not 0.0 <= value < math.inf:
                raise ValueError(f"{name} must be a finite number ≥ 0, not {value!r}")


@dataclass(frozen=True)
class WorkUnit:
    """A batch of primary rays: the pixels of a tile rectangle [x0, x1) × [y0, y1), samples [s0, s1) of a frame.

    Tens of bytes: the rendering actor generates the rays itself, so any actor computes the same unit identically
    and a lost unit can be re-issued anywhere.
    """

    unit_id: int
    frame: int
    x0: int
    y0: int
    x1: int
    y1: int
    s0: int
    s1: int

    @property
    def width(self) -> int:
        return self.x1 - self.x0

    @property
    def height(self) -> int:
        return self.y1 - self.y0

    @property
    def samples(self) -> int:
        return self.s1 - self.s0

    @property
    def paths(self) -> int:
        return self.width * self.height * self.samples


@dataclass
class TileResult:
    """Per-pixel radiance sums of a unit, split into even and odd samples for the error estimate.

    `even + odd` is the sum over all the unit's samples; the two halves are independent estimates of the same
    pixel, so their difference measures the noise without keeping second moments. `albedo` and `normal` are the
    sums over all samples of the first hit's denoising features (see PathTracer.trace), `alpha` the sum of the
    samples' alpha (0 where the camera ray saw the world, else 1); each None unless the frame's settings ask for it.
    """

    unit: WorkUnit
    even: np.ndarray  # (h, w, 3) float32, sum over samples s with s % 2 == 0
    odd: np.ndarray  # (h, w, 3) float32, sum over samples s with s % 2 == 1
    seconds: float = 0.0  # time spent tracing
    rays: int = 0  # rays cast (primary, bounce and shadow), for statistics
    albedo: np.ndarray | None = None  # (h, w, 3) float32, sum over samples of the first hit's albedo
    normal: np.ndarray | None = None  # (h, w, 3) float32, sum over samples of the first hit's shading normal
    alpha: np.ndarray | None = None  # (h, w) float32, sum over samples of their alpha (a transparent film's)

    @property
    def sums(self) -> np.ndarray:
        return self.even + self.odd
