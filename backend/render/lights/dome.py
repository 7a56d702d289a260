"""UsdLux DomeLight of constant colour: radiance from every direction, sampled uniformly over the sphere."""
from __future__ import annotations

import numpy as np

from ..jit import njit
from ..sampling import uniform_sphere
from .base import DOME, RADIANCE, luminance, new_row

UNIFORM_SPHERE_PDF = 1.0 / (4.0 * np.pi)


def make_row(radiance: np.ndarray, scene_radius: float) -> tuple[np.ndarray, float]:
    """The light's row and its power."""
    return new_row(DOME, np.eye(4), radiance), luminance(radiance) * 4.0 * np.pi ** 2 * scene_radius ** 2


@njit
def pdf_direction1(lights, i):
    return UNIFORM_SPHERE_PDF


@njit
def sample1(lights, i, px, py, pz, u1, u2):
    x, y, z = uniform_sphere(u1, u2)
    return x, y, z, np.inf, lights[i, RADIANCE], lights[i, RADIANCE + 1], lights[i, RADIANCE + 2], UNIFORM_SPHERE_PDF
