"""The Sobol sampler: stratified within a pixel, uniform and unrelated across pixels and dimensions."""
from __future__ import annotations

import numpy as np
import pytest

from troupe.backend.render import rng, sobol
from chi2 import chi2_survival

PIXELS = (0, 7, 65535, 123456789)


def pixel_keys(pixel: int, count: int, first: int = 0, seed: int = 0, frame: int = 0) -> np.ndarray:
    return rng.path_keys(seed, frame, np.full(count, pixel), np.arange(first, first + count))


def elementary_cells(points: np.ndarray, k: int, a: int) -> np.ndarray:
    """The cell of each point in the grid of 2^a × 2^(k−a) rectangles."""
    return (points[:, 0] * 2 ** a).astype(int) * 2 ** (k - a) + (points[:, 1] * 2 ** (k - a)).astype(int)


def is_net(points: np.ndarray, k: int) -> bool:
    return all(len(np.unique(elementary_cells(points, k, a))) == 2 ** k for a in range(k + 1))


def uniformity_p_value(values: np.ndarray, bins: int) -> float:
    observed = np.bincount(np.minimum((values * bins).astype(int), bins - 1), minlength=bins)
    expected = len(values) / bins
    return chi2_survival(float(((observed - expected) ** 2 / expected).sum()), bins - 1)


@pytest.mark.parametrize("pixel", PIXELS)
@pytest.mark.parametrize("dim", [0, 2, 13, 4 + 8 * 40])
def test_every_power_of_two_prefix_of_a_pixel_is_a_net(pixel, dim):
    points = sobol.uniform2(pixel_keys(pixel, 1024), dim)
    assert points.min() >= 0.0 and points.max() < 1.0
    for k in (2, 4, 7, 10):
        assert is_net(points[:2 ** k], k), k
    # Later aligned blocks too: an adaptive round or a second work unit continues the same sequence.
    assert is_net(points[256:512], 8)
    ones = sobol.uniform(pixel_keys(pixel, 256), dim)
    assert len(np.unique((ones * 256).astype(int))) == 256


def test_values_are_a_pure_function_of_key_and_dimension():
    keys = pixel_keys(42, 64)
    whole = sobol.uniform2(keys, 6)
    order = np.random.default_rng(1).permutation(64)
    np.testing.assert_array_equal(sobol.uniform2(keys[order], 6), whole[order])
    np.testing.assert_array_equal(sobol.uniform2(keys[10:20], 6), whole[10:20])
    assert not np.array_equal(sobol.uniform2(pixel_keys(42, 64, frame=1), 6), whole)
    assert not np.array_equal(sobol.uniform2(pixel_keys(42, 64, seed=3), 6), whole)


def test_single_samples_are_uniform_across_pixels():
    # Each pixel's first sample, over many pixels: the scrambles make every point uniform on its own.
    keys = rng.path_keys(0, 0, np.arange(200_000), np.zeros(200_000, dtype=np.int64))
    for dim in (0, 9):
        points = sobol.uniform2(keys, dim)
        for axis in (0, 1):
            assert uniformity_p_value(points[:, axis], 64) > 1e-4
        assert uniformity_p_value(elementary_cells(points, 8, 4) / 256.0, 256) > 1e-4


def test_dimensions_and_pixels_are_unrelated():
    # Points of two dimension pairs of one pixel, and of one pair in two pixels, must fill the square jointly: a
    # sampler that shared its scramble between them would put the pairs on a line or a lattice.
    count = 4096
    keys = pixel_keys(5, count)
    pairs = [(sobol.uniform2(keys, 0)[:, 0], sobol.uniform2(keys, 4)[:, 0]),
             (sobol.uniform2(keys, 4)[:, 1], sobol.uniform(keys, 6)),
             (sobol.uniform2(keys, 0)[:, 0], sobol.uniform2(pixel_keys(6, count), 0)[:, 0])]
    for x, y in pairs:
        joint = np.minimum((x * 16).astype(int), 15) * 16 + np.minimum((y * 16).astype(int), 15)
        assert uniformity_p_value(joint / 256.0, 256) > 1e-4


def test_the_joint_test_catches_a_shared_scramble():
    # The control: one dimension paired with itself, as a sampler ignoring the dimension would give.
    x = sobol.uniform2(pixel_keys(5, 4096), 0)[:, 0]
    joint = np.minimum((x * 16).astype(int), 15) * 16 + np.minimum((x * 16).astype(int), 15)
    assert uniformity_p_value(joint / 256.0, 256) < 1e-10


def test_bit_reversal_is_an_involution():
    values = np.random.default_rng(0).integers(0, 2 ** 32, 1000, dtype=np.uint64).astype(np.uint32)
    np.testing.assert_array_equal(rng.reverse_bits(rng.reverse_bits(values)), values)
    assert rng.reverse_bits(np.array([1], dtype=np.uint32))[0] == 2 ** 31
