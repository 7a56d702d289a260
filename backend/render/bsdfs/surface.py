"""The part of UsdPreviewSurface that scenes use: a Lambertian base under a GGX specular lobe.

The specular lobe's normal-incidence reflectance blends the dielectric F0 (specularColor, or from ior) into the
base colour as metallic goes to 1. The diffuse lobe, scaled by 1 − metallic, keeps what the dielectric coat lets
through on the way in and on the way out, (1 − F(cosθi)) (1 − F(cosθo)) / ((1 − F0) · 20/21): reciprocal, and
normalised so that its directional albedo is exactly ρ (1 − F(cosθo)); the coat's own directional albedo never
exceeds F(cosθo), so the two lobes never reflect more than arrives, at any angle. A coat with F0 = 0 is no coat:
with specularColor 0 and metallic 0 the surface is exactly Lambertian (Mitsuba's `diffuse`).

Glass: UsdPreviewSurface's opacity below 1 (with opacityThreshold 0) refracts with its ior. A material with
transmission weight w = 1 − opacity is the mixture (1 − w) · (the two lobes above) + w · a dielectric interface
(`dielectric`: smooth below ggx.MIN_ALPHA, else rough GGX with the material's alpha), whose transmitted light the
tint colours; a thin-walled glass (troupe:thinWalled) is a sheet instead (`thin_dielectric`: always smooth, it
reflects or lets a path through on its own line). The `scatter*1` functions are that mixture, for a path that
crosses the surface into the medium or out of it (eta is the relative index of that crossing); an opaque material
(w = 0) takes the same path through them as without glass.

Glossy (troupe:glossy, Cycles' Glossy BSDF): the specular lobe reflects its F0 at every angle, without Schlick's
rise towards white at grazing angles (`schlick1` of 1 is 1, so the lobe is GGX's with F0 as a factor).

A material is one row of the table that `material_table` builds (DIFFUSE, COAT_F0, F0, ALPHA, P_SPECULAR, GLASS,
ETA, TINT, THIN, GLOSSY, and the inputs the first five derive from: BASE, METALLIC, ROUGHNESS); the scalar functions take the
table and a row index and are what the kernel calls, the array forms loop over them. Where an image texture feeds
an input, the kernel copies the row, sets the input from the texture and calls `derive1`, which recomputes the
derived columns as `material_table` does.
"""
from __future__ import annotations

import numpy as np

from ..jit import leaf, njit
from ..sampling import luminance
from . import dielectric, ggx, lambert, thin_dielectric

# Columns of a material row.
DIFFUSE, COAT_F0, F0, ALPHA, P_SPECULAR, GLASS, ETA, TINT, BASE, METALLIC, ROUGHNESS, THIN, GLOSSY = (
    0, 3, 6, 9, 10, 11, 12, 13, 16, 19, 20, 21, 22)
ROW = 23
LUMINANCE = (0.2126, 0.7152, 0.0722)  # sampling.luminance's weights


def material_table(scene) -> np.ndarray:
    """(M, ROW) float64: each material's Lambertian albedo before the coat takes its share, the dielectric coat's
    F0 (which decides that share), the specular lobe's Schlick F0, its GGX alpha, and the probability of sampling
    the specular lobe."""
    base = scene.base_color.astype(np.float64)
    metallic = scene.metallic.astype(np.float64)[:, None]
    dielectric_f0 = scene.specular_f0.astype(np.float64)
    diffuse = base * (1.0 - metallic)
    f0 = dielectric_f0 * (1.0 - metallic) + base * metallic
    alpha = ggx.alpha_from_roughness(scene.roughness.astype(np.float64))
    w_spec = luminance(f0)
    w_total = w_spec + luminance(diffuse * (1.0 - dielectric_f0))
    p_specular = np.where(w_total > 0, w_spec / np.where(w_total > 0, w_total, 1.0), 0.0)
    count = len(base)
    # A scene's materials without glass may not name its arrays at all (a test's plain namespace of materials).
    transmission, ior, tint, thin, glossy = (getattr(scene, n, None) for n in (
        "transmission", "ior", "transmission_color", "thin_walled", "glossy"))
    glass = np.zeros(count) if transmission is None else transmission.astype(np.float64)
    thin = np.zeros(count) if thin is None else thin.astype(np.float64)
    eta = np.full(count, 1.5) if ior is None else ior.astype(np.float64)
    tint = np.ones((count, 3)) if tint is None else tint.astype(np.float64)
    glossy = np.zeros(count) if glossy is None else glossy.astype(np.float64)
    roughness = scene.roughness.astype(np.float64)[:, None]
    return np.ascontiguousarray(np.concatenate([diffuse, dielectric_f0, f0, alpha[:, None], p_specular[:, None],
                                                glass[:, None], eta[:, None], tint, base, metallic, roughness,
                                                thin[:, None], glossy[:, None]],
                                               axis=1))


@leaf
def derive1(table, m):
    """Recompute row m's DIFFUSE, F0, ALPHA and P_SPECULAR from its BASE, METALLIC, ROUGHNESS and COAT_F0, as
    `material_table` computes them."""
    metallic = table[m, METALLIC]
    w_spec = w_diffuse = 0.0
    for c in range(3):
        base = table[m, BASE + c]
        coat = table[m, COAT_F0 + c]
        table[m, DIFFUSE + c] = base * (1.0 - metallic)
        table[m, F0 + c] = coat * (1.0 - metallic) + base * metallic
        w_spec += LUMINANCE[c] * table[m, F0 + c]
        w_diffuse += LUMINANCE[c] * table[m, DIFFUSE + c] * (1.0 - coat)
    roughness = table[m, ROUGHNESS]
    table[m, ALPHA] = max(roughness * roughness, ggx.MIN_ALPHA)
    total = w_spec + w_diffuse
    table[m, P_SPECULAR] = w_spec / total if total > 0.0 else 0.0


@leaf
def diffuse_albedo1(table, m, woz, wiz):
    """The Lambertian albedo left after the coat's Fresnel reflection on the way in and on the way out."""
    r, g, b = table[m, DIFFUSE], table[m, DIFFUSE + 1], table[m, DIFFUSE + 2]
    cr, cg, cb = table[m, COAT_F0], table[m, COAT_F0 + 1], table[m, COAT_F0 + 2]
    if max(cr, max(cg, cb)) <= 0.0:
        return r, g, b
    co, ci = min(max(woz, 0.0), 1.0), min(max(wiz, 0.0), 1.0)
    scale = 21.0 / 20.0
    r *= (1.0 - ggx.schlick1(cr, co)) * (1.0 - ggx.schlick1(cr, ci)) / max((1.0 - cr) / scale, 1e-12)
    g *= (1.0 - ggx.schlick1(cg, co)) * (1.0 - ggx.schlick1(cg, ci)) / max((1.0 - cg) / scale, 1e-12)
    b *= (1.0 - ggx.schlick1(cb, co)) * (1.0 - ggx.schlick1(cb, ci)) / max((1.0 - cb) / scale, 1e-12)
    return r, g, b


@leaf
def eval1(table, m, wox, woy, woz, wix, wiy, wiz):
    """f · cosθi of both lobes."""
    cos_i = lambert.pdf1(wiz)
    r, g, b = diffuse_albedo1(table, m, woz, wiz)
    r, g, b = r * cos_i, g * cos_i, b * cos_i
    if table[m, P_SPECULAR] > 0.0:
        if table[m, GLOSSY] > 0.0:
            s = ggx.eval1(1.0, 1.0, 1.0, table[m, ALPHA], wox, woy, woz, wix, wiy, wiz)[0]
            sr, sg, sb = s * table[m, F0], s * table[m, F0 + 1], s * table[m, F0 + 2]
        else:
            sr, sg, sb = ggx.eval1(table[m, F0], table[m, F0 + 1], table[m, F0 + 2], table[m, ALPHA],
                                   wox, woy, woz, wix, wiy, wiz)
        r, g, b = r + sr, g + sg, b + sb
    return r, g, b


@leaf
def pdf1(table, m, wox, woy, woz, wix, wiy, wiz):
    """The density of `sample1`: both lobes count, for MIS and for the weight."""
    p = table[m, P_SPECULAR]
    density = lambert.pdf1(wiz)
    if p > 0.0:
        density = density * (1.0 - p) + p * ggx.pdf1(table[m, ALPHA], wox, woy, woz, wix, wiy, wiz)
    return density


@leaf
def sample1(table, m, wox, woy, woz, u_lobe, u1, u2):
    """A direction from the lobe mixture; `u_lobe` chooses the lobe."""
    if u_lobe < table[m, P_SPECULAR]:
        return ggx.sample1(table[m, ALPHA], wox, woy, woz, u1, u2)
    return lambert.sample1(u1, u2)


@leaf
def crossing_eta1(table, m, entering):
    """The relative index of refraction of a path that enters the material's medium (or leaves it)."""
    return table[m, ETA] if entering else 1.0 / table[m, ETA]


@leaf
def _smooth_glass1(table, m):
    """Whether the glass is a delta: a smooth interface, or a sheet (which is always smooth)."""
    return table[m, ALPHA] <= ggx.MIN_ALPHA or table[m, THIN] > 0.0


@leaf
def scatter_eval1(table, m, eta, wox, woy, woz, wix, wiy, wiz):
    """f · |cosθi| of the whole material, transmission included (0 for a smooth glass's delta lobe)."""
    w = table[m, GLASS]
    if w <= 0.0:
        return eval1(table, m, wox, woy, woz, wix, wiy, wiz)
    r = g = b = 0.0
    if wiz > 0.0 and w < 1.0:
        r, g, b = eval1(table, m, wox, woy, woz, wix, wiy, wiz)
        r, g, b = r * (1.0 - w), g * (1.0 - w), b * (1.0 - w)
    if not _smooth_glass1(table, m):
        tr, tg, tb = dielectric.eval1(table[m, TINT], table[m, TINT + 1], table[m, TINT + 2], table[m, ALPHA], eta,
                                      wox, woy, woz, wix, wiy, wiz)
        r, g, b = r + w * tr, g + w * tg, b + w * tb
    return r, g, b


@leaf
def scatter_pdf1(table, m, eta, wox, woy, woz, wix, wiy, wiz):
    """The density of `scatter_sample1`'s non-delta directions."""
    w = table[m, GLASS]
    if w <= 0.0:
        return pdf1(table, m, wox, woy, woz, wix, wiy, wiz)
    density = 0.0
    if wiz > 0.0 and w < 1.0:
        density = (1.0 - w) * pdf1(table, m, wox, woy, woz, wix, wiy, wiz)
    if not _smooth_glass1(table, m):
        density += w * dielectric.pdf1(table[m, ALPHA], eta, wox, woy, woz, wix, wiy, wiz)
    return density


@leaf
def scatter_sample1(table, m, eta, wox, woy, woz, u_lobe, u1, u2):
    """A direction of the whole material: (wi, f · |cosθi|, density, delta). For the smooth glass's delta lobe the
    "f" is its weight and the density 1, with delta True; `u_lobe` chooses glass or the opaque lobes, and within the
    glass reflection or transmission. A sheet's transmission is exactly -wo, below the surface."""
    w = table[m, GLASS]
    if w <= 0.0:
        wix, wiy, wiz = sample1(table, m, wox, woy, woz, u_lobe, u1, u2)
        fr, fg, fb = eval1(table, m, wox, woy, woz, wix, wiy, wiz)
        return wix, wiy, wiz, fr, fg, fb, pdf1(table, m, wox, woy, woz, wix, wiy, wiz), False
    if u_lobe < w:
        u_glass = u_lobe / w
        if table[m, THIN] > 0.0:
            wix, wiy, wiz, wr, wg, wb, _ = thin_dielectric.sample1(table[m, TINT], table[m, TINT + 1],
                                                                   table[m, TINT + 2], table[m, ETA], wox, woy, woz,
                                                                   u_glass)
            return wix, wiy, wiz, wr, wg, wb, 1.0, True
        if _smooth_glass1(table, m):
            wix, wiy, wiz, weight, transmitted = dielectric.sample_smooth1(eta, wox, woy, woz, u_glass)
            if transmitted:
                return (wix, wiy, wiz, weight * table[m, TINT], weight * table[m, TINT + 1],
                        weight * table[m, TINT + 2], 1.0, True)
            return wix, wiy, wiz, weight, weight, weight, 1.0, True
        wix, wiy, wiz, _, _, _, _ = dielectric.sample1(table[m, TINT], table[m, TINT + 1], table[m, TINT + 2],
                                                      table[m, ALPHA], eta, wox, woy, woz, u1, u2, u_glass)
    else:
        wix, wiy, wiz = sample1(table, m, wox, woy, woz, min((u_lobe - w) / (1.0 - w), 1.0 - 2.0 ** -53), u1, u2)
    fr, fg, fb = scatter_eval1(table, m, eta, wox, woy, woz, wix, wiy, wiz)
    return wix, wiy, wiz, fr, fg, fb, scatter_pdf1(table, m, eta, wox, woy, woz, wix, wiy, wiz), False


# What kind of bounce a sample of `scatter_sample1` is, as Cycles counts its bounces by type.
DIFFUSE_BOUNCE, GLOSSY_BOUNCE, TRANSMISSION_BOUNCE = 0, 1, 2


@leaf
def bounce_kind1(table, m, u_lobe, wiz):
    """The kind of the lobe that `scatter_sample1` chose with `u_lobe` for a sample whose direction is `wiz`:
    a reflection off the glass or a sheet, or the specular lobe, is glossy; a refraction is transmission; the
    Lambertian lobe is diffuse. (A sheet's crossing is no bounce: the kernel counts it as transparent.)"""
    w = table[m, GLASS]
    if w > 0.0:
        if u_lobe < w:
            return GLOSSY_BOUNCE if wiz > 0.0 else TRANSMISSION_BOUNCE
        u_lobe = min((u_lobe - w) / (1.0 - w), 1.0 - 2.0 ** -53)
    return GLOSSY_BOUNCE if u_lobe < table[m, P_SPECULAR] else DIFFUSE_BOUNCE


class SurfaceLobes:
    """The materials of N surface points, for the array forms: a material table and each point's row in it."""

    def __init__(self, table: np.ndarray, material: np.ndarray):
        self.table = table
        self.material = np.ascontiguousarray(material, np.int64)

    @property
    def diffuse(self) -> np.ndarray:
        return self.table[self.material, DIFFUSE:DIFFUSE + 3]

    @property
    def alpha(self) -> np.ndarray:
        return self.table[self.material, ALPHA]

    @property
    def p_specular(self) -> np.ndarray:
        return self.table[self.material, P_SPECULAR]


def lobes(scene, material_ids: np.ndarray) -> SurfaceLobes:
    return SurfaceLobes(material_table(scene), material_ids)


@njit
def _eval_all(table, material, wo, wi):
    out = np.empty((len(wo), 3))
    for i in range(len(wo)):
        out[i, 0], out[i, 1], out[i, 2] = eval1(table, material[i], wo[i, 0], wo[i, 1], wo[i, 2],
                                                wi[i, 0], wi[i, 1], wi[i, 2])
    return out


@njit
def _pdf_all(table, material, wo, wi):
    out = np.empty(len(wo))
    for i in range(len(wo)):
        out[i] = pdf1(table, material[i], wo[i, 0], wo[i, 1], wo[i, 2], wi[i, 0], wi[i, 1], wi[i, 2])
    return out


@njit
def _sample_all(table, material, wo, u_lobe, u):
    out = np.empty((len(wo), 3))
    for i in range(len(wo)):
        out[i, 0], out[i, 1], out[i, 2] = sample1(table, material[i], wo[i, 0], wo[i, 1], wo[i, 2], u_lobe[i],
                                                  u[i, 0], u[i, 1])
    return out


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, np.float64)


def eval_cos(s: SurfaceLobes, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    return _eval_all(s.table, s.material, _f64(wo), _f64(wi))


def pdf(s: SurfaceLobes, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    return _pdf_all(s.table, s.material, _f64(wo), _f64(wi))


def sample(s: SurfaceLobes, wo: np.ndarray, u_lobe: np.ndarray, u_dir: np.ndarray) -> np.ndarray:
    return _sample_all(s.table, s.material, _f64(wo), _f64(u_lobe), _f64(u_dir))
