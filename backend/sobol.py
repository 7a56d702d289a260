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
unbiased estimate.
"""
from __future__ import annotations

import numpy as np

from .rng import mix, reverse_bits, word

_U32 = np.uint32
_LK = tuple(_U32(c) for c in (0x6C50B47C, 0xB82F1E52, 0xC7AFE638, 0x8D22F6E6))
# The second Sobol dimension's generator matrix is Pascal's triangle mod 2: output bit m (counted from the top) is
# the parity of the index bits j with j ⊇ m, a superset sum over the 5 bits of a bit position.
_SUPERSET_STEPS = tuple((_U32(1 << b), _U32(m)) for b, m in
                        enumerate((0x55555555, 0x33333333, 0x0F0F0F0F, 0x00FF00FF, 0x0000FFFF)))
_HASH32 = (_U32(0x9E3779B1), _U32(0x85EBCA6B), _U32(16), _U32(13))
_S32 = np.uint64(32)
_LOW32 = np.uint64(0xFFFFFFFF)
_DIMENSION_STEP = 0xD1B54A32D192ED03  # an odd constant, so each dimension gets other seeds
_TO_UNIT = 1.0 / float(1 << 32)


def _laine_karras(x: np.ndarray, seed: np.ndarray) -> np.ndarray:
    """A bijection of uint32 whose output bit r depends only on input bits ≤ r (and the seed)."""
    x = x + seed
    for c in _LK:
        x ^= x * c
    return x


def _scrambled_index(keys: np.ndarray, seed: np.ndarray) -> np.ndarray:
    # Nested uniform scramble of the index's bits from the top: bit j of the result depends on bits ≥ j only. The
    # key holds the index already reversed (see rng.path_keys).
    return reverse_bits(_laine_karras(keys[:, 1].astype(_U32), seed))


def _seeds(keys: np.ndarray, dim: int) -> tuple[np.ndarray, np.ndarray]:
    """Scramble seeds for the index and the first coordinate, from the pixel's hash and the dimension only."""
    bits = mix(keys[:, 0] ^ word((dim + 1) * _DIMENSION_STEP))
    return (bits & _LOW32).astype(_U32), (bits >> _S32).astype(_U32)


def _second_seed(seed: np.ndarray) -> np.ndarray:
    step, multiplier, shift_a, shift_b = _HASH32
    out = (seed ^ step) * multiplier
    out ^= out >> shift_a
    out *= step
    out ^= out >> shift_b
    return out


def _to_unit(bits: np.ndarray) -> np.ndarray:
    return bits.astype(np.float64) * _TO_UNIT


def uniform(keys: np.ndarray, dim: int) -> np.ndarray:
    """Stratified uniform numbers in [0, 1), one per key, for one dimension."""
    seed_index, seed_x = _seeds(keys, dim)
    index = _scrambled_index(keys, seed_index)
    # Owen scrambling the van der Corput point reverse(index) is reverse(LK(index)).
    return _to_unit(reverse_bits(_laine_karras(index, seed_x)))


def uniform2(keys: np.ndarray, dim: int) -> np.ndarray:
    """Dimensions `dim` and `dim + 1` as one stratified 2D point per key, an (N, 2) array."""
    seed_index, seed_x = _seeds(keys, dim)
    index = _scrambled_index(keys, seed_index)
    second = index.copy()
    for shift, mask in _SUPERSET_STEPS:
        second ^= (second >> shift) & mask
    out = np.empty((len(keys), 2))
    out[:, 0] = _to_unit(reverse_bits(_laine_karras(index, seed_x)))
    out[:, 1] = _to_unit(reverse_bits(_laine_karras(second, _second_seed(seed_x))))
    return out
