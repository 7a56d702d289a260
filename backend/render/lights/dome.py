"""UsdLux DomeLight: radiance from every direction. Of a constant colour it is sampled uniformly over the sphere;
with a lat-long texture (the scene's environment map, at most one per scene) it is the map's radiance, sampled by
the map's own importance (`environment`)."""
from __future__ import annotations

import numpy as np

from ..jit import leaf
from ..sampling import uniform_sphere
from . import environment
from .base import DOME, RADIANCE, SIZE_A, luminance, new_row

UNIFORM_SPHERE_PDF = 1.0 / (4.0 * np.pi)
NO_ENVIRONMENT = np.zeros(environment.HEADER)  # the kernels' environment table where a scene has no map


def make_row(radiance: np.ndarray, scene_radius: float) -> tuple[np.ndarray, float]:
    """The row of a dome of constant colour, and its power."""
    return new_row(DOME, np.eye(4), radiance), luminance(radiance) * 4.0 * np.pi ** 2 * scene_radius ** 2


def textured_row(environment_map: environment.EnvironmentMap, scene_radius: float) -> tuple[np.ndarray, float]:
    """The row of the dome that shows `environment_map` (its colour and intensity already in the map), and its
    power."""
    row = new_row(DOME, np.eye(4), np.ones(3))
    row[SIZE_A] = 1.0  # marks the dome whose radiance is the environment table's
    return row, environment_map.power(scene_radius)


@leaf
def textured1(lights, i):
    return lights[i, SIZE_A] > 0.0


@leaf(inline=False)
def pdf_direction1(lights, i, env, dx, dy, dz):
    if textured1(lights, i):
        return environment.pdf_direction1(env, dx, dy, dz)
    return UNIFORM_SPHERE_PDF


@leaf(inline=False)
def radiance1(lights, i, env, dx, dy, dz):
    if textured1(lights, i):
        return environment.radiance1(env, dx, dy, dz)
    return lights[i, RADIANCE], lights[i, RADIANCE + 1], lights[i, RADIANCE + 2]


@leaf(inline=False)
def sample1(lights, i, env, px, py, pz, u1, u2):
    if textured1(lights, i):
        x, y, z, r, g, b, pdf = environment.sample_direction1(env, u1, u2)
        return x, y, z, np.inf, r, g, b, pdf
    x, y, z = uniform_sphere(u1, u2)
    return x, y, z, np.inf, lights[i, RADIANCE], lights[i, RADIANCE + 1], lights[i, RADIANCE + 2], UNIFORM_SPHERE_PDF
