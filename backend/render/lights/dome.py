"""UsdLux DomeLight of constant colour: radiance from every direction, sampled uniformly over the sphere."""
from __future__ import annotations

import numpy as np

from ..sampling import luminance, square_to_uniform_sphere
from .base import LightSample

UNIFORM_SPHERE_PDF = 1.0 / (4.0 * np.pi)


class DomeLight:
    def __init__(self, radiance: np.ndarray, scene_radius: float):
        self.radiance = np.asarray(radiance, dtype=np.float64)
        self.power = float(luminance(self.radiance[None])[0]) * 4.0 * np.pi ** 2 * scene_radius ** 2

    def sample(self, p: np.ndarray, u: np.ndarray) -> LightSample:
        n = len(p)
        return LightSample(square_to_uniform_sphere(u), np.full(n, np.inf),
                           np.broadcast_to(self.radiance, (n, 3)).copy(), np.full(n, UNIFORM_SPHERE_PDF),
                           delta=False)

    def pdf_direction(self) -> float:
        return UNIFORM_SPHERE_PDF

    def seen(self, d: np.ndarray) -> np.ndarray:
        return np.ones(len(d), dtype=bool)
