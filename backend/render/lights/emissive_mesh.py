"""Emissive triangles (UsdPreviewSurface emissiveColor): chosen by power, sampled uniformly by area.

The front face emits; a double-sided gprim's back face emits too.
"""
from __future__ import annotations

import numpy as np

from ..jit import leaf, njit
from ..sampling import luminance, sample_discrete, triangle

_TINY32, _TINY64 = float(np.finfo(np.float32).tiny), float(np.finfo(np.float64).tiny)
# Columns of `table`: the unit normal, the radiance, the area density (pmf / area), a double-sided flag and the
# scene triangle (whose emission texture, if any, the kernel reads at the sampled point).
NORMAL, RADIANCE, PDF_AREA, DOUBLE_SIDED, TRIANGLE = 0, 3, 6, 7, 8


class EmissiveMesh:
    def __init__(self, scene):
        emission = scene.emission[scene.material_ids].astype(np.float64)
        self.triangle_ids = np.flatnonzero(luminance(emission) > 0)
        tri = scene.triangles[self.triangle_ids].astype(np.float64)
        v0, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        cross = np.cross(e1, e2)
        double_area = np.linalg.norm(cross, axis=1)
        area = 0.5 * double_area
        normal = cross / np.where(double_area > 0, double_area, 1.0)[:, None]
        radiance = emission[self.triangle_ids]
        double_sided = scene.double_sided[self.triangle_ids].astype(bool)
        triangle_power = luminance(radiance) * area * np.pi * np.where(double_sided, 2.0, 1.0)
        self.power = float(triangle_power.sum())
        pmf = triangle_power / self.power if self.power > 0 else triangle_power
        self.cdf = np.cumsum(pmf)
        if len(self.cdf):
            self.cdf[-1] = 1.0
        else:
            self.cdf = np.ones(1)  # never sampled: the light set gives an empty mesh no probability
        # Everything a sample needs about its triangle, one row each: v0, e1, e2 (positions), then `table`'s row.
        self.corners = np.ascontiguousarray(np.concatenate([v0, e1, e2], axis=1)).reshape(-1, 9)
        self.table = np.ascontiguousarray(np.concatenate(
            [normal, radiance, (pmf / np.where(area > 0, area, 1.0))[:, None], double_sided[:, None],
             self.triangle_ids[:, None]], axis=1))
        self.table = self.table.reshape(-1, 9)
        # From a scene triangle to its slot here (−1 for triangles that do not emit).
        self.slot_of = np.full(len(scene.triangles), -1, dtype=np.int64)
        self.slot_of[self.triangle_ids] = np.arange(len(self.triangle_ids))

    def __len__(self) -> int:
        return len(self.triangle_ids)

    # The array forms, for tests.
    def sample(self, p: np.ndarray, u_select: np.ndarray, u: np.ndarray):
        from .base import LightSample

        out = _sample_all(self.corners, self.table, self.cdf, np.ascontiguousarray(p, np.float64),
                          np.ascontiguousarray(u_select, np.float64), np.ascontiguousarray(u, np.float64))
        return LightSample(out[:, 0:3], out[:, 3], out[:, 4:7], out[:, 7])

    def emitted(self, triangle_ids: np.ndarray, d: np.ndarray) -> np.ndarray:
        return _emitted_all(self.table, self.slot_of, np.asarray(triangle_ids, np.int64),
                            np.ascontiguousarray(d, np.float64))

    def pdf_hit(self, triangle_ids: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        return _pdf_hit_all(self.table, self.slot_of, np.asarray(triangle_ids, np.int64),
                            np.ascontiguousarray(d, np.float64), np.asarray(t, np.float64))


@leaf
def sample1(corners, table, cdf, px, py, pz, u_select, u1, u2):
    """A point chosen by power and uniformly by area: direction, distance, radiance, solid-angle density, and
    the point as its scene triangle and barycentrics (b1, b2)."""
    s = sample_discrete(cdf, u_select)
    b1, b2 = triangle(u1, u2)
    lx = corners[s, 0] + b1 * corners[s, 3] + b2 * corners[s, 6] - px
    ly = corners[s, 1] + b1 * corners[s, 4] + b2 * corners[s, 7] - py
    lz = corners[s, 2] + b1 * corners[s, 5] + b2 * corners[s, 8] - pz
    dist2 = lx * lx + ly * ly + lz * lz
    dist = np.sqrt(dist2)
    inv = 1.0 / max(dist, _TINY64)
    lx, ly, lz = lx * inv, ly * inv, lz * inv
    cos_light = -(lx * table[s, NORMAL] + ly * table[s, NORMAL + 1] + lz * table[s, NORMAL + 2])
    if dist <= 0.0 or cos_light == 0.0 or (cos_light < 0.0 and table[s, DOUBLE_SIDED] == 0.0):
        return lx, ly, lz, dist, 0.0, 0.0, 0.0, 0.0, np.int64(table[s, TRIANGLE]), b1, b2
    return (lx, ly, lz, dist, table[s, RADIANCE], table[s, RADIANCE + 1], table[s, RADIANCE + 2],
            table[s, PDF_AREA] * dist2 / max(abs(cos_light), _TINY32), np.int64(table[s, TRIANGLE]), b1, b2)


@leaf
def emitted1(table, slot_of, triangle_id, dx, dy, dz):
    """Radiance leaving a hit triangle towards the ray's origin (zero for non-emitters and unlit back faces)."""
    s = slot_of[triangle_id]
    if s < 0:
        return 0.0, 0.0, 0.0
    if dx * table[s, NORMAL] + dy * table[s, NORMAL + 1] + dz * table[s, NORMAL + 2] >= 0.0 \
            and table[s, DOUBLE_SIDED] == 0.0:
        return 0.0, 0.0, 0.0
    return table[s, RADIANCE], table[s, RADIANCE + 1], table[s, RADIANCE + 2]


@leaf
def pdf_hit1(table, slot_of, triangle_id, dx, dy, dz, t):
    """Solid-angle density with which `sample1` would have chosen this hit (before the light choice)."""
    s = max(slot_of[triangle_id], 0)
    cos_light = abs(dx * table[s, NORMAL] + dy * table[s, NORMAL + 1] + dz * table[s, NORMAL + 2])
    return table[s, PDF_AREA] * t * t / max(cos_light, 1e-30)


@njit
def _sample_all(corners, table, cdf, p, u_select, u):
    out = np.empty((len(p), 11))
    for i in range(len(p)):
        (out[i, 0], out[i, 1], out[i, 2], out[i, 3], out[i, 4], out[i, 5], out[i, 6], out[i, 7], out[i, 8],
         out[i, 9], out[i, 10]) = sample1(corners, table, cdf, p[i, 0], p[i, 1], p[i, 2], u_select[i], u[i, 0],
                                          u[i, 1])
    return out


@njit
def _emitted_all(table, slot_of, triangle_ids, d):
    out = np.empty((len(d), 3))
    for i in range(len(d)):
        out[i, 0], out[i, 1], out[i, 2] = emitted1(table, slot_of, triangle_ids[i], d[i, 0], d[i, 1], d[i, 2])
    return out


@njit
def _pdf_hit_all(table, slot_of, triangle_ids, d, t):
    out = np.empty(len(d))
    for i in range(len(d)):
        out[i] = pdf_hit1(table, slot_of, triangle_ids[i], d[i, 0], d[i, 1], d[i, 2], t[i])
    return out
