"""UsdLux DistantLight: light from a direction (local −Z is where it travels), a cone of half angle θ.

`irradiance` is what a surface facing the light receives; spread over the cone that is radiance
E / (π sin²θ). At θ = 0 the light is a delta direction.
"""
from __future__ import annotations

import numpy as np

from ..jit import leaf
from ..sampling import basis, uniform_cone
from .base import AXIS, DELTA, DISTANT, RADIANCE, SIZE_A, luminance, new_row


def make_row(to_world: np.ndarray, irradiance: np.ndarray, size: np.ndarray, scene_radius: float):
    """The light's row and its power."""
    half_angle = float(size[0])
    delta = half_angle <= 1e-6
    radiance = np.asarray(irradiance, np.float64)
    r = new_row(DISTANT, to_world, radiance if delta else radiance / (np.pi * np.sin(half_angle) ** 2))
    r[AXIS:AXIS + 3] *= -1.0  # the light travels along −Z, so it is seen along +Z
    r[SIZE_A] = np.cos(half_angle)
    r[DELTA] = float(delta)
    return r, luminance(irradiance) * np.pi * scene_radius ** 2


@leaf(inline=False)
def pdf_direction1(lights, i):
    return 1.0 / (2.0 * np.pi * (1.0 - lights[i, SIZE_A]))


@leaf(inline=False)
def sample1(lights, i, px, py, pz, u1, u2):
    ax, ay, az = lights[i, AXIS], lights[i, AXIS + 1], lights[i, AXIS + 2]
    if lights[i, DELTA] > 0.0:
        return ax, ay, az, np.inf, lights[i, RADIANCE], lights[i, RADIANCE + 1], lights[i, RADIANCE + 2], 1.0
    sx, sy, sz, tx, ty, tz = basis(ax, ay, az)
    lx, ly, lz = uniform_cone(u1, u2, lights[i, SIZE_A])
    return (lx * sx + ly * tx + lz * ax, lx * sy + ly * ty + lz * ay, lx * sz + ly * tz + lz * az, np.inf,
            lights[i, RADIANCE], lights[i, RADIANCE + 1], lights[i, RADIANCE + 2], pdf_direction1(lights, i))


@leaf(inline=False)
def seen1(lights, i, dx, dy, dz):
    """Whether an escaping ray looks into the light's cone."""
    return lights[i, DELTA] == 0.0 and dx * lights[i, AXIS] + dy * lights[i, AXIS + 1] + dz * lights[i, AXIS + 2] >= lights[i, SIZE_A]
