"""All the lights of a scene behind one interface: choose one by power, sample it, and price what BSDF rays hit.

The lights are the rows of one table (see `base`), in the order area lights (rect, disk, sphere: hit by rays that
pass through them), lights at infinity (distant, dome: seen by rays that leave the scene), point lights, and last
the emissive triangles as one entry. A dome with a lat-long texture reads a second table, the scene's environment
map (`environment`), which every function here is handed as `env`. The kernel calls the scalar functions here;
`Light` gives one row the array forms that tests use.
"""
from __future__ import annotations

import numpy as np

from ...scene.scene_data import SceneData
from ..jit import leaf, njit
from ..sampling import sample_discrete
from . import disk, distant, dome, emissive_mesh, planar, rect, sphere
from .base import CDF_BELOW, DELTA, DISK, DISTANT, DOME, KIND, MESH, PMF, RADIANCE, RECT, ROW, SEEN_BY_ALL, SPHERE, \
    VISIBILITY, LightSample
from .environment import EnvironmentMap


def light_row(kind: int, to_world: np.ndarray, radiance: np.ndarray, size: np.ndarray, cone=(-1.0, 0.0),
              scene_radius: float = 1.0) -> tuple[np.ndarray, float]:
    """The row of one UsdLux light and its power."""
    radiance = np.asarray(radiance, np.float64)
    if kind == RECT:
        return rect.make_row(to_world, radiance, size)
    if kind == DISK:
        return disk.make_row(to_world, radiance, size)
    if kind == SPHERE:
        return sphere.make_row(to_world, radiance, size, cone)
    if kind == DISTANT:
        return distant.make_row(to_world, radiance, size, scene_radius)
    if kind == DOME:
        return dome.make_row(radiance, scene_radius)
    raise ValueError(f"unknown light kind {kind}")


class Light:
    """One light: its row (`index`) in a light table, with the array forms of its functions."""

    def __init__(self, row: np.ndarray, power: float = 0.0, environment: np.ndarray = dome.NO_ENVIRONMENT):
        self.table, self.index = row.reshape(1, ROW), 0
        self.power, self.environment = power, environment

    @classmethod
    def of(cls, kind: int, to_world, radiance, size, cone=(-1.0, 0.0), scene_radius: float = 1.0) -> "Light":
        return cls(*light_row(kind, to_world, radiance, size, cone, scene_radius))

    @property
    def row(self) -> np.ndarray:
        return self.table[self.index]

    @property
    def is_delta(self) -> bool:
        return bool(self.row[DELTA])

    def sample(self, p: np.ndarray, u: np.ndarray) -> LightSample:
        out = _sample_all(self.table, self.index, self.environment, _f64(p), _f64(u))
        return LightSample(out[:, 0:3], out[:, 3], out[:, 4:7], out[:, 7])

    def intersect(self, o: np.ndarray, d: np.ndarray) -> np.ndarray:
        return _intersect_all(self.table, self.index, _f64(o), _f64(d))

    def pdf_hit(self, o: np.ndarray, d: np.ndarray, t: np.ndarray) -> np.ndarray:
        return _pdf_hit_all(self.table, self.index, _f64(o), _f64(d), np.asarray(t, np.float64))

    def seen(self, d: np.ndarray) -> np.ndarray:
        return _seen_all(self.table, self.index, _f64(d))

    def pdf_direction(self, d: np.ndarray) -> np.ndarray:
        return _pdf_direction_all(self.table, self.index, self.environment, _f64(d))


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, np.float64)


class LightSet:
    def __init__(self, scene: SceneData, scene_radius: float):
        area, infinite, point = [], [], []
        cones = scene.light_cone if scene.light_cone is not None else np.tile([-1.0, 0.0], (len(scene.light_kind), 1))
        seen = scene.light_visibility if scene.light_visibility is not None else \
            np.full(len(scene.light_kind), SEEN_BY_ALL)
        self.environment = dome.NO_ENVIRONMENT
        for kind, to_world, radiance, size, cone, seen_by in zip(scene.light_kind, scene.light_to_world,
                                                                 scene.light_radiance, scene.light_size, cones, seen):
            if kind == DOME and size[0] > 0:  # the dome that shows the scene's environment map
                environment_map = EnvironmentMap(scene.light_environment * radiance.astype(np.float64),
                                                 scene.light_environment_to_world)
                self.environment = environment_map.table
                light = Light(*dome.textured_row(environment_map, scene_radius), self.environment)
            else:
                light = Light.of(int(kind), to_world, radiance, size, cone, scene_radius)
            light.row[VISIBILITY] = seen_by
            if kind in (DISTANT, DOME):
                infinite.append(light)
            elif light.is_delta:
                point.append(light)
            else:
                area.append(light)
        self.area_lights, self.infinite_lights, self.point_lights = area, infinite, point
        self.mesh = emissive_mesh.EmissiveMesh(scene)
        entries = area + infinite + point
        if len(self.mesh):
            mesh_row = np.zeros(ROW)
            mesh_row[KIND] = MESH
            entries.append(Light(mesh_row, self.mesh.power))
        for entry in entries:
            entry.environment = self.environment
        power = np.array([e.power for e in entries], dtype=np.float64)
        total = power.sum()
        pmf = power / total if total > 0 else power
        self.cdf = np.cumsum(pmf) if len(pmf) else np.ones(1)
        if len(pmf):
            self.cdf[-1] = 1.0
        self.table = np.zeros((max(len(entries), 1), ROW))
        for index, (entry, p) in enumerate(zip(entries, pmf)):
            self.table[index] = entry.row
            self.table[index, PMF], self.table[index, CDF_BELOW] = p, self.cdf[index] - p
            entry.table, entry.index = self.table, index  # the handles read their row here, probability included
        self.count = len(entries)
        self.area_count, self.infinite_count = len(area), len(infinite)
        self.mesh_pmf = float(pmf[-1]) if len(self.mesh) else 0.0
        self.pmf_of = {id(e): p for e, p in zip(entries[:len(area) + len(infinite)], pmf)}
        self.pmf_of[id(self.mesh)] = self.mesh_pmf

    def __bool__(self) -> bool:
        return self.count > 0 and bool(self.cdf[-1] > 0)

    def sample(self, p: np.ndarray, u_select: np.ndarray, u: np.ndarray) -> tuple[LightSample, np.ndarray]:
        """One light sample per point (the density includes the light choice), and a delta mask: the array form."""
        out = _set_sample_all(self.table, self.count, self.cdf, self.mesh.corners, self.mesh.table, self.mesh.cdf,
                              self.environment, np.ascontiguousarray(p, np.float64),
                              np.ascontiguousarray(u_select, np.float64), np.ascontiguousarray(u, np.float64))
        return LightSample(out[:, 0:3], out[:, 3], out[:, 4:7], out[:, 7]), out[:, 8] > 0


@leaf(inline=False)
def sample1(lights, i, env, px, py, pz, u1, u2):
    """A sample of one analytic light: direction, distance, radiance and its own solid-angle density."""
    kind = lights[i, KIND]
    if kind == RECT:
        return rect.sample1(lights, i, px, py, pz, u1, u2)
    if kind == DISK:
        return disk.sample1(lights, i, px, py, pz, u1, u2)
    if kind == SPHERE:
        return sphere.sample1(lights, i, px, py, pz, u1, u2)
    if kind == DISTANT:
        return distant.sample1(lights, i, px, py, pz, u1, u2)
    return dome.sample1(lights, i, env, px, py, pz, u1, u2)


@leaf(inline=False)
def intersect1(lights, i, ox, oy, oz, dx, dy, dz):
    """Distance along a unit ray to an area light's emitting surface; inf where missed."""
    kind = lights[i, KIND]
    if kind == RECT:
        return rect.intersect1(lights, i, ox, oy, oz, dx, dy, dz)
    if kind == DISK:
        return disk.intersect1(lights, i, ox, oy, oz, dx, dy, dz)
    return sphere.intersect1(lights, i, ox, oy, oz, dx, dy, dz)


@leaf(inline=False)
def emitted1(lights, i, ox, oy, oz):
    """Radiance from an area light towards the origin of a ray that hits it."""
    if lights[i, KIND] == SPHERE:
        return sphere.emitted1(lights, i, ox, oy, oz)
    return lights[i, RADIANCE], lights[i, RADIANCE + 1], lights[i, RADIANCE + 2]


@leaf(inline=False)
def pdf_hit1(lights, i, ox, oy, oz, dx, dy, dz, t):
    """The solid-angle density with which `sample1` would have chosen where a ray from o hits the light."""
    if lights[i, KIND] == SPHERE:
        return sphere.pdf_hit1(lights, i, ox, oy, oz)
    return planar.pdf_hit(lights, i, dx, dy, dz, t)


@leaf(inline=False)
def seen1(lights, i, dx, dy, dz):
    """Whether a ray that leaves the scene in direction d sees this light at infinity."""
    if lights[i, KIND] == DISTANT:
        return distant.seen1(lights, i, dx, dy, dz)
    return True


@leaf(inline=False)
def pdf_direction1(lights, i, env, dx, dy, dz):
    """The solid-angle density with which `sample1` would have chosen direction d of a light at infinity."""
    if lights[i, KIND] == DISTANT:
        return distant.pdf_direction1(lights, i)
    return dome.pdf_direction1(lights, i, env, dx, dy, dz)


@leaf(inline=False)
def radiance_at_infinity1(lights, i, env, dx, dy, dz):
    """The radiance a ray leaving the scene in direction d receives from a light at infinity that it sees."""
    if lights[i, KIND] == DISTANT:
        return lights[i, RADIANCE], lights[i, RADIANCE + 1], lights[i, RADIANCE + 2]
    return dome.radiance1(lights, i, env, dx, dy, dz)


@leaf
def set_sample1(lights, count, cdf, corners, mesh_table, mesh_cdf, env, px, py, pz, u_select, u1, u2):
    """A light chosen by power and sampled: direction, distance, radiance, density (choice included), delta, and
    for an emissive triangle the scene triangle and the point's barycentrics (−1, 0, 0 for other lights)."""
    i = 0 if count == 1 else sample_discrete(cdf, u_select)
    p = lights[i, PMF]
    if lights[i, KIND] == MESH:
        # The choice's number, rescaled to [0, 1), picks the triangle.
        u_rest = u_select
        if p < 1.0:
            u_rest = min(max((u_select - lights[i, CDF_BELOW]) / p, 0.0), 1.0 - 2.0 ** -53)
        wx, wy, wz, dist, r, g, b, pdf, triangle, b1, b2 = emissive_mesh.sample1(
            corners, mesh_table, mesh_cdf, px, py, pz, u_rest, u1, u2)
        return wx, wy, wz, dist, r, g, b, pdf * p, False, triangle, b1, b2
    wx, wy, wz, dist, r, g, b, pdf = sample1(lights, i, env, px, py, pz, u1, u2)
    return wx, wy, wz, dist, r, g, b, pdf * p, lights[i, DELTA] > 0.0, np.int64(-1), 0.0, 0.0


@njit
def _sample_all(lights, i, env, p, u):
    out = np.empty((len(p), 8))
    for k in range(len(p)):
        (out[k, 0], out[k, 1], out[k, 2], out[k, 3], out[k, 4], out[k, 5], out[k, 6],
         out[k, 7]) = sample1(lights, i, env, p[k, 0], p[k, 1], p[k, 2], u[k, 0], u[k, 1])
    return out


@njit
def _set_sample_all(table, count, cdf, corners, mesh_table, mesh_cdf, env, p, u_select, u):
    out = np.empty((len(p), 9))
    for k in range(len(p)):
        (out[k, 0], out[k, 1], out[k, 2], out[k, 3], out[k, 4], out[k, 5], out[k, 6], out[k, 7],
         delta, _, _, _) = set_sample1(table, count, cdf, corners, mesh_table, mesh_cdf, env, p[k, 0], p[k, 1], p[k, 2],
                              u_select[k], u[k, 0], u[k, 1])
        out[k, 8] = 1.0 if delta else 0.0
    return out


@njit
def _intersect_all(lights, i, o, d):
    return np.array([intersect1(lights, i, o[k, 0], o[k, 1], o[k, 2], d[k, 0], d[k, 1], d[k, 2])
                     for k in range(len(o))])


@njit
def _pdf_hit_all(lights, i, o, d, t):
    return np.array([pdf_hit1(lights, i, o[k, 0], o[k, 1], o[k, 2], d[k, 0], d[k, 1], d[k, 2], t[k])
                     for k in range(len(o))])


@njit
def _seen_all(lights, i, d):
    return np.array([seen1(lights, i, d[k, 0], d[k, 1], d[k, 2]) for k in range(len(d))])


@njit
def _pdf_direction_all(lights, i, env, d):
    return np.array([pdf_direction1(lights, i, env, d[k, 0], d[k, 1], d[k, 2]) for k in range(len(d))])
