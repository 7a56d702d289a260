"""Glass: the boundary between two dielectrics, smooth (a delta BSDF) or rough (Walter, Marschner, Li, Torrance
2007, "Microfacet Models for Refraction through Rough Surfaces"), reflecting and refracting by the exact Fresnel
equations.

The other lobes only reflect; a glass surface must also let light through, from either side, so that a path can
enter an object and leave it again.

Conventions. Directions are local, +z the shading normal, which points out of the medium: wo.z < 0 means the path
is inside. wo points back along the path (toward the camera), wi is the sampled direction (toward the light).
`eta` is the medium's index of refraction over the outside's (1.5 for glass in air); a crossing's relative index
is eta_rel = η(wi's side) / η(wo's side): eta seen from outside, 1 / eta from inside.

Camera paths carry radiance, and radiance is not conserved across refraction (L / η² is): a path that crosses
from wo's side to wi's multiplies its throughput by (η_o / η_i)² = 1 / eta_rel² (Veach 1997, §5.2). The smooth
weight and the rough transmitted lobe include that factor; without it the smooth surface conserves energy exactly
and the rough one never creates any. Light paths, which carry importance, would leave it out.

The rough surface uses ggx.py's GGX normals and height-correlated Smith masking. Its sampler draws a normal visible
from wo's side, then reflects or refracts through it with the facet's Fresnel reflectance as the probability, so
the weight is G2 / G1 ≤ 1 (times the tint and 1 / eta_rel² when transmitted): bounded at every angle. Below
ggx.MIN_ALPHA D's peak overflows: such glass is the smooth one. Evaluated in float64, like ggx.py; the scalar
functions are the kernel's, the array forms loop over them, for tests.
"""
from __future__ import annotations

import numpy as np

from ..jit import leaf, njit
from . import ggx


@leaf
def relative_eta1(cos_o, eta):
    """η(far side) / η(near side) for a direction at signed cosine `cos_o` to the outward normal."""
    return eta if cos_o >= 0.0 else 1.0 / eta


@leaf
def fresnel1(cos_i, eta):
    """Unpolarised reflectance of a direction at signed cosine `cos_i` to the outward normal (negative: inside),
    and the signed cosine of its refracted direction, on the other side; under total internal reflection F = 1
    and the cosine is 0."""
    eta_rel = relative_eta1(cos_i, eta)
    ci = min(abs(cos_i), 1.0)
    sin2_t = (1.0 - ci * ci) / (eta_rel * eta_rel)
    if sin2_t >= 1.0:
        return 1.0, 0.0
    ct = np.sqrt(1.0 - sin2_t)
    rs = (ci - eta_rel * ct) / (ci + eta_rel * ct)
    rp = (eta_rel * ci - ct) / (eta_rel * ci + ct)
    return 0.5 * (rs * rs + rp * rp), (-ct if cos_i >= 0.0 else ct)


@leaf
def _refract(wox, woy, woz, mx, my, mz, cos_om, cos_t, eta_rel):
    # Snell's law: the part of wo along the surface shrinks by 1 / eta_rel and turns round; cos_t is the rest.
    along = cos_om / eta_rel + cos_t
    return -wox / eta_rel + along * mx, -woy / eta_rel + along * my, -woz / eta_rel + along * mz


@leaf
def sample_smooth1(eta, wox, woy, woz, u):
    """The mirror direction with probability F, else the refracted one: (wi, weight, transmitted). The weight is
    f cosθi / (probability of the choice): 1 for reflection, 1 / eta_rel² for transmission (radiance)."""
    f, cos_t = fresnel1(woz, eta)
    if u < f:
        return -wox, -woy, woz, 1.0, False
    eta_rel = relative_eta1(woz, eta)
    wix, wiy, wiz = _refract(wox, woy, woz, 0.0, 0.0, 1.0, woz, cos_t, eta_rel)
    return wix, wiy, wiz, 1.0 / (eta_rel * eta_rel), True


@leaf
def _facet1(eta, wox, woy, woz, wix, wiy, wiz):
    """The outward microfacet normal (z > 0) that scatters wo into wi, and whether the scattering transmits; a
    zero normal where no facet can: the half vector of reflection, Walter's generalised one of transmission."""
    transmitted = woz * wiz < 0.0
    scale = relative_eta1(woz, eta) if transmitted else 1.0
    hx, hy, hz = wox + scale * wix, woy + scale * wiy, woz + scale * wiz
    length = np.sqrt(hx * hx + hy * hy + hz * hz)
    if woz == 0.0 or wiz == 0.0 or length == 0.0 or hz == 0.0:
        return 0.0, 0.0, 0.0, transmitted
    inv = 1.0 / length if hz > 0.0 else -1.0 / length
    mx, my, mz = hx * inv, hy * inv, hz * inv
    # A facet seen from behind, by either direction, neither reflects nor refracts between them.
    if (wox * mx + woy * my + woz * mz) * woz <= 0.0 or (wix * mx + wiy * my + wiz * mz) * wiz <= 0.0:
        return 0.0, 0.0, 0.0, transmitted
    return mx, my, mz, transmitted


@leaf
def eval1(tint_r, tint_g, tint_b, alpha, eta, wox, woy, woz, wix, wiy, wiz):
    """f · |cosθi|: F D G2 / (4 |cosθo|) for reflection, (1 − F) D G2 |wo·m| |wi·m| / (|cosθo| (wo·m + eta_rel
    wi·m)²) times the tint for transmission (Walter et al.'s f_t for radiance, η_o² cancelled into eta_rel)."""
    mx, my, mz, transmitted = _facet1(eta, wox, woy, woz, wix, wiy, wiz)
    if mz == 0.0:
        return 0.0, 0.0, 0.0
    cos_om = wox * mx + woy * my + woz * mz
    f, _ = fresnel1(cos_om, eta)
    dg2 = ggx.distribution1(mz, alpha) / (1.0 + ggx.smith_lambda1(woz, alpha) + ggx.smith_lambda1(wiz, alpha))
    if not transmitted:
        value = f * dg2 / (4.0 * abs(woz))
        return value, value, value
    cos_im = wix * mx + wiy * my + wiz * mz
    denom = cos_om + relative_eta1(woz, eta) * cos_im
    value = (1.0 - f) * dg2 * abs(cos_om * cos_im) / (abs(woz) * denom * denom)
    return tint_r * value, tint_g * value, tint_b * value


@leaf
def pdf1(alpha, eta, wox, woy, woz, wix, wiy, wiz):
    """Solid-angle density of `sample1`: the visible normal's density D_wo(m) = G1 |wo·m| D / |cosθo|, times the
    chosen event's probability (F or 1 − F), times dm/dwi: 1 / (4 |wo·m|) reflected, eta_rel² |wi·m| / (wo·m +
    eta_rel wi·m)² transmitted."""
    mx, my, mz, transmitted = _facet1(eta, wox, woy, woz, wix, wiy, wiz)
    if mz == 0.0:
        return 0.0
    cos_om = wox * mx + woy * my + woz * mz
    f, _ = fresnel1(cos_om, eta)
    visible = ggx.distribution1(mz, alpha) * abs(cos_om) / ((1.0 + ggx.smith_lambda1(woz, alpha)) * abs(woz))
    if not transmitted:
        return f * visible / (4.0 * abs(cos_om))
    cos_im = wix * mx + wiy * my + wiz * mz
    eta_rel = relative_eta1(woz, eta)
    denom = cos_om + eta_rel * cos_im
    return (1.0 - f) * visible * eta_rel * eta_rel * abs(cos_im) / (denom * denom)


@leaf
def sample1(tint_r, tint_g, tint_b, alpha, eta, wox, woy, woz, u1, u2, u3):
    """A direction, u1 and u2 choosing the visible normal and u3 reflection or transmission: (wi, weight,
    transmitted), the weight eval1 / pdf1 in closed form. The weight is zero where the scattered direction ends on
    the wrong side of the surface (a reflection below it, a refraction back out), which the path discards."""
    # Negating all of wo (not only z) views the same isotropic surface from above, and keeps the normal outward.
    side = 1.0 if woz >= 0.0 else -1.0
    mx, my, mz = ggx.visible_normal1(alpha, side * wox, side * woy, side * woz, u1, u2)
    cos_om = wox * mx + woy * my + woz * mz
    f, cos_t = fresnel1(cos_om, eta)
    lambda_o = ggx.smith_lambda1(woz, alpha)
    if u3 < f:
        wix, wiy, wiz = 2.0 * cos_om * mx - wox, 2.0 * cos_om * my - woy, 2.0 * cos_om * mz - woz
        if wiz * woz <= 0.0:
            return wix, wiy, wiz, 0.0, 0.0, 0.0, False
        weight = (1.0 + lambda_o) / (1.0 + lambda_o + ggx.smith_lambda1(wiz, alpha))
        return wix, wiy, wiz, weight, weight, weight, False
    eta_rel = relative_eta1(cos_om, eta)
    wix, wiy, wiz = _refract(wox, woy, woz, mx, my, mz, cos_om, cos_t, eta_rel)
    if wiz * woz >= 0.0:
        return wix, wiy, wiz, 0.0, 0.0, 0.0, True
    weight = (1.0 + lambda_o) / ((1.0 + lambda_o + ggx.smith_lambda1(wiz, alpha)) * eta_rel * eta_rel)
    return wix, wiy, wiz, tint_r * weight, tint_g * weight, tint_b * weight, True


@njit
def _fresnel_all(cos_i, eta):
    reflectance, cos_t = np.empty(len(cos_i)), np.empty(len(cos_i))
    for i in range(len(cos_i)):
        reflectance[i], cos_t[i] = fresnel1(cos_i[i], eta[i])
    return reflectance, cos_t


@njit
def _sample_smooth_all(eta, wo, u):
    wi, weight, transmitted = np.empty((len(wo), 3)), np.empty(len(wo)), np.empty(len(wo), np.bool_)
    for i in range(len(wo)):
        wi[i, 0], wi[i, 1], wi[i, 2], weight[i], transmitted[i] = sample_smooth1(eta[i], wo[i, 0], wo[i, 1],
                                                                                 wo[i, 2], u[i])
    return wi, weight, transmitted


@njit
def _eval_all(tint, alpha, eta, wo, wi):
    out = np.empty((len(wo), 3))
    for i in range(len(wo)):
        out[i, 0], out[i, 1], out[i, 2] = eval1(tint[i, 0], tint[i, 1], tint[i, 2], alpha[i], eta[i],
                                                wo[i, 0], wo[i, 1], wo[i, 2], wi[i, 0], wi[i, 1], wi[i, 2])
    return out


@njit
def _pdf_all(alpha, eta, wo, wi):
    out = np.empty(len(wo))
    for i in range(len(wo)):
        out[i] = pdf1(alpha[i], eta[i], wo[i, 0], wo[i, 1], wo[i, 2], wi[i, 0], wi[i, 1], wi[i, 2])
    return out


@njit
def _sample_all(tint, alpha, eta, wo, u):
    wi, weight, transmitted = np.empty((len(wo), 3)), np.empty((len(wo), 3)), np.empty(len(wo), np.bool_)
    for i in range(len(wo)):
        (wi[i, 0], wi[i, 1], wi[i, 2], weight[i, 0], weight[i, 1], weight[i, 2],
         transmitted[i]) = sample1(tint[i, 0], tint[i, 1], tint[i, 2], alpha[i], eta[i], wo[i, 0], wo[i, 1],
                                   wo[i, 2], u[i, 0], u[i, 1], u[i, 2])
    return wi, weight, transmitted


def _f64(a, shape) -> np.ndarray:
    """`a` as a contiguous float64 array of `shape`: a scalar alpha, eta or tint serves every row."""
    return np.ascontiguousarray(np.broadcast_to(np.asarray(a, np.float64), shape))


def fresnel(cos_i: np.ndarray, eta) -> tuple[np.ndarray, np.ndarray]:
    n = len(cos_i)
    return _fresnel_all(_f64(cos_i, (n,)), _f64(eta, (n,)))


def sample_smooth(eta, wo: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(wo)
    return _sample_smooth_all(_f64(eta, (n,)), _f64(wo, (n, 3)), _f64(u, (n,)))


def eval_cos(tint, alpha, eta, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    n = len(wo)
    return _eval_all(_f64(tint, (n, 3)), _f64(alpha, (n,)), _f64(eta, (n,)), _f64(wo, (n, 3)), _f64(wi, (n, 3)))


def pdf(alpha, eta, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    n = len(wo)
    return _pdf_all(_f64(alpha, (n,)), _f64(eta, (n,)), _f64(wo, (n, 3)), _f64(wi, (n, 3)))


def sample(tint, alpha, eta, wo: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = len(wo)
    return _sample_all(_f64(tint, (n, 3)), _f64(alpha, (n,)), _f64(eta, (n,)), _f64(wo, (n, 3)), _f64(u, (n, 3)))
