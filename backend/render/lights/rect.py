"""UsdLux RectLight: a one-sided rectangle emitting along its local −Z, sampled uniformly by area."""
from __future__ import annotations

import numpy as np

from .planar import PlanarEmitter


class RectLight(PlanarEmitter):
    def __init__(self, to_world: np.ndarray, radiance: np.ndarray, size: np.ndarray):
        super().__init__(to_world, radiance)
        self.half_w, self.half_h = 0.5 * float(size[0]), 0.5 * float(size[1])
        self.area = 4.0 * self.half_w * self.half_h

    def _point(self, u: np.ndarray) -> np.ndarray:
        return (self.center + ((2.0 * u[:, 0] - 1.0) * self.half_w)[:, None] * self.axis_x
                + ((2.0 * u[:, 1] - 1.0) * self.half_h)[:, None] * self.axis_y)

    def _contains(self, local: np.ndarray) -> np.ndarray:
        return (np.abs(local @ self.axis_x) <= self.half_w) & (np.abs(local @ self.axis_y) <= self.half_h)
