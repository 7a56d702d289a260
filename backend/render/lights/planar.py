"""What a one-sided planar emitter (rect, disk) does once its shape says where its points are."""
from __future__ import annotations

import numpy as np

from ..sampling import dot, luminance
from .base import LightSample, frame_of


class PlanarEmitter:
    """Emits `radiance` along its local −Z; subclasses give `area`, `_point(u)` (uniform by area) and
    `_contains(local)` for points relative to the centre in the light's plane."""

    area: float

    def __init__(self, to_world: np.ndarray, radiance: np.ndarray):
        self.center, self.axis_x, self.axis_y, z = frame_of(to_world)
        self.normal = -z
        self.radiance = np.asarray(radiance, dtype=np.float64)

    @property
    def power(self) -> float:
        return float(luminance(self.radiance[None])[0]) * self.area * np.pi

    def sample(self, p: np.ndarray, u: np.ndarray) -> LightSample:
        to_light = self._point(u) - p
        dist2 = dot(to_light, to_light)
        dist = np.sqrt(dist2)
        wi = to_light / np.where(dist > 0, dist, 1.0)[:, None]
        cos_light = -(wi @ self.normal)
        lit = (cos_light > 0) & (dist > 0)
        pdf = np.where(lit, dist2 / (self.area * np.where(lit, cos_light, 1.0)), 0.0)
        return LightSample(wi, dist, np.where(lit[:, None], self.radiance, 0.0), pdf, delta=False)

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Distance to the emitting face along unit rays, inf where missed or seen from behind."""
        facing = d @ self.normal
        front = facing < 0
        t = np.where(front, ((self.center - o) @ self.normal) / np.where(front, facing, -1.0), np.inf)
        local = o + np.where(np.isfinite(t), t, 0.0)[:, None] * d - self.center
        return np.where(front & self._contains(local) & (t > 0), t, np.inf)

    def emitted(self, o: np.ndarray) -> np.ndarray:
        """Radiance towards ray origins o whose rays hit the emitting face."""
        return np.broadcast_to(self.radiance, (len(o), 3))

    def pdf_hit(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        return t * t / (self.area * np.maximum(np.abs(d @ self.normal), 1e-300))
