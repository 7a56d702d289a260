"""Emissive triangles (UsdPreviewSurface emissiveColor): chosen by power, sampled uniformly by area.

The front face emits; a double-sided gprim's back face emits too.
"""
from __future__ import annotations

import numpy as np

from ..sampling import DiscreteCdf, dot, luminance, square_to_triangle
from .base import LightSample

_TINY32, _TINY64 = np.finfo(np.float32).tiny, np.finfo(np.float64).tiny


class EmissiveMesh:
    def __init__(self, scene):
        emission = scene.emission[scene.material_ids].astype(np.float64)
        self.triangle_ids = np.flatnonzero(luminance(emission) > 0)
        tri = scene.triangles[self.triangle_ids].astype(np.float64)
        self.v0 = tri[:, 0]
        self.e1 = tri[:, 1] - tri[:, 0]
        self.e2 = tri[:, 2] - tri[:, 0]
        cross = np.cross(self.e1, self.e2)
        double_area = np.sqrt(dot(cross, cross))
        self.area = 0.5 * double_area
        self.normal = cross / np.where(double_area > 0, double_area, 1.0)[:, None]
        self.radiance = emission[self.triangle_ids]
        self.double_sided = scene.double_sided[self.triangle_ids].astype(bool)
        sides = np.where(self.double_sided, 2.0, 1.0)
        triangle_power = luminance(self.radiance) * self.area * np.pi * sides
        self.power = float(triangle_power.sum())
        self.pmf = triangle_power / self.power if self.power > 0 else triangle_power
        self.cdf = np.cumsum(self.pmf)
        if len(self.cdf):
            self.cdf[-1] = 1.0
        self.choose = DiscreteCdf(self.cdf)
        # Everything a sample needs about its triangle, one row per field, so that sampling costs a gather per
        # table: v0, e1, e2 in float64 (positions), then the normal, radiance, the area density pmf / area and a
        # double-sided flag in float32.
        self.corners = np.ascontiguousarray(np.concatenate([self.v0.T, self.e1.T, self.e2.T]))
        self.table = np.concatenate([self.normal.T, self.radiance.T,
                                     (self.pmf / np.where(self.area > 0, self.area, 1.0))[None],
                                     self.double_sided[None].astype(np.float64)]).astype(np.float32)
        # From a scene triangle to its slot here (−1 for triangles that do not emit).
        self.slot_of = np.full(len(scene.triangles), -1, dtype=np.int64)
        self.slot_of[self.triangle_ids] = np.arange(len(self.triangle_ids))

    def __len__(self) -> int:
        return len(self.triangle_ids)

    def sample(self, p: np.ndarray, u_select: np.ndarray, u: np.ndarray) -> LightSample:
        """Points chosen by power and uniformly by area; directions and radiance come in float32."""
        slot = self.choose.sample(u_select)
        corners, row = np.take(self.corners, slot, axis=1), np.take(self.table, slot, axis=1)
        bary = square_to_triangle(u)
        to_light = bary[:, 0] * corners[3:6]  # (3, N), float64: a difference of positions
        to_light += bary[:, 1] * corners[6:9]
        to_light += corners[0:3]
        to_light -= p.T
        dist2 = to_light[0] * to_light[0]
        dist2 += to_light[1] * to_light[1]
        dist2 += to_light[2] * to_light[2]
        dist = np.sqrt(dist2)
        lit = dist > 0
        # Plain divisions rather than np.where or masked ones, which cost several times more: 0 / tiny is 0.
        wi = np.divide(to_light, np.maximum(dist, _TINY64), out=np.empty(to_light.shape, np.float32)).T
        cos_light = -dot(wi, row[0:3].T)
        lit &= ((cos_light > 0) | (row[7] > 0)) & (cos_light != 0)
        pdf = row[6] * dist2
        pdf /= np.maximum(np.abs(cos_light), _TINY32)
        pdf *= lit
        row[3:6] *= lit
        return LightSample(wi, dist, row[3:6].T, pdf, delta=False)

    def emitted(self, triangle: np.ndarray, d: np.ndarray) -> np.ndarray:
        """Radiance leaving hit triangles towards the ray origin (zero for non-emitters and unlit back faces)."""
        if not len(self):
            return np.zeros((len(d), 3), np.float32)
        slot = np.take(self.slot_of, triangle)
        emits = slot >= 0
        row = np.take(self.table, np.maximum(slot, 0), axis=1)
        visible = emits & ((dot(d, row[0:3].T) < 0) | (row[7] > 0))
        return (row[3:6] * visible).T

    def pdf_hit(self, triangle: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Solid-angle density with which `sample` would have chosen these hits (before the light choice)."""
        row = np.take(self.table, np.maximum(np.take(self.slot_of, triangle), 0), axis=1)
        cos_light = np.abs(dot(d, row[0:3].T))
        t = np.asarray(t, np.float64)
        return row[6] * t * t / np.maximum(cos_light, 1e-30)
