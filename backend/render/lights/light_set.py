"""All the lights of a scene behind one interface: choose one by power, sample it, and price what BSDF rays hit."""
from __future__ import annotations

import numpy as np

from ..sampling import DiscreteCdf, put_rows, take_rows
from ...scene.scene_data import DISK, DISTANT, DOME, RECT, SPHERE, SceneData
from .base import LightSample
from .disk import DiskLight
from .distant import DistantLight
from .dome import DomeLight
from .emissive_mesh import EmissiveMesh
from .rect import RectLight
from .sphere import SphereLight


class LightSet:
    def __init__(self, scene: SceneData, scene_radius: float):
        self.area_lights = []  # rect, disk, sphere: finite, hit by rays that pass through them
        self.infinite_lights = []  # distant, dome: hit by rays that leave the scene
        self.point_lights = []
        cones = scene.light_cone if scene.light_cone is not None else np.tile([-1.0, 0.0], (len(scene.light_kind), 1))
        for kind, to_world, radiance, size, cone in zip(scene.light_kind, scene.light_to_world, scene.light_radiance,
                                                        scene.light_size, cones):
            if kind == RECT:
                self.area_lights.append(RectLight(to_world, radiance, size))
            elif kind == DISK:
                self.area_lights.append(DiskLight(to_world, radiance, size))
            elif kind == SPHERE:
                light = SphereLight(to_world, radiance, size, cone)
                (self.point_lights if light.is_point else self.area_lights).append(light)
            elif kind == DISTANT:
                self.infinite_lights.append(DistantLight(to_world, radiance, size, scene_radius))
            elif kind == DOME:
                self.infinite_lights.append(DomeLight(radiance, scene_radius))
        self.mesh = EmissiveMesh(scene)
        self.entries = self.area_lights + self.infinite_lights + self.point_lights
        if len(self.mesh):
            self.entries.append(self.mesh)
        power = np.array([e.power for e in self.entries], dtype=np.float64)
        total = power.sum()
        self.pmf = power / total if total > 0 else power
        self.cdf = np.cumsum(self.pmf)
        if len(self.cdf):
            self.cdf[-1] = 1.0
        self.choose = DiscreteCdf(self.cdf)
        self.pmf_of = {id(e): p for e, p in zip(self.entries, self.pmf)}

    def __bool__(self) -> bool:
        return bool(self.entries) and bool(self.cdf[-1] > 0)

    def sample(self, p: np.ndarray, u_select: np.ndarray, u: np.ndarray) -> tuple[LightSample, np.ndarray]:
        """One light sample per point; the density includes the light choice. Returns also a delta mask."""
        n = len(p)
        if len(self.entries) == 1:
            return self._sample_entry(0, p, u_select, u)
        choice = self.choose.sample(u_select)
        wi = np.zeros((n, 3), order="F")
        distance = np.zeros(n)
        radiance = np.zeros((n, 3), order="F")
        pdf = np.zeros(n)
        delta = np.zeros(n, dtype=bool)
        for index in np.unique(choice):
            points = np.flatnonzero(choice == index)
            s, is_delta = self._sample_entry(index, take_rows(p, points), u_select[points], take_rows(u, points))
            put_rows(wi, points, s.wi)
            put_rows(radiance, points, s.radiance)
            distance[points], pdf[points], delta[points] = s.distance, s.pdf, is_delta
        return LightSample(wi, distance, radiance, pdf, delta=False), delta

    def _sample_entry(self, index: int, p: np.ndarray, u_select: np.ndarray, u: np.ndarray):
        entry = self.entries[index]
        if entry is self.mesh:
            # Reuse the choice's number, rescaled to [0, 1), to pick the triangle (as it is, for the only light).
            u_rest = u_select
            if self.pmf[index] < 1.0:
                lower = self.cdf[index] - self.pmf[index]
                u_rest = np.clip((u_select - lower) / self.pmf[index], 0.0, np.nextafter(1.0, 0.0))
            s = entry.sample(p, u_rest, u)
        else:
            s = entry.sample(p, u)
        s.pdf = s.pdf * self.pmf[index]
        return s, np.full(len(p), s.delta)

    def pdf_mesh_hit(self, triangle: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        if not len(self.mesh):
            return np.zeros(len(d))
        return self.pmf_of[id(self.mesh)] * self.mesh.pdf_hit(triangle, d, t)
