"""The GGX (Trowbridge–Reitz) microfacet reflection lobe with Schlick's Fresnel.

Sampling draws visible normals (Heitz 2018, "Sampling the GGX Distribution of Visible Normals"), so the sample
weight stays bounded at grazing angles. All directions are local: +z is the shading normal.
"""
from __future__ import annotations

import numpy as np

from ..sampling import dot, normalize, vec3

# Below this alpha the lobe is a near-mirror: sampling still works, but D's peak would overflow the weights.
MIN_ALPHA = 1e-3


def alpha_from_roughness(roughness: np.ndarray) -> np.ndarray:
    return np.maximum(roughness * roughness, MIN_ALPHA)


def distribution(wm: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    a2 = alpha * alpha
    cos2 = wm[:, 2] ** 2
    denom = cos2 * (a2 - 1.0) + 1.0
    return np.where(wm[:, 2] > 0, a2 / (np.pi * denom * denom), 0.0)


def smith_lambda(w: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    cos2 = np.maximum(w[:, 2] ** 2, 1e-300)
    tan2 = np.maximum(1.0 - cos2, 0.0) / cos2
    return 0.5 * (np.sqrt(1.0 + alpha * alpha * tan2) - 1.0)


def smith_g1(w: np.ndarray, alpha: np.ndarray) -> np.ndarray:
    return 1.0 / (1.0 + smith_lambda(w, alpha))


def fresnel_schlick(f0: np.ndarray, cos_theta: np.ndarray) -> np.ndarray:
    m = np.clip(1.0 - cos_theta, 0.0, 1.0)
    m5 = (m * m) * (m * m) * m
    return f0 + (1.0 - f0) * m5[:, None]


def _half_vector(wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    return normalize(wo + wi)


def eval_cos(f0: np.ndarray, alpha: np.ndarray, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """f · cosθi = F D G2 / (4 cosθo); zero unless both directions are above the surface."""
    wm = _half_vector(wo, wi)
    valid = (wo[:, 2] > 0) & (wi[:, 2] > 0)
    g2 = 1.0 / (1.0 + smith_lambda(wo, alpha) + smith_lambda(wi, alpha))
    value = distribution(wm, alpha) * g2 / (4.0 * np.where(valid, wo[:, 2], 1.0))
    fresnel = fresnel_schlick(f0, np.abs(dot(wo, wm)))
    return fresnel * np.where(valid, value, 0.0)[:, None]


def pdf(alpha: np.ndarray, wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """Solid-angle density of `sample`: D_wo(wm) / (4 |wo·wm|)."""
    wm = _half_vector(wo, wi)
    valid = (wo[:, 2] > 0) & (wi[:, 2] > 0)
    wo_dot_m = dot(wo, wm)
    visible = smith_g1(wo, alpha) * np.maximum(wo_dot_m, 0.0) * distribution(wm, alpha)
    visible /= np.where(valid, wo[:, 2], 1.0)
    return np.where(valid & (wo_dot_m > 0), visible / (4.0 * np.where(wo_dot_m > 0, wo_dot_m, 1.0)), 0.0)


def sample_visible_normal(alpha: np.ndarray, wo: np.ndarray, u: np.ndarray) -> np.ndarray:
    # Stretch the view direction to the unit-roughness configuration, sample the projected hemisphere, unstretch.
    vh = normalize(vec3(alpha * wo[:, 0], alpha * wo[:, 1], wo[:, 2]))
    len2 = vh[:, 0] ** 2 + vh[:, 1] ** 2
    inv_len = np.where(len2 > 0, 1.0 / np.sqrt(np.where(len2 > 0, len2, 1.0)), 0.0)
    t1 = vec3(np.where(len2 > 0, -vh[:, 1] * inv_len, 1.0), vh[:, 0] * inv_len, np.zeros_like(len2))
    t2 = np.cross(vh, t1)
    r = np.sqrt(u[:, 0])
    phi = 2.0 * np.pi * u[:, 1]
    p1 = r * np.cos(phi)
    p2 = r * np.sin(phi)
    s = 0.5 * (1.0 + vh[:, 2])
    p2 = (1.0 - s) * np.sqrt(np.maximum(0.0, 1.0 - p1 * p1)) + s * p2
    p3 = np.sqrt(np.maximum(0.0, 1.0 - p1 * p1 - p2 * p2))
    nh = p1[:, None] * t1 + p2[:, None] * t2 + p3[:, None] * vh
    return normalize(vec3(alpha * nh[:, 0], alpha * nh[:, 1], np.maximum(nh[:, 2], 1e-12)))


def sample(alpha: np.ndarray, wo: np.ndarray, u: np.ndarray) -> np.ndarray:
    wm = sample_visible_normal(alpha, wo, u)
    return 2.0 * dot(wo, wm)[:, None] * wm - wo
