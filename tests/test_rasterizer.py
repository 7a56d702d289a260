"""The rasterizer: an image independent of the tiles' arrival order, progressive previews, half-buffers."""
from __future__ import annotations

import random

import numpy as np
import pytest

from troupe.backend.frame.master import plan_frame
from troupe.backend.frame.rasterizer import Rasterizer
from troupe.backend.render.work import RenderSettings, TileResult

SETTINGS = RenderSettings(20, 12, spp=7)


def tiles(seed=0):
    rng = np.random.default_rng(seed)
    units = plan_frame(SETTINGS, 0, tile=8, samples_per_unit=2)
    # Values spread over 60 binary orders of magnitude: summed in float32 in arrival order, about a tenth of the
    # pixels change their bits from one order to another.
    def values(u):
        shape = (u.height, u.width, 3)
        return (rng.random(shape) * np.exp2(rng.integers(0, 60, shape))).astype(np.float32)

    return units, [TileResult(u, values(u), values(u)) for u in units]


def raster(units, arriving, features=False):
    r = Rasterizer(SETTINGS.width, SETTINGS.height, SETTINGS.spp, units, features)
    for tile in arriving:
        assert r.add(tile)
    return r


def test_the_image_does_not_depend_on_arrival_order():
    units, all_tiles = tiles()
    first = raster(units, all_tiles).result()
    for seed in range(5):
        shuffled = all_tiles[:]
        random.Random(seed).shuffle(shuffled)
        again = raster(units, shuffled).result()
        assert np.array_equal(again.image, first.image) and np.array_equal(again.even, first.even)
    assert first.image.dtype == np.float32 and first.image.shape == (12, 20, 3)


def test_the_image_is_the_mean_and_the_halves_are_the_even_and_odd_means():
    units, all_tiles = tiles(1)
    result = raster(units, all_tiles).result()
    even = np.zeros((12, 20, 3))
    odd = np.zeros((12, 20, 3))
    for t in all_tiles:
        u = t.unit
        even[u.y0:u.y1, u.x0:u.x1] += t.even
        odd[u.y0:u.y1, u.x0:u.x1] += t.odd
    np.testing.assert_allclose(result.image, (even + odd) / 7, rtol=1e-6)
    np.testing.assert_allclose(result.even, even / 4, rtol=1e-6)
    np.testing.assert_allclose(result.odd, odd / 3, rtol=1e-6)
    assert result.error_estimate() > 0


def test_duplicates_and_foreign_units_are_refused_and_missing_units_block_the_result():
    units, all_tiles = tiles()
    r = raster(units, all_tiles[1:])
    assert not r.complete and r.missing() == [units[0]]
    with pytest.raises(RuntimeError, match="1 units"):
        r.result()
    assert not r.add(all_tiles[1])
    foreign = plan_frame(SETTINGS, 0, first_id=1000, tile=8, samples_per_unit=2)[0]
    assert not r.add(TileResult(foreign, all_tiles[0].even, all_tiles[0].odd))
    preview = r.preview()
    assert preview.shape == (12, 20, 3) and np.isfinite(preview).all()
    assert r.add(all_tiles[0]) and r.complete


def test_non_finite_values_are_zeroed_and_counted():
    units, all_tiles = tiles()
    all_tiles[3].even[0, 0] = [np.nan, np.inf, 1.0]
    r = raster(units, all_tiles)
    assert r.nonfinite == 2 and np.isfinite(r.result().image).all()


def test_denoising_features_are_means_over_all_samples_in_the_same_fixed_order():
    units, all_tiles = tiles(2)
    rng = np.random.default_rng(3)
    for t in all_tiles:
        shape = t.even.shape
        t.albedo = (rng.random(shape) * np.exp2(rng.integers(0, 60, shape))).astype(np.float32)
        t.normal = rng.standard_normal(shape).astype(np.float32)
    first = raster(units, all_tiles, features=True).result()
    shuffled = all_tiles[::-1]
    again = raster(units, shuffled, features=True).result()
    assert np.array_equal(again.albedo, first.albedo) and np.array_equal(again.normal, first.normal)
    albedo = np.zeros((12, 20, 3))
    for t in all_tiles:
        albedo[t.unit.y0:t.unit.y1, t.unit.x0:t.unit.x1] += t.albedo
    np.testing.assert_allclose(first.albedo, albedo / 7, rtol=1e-6)
    assert first.albedo.dtype == first.normal.dtype == np.float32


def test_features_are_summed_only_when_asked_for_and_a_tile_payload_carries_them_only_when_it_has_them():
    from troupe.backend.frame.payloads import PayloadError, tile_from_wire, tile_to_wire

    units, all_tiles = tiles(4)
    assert "albedo" not in tile_to_wire(all_tiles[0]) and tile_from_wire(tile_to_wire(all_tiles[0])).albedo is None
    unasked = raster(units, all_tiles).result()
    assert unasked.albedo is None and unasked.normal is None
    asked = raster(units, all_tiles, features=True).result()  # a tile without features counts as zero
    assert asked.albedo.shape == (12, 20, 3) and not asked.albedo.any() and not asked.normal.any()
    tile = all_tiles[0]
    tile.albedo = np.full_like(tile.even, 0.5)
    tile.normal = np.full_like(tile.even, -1.0)
    assert raster(units, all_tiles).result().albedo is None  # not asked for: ignored
    back = tile_from_wire(tile_to_wire(tile))
    assert np.array_equal(back.albedo, tile.albedo) and np.array_equal(back.normal, tile.normal)
    payload = tile_to_wire(tile)
    payload["normal"] = np.zeros((1, 1, 3), np.float32)
    with pytest.raises(PayloadError, match="normal must be"):
        tile_from_wire(payload)
