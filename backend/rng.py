"""Counter-based random numbers: a pure function of (seed, frame, pixel, sample, dimension).

No generator state exists anywhere, so a work unit traced on any actor, in any order, re-issued or stolen, draws
exactly the same numbers. A path's key is two counters, (hash of seed, frame and pixel; sample index), from which
each sampler draws any dimension: this module's independent one by hashing them (SplitMix64's finaliser applied to
a chain of the counters), `sobol` by scrambling a low-discrepancy sequence with the pixel's hash.
"""
from __future__ import annotations

import numpy as np

GOLDEN = 0x9E3779B97F4A7C15
_GOLDEN = np.uint64(GOLDEN)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = (np.uint64(s) for s in (30, 27, 31, 11))
_TO_UNIT = 1.0 / float(1 << 53)
_SWAPS = tuple((np.uint32(1 << b), np.uint32(m)) for b, m in enumerate((0x55555555, 0x33333333, 0x0F0F0F0F)))


def mix(x: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser: a bijection of uint64 whose every output bit depends on every input bit. Arrays
    only: numpy wraps array arithmetic modulo 2^64 silently, but warns about a scalar's overflow."""
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    return x ^ (x >> _S31)


def word(value: int) -> np.uint64:
    """A Python integer modulo 2^64, as a numpy scalar to combine with arrays."""
    return np.uint64(value & 0xFFFFFFFFFFFFFFFF)


def reverse_bits(x: np.ndarray) -> np.ndarray:
    """Each uint32's bits in reverse order."""
    for shift, mask in _SWAPS:
        x = ((x >> shift) & mask) | ((x & mask) << shift)
    return x.byteswap()


def path_keys(seed: int, frame: int, pixel: np.ndarray, sample: np.ndarray) -> np.ndarray:
    """One key per path, an (N, 2) uint64 array: the hash of (seed, frame, pixel), and the sample index (< 2^32)
    with its 32 bits reversed, the order in which `sobol`'s scrambles take it."""
    head = mix(np.array([word(seed * GOLDEN + frame)]))
    pixel_hash = mix(head ^ (pixel.astype(np.uint64) * _GOLDEN))
    return np.stack([pixel_hash, reverse_bits(sample.astype(np.uint32)).astype(np.uint64)], axis=-1)


def dimension_hash(keys: np.ndarray, dim: int) -> np.ndarray:
    """A uint64 per path, independent for every dimension of every path."""
    return mix(mix(keys[:, 0] ^ (keys[:, 1] + _M1)) + word((dim + 1) * GOLDEN))


def uniform(keys: np.ndarray, dim: int) -> np.ndarray:
    """Independent uniform numbers in [0, 1) as float64, one per key, for one dimension."""
    return (dimension_hash(keys, dim) >> _S11).astype(np.float64) * _TO_UNIT


def uniform2(keys: np.ndarray, dim: int) -> np.ndarray:
    """Two dimensions `dim` and `dim + 1` as an (N, 2) array."""
    return np.stack([uniform(keys, dim), uniform(keys, dim + 1)], axis=-1)
