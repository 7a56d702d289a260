"""Owen-scrambled Sobol points, padded by dimension pairs: the default sampler.

Each call draws one 1D or 2D point per path from the first two dimensions of Sobol's sequence, a (0, 2)-sequence:
the 2^k points at indices m·2^k … (m + 1)·2^k − 1 put one point in each cell of every grid of 2^k equal
rectangles (a (0, k, 2)-net). A pixel's
samples 0 … N − 1 of one call are such a block, so the pixel's jitter, a light sample's point or a bounce's
direction are stratified across that pixel's samples. Decorrelation between calls (dimension pairs) and between
pixels comes from hashes of (pixel, dimension): they shuffle the sample order (an Owen scramble of the index,
which keeps aligned blocks whole) and Owen-scramble the point's coordinates, which leaves every single point
uniformly distributed, so estimates stay unbiased (Burley 2020, "Practical Hash-based Owen Scrambling", with the
hash-based nested uniform scramble of Laine and Karras). Everything is a pure function of the path's key and the
dimension, as `rng`'s independent numbers are; a sample's two halves (even and odd sample indices) each remain an
unbiased estimate. The scalar `point1` and `point2` are what the kernel calls; `uniforms` loops over them.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .jit import leaf, njit
from .rng import mix, reverse32, split_rows

_LOW32 = np.uint64(0xFFFFFFFF)
_DIMENSION_STEP = np.uint64(0xD1B54A32D192ED03)  # an odd constant, so each dimension gets other seeds
_TO_UNIT = 1.0 / float(1 << 32)


@leaf
def _laine_karras(x):
    """A bijection of 32-bit words (x already offset by its seed) whose output bit r depends only on input bits
    <= r: the nested uniform scramble, applied to bit-reversed values."""
    x = (x ^ (x * np.uint64(0x6C50B47C))) & _LOW32
    x = (x ^ (x * np.uint64(0xB82F1E52))) & _LOW32
    x = (x ^ (x * np.uint64(0xC7AFE638))) & _LOW32
    return (x ^ (x * np.uint64(0x8D22F6E6))) & _LOW32


@leaf
def _second_seed(seed):
    out = ((seed ^ np.uint64(0x9E3779B1)) * np.uint64(0x85EBCA6B)) & _LOW32
    out ^= out >> np.uint64(16)
    out = (out * np.uint64(0x9E3779B1)) & _LOW32
    return out ^ (out >> np.uint64(13))


@leaf
def _scrambled_index(key0, key1, dim):
    """The sample's index in the pixel's shuffled order, and the scramble seed of the first coordinate: both from
    the pixel's hash and the dimension only (the key holds the index already reversed, see rng.sample_word)."""
    bits = mix(key0 ^ (np.uint64(dim + 1) * _DIMENSION_STEP))
    index = reverse32(_laine_karras((key1 + bits) & _LOW32))
    return index, bits >> np.uint64(32)


@leaf
def point1(key0, key1, dim):
    """A stratified uniform number in [0, 1) for dimension `dim`."""
    index, seed_x = _scrambled_index(key0, key1, dim)
    # Owen scrambling the van der Corput point reverse(index) is reverse(LK(index)).
    return float(reverse32(_laine_karras((index + seed_x) & _LOW32))) * _TO_UNIT


@leaf
def point2(key0, key1, dim):
    """Dimensions `dim` and `dim + 1` as one stratified 2D point; its x is point1(key0, key1, dim)."""
    index, seed_x = _scrambled_index(key0, key1, dim)
    x = float(reverse32(_laine_karras((index + seed_x) & _LOW32))) * _TO_UNIT
    # Sobol's second dimension: its generator matrix is Pascal's triangle mod 2, so output bit m (from the top) is
    # the parity of the index bits j with j a superset of m, a superset sum over the 5 bits of a bit position.
    second = index
    second ^= (second >> np.uint64(1)) & np.uint64(0x55555555)
    second ^= (second >> np.uint64(2)) & np.uint64(0x33333333)
    second ^= (second >> np.uint64(4)) & np.uint64(0x0F0F0F0F)
    second ^= (second >> np.uint64(8)) & np.uint64(0x00FF00FF)
    second ^= (second >> np.uint64(16)) & np.uint64(0x0000FFFF)
    y = float(reverse32(_laine_karras((second + _second_seed(seed_x)) & _LOW32))) * _TO_UNIT
    return x, y


@njit
def _rows(keys, dims, widths):
    rows = np.empty((widths.sum(), len(keys)))
    r = 0
    for g in range(len(dims)):
        for i in range(len(keys)):
            if widths[g] == 1:
                rows[r, i] = point1(keys[i, 0], keys[i, 1], dims[g])
            else:
                rows[r, i], rows[r + 1, i] = point2(keys[i, 0], keys[i, 1], dims[g])
        r += widths[g]
    return rows


def uniform(keys: np.ndarray, dim: int) -> np.ndarray:
    """Stratified uniform numbers in [0, 1), one per key, for one dimension."""
    return uniforms(keys, [(dim, 1)])[0]


def uniform2(keys: np.ndarray, dim: int) -> np.ndarray:
    """Dimensions `dim` and `dim + 1` as one stratified 2D point per key, an (N, 2) array."""
    return uniforms(keys, [(dim, 2)])[0]


def uniforms(keys: np.ndarray, groups: Sequence[tuple[int, int]]) -> list[np.ndarray]:
    """Several draws at once: a group (dim, 1) gives what uniform(keys, dim) gives, (dim, 2) what
    uniform2(keys, dim) gives."""
    if any(width not in (1, 2) for _, width in groups):
        raise ValueError(f"draws are of one or two dimensions, not {[width for _, width in groups]}")
    dims = np.array([dim for dim, _ in groups], np.int64)
    widths = np.array([width for _, width in groups], np.int64)
    return split_rows(_rows(np.ascontiguousarray(keys), dims, widths), list(widths))
