"""Warps from the unit square, and the vector helpers the BSDFs and lights share.

Vectors are (N, 3) arrays. The tracer stores them column by column (Fortran order), so that each component is
contiguous and numpy's loops run over N rather than over 3; `vec3` and `take_rows` build such arrays, and every
helper here accepts either order. Results keep the inputs' precision (float32 in, float32 out).
"""
from __future__ import annotations

import numpy as np

INV_PI = 1.0 / np.pi


def vec3(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """An (N, 3) array of the three columns, stored column by column."""
    return np.stack([x, y, z]).T


def take_rows(a: np.ndarray, index: np.ndarray) -> np.ndarray:
    """a[index] for integer indices, several times faster than fancy indexing; the rows come back stored the way
    `a` stores them (np.take copies any array that is not row-major first, so a column-by-column one is taken
    through its transpose)."""
    if a.ndim == 2 and a.flags.f_contiguous:
        return np.take(a.T, index, axis=1).T
    return np.take(a, index, axis=0)


def put_rows(a: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """a[index] = values, one column at a time (numpy's 1-D scatter is much faster than its 2-D one)."""
    for c in range(a.shape[1]):
        a[:, c][index] = values[:, c]


def add_rows(a: np.ndarray, index: np.ndarray, values: np.ndarray) -> None:
    """a[index] += values for distinct indices, one column at a time."""
    for c in range(a.shape[1]):
        column = a[:, c]
        column[index] += values[:, c]


def dot(a: np.ndarray, b: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
    out = np.multiply(a[:, 0], b[:, 0], out=out)
    out += a[:, 1] * b[:, 1]
    out += a[:, 2] * b[:, 2]
    return out


def max3(rgb: np.ndarray) -> np.ndarray:
    """The largest of each row's three components."""
    return np.maximum(np.maximum(rgb[:, 0], rgb[:, 1]), rgb[:, 2])


def normalize(v: np.ndarray) -> np.ndarray:
    length = np.sqrt(dot(v, v))
    length[length == 0] = 1.0
    return v / length[:, None]


def luminance(rgb: np.ndarray) -> np.ndarray:
    """Rec. 709 luminance, the weight used to choose lights and lobes."""
    return rgb @ np.array([0.2126, 0.7152, 0.0722])


def orthonormal_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two tangents completing unit normals n (Duff et al. 2017, branchless)."""
    nx, ny, nz = n[:, 0], n[:, 1], n[:, 2]
    sign = (nz >= 0).astype(nz.dtype)  # ±1 by arithmetic: np.where costs a mispredicted branch per element
    sign *= 2.0
    sign -= 1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    rows = np.empty((6, len(n)), nz.dtype)  # s then t, each as three contiguous rows
    np.multiply(nx * nx, a, out=rows[0])
    rows[0] *= sign
    rows[0] += 1.0
    np.multiply(sign, b, out=rows[1])
    np.multiply(sign, nx, out=rows[2])
    np.negative(rows[2], out=rows[2])
    rows[3] = b
    np.multiply(ny * ny, a, out=rows[4])
    rows[4] += sign
    np.negative(ny, out=rows[5])
    return rows[0:3].T, rows[3:6].T


def to_local(v: np.ndarray, s: np.ndarray, t: np.ndarray, n: np.ndarray) -> np.ndarray:
    rows = np.empty((3, len(v)), np.result_type(v, s, t, n))
    for row, axis in zip(rows, (s, t, n)):
        dot(v, axis, out=row)
    return rows.T


def to_world(v: np.ndarray, s: np.ndarray, t: np.ndarray, n: np.ndarray) -> np.ndarray:
    out = v[:, 0:1] * s
    out += v[:, 1:2] * t
    out += v[:, 2:3] * n
    return out


def square_to_disk(u: np.ndarray) -> np.ndarray:
    """Shirley–Chiu concentric map to the unit disk, (N, 2) → (N, 2)."""
    a = 2.0 * u[:, 0] - 1.0
    b = 2.0 * u[:, 1] - 1.0
    first = np.abs(a) > np.abs(b)
    r = np.where(first, a, b)
    safe_a = np.where(a == 0, 1.0, a)
    safe_b = np.where(b == 0, 1.0, b)
    phi = np.where(first, (np.pi / 4) * (b / safe_a), np.pi / 2 - (np.pi / 4) * (a / safe_b))
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    return np.stack([r * np.cos(phi), r * np.sin(phi)]).T


def square_to_cosine_hemisphere(u: np.ndarray, dtype=np.float64) -> np.ndarray:
    """Cosine-weighted directions about +z. `dtype` float32 gives directions good to about 1e-7 (the map itself
    runs in u's precision, only the trigonometry in float32, which numpy vectorises and float64 it does not)."""
    # The polar map (Malley's method): fewer array operations than the concentric one, and independent samples
    # gain nothing from the concentric map's lower distortion.
    r = np.sqrt(u[:, 0]).astype(dtype, copy=False)
    phi = (2.0 * np.pi * u[:, 1]).astype(dtype, copy=False)
    z = np.sqrt(1.0 - u[:, 0]).astype(dtype, copy=False)
    return vec3(r * np.cos(phi), r * np.sin(phi), z)


def square_to_uniform_sphere(u: np.ndarray) -> np.ndarray:
    z = 1.0 - 2.0 * u[:, 0]
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    return vec3(r * np.cos(phi), r * np.sin(phi), z)


def square_to_uniform_cone(u: np.ndarray, cos_max: np.ndarray) -> np.ndarray:
    """Directions within angle acos(cos_max) of +z, uniform in solid angle."""
    z = 1.0 - u[:, 0] * (1.0 - cos_max)
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    return vec3(r * np.cos(phi), r * np.sin(phi), z)


def square_to_triangle(u: np.ndarray) -> np.ndarray:
    """Uniform barycentrics (b1, b2) of the second and third vertex on a triangle."""
    root = np.sqrt(u[:, 0])
    return np.stack([1.0 - root, u[:, 1] * root]).T


def power_heuristic(pdf_a: np.ndarray, pdf_b: np.ndarray) -> np.ndarray:
    a2 = pdf_a * pdf_a
    total = a2 + pdf_b * pdf_b
    return np.divide(a2, total, out=np.zeros_like(total), where=total > 0)


class DiscreteCdf:
    """Inverts a discrete CDF for many uniform numbers at once: the index i with cdf[i−1] ≤ u < cdf[i] (the last
    one where u reaches past the end), exactly what np.searchsorted(cdf, u, "right") gives, but much faster:
    searchsorted costs a binary search per number."""

    SCAN = 16  # up to this many entries, one comparison per entry is the fastest
    STEPS = 8  # guide-table steps before the numbers still searching fall back to searchsorted

    def __init__(self, cdf: np.ndarray):
        self.cdf = np.asarray(cdf, dtype=np.float64)
        n = len(self.cdf)
        # guide[k]: the answer for u = k / n, a lower bound for every u in [k / n, (k + 1) / n).
        self.guide = np.minimum(np.searchsorted(self.cdf, np.arange(n) / n, side="right"), max(n - 1, 0))

    def sample(self, u: np.ndarray) -> np.ndarray:
        n = len(self.cdf)
        if n <= self.SCAN:
            index = np.zeros(len(u), dtype=np.intp)
            for c in self.cdf[:-1]:
                index += u >= c
            return index
        index = self.guide[np.minimum((u * n).astype(np.intp), n - 1)]
        for _ in range(self.STEPS):
            ahead = np.take(self.cdf, index) <= u
            ahead &= index < n - 1
            if not ahead.any():
                return index
            index += ahead
        rest = np.flatnonzero(np.take(self.cdf, index) <= u)
        index[rest] = np.minimum(np.searchsorted(self.cdf, u[rest], side="right"), n - 1)
        return index
