"""Image texture lookups for the kernels, in the packed form of `scene/images.py` (texels and table).

UsdUVTexture's conventions (UsdPreviewSurface specification, "Texture Reader"): st (0, 0) samples the lower-left
corner of the image as viewed on a monitor and (1, 1) the upper-right, while the texels are stored from the top row
down, so t runs against the rows. Texel centres lie at ((i + ½) / width, 1 − (j + ½) / height) for column i and
row j counted from the top.

Filtering is bilinear within a level and linear between the two levels that the footprint selects (trilinear): a
footprint of f in st units covers f × max(width, height) texels of level 0, so the level is log2 of that, clamped to
the pyramid; a footprint of one texel or less (0 included) reads level 0 only.
"""
from __future__ import annotations

import numpy as np

from ..scene.texture_bindings import WRAP_CLAMP, WRAP_MIRROR, WRAP_REPEAT
from .jit import leaf, njit


@leaf
def _wrap(i, size, mode):
    """The texel index that index i outside [0, size) reads under `mode`; -1 where it reads transparent black."""
    if 0 <= i < size:
        return i
    if mode == WRAP_REPEAT:
        return i % size
    if mode == WRAP_MIRROR:
        i = i % (2 * size)
        return 2 * size - 1 - i if i >= size else i
    if mode == WRAP_CLAMP:
        return 0 if i < 0 else size - 1
    return -1


@leaf
def _bilinear(texels, table, image, level, u, v, wrap_s, wrap_t):
    offset = table[image, 1 + 3 * level]
    width = table[image, 2 + 3 * level]
    height = table[image, 3 + 3 * level]
    x = u * width - 0.5
    y = (1.0 - v) * height - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = x - x0, y - y0
    r = g = b = a = 0.0
    for dy in range(2):
        row = _wrap(np.int64(y0) + dy, height, wrap_t)
        wy = fy if dy else 1.0 - fy
        for dx in range(2):
            column = _wrap(np.int64(x0) + dx, width, wrap_s)
            if row < 0 or column < 0:
                continue
            weight = wy * (fx if dx else 1.0 - fx)
            texel = offset + row * width + column
            r += weight * texels[texel, 0]
            g += weight * texels[texel, 1]
            b += weight * texels[texel, 2]
            a += weight * texels[texel, 3]
    return r, g, b, a


@leaf
def lookup1(texels, table, image, u, v, footprint, wrap_s, wrap_t):
    """The filtered (r, g, b, a) of `image` at st = (u, v) for a footprint `footprint` wide in st units."""
    levels = table[image, 0]
    size = max(table[image, 2], table[image, 3])
    lod = np.log2(footprint * size) if footprint * size > 1.0 else 0.0
    lod = min(lod, levels - 1.0)
    finer = np.int64(lod)
    r, g, b, a = _bilinear(texels, table, image, finer, u, v, wrap_s, wrap_t)
    blend = lod - finer
    if blend > 0.0:
        r1, g1, b1, a1 = _bilinear(texels, table, image, finer + 1, u, v, wrap_s, wrap_t)
        r += blend * (r1 - r)
        g += blend * (g1 - g)
        b += blend * (b1 - b)
        a += blend * (a1 - a)
    return r, g, b, a
