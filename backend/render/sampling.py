"""Warps from the unit square, and the small vector helpers that the BSDFs and lights share.

The scalar functions are what the kernel calls; the `square_to_*` array forms loop over them, for the χ² tests.
"""
from __future__ import annotations

import numpy as np

from .jit import leaf, njit

INV_PI = 1.0 / np.pi


def normalize(v: np.ndarray) -> np.ndarray:
    length = np.linalg.norm(v, axis=1)
    length[length == 0] = 1.0
    return v / length[:, None]


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance, the weight used to choose lights and lobes."""
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


@leaf
def cos_sin(phi):
    """cos φ and sin φ in single precision, a direction's accuracy (about 1e-7), at half the cost of double's."""
    angle = np.float32(phi)
    return float(np.cos(angle)), float(np.sin(angle))


@leaf(inline=False)
def disk(u1, u2):
    """Shirley–Chiu concentric map of the unit square to the unit disk."""
    a, b = 2.0 * u1 - 1.0, 2.0 * u2 - 1.0
    if a == 0.0 and b == 0.0:
        return 0.0, 0.0
    if abs(a) > abs(b):
        r, phi = a, (np.pi / 4) * (b / a)
    else:
        r, phi = b, np.pi / 2 - (np.pi / 4) * (a / b)
    c, s = cos_sin(phi)
    return r * c, r * s


@leaf
def cosine_hemisphere(u1, u2):
    """A cosine-weighted direction about +z (Malley's method on the polar map: independent samples gain nothing
    from the concentric map's lower distortion)."""
    r, (c, s) = np.sqrt(u1), cos_sin(2.0 * np.pi * u2)
    return r * c, r * s, np.sqrt(max(0.0, 1.0 - u1))


@leaf(inline=False)
def uniform_sphere(u1, u2):
    z = 1.0 - 2.0 * u1
    r, (c, s) = np.sqrt(max(0.0, 1.0 - z * z)), cos_sin(2.0 * np.pi * u2)
    return r * c, r * s, z


@leaf(inline=False)
def uniform_cone(u1, u2, cos_max):
    """A direction within angle acos(cos_max) of +z, uniform in solid angle."""
    z = 1.0 - u1 * (1.0 - cos_max)
    r, (c, s) = np.sqrt(max(0.0, 1.0 - z * z)), cos_sin(2.0 * np.pi * u2)
    return r * c, r * s, z


@leaf
def triangle(u1, u2):
    """Uniform barycentrics (b1, b2) of the second and third vertex of a triangle."""
    root = np.sqrt(u1)
    return 1.0 - root, u2 * root


@leaf
def basis(nx, ny, nz):
    """Two unit tangents completing the unit normal n (Duff et al. 2017)."""
    sign = 1.0 if nz >= 0.0 else -1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return 1.0 + sign * nx * nx * a, sign * b, -sign * nx, b, sign + ny * ny * a, -ny


@leaf
def power_heuristic(pdf_a, pdf_b):
    a2 = pdf_a * pdf_a
    total = a2 + pdf_b * pdf_b
    return a2 / total if total > 0.0 else 0.0


@leaf
def sample_discrete(cdf, u):
    """The index i with cdf[i−1] <= u < cdf[i] (the last one where u reaches past the end)."""
    return min(np.searchsorted(cdf, u, side="right"), len(cdf) - 1)


@njit
def _warp_all(kind, u, parameter):
    out = np.empty((len(u), 3))
    for i in range(len(u)):
        if kind == 0:
            out[i, 0], out[i, 1] = disk(u[i, 0], u[i, 1])
            out[i, 2] = 0.0
        elif kind == 1:
            out[i, 0], out[i, 1], out[i, 2] = cosine_hemisphere(u[i, 0], u[i, 1])
        elif kind == 2:
            out[i, 0], out[i, 1], out[i, 2] = uniform_sphere(u[i, 0], u[i, 1])
        elif kind == 3:
            out[i, 0], out[i, 1], out[i, 2] = uniform_cone(u[i, 0], u[i, 1], parameter[i])
        else:
            out[i, 0], out[i, 1] = triangle(u[i, 0], u[i, 1])
            out[i, 2] = 0.0
    return out


def _warp(kind: int, u: np.ndarray, parameter: np.ndarray | None = None) -> np.ndarray:
    u = np.ascontiguousarray(u, np.float64)
    return _warp_all(kind, u, np.zeros(len(u)) if parameter is None else np.ascontiguousarray(parameter, np.float64))


# The warps over arrays of (N, 2) uniform numbers, for tests and host code: loops over the kernel's own functions.
def square_to_disk(u: np.ndarray) -> np.ndarray:
    return _warp(0, u)[:, :2]


def square_to_cosine_hemisphere(u: np.ndarray) -> np.ndarray:
    return _warp(1, u)


def square_to_uniform_sphere(u: np.ndarray) -> np.ndarray:
    return _warp(2, u)


def square_to_uniform_cone(u: np.ndarray, cos_max: np.ndarray) -> np.ndarray:
    return _warp(3, u, cos_max)


def square_to_triangle(u: np.ndarray) -> np.ndarray:
    return _warp(4, u)[:, :2]


