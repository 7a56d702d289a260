"""What a one-sided planar emitter (rect, disk) does once its shape says where its points are: emits its radiance
along AXIS, sampled uniformly by area."""
from __future__ import annotations

import numpy as np

from ..jit import njit
from .base import AREA, AXIS, AXIS_X, AXIS_Y, CENTER, RADIANCE


@njit
def sample_at(row, px, py, pz, a, b):
    """The sample from p towards the light's point at (a, b) along its axes from the centre: direction, distance,
    radiance and solid-angle density."""
    lx = row[CENTER] + a * row[AXIS_X] + b * row[AXIS_Y] - px
    ly = row[CENTER + 1] + a * row[AXIS_X + 1] + b * row[AXIS_Y + 1] - py
    lz = row[CENTER + 2] + a * row[AXIS_X + 2] + b * row[AXIS_Y + 2] - pz
    dist2 = lx * lx + ly * ly + lz * lz
    dist = np.sqrt(dist2)
    if dist > 0.0:
        lx, ly, lz = lx / dist, ly / dist, lz / dist
    cos_light = -(lx * row[AXIS] + ly * row[AXIS + 1] + lz * row[AXIS + 2])
    if cos_light <= 0.0 or dist <= 0.0:
        return lx, ly, lz, dist, 0.0, 0.0, 0.0, 0.0
    return (lx, ly, lz, dist, row[RADIANCE], row[RADIANCE + 1], row[RADIANCE + 2],
            dist2 / (row[AREA] * cos_light))


@njit
def plane_hit(row, ox, oy, oz, dx, dy, dz):
    """Distance to the emitting face's plane along a ray seen from the front, and the point relative to the
    centre; t = inf from behind."""
    facing = dx * row[AXIS] + dy * row[AXIS + 1] + dz * row[AXIS + 2]
    if facing >= 0.0:
        return np.inf, 0.0, 0.0, 0.0
    t = ((row[CENTER] - ox) * row[AXIS] + (row[CENTER + 1] - oy) * row[AXIS + 1]
         + (row[CENTER + 2] - oz) * row[AXIS + 2]) / facing
    return t, ox + t * dx - row[CENTER], oy + t * dy - row[CENTER + 1], oz + t * dz - row[CENTER + 2]


@njit
def pdf_hit(row, dx, dy, dz, t):
    return t * t / (row[AREA] * max(abs(dx * row[AXIS] + dy * row[AXIS + 1] + dz * row[AXIS + 2]), 1e-300))
