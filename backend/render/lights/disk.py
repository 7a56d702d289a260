"""UsdLux DiskLight: a one-sided disk emitting along its local −Z, sampled uniformly by area."""
from __future__ import annotations

import numpy as np

from ..jit import leaf
from ..sampling import disk
from . import planar
from .base import AREA, DISK, SIZE_A, luminance, new_row


def make_row(to_world: np.ndarray, radiance: np.ndarray, size: np.ndarray) -> tuple[np.ndarray, float]:
    """The light's row and its power."""
    r = new_row(DISK, to_world, radiance)
    r[SIZE_A] = float(size[0])
    r[AREA] = np.pi * r[SIZE_A] ** 2
    return r, luminance(radiance) * r[AREA] * np.pi


@leaf(inline=False)
def sample1(lights, i, px, py, pz, u1, u2):
    a, b = disk(u1, u2)
    return planar.sample_at(lights, i, px, py, pz, a * lights[i, SIZE_A], b * lights[i, SIZE_A])


@leaf(inline=False)
def intersect1(lights, i, ox, oy, oz, dx, dy, dz):
    t, lx, ly, lz = planar.plane_hit(lights, i, ox, oy, oz, dx, dy, dz)
    if not (t > 0.0 and t < np.inf) or lx * lx + ly * ly + lz * lz > lights[i, SIZE_A] ** 2:
        return np.inf
    return t
