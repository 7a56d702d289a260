"""UsdLux DistantLight: light from a direction (local −Z is where it travels), a cone of half angle θ.

`irradiance` is what a surface facing the light receives; spread over the cone that is radiance
E / (π sin²θ). At θ = 0 the light is a delta direction.
"""
from __future__ import annotations

import numpy as np

from ..sampling import luminance, orthonormal_basis, square_to_uniform_cone, to_world
from .base import LightSample, frame_of


class DistantLight:
    def __init__(self, to_world_matrix: np.ndarray, irradiance: np.ndarray, size: np.ndarray, scene_radius: float):
        self.toward = frame_of(to_world_matrix)[3]  # the light travels along −Z, so it is seen along +Z
        self.half_angle = float(size[0])
        self.irradiance = np.asarray(irradiance, dtype=np.float64)
        self.is_delta = self.half_angle <= 1e-6
        self.cos_max = np.cos(self.half_angle)
        self.radiance = (self.irradiance if self.is_delta
                         else self.irradiance / (np.pi * np.sin(self.half_angle) ** 2))
        self.power = float(luminance(self.irradiance[None])[0]) * np.pi * scene_radius ** 2

    def sample(self, p: np.ndarray, u: np.ndarray) -> LightSample:
        n = len(p)
        if self.is_delta:
            wi = np.broadcast_to(self.toward, (n, 3)).copy()
            return LightSample(wi, np.full(n, np.inf), np.broadcast_to(self.radiance, (n, 3)).copy(),
                               np.ones(n), delta=True)
        axis = np.broadcast_to(self.toward, (n, 3))
        s, t = orthonormal_basis(axis)
        wi = to_world(square_to_uniform_cone(u, np.full(n, self.cos_max)), s, t, axis)
        pdf = np.full(n, self.pdf_direction())
        return LightSample(wi, np.full(n, np.inf), np.broadcast_to(self.radiance, (n, 3)).copy(), pdf, delta=False)

    def pdf_direction(self) -> float:
        return 1.0 / (2.0 * np.pi * (1.0 - self.cos_max))

    def seen(self, d: np.ndarray) -> np.ndarray:
        """Which escaping rays look into the light's cone."""
        if self.is_delta:
            return np.zeros(len(d), dtype=bool)
        return d @ self.toward >= self.cos_max
