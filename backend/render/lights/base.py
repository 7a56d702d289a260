"""What every light returns when it is sampled from a shading point."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class LightSample:
    wi: np.ndarray  # (N, 3) unit direction from the shading point to the light
    distance: np.ndarray  # (N,) to the sampled point; inf for lights at infinity
    radiance: np.ndarray  # (N, 3) arriving radiance; for delta lights the arriving irradiance-per-cosine
    pdf: np.ndarray  # (N,) solid-angle density of wi; 1 for delta lights; 0 marks an invalid sample
    delta: bool  # a point or infinitely distant light: no BSDF sample can hit it, so no MIS


def frame_of(to_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Origin and unit axes of a light's transform (sizes are already in world units)."""
    m = np.asarray(to_world, dtype=np.float64)
    axes = [m[:3, i] / (np.linalg.norm(m[:3, i]) or 1.0) for i in range(3)]
    return m[:3, 3].copy(), axes[0], axes[1], axes[2]


def no_hit(n: int) -> np.ndarray:
    return np.full(n, np.inf)
