"""Counter-based random numbers: a pure function of (seed, frame, pixel, sample, dimension).

No generator state exists anywhere, so a work unit traced on any actor, in any order, re-issued or stolen, draws
exactly the same numbers. A path's key is two counters, (hash of seed, frame and pixel; sample index), from which
each sampler draws any dimension: this module's independent one by hashing them (SplitMix64's finaliser applied to
a chain of the counters), `sobol` by scrambling a low-discrepancy sequence with the pixel's hash.

The scalar functions are what the tracer's kernel calls; the array functions loop over them, for tests and for the
host code, so there is one definition of every number.
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .jit import leaf, njit

GOLDEN = 0x9E3779B97F4A7C15
_GOLDEN = np.uint64(GOLDEN)
_M1 = np.uint64(0xBF58476D1CE4E5B9)
_M2 = np.uint64(0x94D049BB133111EB)
_S30, _S27, _S31, _S11 = (np.uint64(s) for s in (30, 27, 31, 11))
_LOW32 = np.uint64(0xFFFFFFFF)
_TO_UNIT = 1.0 / float(1 << 53)
INDEPENDENT, SOBOL = 0, 1  # the samplers, as the kernel is told


@leaf
def mix(x):
    """SplitMix64's finaliser: a bijection of uint64 whose every output bit depends on every input bit."""
    x = (x ^ (x >> _S30)) * _M1
    x = (x ^ (x >> _S27)) * _M2
    return x ^ (x >> _S31)


@leaf
def reverse32(x):
    """A 32-bit word's bits in reverse order (taken and returned as uint64)."""
    x = ((x >> np.uint64(1)) & np.uint64(0x55555555)) | ((x & np.uint64(0x55555555)) << np.uint64(1))
    x = ((x >> np.uint64(2)) & np.uint64(0x33333333)) | ((x & np.uint64(0x33333333)) << np.uint64(2))
    x = ((x >> np.uint64(4)) & np.uint64(0x0F0F0F0F)) | ((x & np.uint64(0x0F0F0F0F)) << np.uint64(4))
    x = ((x >> np.uint64(8)) & np.uint64(0x00FF00FF)) | ((x & np.uint64(0x00FF00FF)) << np.uint64(8))
    return ((x >> np.uint64(16)) | (x << np.uint64(16))) & _LOW32


@leaf(inline=False)
def frame_head(seed, frame):
    """The hash of (seed, frame) that every pixel's key starts from."""
    return mix((np.uint64(seed) * _GOLDEN + np.uint64(frame)))


@leaf
def pixel_hash(head, pixel):
    return mix(np.uint64(head) ^ (np.uint64(pixel) * _GOLDEN))


@leaf
def sample_word(sample):
    """The second counter of a key: the sample index (< 2^32) with its 32 bits reversed, the order in which
    `sobol`'s scrambles take it."""
    return reverse32(np.uint64(sample))


@leaf
def independent(key0, key1, dim):
    """An independent uniform number in [0, 1) for dimension `dim` of the path with key (key0, key1)."""
    path = mix(key0 ^ (key1 + _M1))
    bits = mix(path + np.uint64(dim + 1) * _GOLDEN) >> _S11
    return float(bits) * _TO_UNIT


@njit
def _path_keys(head, pixel, sample):
    keys = np.empty((len(pixel), 2), np.uint64)
    for i in range(len(pixel)):
        keys[i, 0] = pixel_hash(head, pixel[i])
        keys[i, 1] = sample_word(sample[i])
    return keys


def path_keys(seed: int, frame: int, pixel: np.ndarray, sample: np.ndarray) -> np.ndarray:
    """One key per path, an (N, 2) uint64 array: the hash of (seed, frame, pixel), and `sample_word`."""
    head = np.uint64(frame_head(np.uint64(seed & 0xFFFFFFFFFFFFFFFF), np.uint64(frame)))
    return _path_keys(head, np.asarray(pixel, np.int64), np.asarray(sample, np.int64))


def reverse_bits(x: np.ndarray) -> np.ndarray:
    """Each uint32's bits in reverse order."""
    return _reverse_all(np.asarray(x, np.uint32).ravel()).reshape(np.shape(x))


@njit
def _reverse_all(x):
    out = np.empty_like(x)
    for i in range(len(x)):
        out[i] = np.uint32(reverse32(np.uint64(x[i])))
    return out


@njit
def _independent_rows(keys, dims):
    rows = np.empty((len(dims), len(keys)))
    for r in range(len(dims)):
        for i in range(len(keys)):
            rows[r, i] = independent(keys[i, 0], keys[i, 1], dims[r])
    return rows


def uniform(keys: np.ndarray, dim: int) -> np.ndarray:
    """Independent uniform numbers in [0, 1) as float64, one per key, for one dimension."""
    return uniforms(keys, [(dim, 1)])[0]


def uniform2(keys: np.ndarray, dim: int) -> np.ndarray:
    """Two dimensions `dim` and `dim + 1` as an (N, 2) array."""
    return uniforms(keys, [(dim, 2)])[0]


def uniforms(keys: np.ndarray, groups: Sequence[tuple[int, int]]) -> list[np.ndarray]:
    """Several draws at once: a group (dim, 1) gives what uniform(keys, dim) gives, (dim, 2) what
    uniform2(keys, dim) gives."""
    dims = np.array([first + i for first, width in groups for i in range(width)], np.int64)
    return split_rows(_independent_rows(np.ascontiguousarray(keys), dims), [width for _, width in groups])


def split_rows(rows: np.ndarray, widths: Sequence[int]) -> list[np.ndarray]:
    """Consecutive rows of a (rows, N) array as draws: one row as (N,), two as an (N, 2) column-by-column view."""
    draws, row = [], 0
    for width in widths:
        draws.append(rows[row] if width == 1 else rows[row:row + width].T)
        row += width
    return draws
