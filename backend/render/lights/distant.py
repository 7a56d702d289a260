"""UsdLux DistantLight: light from a direction (local −Z is where it travels), a cone of half angle θ.

`irradiance` is what a surface facing the light receives; spread over the cone that is radiance
E / (π sin²θ). At θ = 0 the light is a delta direction.
"""
from __future__ import annotations

import numpy as np

from ..jit import njit
from ..sampling import basis, uniform_cone
from .base import AXIS, DELTA, DISTANT, RADIANCE, SIZE_A, luminance, new_row


def row(to_world: np.ndarray, irradiance: np.ndarray, size: np.ndarray, scene_radius: float):
    """The light's row and its power."""
    half_angle = float(size[0])
    delta = half_angle <= 1e-6
    radiance = np.asarray(irradiance, np.float64)
    r = new_row(DISTANT, to_world, radiance if delta else radiance / (np.pi * np.sin(half_angle) ** 2))
    r[AXIS:AXIS + 3] *= -1.0  # the light travels along −Z, so it is seen along +Z
    r[SIZE_A] = np.cos(half_angle)
    r[DELTA] = float(delta)
    return r, luminance(irradiance) * np.pi * scene_radius ** 2


@njit
def pdf_direction1(row):
    return 1.0 / (2.0 * np.pi * (1.0 - row[SIZE_A]))


@njit
def sample1(row, px, py, pz, u1, u2):
    ax, ay, az = row[AXIS], row[AXIS + 1], row[AXIS + 2]
    if row[DELTA] > 0.0:
        return ax, ay, az, np.inf, row[RADIANCE], row[RADIANCE + 1], row[RADIANCE + 2], 1.0
    sx, sy, sz, tx, ty, tz = basis(ax, ay, az)
    lx, ly, lz = uniform_cone(u1, u2, row[SIZE_A])
    return (lx * sx + ly * tx + lz * ax, lx * sy + ly * ty + lz * ay, lx * sz + ly * tz + lz * az, np.inf,
            row[RADIANCE], row[RADIANCE + 1], row[RADIANCE + 2], pdf_direction1(row))


@njit
def seen1(row, dx, dy, dz):
    """Whether an escaping ray looks into the light's cone."""
    return row[DELTA] == 0.0 and dx * row[AXIS] + dy * row[AXIS + 1] + dz * row[AXIS + 2] >= row[SIZE_A]
