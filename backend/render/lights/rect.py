"""UsdLux RectLight: a one-sided rectangle emitting along its local −Z, sampled uniformly by area."""
from __future__ import annotations

import numpy as np

from ..jit import leaf
from . import planar
from .base import AREA, AXIS_X, AXIS_Y, RECT, SIZE_A, SIZE_B, luminance, new_row


def make_row(to_world: np.ndarray, radiance: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, float]:
    """The light's row and its power."""
    r = new_row(RECT, to_world, radiance)
    r[SIZE_A], r[SIZE_B] = 0.5 * float(size[0]), 0.5 * float(size[1])
    r[AREA] = 4.0 * r[SIZE_A] * r[SIZE_B]
    return r, luminance(radiance) * r[AREA] * np.pi


@leaf(inline=False)
def sample1(lights, i, px, py, pz, u1, u2):
    return planar.sample_at(lights, i, px, py, pz, (2.0 * u1 - 1.0) * lights[i, SIZE_A], (2.0 * u2 - 1.0) * lights[i, SIZE_B])


@leaf(inline=False)
def intersect1(lights, i, ox, oy, oz, dx, dy, dz):
    """Distance to the emitting face along a unit ray; inf where missed or seen from behind."""
    t, lx, ly, lz = planar.plane_hit(lights, i, ox, oy, oz, dx, dy, dz)
    if not (t > 0.0 and t < np.inf):
        return np.inf
    if abs(lx * lights[i, AXIS_X] + ly * lights[i, AXIS_X + 1] + lz * lights[i, AXIS_X + 2]) > lights[i, SIZE_A]:
        return np.inf
    if abs(lx * lights[i, AXIS_Y] + ly * lights[i, AXIS_Y + 1] + lz * lights[i, AXIS_Y + 2]) > lights[i, SIZE_B]:
        return np.inf
    return t
