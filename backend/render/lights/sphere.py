"""UsdLux SphereLight: an emitting sphere sampled by the cone it subtends, or a point light at radius 0.

With UsdLuxShapingAPI's cone it is a spot light: emission towards a point at angle θ from the light's −Z axis is
scaled by smoothstep(0, 1, (cosθ − cos_cone) / ((1 − cos_cone) · softness)), Cycles' spot with blend = softness.
"""
from __future__ import annotations

import numpy as np

from ..jit import leaf
from ..sampling import basis, uniform_cone
from .base import AXIS, CENTER, COS_CONE, DELTA, RADIANCE, SIZE_A, SOFTNESS, SPHERE, luminance, new_row


def make_row(to_world: np.ndarray, radiance: np.ndarray, size: np.ndarray,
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


@leaf(inline=False)
def cone_factor1(lights, i, px, py, pz):
    """How much of the emission reaches point p through the cone (1 for an unshaped light)."""
    cos_cone = lights[i, COS_CONE]
    if cos_cone <= -1.0:
        return 1.0
    ox, oy, oz = px - lights[i, CENTER], py - lights[i, CENTER + 1], pz - lights[i, CENTER + 2]
    length = np.sqrt(ox * ox + oy * oy + oz * oz)
    cos_theta = (ox * lights[i, AXIS] + oy * lights[i, AXIS + 1] + oz * lights[i, AXIS + 2]) / (length if length > 0.0 else 1.0)
    if lights[i, SOFTNESS] <= 0.0:
        return 1.0 if cos_theta > cos_cone else 0.0
    x = min(max((cos_theta - cos_cone) / ((1.0 - cos_cone) * lights[i, SOFTNESS]), 0.0), 1.0)
    return x * x * (3.0 - 2.0 * x)


@leaf(inline=False)
def _cos_max(lights, i, dist_c):
    sin2 = min((lights[i, SIZE_A] / max(dist_c, 1e-300)) ** 2, 1.0)
    return np.sqrt(1.0 - sin2)


@leaf(inline=False)
def sample1(lights, i, px, py, pz, u1, u2):
    cx, cy, cz = lights[i, CENTER] - px, lights[i, CENTER + 1] - py, lights[i, CENTER + 2] - pz
    dist2 = cx * cx + cy * cy + cz * cz
    dist_c = np.sqrt(dist2)
    inv = 1.0 / dist_c if dist_c > 0.0 else 1.0
    ax, ay, az = cx * inv, cy * inv, cz * inv
    scale = cone_factor1(lights, i, px, py, pz)
    if lights[i, DELTA] > 0.0:
        scale = scale / dist2 if dist2 > 0.0 else 0.0
        return ax, ay, az, dist_c, lights[i, RADIANCE] * scale, lights[i, RADIANCE + 1] * scale, lights[i, RADIANCE + 2] * scale, 1.0
    radius = lights[i, SIZE_A]
    cos_max = _cos_max(lights, i, dist_c)
    sx, sy, sz, tx, ty, tz = basis(ax, ay, az)
    lx, ly, lz = uniform_cone(u1, u2, cos_max)
    wx, wy, wz = lx * sx + ly * tx + lz * ax, lx * sy + ly * ty + lz * ay, lx * sz + ly * tz + lz * az
    b = wx * cx + wy * cy + wz * cz
    dist = b - np.sqrt(max(b * b - (dist_c * dist_c - radius * radius), 0.0))
    if dist_c <= radius:
        return wx, wy, wz, dist, 0.0, 0.0, 0.0, 0.0
    pdf = 1.0 / (2.0 * np.pi * max(1.0 - cos_max, 1e-300))
    return wx, wy, wz, dist, lights[i, RADIANCE] * scale, lights[i, RADIANCE + 1] * scale, lights[i, RADIANCE + 2] * scale, pdf


@leaf(inline=False)
def intersect1(lights, i, ox, oy, oz, dx, dy, dz):
    if lights[i, DELTA] > 0.0:
        return np.inf
    qx, qy, qz = ox - lights[i, CENTER], oy - lights[i, CENTER + 1], oz - lights[i, CENTER + 2]
    b = qx * dx + qy * dy + qz * dz
    c = qx * qx + qy * qy + qz * qz - lights[i, SIZE_A] ** 2
    disc = b * b - c
    t = -b - np.sqrt(max(disc, 0.0))
    return t if disc >= 0.0 and c > 0.0 and t > 0.0 else np.inf


@leaf(inline=False)
def emitted1(lights, i, ox, oy, oz):
    """Radiance towards a ray origin whose ray hits the sphere."""
    scale = cone_factor1(lights, i, ox, oy, oz)
    return lights[i, RADIANCE] * scale, lights[i, RADIANCE + 1] * scale, lights[i, RADIANCE + 2] * scale


@leaf(inline=False)
def pdf_hit1(lights, i, ox, oy, oz):
    dx, dy, dz = lights[i, CENTER] - ox, lights[i, CENTER + 1] - oy, lights[i, CENTER + 2] - oz
    cos_max = _cos_max(lights, i, np.sqrt(dx * dx + dy * dy + dz * dz))
    return 1.0 / (2.0 * np.pi * max(1.0 - cos_max, 1e-300))
