"""UsdLux SphereLight: an emitting sphere sampled by the cone it subtends, or a point light at radius 0.

With UsdLuxShapingAPI's cone it is a spot light: emission towards a point at angle θ from the light's −Z axis is
scaled by smoothstep(0, 1, (cosθ − cos_cone) / ((1 − cos_cone) · softness)), Cycles' spot with blend = softness.
"""
from __future__ import annotations

import numpy as np

from ..sampling import dot, luminance, orthonormal_basis, square_to_uniform_cone, to_world
from .base import LightSample, frame_of, no_hit


class SphereLight:
    def __init__(self, to_world_matrix: np.ndarray, radiance: np.ndarray, size: np.ndarray,
                 cone: np.ndarray = (-1.0, 0.0)):
        self.center, _, _, z = frame_of(to_world_matrix)
        self.axis = -z
        self.radius = float(size[0])
        self.radiance = np.asarray(radiance, dtype=np.float64)  # radiant intensity when radius is 0
        self.is_point = self.radius <= 0
        self.cos_cone, self.softness = float(cone[0]), float(cone[1])
        self.shaped = self.cos_cone > -1.0
        lum = float(luminance(self.radiance[None])[0])
        self.power = lum * 4.0 * np.pi if self.is_point else lum * 4.0 * np.pi ** 2 * self.radius ** 2
        if self.shaped:
            self.power *= 0.5 * (1.0 - self.cos_cone)  # the share of directions the cone lets through

    def cone_factor(self, p: np.ndarray) -> np.ndarray:
        """How much of the emission reaches points p through the cone (1 for an unshaped light)."""
        if not self.shaped:
            return np.ones(len(p))
        outward = p - self.center
        length = np.sqrt(dot(outward, outward))
        cos_theta = (outward @ self.axis) / np.where(length > 0, length, 1.0)
        if self.softness <= 0:
            return (cos_theta > self.cos_cone).astype(np.float64)
        x = np.clip((cos_theta - self.cos_cone) / ((1.0 - self.cos_cone) * self.softness), 0.0, 1.0)
        return x * x * (3.0 - 2.0 * x)

    def _cone(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        to_center = self.center - p
        dist_c = np.sqrt(dot(to_center, to_center))
        axis = to_center / np.where(dist_c > 0, dist_c, 1.0)[:, None]
        sin2 = np.minimum((self.radius / np.maximum(dist_c, 1e-300)) ** 2, 1.0)
        return axis, dist_c, np.sqrt(1.0 - sin2)

    def sample(self, p: np.ndarray, u: np.ndarray) -> LightSample:
        to_center = self.center - p
        if self.is_point:
            dist2 = dot(to_center, to_center)
            dist = np.sqrt(dist2)
            wi = to_center / np.where(dist > 0, dist, 1.0)[:, None]
            radiance = self.radiance * (self.cone_factor(p) / np.where(dist2 > 0, dist2, np.inf))[:, None]
            return LightSample(wi, dist, radiance, np.ones(len(p)), delta=True)
        axis, dist_c, cos_max = self._cone(p)
        outside = dist_c > self.radius
        s, t = orthonormal_basis(axis)
        wi = to_world(square_to_uniform_cone(u, cos_max), s, t, axis)
        # Distance to the near side of the sphere along wi.
        b = dot(wi, to_center)
        disc = np.maximum(b * b - (dist_c ** 2 - self.radius ** 2), 0.0)
        dist = b - np.sqrt(disc)
        pdf = np.where(outside, 1.0 / (2.0 * np.pi * np.maximum(1.0 - cos_max, 1e-300)), 0.0)
        radiance = np.where(outside[:, None], self.radiance, 0.0)
        if self.shaped:
            radiance = radiance * self.cone_factor(p)[:, None]
        return LightSample(wi, dist, radiance, pdf, delta=False)

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        if self.is_point:
            return no_hit(len(o))
        oc = o - self.center
        b = dot(oc, d)
        c = dot(oc, oc) - self.radius ** 2
        disc = b * b - c
        t = -b - np.sqrt(np.maximum(disc, 0.0))
        return np.where((disc >= 0) & (c > 0) & (t > 0), t, np.inf)

    def emitted(self, o: np.ndarray) -> np.ndarray:
        """Radiance towards ray origins o whose rays hit the sphere."""
        return self.radiance * self.cone_factor(o)[:, None]

    def pdf_hit(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        _, _, cos_max = self._cone(o)
        return 1.0 / (2.0 * np.pi * np.maximum(1.0 - cos_max, 1e-300))
