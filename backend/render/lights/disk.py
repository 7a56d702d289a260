"""UsdLux DiskLight: a one-sided disk emitting along its local −Z, sampled uniformly by area."""
from __future__ import annotations

import numpy as np

from ..sampling import dot, square_to_disk
from .planar import PlanarEmitter


class DiskLight(PlanarEmitter):
    def __init__(self, to_world: np.ndarray, radiance: np.ndarray, size: np.ndarray):
        super().__init__(to_world, radiance)
        self.radius = float(size[0])
        self.area = np.pi * self.radius ** 2

    def _point(self, u: np.ndarray) -> np.ndarray:
        disk = square_to_disk(u) * self.radius
        return self.center + disk[:, 0:1] * self.axis_x + disk[:, 1:2] * self.axis_y

    def _contains(self, local: np.ndarray) -> np.ndarray:
        return dot(local, local) <= self.radius ** 2
