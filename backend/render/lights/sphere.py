"""UsdLux SphereLight: an emitting sphere sampled by the cone it subtends, or a point light at radius 0.

With UsdLuxShapingAPI's cone it is a spot light: emission towards a point at angle θ from the light's −Z axis is
scaled by smoothstep(0, 1, (cosθ − cos_cone) / ((1 − cos_cone) · softness)), Cycles' spot with blend = softness.
"""
from __future__ import annotations

import numpy as np

from ..jit import njit
from ..sampling import basis, uniform_cone
from .base import AXIS, CENTER, COS_CONE, DELTA, RADIANCE, SIZE_A, SOFTNESS, SPHERE, luminance, new_row


def row(to_world: np.ndarray, radiance: np.ndarray, size: np.ndarray,
        cone: np.ndarray = (-1.0, 0.0)) -> tuple[np.ndarray, float]:
    """The light's row and its power; `radiance` is the radiant intensity when the radius is 0."""
    r = new_row(SPHERE, to_world, radiance)
    r[SIZE_A] = max(float(size[0]), 0.0)
    r[DELTA] = float(r[SIZE_A] <= 0.0)
    r[COS_CONE], r[SOFTNESS] = float(cone[0]), float(cone[1])
    lum = luminance(radiance)
    power = lum * 4.0 * np.pi if r[DELTA] else lum * 4.0 * np.pi ** 2 * r[SIZE_A] ** 2
    if r[COS_CONE] > -1.0:
        power *= 0.5 * (1.0 - r[COS_CONE])  # the share of directions the cone lets through
    return r, power


@njit
def cone_factor1(row, px, py, pz):
    """How much of the emission reaches point p through the cone (1 for an unshaped light)."""
    cos_cone = row[COS_CONE]
    if cos_cone <= -1.0:
        return 1.0
    ox, oy, oz = px - row[CENTER], py - row[CENTER + 1], pz - row[CENTER + 2]
    length = np.sqrt(ox * ox + oy * oy + oz * oz)
    cos_theta = (ox * row[AXIS] + oy * row[AXIS + 1] + oz * row[AXIS + 2]) / (length if length > 0.0 else 1.0)
    if row[SOFTNESS] <= 0.0:
        return 1.0 if cos_theta > cos_cone else 0.0
    x = min(max((cos_theta - cos_cone) / ((1.0 - cos_cone) * row[SOFTNESS]), 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@njit
def _cos_max(row, dist_c):
    sin2 = min((row[SIZE_A] / max(dist_c, 1e-300)) ** 2, 1.0)
    return np.sqrt(1.0 - sin2)


@njit
def sample1(row, px, py, pz, u1, u2):
    cx, cy, cz = row[CENTER] - px, row[CENTER + 1] - py, row[CENTER + 2] - pz
    dist2 = cx * cx + cy * cy + cz * cz
    dist_c = np.sqrt(dist2)
    inv = 1.0 / dist_c if dist_c > 0.0 else 1.0
    ax, ay, az = cx * inv, cy * inv, cz * inv
    scale = cone_factor1(row, px, py, pz)
    if row[DELTA] > 0.0:
        scale = scale / dist2 if dist2 > 0.0 else 0.0
        return ax, ay, az, dist_c, row[RADIANCE] * scale, row[RADIANCE + 1] * scale, row[RADIANCE + 2] * scale, 1.0
    radius = row[SIZE_A]
    cos_max = _cos_max(row, dist_c)
    sx, sy, sz, tx, ty, tz = basis(ax, ay, az)
    lx, ly, lz = uniform_cone(u1, u2, cos_max)
    wx, wy, wz = lx * sx + ly * tx + lz * ax, lx * sy + ly * ty + lz * ay, lx * sz + ly * tz + lz * az
    b = wx * cx + wy * cy + wz * cz
    dist = b - np.sqrt(max(b * b - (dist_c * dist_c - radius * radius), 0.0))
    if dist_c <= radius:
        return wx, wy, wz, dist, 0.0, 0.0, 0.0, 0.0
    pdf = 1.0 / (2.0 * np.pi * max(1.0 - cos_max, 1e-300))
    return wx, wy, wz, dist, row[RADIANCE] * scale, row[RADIANCE + 1] * scale, row[RADIANCE + 2] * scale, pdf


@njit
def intersect1(row, ox, oy, oz, dx, dy, dz):
    if row[DELTA] > 0.0:
        return np.inf
    qx, qy, qz = ox - row[CENTER], oy - row[CENTER + 1], oz - row[CENTER + 2]
    b = qx * dx + qy * dy + qz * dz
    c = qx * qx + qy * qy + qz * qz - row[SIZE_A] ** 2
    disc = b * b - c
    t = -b - np.sqrt(max(disc, 0.0))
    return t if disc >= 0.0 and c > 0.0 and t > 0.0 else np.inf


@njit
def emitted1(row, ox, oy, oz):
    """Radiance towards a ray origin whose ray hits the sphere."""
    scale = cone_factor1(row, ox, oy, oz)
    return row[RADIANCE] * scale, row[RADIANCE + 1] * scale, row[RADIANCE + 2] * scale


@njit
def pdf_hit1(row, ox, oy, oz):
    dx, dy, dz = row[CENTER] - ox, row[CENTER + 1] - oy, row[CENTER + 2] - oz
    cos_max = _cos_max(row, np.sqrt(dx * dx + dy * dy + dz * dz))
    return 1.0 / (2.0 * np.pi * max(1.0 - cos_max, 1e-300))
