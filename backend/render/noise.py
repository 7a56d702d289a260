"""Blender's Noise Texture (3D, fBM): Perlin's improved gradient noise over integer lattice cells hashed with Bob
Jenkins' lookup3 mix, summed over octaves, as Blender defines it.

The published pieces: the hash is lookup3's `final` mix of the cell's three coordinates (seeded 0xdeadbeef + 12 +
13, the convention of `hashword` for three words); a corner's gradient is one of the 12 cube-edge directions
picked by the hash's low four bits (Perlin 2002); the corners are blended by the quintic fade 6t⁵ − 15t⁴ + 10t³;
Blender scales the result by 0.982 to reach ±1, repeats the lattice every 100 000 units (large coordinates keep
their precision), and sums `detail` + 1 octaves (and a fractional one) of scale `lacunarity`ⁱ and amplitude
`roughness`ⁱ, normalised to [0, 1]. Distortion displaces the point by three further noises, and the Color output
is the noise at three points far apart; their offsets come from the same hash of the seeds 0–4 (`OFFSETS`).
"""
from __future__ import annotations

import math

import numpy as np

from .jit import leaf

_MASK = 0xFFFFFFFF


def _rotate(x: int, k: int) -> int:
    return ((x << k) | (x >> (32 - k))) & _MASK


def _final(a: int, b: int, c: int) -> int:
    """lookup3's final mix of three 32-bit words; returns c."""
    words = [a, b, c]
    for target, source, k in ((2, 1, 14), (0, 2, 11), (1, 0, 25), (2, 1, 16), (0, 2, 4), (1, 0, 14), (2, 1, 24)):
        words[target] = ((words[target] ^ words[source]) - _rotate(words[source], k)) & _MASK
    return words[2]


def _seed_offsets() -> np.ndarray:
    """(5, 3) Blender's random_float3_offset(seed) for seeds 0–4: 100 + 100 × the hash of (seed, axis) as floats,
    in float32 as Blender computes it."""
    out = np.empty((5, 3))
    for seed in range(5):
        for axis in range(3):
            kx, ky = (int(np.float32(v).view(np.uint32)) for v in (seed, axis))
            a = b = c = (0xDEADBEEF + (2 << 2) + 13) & _MASK
            h = _final((a + kx) & _MASK, (b + ky) & _MASK, c)
            unit = np.float32(h) * np.float32(1.0 / _MASK)
            out[seed, axis] = np.float32(100.0) + unit * np.float32(100.0)
    return out


OFFSETS = _seed_offsets()
_SEED3 = (0xDEADBEEF + (3 << 2) + 13) & _MASK


@leaf
def _rot(x, k):
    return ((x << k) | (x >> (32 - k))) & 0xFFFFFFFF


@leaf
def hash3(kx, ky, kz):
    """lookup3 of three 32-bit words (as int64 in [0, 2³²))."""
    a = (_SEED3 + kx) & 0xFFFFFFFF
    b = (_SEED3 + ky) & 0xFFFFFFFF
    c = (_SEED3 + kz) & 0xFFFFFFFF
    c = ((c ^ b) - _rot(b, 14)) & 0xFFFFFFFF
    a = ((a ^ c) - _rot(c, 11)) & 0xFFFFFFFF
    b = ((b ^ a) - _rot(a, 25)) & 0xFFFFFFFF
    c = ((c ^ b) - _rot(b, 16)) & 0xFFFFFFFF
    a = ((a ^ c) - _rot(c, 4)) & 0xFFFFFFFF
    b = ((b ^ a) - _rot(a, 14)) & 0xFFFFFFFF
    c = ((c ^ b) - _rot(b, 24)) & 0xFFFFFFFF
    return c


@leaf
def _gradient(h, x, y, z):
    h = h & 15
    u = x if h < 8 else y
    v = y if h < 4 else (x if h == 12 or h == 14 else z)
    return (-u if h & 1 else u) + (-v if h & 2 else v)


@leaf
def _fade(t):
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


@leaf(inline=False)
def signed_noise1(x, y, z):
    """Blender's signed 3D Perlin noise at (x, y, z), in about [−1, 1]."""
    x, y, z = np.fmod(x, 100000.0), np.fmod(y, 100000.0), np.fmod(z, 100000.0)
    fx, fy, fz = np.floor(x), np.floor(y), np.floor(z)
    ix, iy, iz = np.int64(fx), np.int64(fy), np.int64(fz)
    x, y, z = x - fx, y - fy, z - fz
    u, v, w = _fade(x), _fade(y), _fade(z)
    x0, y0, z0 = ix & 0xFFFFFFFF, iy & 0xFFFFFFFF, iz & 0xFFFFFFFF
    x1, y1, z1 = (ix + 1) & 0xFFFFFFFF, (iy + 1) & 0xFFFFFFFF, (iz + 1) & 0xFFFFFFFF
    n000 = _gradient(hash3(x0, y0, z0), x, y, z)
    n100 = _gradient(hash3(x1, y0, z0), x - 1.0, y, z)
    n010 = _gradient(hash3(x0, y1, z0), x, y - 1.0, z)
    n110 = _gradient(hash3(x1, y1, z0), x - 1.0, y - 1.0, z)
    n001 = _gradient(hash3(x0, y0, z1), x, y, z - 1.0)
    n101 = _gradient(hash3(x1, y0, z1), x - 1.0, y, z - 1.0)
    n011 = _gradient(hash3(x0, y1, z1), x, y - 1.0, z - 1.0)
    n111 = _gradient(hash3(x1, y1, z1), x - 1.0, y - 1.0, z - 1.0)
    near = (1.0 - v) * (n000 * (1.0 - u) + n100 * u) + v * (n010 * (1.0 - u) + n110 * u)
    far = (1.0 - v) * (n001 * (1.0 - u) + n101 * u) + v * (n011 * (1.0 - u) + n111 * u)
    r = 0.982 * ((1.0 - w) * near + w * far)
    return r if math.isfinite(r) else 0.0


@leaf(inline=False)
def fbm1(x, y, z, detail, roughness, lacunarity, normalize):
    """Blender's fBM of `detail` octaves (and a fractional one) at (x, y, z)."""
    scale, amplitude, total, peak = 1.0, 1.0, 0.0, 0.0
    for _ in range(np.int64(detail) + 1):
        total += signed_noise1(scale * x, scale * y, scale * z) * amplitude
        peak += amplitude
        amplitude *= roughness
        scale *= lacunarity
    remainder = detail - np.floor(detail)
    if remainder != 0.0:
        more = total + signed_noise1(scale * x, scale * y, scale * z) * amplitude
        if normalize:
            low, high = 0.5 * total / peak + 0.5, 0.5 * more / (peak + amplitude) + 0.5
        else:
            low, high = total, more
        return low + remainder * (high - low)
    return 0.5 * total / peak + 0.5 if normalize else total


@leaf(inline=False)
def noise_texture1(x, y, z, detail, roughness, lacunarity, distortion, normalize, colour):
    """Blender's Noise Texture (3D, fBM) at the scaled point (x, y, z): (fac, fac, fac), or its Color."""
    detail = min(max(detail, 0.0), 15.0)
    roughness, lacunarity = max(roughness, 0.0), max(lacunarity, 0.0)
    if distortion != 0.0:
        dx = signed_noise1(x + OFFSETS[0, 0], y + OFFSETS[0, 1], z + OFFSETS[0, 2]) * distortion
        dy = signed_noise1(x + OFFSETS[1, 0], y + OFFSETS[1, 1], z + OFFSETS[1, 2]) * distortion
        dz = signed_noise1(x + OFFSETS[2, 0], y + OFFSETS[2, 1], z + OFFSETS[2, 2]) * distortion
        x, y, z = x + dx, y + dy, z + dz
    fac = fbm1(x, y, z, detail, roughness, lacunarity, normalize)
    if not colour:
        return fac, fac, fac
    return (fac, fbm1(x + OFFSETS[3, 0], y + OFFSETS[3, 1], z + OFFSETS[3, 2], detail, roughness, lacunarity,
                      normalize),
            fbm1(x + OFFSETS[4, 0], y + OFFSETS[4, 1], z + OFFSETS[4, 2], detail, roughness, lacunarity, normalize))
