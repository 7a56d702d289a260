"""The GGX (Trowbridge–Reitz) microfacet reflection lobe with Schlick's Fresnel.

Sampling draws visible normals (Heitz 2018, "Sampling the GGX Distribution of Visible Normals"), so the sample
weight stays bounded at grazing angles. All directions are local: +z is the shading normal. Evaluated in float64,
because at its smallest alpha D's peak is a difference of nearly equal numbers. The scalar functions are the
kernel's; the array forms loop over them, for tests.
"""
from __future__ import annotations

import numpy as np

from ..jit import leaf, njit
from ..sampling import cos_sin

# Below this alpha the lobe is a near-mirror: sampling still works, but D's peak would overflow the weights.
MIN_ALPHA = 1e-3


def alpha_from_roughness(roughness: np.ndarray) -> np.ndarray:
    return np.maximum(roughness * roughness, MIN_ALPHA)


@leaf
def distribution1(mz, alpha):
    if mz <= 0.0:
        return 0.0
    a2 = alpha * alpha
    denom = mz * mz * (a2 - 1.0) + 1.0
    return a2 / (np.pi * denom * denom)


@leaf
def smith_lambda1(wz, alpha):
    cos2 = max(wz * wz, 1e-300)
    tan2 = max(1.0 - cos2, 0.0) / cos2
    return 0.5 * (np.sqrt(1.0 + alpha * alpha * tan2) - 1.0)


@leaf
def schlick1(f0, cos_theta):
    m = min(max(1.0 - cos_theta, 0.0), 1.0)
    m5 = (m * m) * (m * m) * m
    return f0 + (1.0 - f0) * m5


@leaf
def _half(wox, woy, woz, wix, wiy, wiz):
    hx, hy, hz = wox + wix, woy + wiy, woz + wiz
    length = np.sqrt(hx * hx + hy * hy + hz * hz)
    if length == 0.0:
        return hx, hy, hz
    return hx / length, hy / length, hz / length


@leaf
def eval1(f0r, f0g, f0b, alpha, wox, woy, woz, wix, wiy, wiz):
    """f · cosθi = F D G2 / (4 cosθo); zero unless both directions are above the surface."""
    if woz <= 0.0 or wiz <= 0.0:
        return 0.0, 0.0, 0.0
    mx, my, mz = _half(wox, woy, woz, wix, wiy, wiz)
    g2 = 1.0 / (1.0 + smith_lambda1(woz, alpha) + smith_lambda1(wiz, alpha))
    value = distribution1(mz, alpha) * g2 / (4.0 * woz)
    cos_h = abs(wox * mx + woy * my + woz * mz)
    return schlick1(f0r, cos_h) * value, schlick1(f0g, cos_h) * value, schlick1(f0b, cos_h) * value


@leaf
def pdf1(alpha, wox, woy, woz, wix, wiy, wiz):
    """Solid-angle density of `sample1`: D_wo(wm) / (4 |wo·wm|)."""
    if woz <= 0.0 or wiz <= 0.0:
        return 0.0
    mx, my, mz = _half(wox, woy, woz, wix, wiy, wiz)
    wo_dot_m = wox * mx + woy * my + woz * mz
    if wo_dot_m <= 0.0:
        return 0.0
    visible = distribution1(mz, alpha) * wo_dot_m / ((1.0 + smith_lambda1(woz, alpha)) * woz)
    return visible / (4.0 * wo_dot_m)


@leaf
def visible_normal1(alpha, wox, woy, woz, u1, u2):
    # Stretch the view direction to the unit-roughness configuration, sample the projected hemisphere, unstretch.
    vx, vy, vz = alpha * wox, alpha * woy, woz
    length = np.sqrt(vx * vx + vy * vy + vz * vz)
    vx, vy, vz = vx / length, vy / length, vz / length
    len2 = vx * vx + vy * vy
    if len2 > 0.0:
        inv = 1.0 / np.sqrt(len2)
        t1x, t1y = -vy * inv, vx * inv
    else:
        t1x, t1y = 1.0, 0.0
    t2x, t2y, t2z = vy * 0.0 - vz * t1y, vz * t1x, vx * t1y - vy * t1x  # v × t1, with t1's z = 0
    r, (c, s) = np.sqrt(u1), cos_sin(2.0 * np.pi * u2)
    p1, p2 = r * c, r * s
    s = 0.5 * (1.0 + vz)
    p2 = (1.0 - s) * np.sqrt(max(0.0, 1.0 - p1 * p1)) + s * p2
    p3 = np.sqrt(max(0.0, 1.0 - p1 * p1 - p2 * p2))
    nx = p1 * t1x + p2 * t2x + p3 * vx
    ny = p1 * t1y + p2 * t2y + p3 * vy
    nz = p2 * t2z + p3 * vz
    mx, my, mz = alpha * nx, alpha * ny, max(nz, 1e-12)
    length = np.sqrt(mx * mx + my * my + mz * mz)
    return mx / length, my / length, mz / length


@leaf
def sample1(alpha, wox, woy, woz, u1, u2):
    mx, my, mz = visible_normal1(alpha, wox, woy, woz, u1, u2)
    c = 2.0 * (wox * mx + woy * my + woz * mz)
    return c * mx - wox, c * my - woy, c * mz - woz


@njit
def _eval_all(f0, alpha, wo, wi):
    out = np.empty((len(wo), 3))
    for i in range(len(wo)):
        out[i, 0], out[i, 1], out[i, 2] = eval1(f0[i, 0], f0[i, 1], f0[i, 2], alpha[i], wo[i, 0], wo[i, 1],
                                                wo[i, 2], wi[i, 0], wi[i, 1], wi[i, 2])
    return out


@njit
def _pdf_all(alpha, wo, wi):
    out = np.empty(len(wo))
    for i in range(len(wo)):
        out[i] = pdf1(alpha[i], wo[i, 0], wo[i, 1], wo[i, 2], wi[i, 0], wi[i, 1], wi[i, 2])
    return out


@njit
def _sample_all(alpha, wo, u):
    out = np.empty((len(wo), 3))
    for i in range(len(wo)):
        out[i, 0], out[i, 1], out[i, 2] = sample1(alpha[i], wo[i, 0], wo[i, 1], wo[i, 2], u[i, 0], u[i, 1])
    return out


def _f64(a: np.ndarray) -> np.ndarray:
    return np.ascontiguousarray(a, np.float64)


def eval_cos(f0: np.ndarray, alpha: np.ndarray, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    return _eval_all(_f64(f0), _f64(alpha), _f64(wo), _f64(wi))


def pdf(alpha: np.ndarray, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    return _pdf_all(_f64(alpha), _f64(wo), _f64(wi))


def sample(alpha: np.ndarray, wo: np.ndarray, u: np.ndarray) -> np.ndarray:
    return _sample_all(_f64(alpha), _f64(wo), _f64(u))


@njit
def _distribution_all(mz, alpha):
    return np.array([distribution1(mz[i], alpha[i]) for i in range(len(mz))])


@njit
def _smith_g1_all(wz, alpha):
    return np.array([1.0 / (1.0 + smith_lambda1(wz[i], alpha[i])) for i in range(len(wz))])


def distribution(wm: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    return _distribution_all(_f64(wm[:, 2]), _f64(np.broadcast_to(alpha, len(wm))))


def smith_g1(w: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    return _smith_g1_all(_f64(w[:, 2]), _f64(np.broadcast_to(alpha, len(w))))
