"""Counter-based random numbers: a pure function of (seed, frame, pixel, sample, dimension).

No generator state exists anywhere, so a work unit traced on any actor, in any order, re-issued or stolen, draws
exactly the same numbers. A path's key is two counters, (hash of seed, frame and pixel; sample index), from which
each sampler draws any dimension: this module's independent one by hashing them (SplitMix64's finaliser applied to
a chain of the counters), `sobol` by scrambling a low-discrepancy sequence with the pixel's hash.
"""
from __future__ import annotations

from collections.abc import Sequence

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
    shifted = x >> _S30
    x = shifted ^ x  # a new array, so the input is left alone and the rest needs no more temporaries
    x *= _M1
    np.right_shift(x, _S27, out=shifted)
    x ^= shifted
    x *= _M2
    np.right_shift(x, _S31, out=shifted)
    x ^= shifted
    return x


def word(value: int) -> np.uint64:
    """A Python integer modulo 2^64, as a numpy scalar to combine with arrays."""
    return np.uint64(value & 0xFFFFFFFFFFFFFFFF)


def reverse_bits(x: np.ndarray, inplace: bool = False) -> np.ndarray:
    """Each uint32's bits in reverse order; `inplace` overwrites x with them (one temporary instead of ten)."""
    if not inplace:
        x = x.copy()
    low = np.empty_like(x)
    for shift, mask in _SWAPS:
        np.right_shift(x, shift, out=low)
        low &= mask
        x &= mask
        x <<= shift
        x |= low
    x.byteswap(inplace=True)
    return x


def path_keys(seed: int, frame: int, pixel: np.ndarray, sample: np.ndarray) -> np.ndarray:
    """One key per path, an (N, 2) uint64 array: the hash of (seed, frame, pixel), and the sample index (< 2^32)
    with its 32 bits reversed, the order in which `sobol`'s scrambles take it."""
    head = mix(np.array([word(seed * GOLDEN + frame)]))
    pixel_hash = mix(head ^ (pixel.astype(np.uint64) * _GOLDEN))
    return np.stack([pixel_hash, reverse_bits(sample.astype(np.uint32)).astype(np.uint64)], axis=-1)


def uniform(keys: np.ndarray, dim: int) -> np.ndarray:
    """Independent uniform numbers in [0, 1) as float64, one per key, for one dimension."""
    return uniforms(keys, [(dim, 1)])[0]


def uniform2(keys: np.ndarray, dim: int) -> np.ndarray:
    """Two dimensions `dim` and `dim + 1` as an (N, 2) array."""
    return uniforms(keys, [(dim, 2)])[0]


def uniforms(keys: np.ndarray, groups: Sequence[tuple[int, int]]) -> list[np.ndarray]:
    """Several draws at once: a group (dim, 1) gives what uniform(keys, dim) gives, (dim, 2) what
    uniform2(keys, dim) gives, the same numbers; the path's own hash is computed once for all of them."""
    dims = [first + i for first, width in groups for i in range(width)]
    path_hash = mix(keys[:, 0] ^ (keys[:, 1] + _M1))
    bits = mix(path_hash + np.array([word((dim + 1) * GOLDEN) for dim in dims], np.uint64)[:, None])
    bits >>= _S11
    rows = np.multiply(bits, _TO_UNIT)
    return split_rows(rows, [width for _, width in groups])


def split_rows(rows: np.ndarray, widths: Sequence[int]) -> list[np.ndarray]:
    """Consecutive rows of a (rows, N) array as draws: one row as (N,), two as an (N, 2) column-by-column view."""
    draws, row = [], 0
    for width in widths:
        draws.append(rows[row] if width == 1 else rows[row:row + width].T)
        row += width
    return draws
