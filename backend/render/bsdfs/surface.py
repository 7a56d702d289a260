"""The part of UsdPreviewSurface that scenes use: a Lambertian base under a GGX specular lobe.

The specular lobe's normal-incidence reflectance blends the dielectric F0 (specularColor, or from ior) into the
base colour as metallic goes to 1. The diffuse lobe, scaled by 1 − metallic, keeps what the dielectric coat lets
through on the way in and on the way out, (1 − F(cosθi)) (1 − F(cosθo)) / ((1 − F0) · 20/21): reciprocal, and
normalised so that its directional albedo is exactly ρ (1 − F(cosθo)); the coat's own directional albedo never
exceeds F(cosθo), so the two lobes never reflect more than arrives, at any angle. A coat with F0 = 0 is no coat:
with specularColor 0 and metallic 0 the surface is exactly Lambertian (Mitsuba's `diffuse`).

Results come in the precision of the directions given; the GGX lobe is always evaluated in float64, because at
its smallest alpha D's peak is a difference of nearly equal numbers.
"""
from __future__ import annotations

import numpy as np

from ..sampling import add_rows, luminance, max3, put_rows, take_rows
from . import ggx, lambert


class MaterialTable:
    """Lobe parameters of M materials, one column per material and one row per field, so that looking up points
    is one gather per field; and whether any material has a coat or a specular lobe at all."""

    def __init__(self, rows: np.ndarray):
        self.rows = rows  # (11, M): diffuse (3), coat_f0 (3), f0 (3), alpha, p_specular
        self.any_coated = bool((rows[3:6] > 0).any())
        self.any_specular = bool((rows[10] > 0).any())


class SurfaceLobes:
    """The lobes of N surface points: each point's material in a table. A field is gathered from the table when
    first asked for, so that a purely Lambertian scene never touches its specular parameters."""

    def __init__(self, table: MaterialTable, material: np.ndarray):
        self.table = table
        self.material = material
        self._gathered: dict[tuple[int, int], np.ndarray] = {}

    def _rows(self, start: int, stop: int) -> np.ndarray:
        rows = self._gathered.get((start, stop))
        if rows is None:
            rows = self._gathered[start, stop] = np.take(self.table.rows[start:stop], self.material, axis=1)
        return rows

    @property
    def diffuse(self) -> np.ndarray:
        """(N, 3) Lambertian albedo before the coat takes its share"""
        return self._rows(0, 3).T

    @property
    def coat_f0(self) -> np.ndarray:
        """(N, 3) the dielectric coat's F0, which decides that share"""
        return self._rows(3, 6).T

    @property
    def f0(self) -> np.ndarray:
        """(N, 3) Schlick F0 of the specular lobe"""
        return self._rows(6, 9).T

    @property
    def alpha(self) -> np.ndarray:
        """(N,) GGX alpha"""
        return self._rows(9, 10)[0]

    @property
    def p_specular(self) -> np.ndarray:
        """(N,) probability of sampling the specular lobe"""
        return self._rows(10, 11)[0]

    def select(self, index: np.ndarray) -> "SurfaceLobes":
        """The lobes at an integer index array or a boolean mask."""
        return SurfaceLobes(self.table, self.material[index])

    def specular_points(self) -> np.ndarray | None:
        """Indices of the points with a specular lobe; None when there are none."""
        if not self.table.any_specular:
            return None
        specular = self.p_specular > 0
        return np.flatnonzero(specular) if specular.any() else None

    def diffuse_albedo(self, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
        if not self.table.any_coated:
            return self.diffuse
        coated = max3(self.coat_f0) > 0
        if not coated.any():
            return self.diffuse
        coated = np.flatnonzero(coated)
        f0 = take_rows(self.coat_f0, coated)
        through = ((1.0 - ggx.fresnel_schlick(f0, np.clip(wo[:, 2][coated], 0.0, 1.0)))
                   * (1.0 - ggx.fresnel_schlick(f0, np.clip(wi[:, 2][coated], 0.0, 1.0))))
        albedo = self.diffuse.copy(order="K")
        put_rows(albedo, coated, take_rows(albedo, coated) * through / np.maximum((1.0 - f0) * (20.0 / 21.0), 1e-12))
        return albedo


def lobes(scene, material_ids: np.ndarray, dtype=np.float64) -> SurfaceLobes:
    """The lobes of points of the given materials, in precision `dtype`."""
    base = scene.base_color.astype(np.float64)
    metallic = scene.metallic.astype(np.float64)[:, None]
    dielectric_f0 = scene.specular_f0.astype(np.float64)
    diffuse = base * (1.0 - metallic)
    f0 = dielectric_f0 * (1.0 - metallic) + base * metallic
    alpha = ggx.alpha_from_roughness(scene.roughness.astype(np.float64))
    w_spec = luminance(f0)
    w_total = w_spec + luminance(diffuse * (1.0 - dielectric_f0))
    p_specular = np.where(w_total > 0, w_spec / np.where(w_total > 0, w_total, 1.0), 0.0)
    rows = np.concatenate([diffuse.T, dielectric_f0.T, f0.T, alpha[None], p_specular[None]]).astype(dtype)
    return SurfaceLobes(MaterialTable(rows), np.asarray(material_ids))


def _float64(v: np.ndarray, index: np.ndarray) -> np.ndarray:
    return take_rows(v, index).astype(np.float64, copy=False)


def eval_cos(s: SurfaceLobes, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    value = lambert.eval_cos(s.diffuse_albedo(wo, wi), wi)
    spec = s.specular_points()
    if spec is not None:
        add_rows(value, spec, ggx.eval_cos(_float64(s.f0, spec), s.alpha[spec].astype(np.float64),
                                           _float64(wo, spec), _float64(wi, spec)))
    return value


def pdf(s: SurfaceLobes, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    density = lambert.pdf(wi)
    spec = s.specular_points()
    if spec is not None:
        p = s.p_specular[spec].astype(np.float64)
        density *= 1.0 - s.p_specular
        density[spec] += p * ggx.pdf(s.alpha[spec].astype(np.float64), _float64(wo, spec), _float64(wi, spec))
    return density


def sample(s: SurfaceLobes, wo: np.ndarray, u_lobe: np.ndarray | None, u_dir: np.ndarray) -> np.ndarray:
    """A direction from the lobe mixture, in wo's precision; its density is `pdf` (both lobes count, for MIS and
    the weight). `u_lobe` chooses the lobe; it may be None where no material has a specular lobe."""
    wi = lambert.sample(u_dir, wo.dtype)
    if not s.table.any_specular:
        return wi
    specular = np.flatnonzero(u_lobe < s.p_specular)
    if len(specular):
        put_rows(wi, specular, ggx.sample(s.alpha[specular].astype(np.float64), _float64(wo, specular),
                                          take_rows(u_dir, specular)))
    return wi
