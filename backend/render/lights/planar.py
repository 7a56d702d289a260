"""What a one-sided planar emitter (rect, disk) does once its shape says where its points are: emits its radiance
along AXIS, sampled uniformly by area."""
from __future__ import annotations

import numpy as np

from ..jit import leaf
from .base import AREA, AXIS, AXIS_X, AXIS_Y, CENTER, RADIANCE


@leaf(inline=False)
def sample_at(lights, i, px, py, pz, a, b):
    """The sample from p towards the light's point at (a, b) along its axes from the centre: direction, distance,
    radiance and solid-angle density."""
    lx = lights[i, CENTER] + a * lights[i, AXIS_X] + b * lights[i, AXIS_Y] - px
    ly = lights[i, CENTER + 1] + a * lights[i, AXIS_X + 1] + b * lights[i, AXIS_Y + 1] - py
    lz = lights[i, CENTER + 2] + a * lights[i, AXIS_X + 2] + b * lights[i, AXIS_Y + 2] - pz
    dist2 = lx * lx + ly * ly + lz * lz
    dist = np.sqrt(dist2)
    if dist > 0.0:
        lx, ly, lz = lx / dist, ly / dist, lz / dist
    cos_light = -(lx * lights[i, AXIS] + ly * lights[i, AXIS + 1] + lz * lights[i, AXIS + 2])
    if cos_light <= 0.0 or dist <= 0.0:
        return lx, ly, lz, dist, 0.0, 0.0, 0.0, 0.0
    return (lx, ly, lz, dist, lights[i, RADIANCE], lights[i, RADIANCE + 1], lights[i, RADIANCE + 2],
            dist2 / (lights[i, AREA] * cos_light))


@leaf(inline=False)
def plane_hit(lights, i, ox, oy, oz, dx, dy, dz):
    """Distance to the emitting face's plane along a ray seen from the front, and the point relative to the
    centre; t = inf from behind."""
    facing = dx * lights[i, AXIS] + dy * lights[i, AXIS + 1] + dz * lights[i, AXIS + 2]
    if facing >= 0.0:
        return np.inf, 0.0, 0.0, 0.0
    t = ((lights[i, CENTER] - ox) * lights[i, AXIS] + (lights[i, CENTER + 1] - oy) * lights[i, AXIS + 1]
         + (lights[i, CENTER + 2] - oz) * lights[i, AXIS + 2]) / facing
    return t, ox + t * dx - lights[i, CENTER], oy + t * dy - lights[i, CENTER + 1], oz + t * dz - lights[i, CENTER + 2]


@leaf(inline=False)
def pdf_hit(lights, i, dx, dy, dz, t):
    return t * t / (lights[i, AREA] * max(abs(dx * lights[i, AXIS] + dy * lights[i, AXIS + 1] + dz * lights[i, AXIS + 2]), 1e-300))
