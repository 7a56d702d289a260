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
unbiased estimate. `uniforms` draws several calls' points in one pass per step, the same numbers as one call each.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .rng import mix, reverse_bits, split_rows, word

_U32 = np.uint32
_LK = tuple(_U32(c) for c in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6))
# The second Sobol dimension's generator matrix is Pascal's triangle mod 2: output bit m (counted from the top) is
# the parity of the index bits j with j ⊇ m, a superset sum over the 5 bits of a bit position.
_SUPERSET_STEPS = tuple((_U32(1 << b), _U32(m)) for b, m in
                        enumerate((0x55555555, 0x33333333, 0x0F0F0F0F, 0x00FF00FF, 0x0000FFFF)))
_HASH32 = (_U32(0x9E3779B1), _U32(0x85EBCA6B), _U32(16), _U32(13))
_S32 = np.uint64(32)
_DIMENSION_STEP = 0xD1B54A32D192ED03  # an odd constant, so each dimension gets other seeds
_TO_UNIT = 1.0 / float(1 << 32)


def _laine_karras(x: np.ndarray) -> np.ndarray:
    """Overwrites x, already offset by its seed, with a bijection of uint32 whose output bit r depends only on input
    bits ≤ r (and the seed)."""
    product = np.empty_like(x)
    for c in _LK:
        np.multiply(x, c, out=product)
        x ^= product
    return x


def _second_seed(seed: np.ndarray) -> np.ndarray:
    step, multiplier, shift_a, shift_b = _HASH32
    out = seed ^ step
    out *= multiplier
    out ^= out >> shift_a
    out *= step
    out ^= out >> shift_b
    return out


def uniform(keys: np.ndarray, dim: int) -> np.ndarray:
    """Stratified uniform numbers in [0, 1), one per key, for one dimension."""
    return uniforms(keys, [(dim, 1)])[0]


def uniform2(keys: np.ndarray, dim: int) -> np.ndarray:
    """Dimensions `dim` and `dim + 1` as one stratified 2D point per key, an (N, 2) array."""
    return uniforms(keys, [(dim, 2)])[0]


def uniforms(keys: np.ndarray, groups: Sequence[tuple[int, int]]) -> list[np.ndarray]:
    """Several draws at once: a group (dim, 1) gives what uniform(keys, dim) gives, (dim, 2) what
    uniform2(keys, dim) gives, the same numbers, computed a step at a time for all groups together."""
    if any(width not in (1, 2) for _, width in groups):
        raise ValueError(f"draws are of one or two dimensions, not {[width for _, width in groups]}")
    n = len(keys)
    # 2D groups first, so that each one's two coordinates become adjacent rows of the result.
    order = sorted(range(len(groups)), key=lambda g: -groups[g][1])
    pairs = sum(groups[g][1] == 2 for g in order)
    # Scramble seeds from the pixel's hash and the dimension only: the low half for the index, the high half for
    # the first coordinate.
    bits = mix(keys[:, 0] ^ np.array([word((groups[g][0] + 1) * _DIMENSION_STEP) for g in order], np.uint64)[:, None])
    # Nested uniform scramble of the index's bits from the top: bit j of the result depends on bits ≥ j only. The
    # key holds the index already reversed (see rng.path_keys); the sum's low 32 bits are index + low seed.
    index = np.empty((len(order), n), _U32)
    np.add(keys[:, 1], bits, out=index, casting="unsafe")
    reverse_bits(_laine_karras(index), inplace=True)
    seed_x = (bits >> _S32).astype(_U32)
    coordinates = np.empty((len(order) + pairs, n), _U32)
    xy = coordinates[:2 * pairs].reshape(pairs, 2, n)
    np.add(index[:pairs], seed_x[:pairs], out=xy[:, 0])
    np.add(index[pairs:], seed_x[pairs:], out=coordinates[2 * pairs:])
    second, shifted = index[:pairs], np.empty((pairs, n), _U32)
    for shift, mask in _SUPERSET_STEPS:
        np.right_shift(second, shift, out=shifted)
        shifted &= mask
        second ^= shifted
    np.add(second, _second_seed(seed_x[:pairs]), out=xy[:, 1])
    # Owen scrambling the van der Corput point reverse(index) is reverse(LK(index)); likewise the second dimension.
    points = np.multiply(reverse_bits(_laine_karras(coordinates), inplace=True), _TO_UNIT)
    draws = split_rows(points, [groups[g][1] for g in order])
    result = [None] * len(groups)
    for g, draw in zip(order, draws):
        result[g] = draw
    return result
