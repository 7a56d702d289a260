"""The path tracer against closed forms, against Mitsuba 3, and against itself at other scales."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import OpenEXR
import pytest

from troupe.backend.render import rng, sobol
from troupe.backend.render.sampling import sample_discrete
from troupe.backend.render.tracer import PathTracer
from troupe.backend.scene.usd_loader import load_usd
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.scenes.analytic import rect_plane_expected_radiance
from troupe.scenes.catalog import scene_path, transformed_copy

REFERENCE = Path(__file__).resolve().parents[2] / "shared" / "refs" / "cornell-mitsuba-16384spp.exr"


def render(scene, spp, max_depth=6, seed=0, window=None, resolution=None, tile=32, sampler="sobol", **tracer_args):
    """The image (or a window x0, y0, x1, y1 of it) traced unit by unit, as the actors would."""
    width, height = resolution or scene.camera.resolution
    tracer = PathTracer(scene, RenderSettings(width, height, spp, max_depth, seed, sampler), **tracer_args)
    x0, y0, x1, y1 = window or (0, 0, width, height)
    image = np.zeros((y1 - y0, x1 - x0, 3))
    for y in range(y0, y1, tile):
        for x in range(x0, x1, tile):
            result = tracer.trace(WorkUnit(0, 0, x, y, min(x + tile, x1), min(y + tile, y1), 0, spp))
            image[y - y0:y - y0 + result.unit.height, x - x0:x - x0 + result.unit.width] = result.sums / spp
    return image


def relative_mse(image, reference):
    return float(np.mean((image - reference) ** 2 / (reference ** 2 + 1e-2)))


@pytest.fixture(scope="module")
def cornell():
    return load_usd(scene_path("cornell"))


@pytest.fixture(scope="module")
def mitsuba_reference():
    with OpenEXR.File(str(REFERENCE)) as exr:
        return exr.channels()["RGB"].pixels.astype(np.float64)


def test_white_furnace_returns_the_dome_radiance():
    # A convex albedo-1 sphere sees only the dome, so every pixel, sphere or sky, equals the dome's radiance.
    scene = load_usd(scene_path("furnace"))
    image = render(scene, 1024, max_depth=-1, window=(16, 16, 48, 48))
    assert np.isfinite(image).all()
    assert abs(image.mean() - 1.0) < 0.005


def test_plane_under_rect_light_matches_the_closed_form():
    scene = load_usd(scene_path("rect_plane"))
    width, height = scene.camera.resolution
    cx, cy = width // 2, height // 2
    centre = render(scene, 1024, window=(cx - 2, cy - 2, cx + 2, cy + 2))
    assert abs(centre.mean() / rect_plane_expected_radiance() - 1.0) < 0.01


def test_a_unit_is_a_pure_function_of_its_name(cornell):
    unit = WorkUnit(7, 3, 100, 90, 132, 122, 4, 12)
    settings = RenderSettings(256, 256, 16, 6, 5)
    first = PathTracer(cornell, settings).trace(unit)
    again = PathTracer(cornell, settings).trace(unit)
    assert np.array_equal(first.even, again.even) and np.array_equal(first.odd, again.odd)
    other_frame = PathTracer(cornell, settings).trace(WorkUnit(7, 4, 100, 90, 132, 122, 4, 12))
    assert not np.array_equal(first.sums, other_frame.sums)


def test_a_pixels_sums_do_not_depend_on_the_tile_it_is_traced_in(cornell):
    # So a frame's tile side may be chosen freely (say, from the number of actors) without changing a bit of the
    # image; its sample ranges may not, since the rasterizer sums them in float64 in order.
    tracer = PathTracer(cornell, RenderSettings(256, 256, 8, 6, 2))
    whole = tracer.trace(WorkUnit(0, 0, 96, 96, 160, 160, 0, 8))
    for y0 in (96, 128):
        for x0 in (96, 128):
            part = tracer.trace(WorkUnit(1, 0, x0, y0, x0 + 32, y0 + 32, 0, 8))
            window = np.s_[y0 - 96:y0 - 64, x0 - 96:x0 - 64]
            assert np.array_equal(part.even, whole.even[window]) and np.array_equal(part.odd, whole.odd[window])


def test_sample_ranges_add_up(cornell):
    tracer = PathTracer(cornell, RenderSettings(256, 256, 16, 6, 0))
    whole = tracer.trace(WorkUnit(0, 0, 120, 120, 136, 136, 0, 16))
    halves = [tracer.trace(WorkUnit(0, 0, 120, 120, 136, 136, s, s + 8)) for s in (0, 8)]
    np.testing.assert_allclose(whole.sums, halves[0].sums + halves[1].sums, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(whole.even, halves[0].even + halves[1].even, rtol=1e-5, atol=1e-6)


def test_halves_split_by_sample_parity_from_any_start(cornell):
    # A unit may start at an odd sample index (an adaptive round, a stolen remainder): even and odd stay the parity
    # of the sample index itself, not of its place in the unit.
    tracer = PathTracer(cornell, RenderSettings(256, 256, 16, 6, 0))
    whole = tracer.trace(WorkUnit(0, 0, 120, 120, 136, 136, 0, 16))
    parts = [tracer.trace(WorkUnit(0, 0, 120, 120, 136, 136, s0, s1)) for s0, s1 in ((0, 5), (5, 6), (6, 16))]
    for half in ("even", "odd"):
        np.testing.assert_allclose(getattr(whole, half), sum(getattr(part, half) for part in parts), rtol=1e-5,
                                   atol=1e-6)


@pytest.mark.parametrize("module", [sobol, rng], ids=["sobol", "independent"])
def test_draws_made_together_are_the_draws_made_one_at_a_time(module):
    keys = rng.path_keys(1, 2, np.repeat(np.arange(40), 8), np.tile(np.arange(3, 11), 40))
    groups = [(12, 1), (13, 2), (15, 1), (16, 2), (18, 1)]
    for (dim, width), draw in zip(groups, module.uniforms(keys, groups)):
        alone = module.uniform(keys, dim) if width == 1 else module.uniform2(keys, dim)
        np.testing.assert_array_equal(draw, alone)


def test_max_depth_has_mitsubas_meaning(cornell):
    window = (96, 0, 160, 64)  # the luminaire and the ceiling around it
    only_emitters = render(cornell, 4, max_depth=1, window=window)
    lit = only_emitters.max(axis=2) > 0
    assert 0 < lit.mean() < 0.5  # the luminaire, nothing else
    np.testing.assert_allclose(only_emitters[lit].max(axis=0), [18.387, 10.9873, 2.75357], rtol=1e-5)
    direct = render(cornell, 16, max_depth=2, window=window)
    indirect = render(cornell, 16, max_depth=3, window=window)
    assert direct[~lit].mean() > 0
    assert indirect[~lit].mean() > direct[~lit].mean()
    assert render(cornell, 4, max_depth=0, window=window).max() == 0


def test_sampling_strategies_agree(cornell):
    # BSDF sampling alone rarely finds the small luminaire: it agrees only in expectation, with more noise.
    window = (96, 96, 160, 160)
    means = [render(cornell, 128, window=window, strategy=s).mean(axis=(0, 1)) for s in ("mis", "light", "bsdf")]
    np.testing.assert_allclose(means[1], means[0], rtol=0.01)
    np.testing.assert_allclose(means[2], means[0], rtol=0.03)


@pytest.mark.slow
@pytest.mark.parametrize("sampler", ["sobol", "independent"])
def test_cornell_box_mean_matches_mitsuba(cornell, mitsuba_reference, sampler):
    image = render(cornell, 64, sampler=sampler)
    assert np.isfinite(image).all()
    ours, theirs = image.mean(axis=(0, 1)), mitsuba_reference.mean(axis=(0, 1))
    assert np.all(np.abs(ours / theirs - 1.0) < 0.005), (ours, theirs)


# Windows over the light, a shadow, both walls and a box.
ERROR_WINDOWS = [(112, 0, 144, 32), (32, 200, 64, 232), (8, 100, 40, 132), (216, 100, 248, 132), (160, 170, 192, 202)]


def windowed_error(scene, reference, spp, sampler, seeds=(11,)):
    """The relMSE over the windows, averaged over renders with these seeds: at few samples the error of one
    render still swings by a fifth with the odd bright path, so the cheap low-spp points average several."""
    return np.mean([relative_mse(render(scene, spp, window=w, seed=seed, sampler=sampler),
                                 reference[w[1]:w[3], w[0]:w[2]]) for w in ERROR_WINDOWS for seed in seeds])


SEEDS_AT = {64: (11, 12, 13, 14), 256: (11, 12), 1024: (11,)}


@pytest.mark.slow
def test_cornell_box_error_falls_as_one_over_n(cornell, mitsuba_reference):
    # Independent samples without bias give relMSE ∝ 1/N, plus the reference's own noise (16384 spp), so 64 → 1024
    # spp divides it by (1/64 + 1/16384) / (1/1024 + 1/16384).
    errors = {spp: windowed_error(cornell, mitsuba_reference, spp, "independent", seeds)
              for spp, seeds in SEEDS_AT.items()}
    expected = (1 / 64 + 1 / 16384) / (1 / 1024 + 1 / 16384)
    assert 0.75 * expected < errors[64] / errors[1024] < 1.25 * expected, errors
    assert errors[64] > errors[256] > errors[1024]


@pytest.mark.slow
def test_sobol_points_converge_faster_without_bias(cornell, mitsuba_reference):
    # Stratified points lower the error at every sample count and make it fall at least as fast as 1/N; a bias
    # would make it level off at the bias² instead, far above the reference's own noise at 1024 spp.
    sobol = {spp: windowed_error(cornell, mitsuba_reference, spp, "sobol", SEEDS_AT[spp]) for spp in (64, 1024)}
    independent = windowed_error(cornell, mitsuba_reference, 64, "independent", SEEDS_AT[64])
    assert sobol[64] < 0.5 * independent, (sobol, independent)
    expected = (1 / 64 + 1 / 16384) / (1 / 1024 + 1 / 16384)
    assert sobol[64] / sobol[1024] > 0.75 * expected, sobol


@pytest.mark.slow
@pytest.mark.parametrize("scale, translate", [(1e-3, 0.0), (1e4, 0.0), (1.0, 1e5)])
def test_cornell_box_renders_the_same_at_any_scale_and_place(cornell, tmp_path, scale, translate):
    moved = load_usd(transformed_copy(scene_path("cornell"), tmp_path / "moved.usda", scale=scale,
                                      translate=(translate,) * 3))
    spp = 32
    original = render(cornell, spp, seed=3)
    copy = render(moved, spp, seed=3)
    assert np.isfinite(copy).all()
    # The same random numbers drive the same paths, so beyond float rounding the images agree pixel by pixel.
    np.testing.assert_allclose(copy.mean(axis=(0, 1)), original.mean(axis=(0, 1)), rtol=0.005)
    assert relative_mse(copy, original) < 1e-3


def _spot_stage(path, cone_angle=None, softness=0.0):
    from pxr import Gf, Usd, UsdGeom, UsdLux

    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.SetStageUpAxis(stage, "Z")
    floor = UsdGeom.Mesh.Define(stage, "/World/floor")
    floor.CreatePointsAttr([(-5, -5, 0), (5, -5, 0), (5, 5, 0), (-5, 5, 0)])
    floor.CreateFaceVertexCountsAttr([4])
    floor.CreateFaceVertexIndicesAttr([0, 1, 2, 3])
    light = UsdLux.SphereLight.Define(stage, "/World/spot")
    light.CreateRadiusAttr(0.0)
    light.CreateIntensityAttr(10.0)
    UsdGeom.Xformable(light).AddTranslateOp().Set(Gf.Vec3d(0, 0, 2))
    if cone_angle is not None:
        shaping = UsdLux.ShapingAPI.Apply(light.GetPrim())
        shaping.CreateShapingConeAngleAttr(cone_angle)
        shaping.CreateShapingConeSoftnessAttr(softness)
    camera = UsdGeom.Camera.Define(stage, "/World/camera")
    UsdGeom.Xformable(camera).AddTranslateOp().Set(Gf.Vec3d(0, 0, 6))
    camera.CreateFocalLengthAttr(20.0)
    camera.CreateHorizontalApertureAttr(36.0)
    camera.CreateVerticalApertureAttr(36.0)
    stage.Save()
    return load_usd(path)


def test_a_shaped_sphere_light_is_a_spot(tmp_path):
    # Camera looks straight down from 6 m at a floor lit by a point light 2 m up: a floor point at horizontal
    # distance r sees the light at θ = atan(r / 2) from the spot's axis.
    spot = _spot_stage(tmp_path / "spot.usda", cone_angle=30.0, softness=0.5)
    hard = _spot_stage(tmp_path / "hard.usda", cone_angle=30.0)
    bare = _spot_stage(tmp_path / "bare.usda")
    assert spot.light_cone is not None and bare.light_cone is None and not spot.warnings
    images = [render(s, 4, max_depth=2, resolution=(64, 64)) for s in (spot, hard, bare)]
    half_width = 6.0 * 18.0 / 20.0  # the floor's half extent seen at the image's edge

    def theta(column, edge):
        x = ((column + edge) / 64 * 2 - 1) * half_width
        return np.degrees(np.arctan2(abs(x), 2.0))

    def angles(column):  # the range of angles a pixel's jittered samples can see, rows near the centre
        ends = [theta(column, 0.0), theta(column, 1.0)]
        return (0.0 if column in (31, 32) else min(ends)), max(ends)

    row = 32
    for column in range(64):
        low, high = angles(column)
        unshaped = images[2][row, column, 0]
        if high < 30.0 * 0.5:  # inside the smooth edge: full strength, as the unshaped light
            assert images[0][row, column, 0] == pytest.approx(unshaped, rel=1e-6)
        if low > 30.5:
            assert images[0][row, column, 0] == 0 and images[1][row, column, 0] == 0
        if high < 29.5:
            assert images[1][row, column, 0] == pytest.approx(unshaped, rel=1e-6)
    ring = [c for c in range(64) if angles(c)[0] > 18.0 and angles(c)[1] < 27.0]
    assert ring and all(0 < images[0][row, c, 0] < images[2][row, c, 0] for c in ring)


def test_first_hit_features_are_the_material_the_world_and_a_normal_facing_the_camera(cornell):
    settings = RenderSettings(64, 64, 4, 6, 0, features=True)
    unit = WorkUnit(0, 0, 0, 0, 64, 64, 0, 4)
    tile = PathTracer(cornell, settings).trace(unit)
    albedo, normal = tile.albedo / 4, tile.normal / 4
    # The features belong to the camera ray's first hit, so they do not depend on how deep paths go; asking for
    # them changes no radiance bit.
    emitters_only = PathTracer(cornell, RenderSettings(64, 64, 4, 1, 0, features=True)).trace(unit)
    assert np.array_equal(emitters_only.albedo, tile.albedo) and np.array_equal(emitters_only.normal, tile.normal)
    unasked = PathTracer(cornell, RenderSettings(64, 64, 4, 6, 0)).trace(unit)
    assert unasked.albedo is None and unasked.normal is None
    assert np.array_equal(unasked.even, tile.even) and np.array_equal(unasked.odd, tile.odd)
    assert albedo.min() >= 0 and albedo.max() <= 1
    whole = np.abs(np.linalg.norm(normal, axis=-1) - 1) < 1e-6  # all four samples hit one flat surface
    assert whole.mean() > 0.5
    colours = np.clip(cornell.base_color + cornell.specular_f0 + cornell.emission, 0, 1)
    distance = np.abs(albedo[whole][:, None, :] - colours[None]).max(axis=-1).min(axis=-1)
    assert (distance < 1e-6).mean() > 0.99  # the rest: the lamp's edge pixels, which share the ceiling's plane
    tracer = PathTracer(cornell, settings)
    ys, xs = np.mgrid[0:64, 0:64]
    centre = np.full((64 * 64, 2), 0.5)
    _, d, _, _ = tracer.camera.generate(xs.ravel(), ys.ravel(), centre, centre)
    assert (np.einsum("nk,nk->n", normal.reshape(-1, 3), d)[whole.ravel()] < 0).all()


def test_a_camera_ray_that_escapes_has_the_world_colour_as_albedo_and_no_normal():
    scene = load_usd(scene_path("furnace"))
    width, height = scene.camera.resolution
    tile = PathTracer(scene, RenderSettings(width, height, 2, 3, 0, features=True)).trace(
        WorkUnit(0, 0, 0, 0, width, height, 0, 2))
    sky = ~tile.normal.any(axis=-1)
    assert 0 < sky.mean() < 1
    # The dome's radiance is 1 and the sphere's albedo is 1: every pixel, sky or sphere, has albedo 1.
    np.testing.assert_allclose(tile.albedo / 2, 1.0, atol=1e-6)


def test_discrete_choice_inverts_the_cdf_at_and_between_its_boundaries():
    # At random numbers and exactly at and just below each boundary, with empty entries and 2000 tiny ones.
    generator = np.random.default_rng(5)
    pmfs = [np.array([1.0]), np.array([0.3, 0.0, 0.7]), generator.random(12), generator.random(500),
            np.concatenate([np.full(2000, 1e-7), [1.0], np.zeros(3)])]
    for pmf in pmfs:
        cdf = np.cumsum(pmf / pmf.sum())
        cdf[-1] = 1.0
        u = np.concatenate([generator.random(20_000), cdf[:-1], np.nextafter(cdf[:-1], 0.0),
                            [0.0, np.nextafter(1.0, 0.0)]])
        expected = np.minimum(np.searchsorted(cdf, u, side="right"), len(cdf) - 1)
        assert np.array_equal([sample_discrete(cdf, v) for v in u], expected), len(cdf)


@pytest.mark.slow
def test_the_compiled_tracer_matches_the_numpy_tracers_1024_spp_cornell_box_within_noise(cornell):
    # benchmarks/results/cornell-troupe-2048spp.exr was rendered by the numpy wavefront tracer this kernel replaced
    # (commit e719d37, same scene, sampler and max depth). The kernel's 1024-spp image must agree with it within
    # the two images' noise, block by block: each block's noise comes from this render's half-buffers (the mean of
    # the even against the odd samples), the older image's from the same per-sample variance at twice the samples.
    from troupe.backend.engines.local import LocalEngine

    old_path = Path(__file__).resolve().parents[1] / "benchmarks" / "results" / "cornell-troupe-2048spp.exr"
    with OpenEXR.File(str(old_path)) as exr:
        old = exr.channels()["RGB"].pixels.astype(np.float64)
    with LocalEngine(actors=2) as engine:
        new = engine.render(cornell, RenderSettings(256, 256, 1024, 6))

    def blocks(a, size=16):
        return a.reshape(256 // size, size, 256 // size, size, 3).mean(axis=(1, 3))

    half = (new.even.astype(np.float64) - new.odd) / 2.0  # about the full image's error, pixel by pixel
    noise_new = np.sqrt(blocks(half ** 2) / 16 ** 2)
    z = (blocks(new.image.astype(np.float64)) - blocks(old)) / np.sqrt(noise_new ** 2 * 1.5 + 1e-12)
    assert (np.abs(z) < 4).mean() > 0.99, np.abs(z).max()
    np.testing.assert_allclose(new.image.mean(axis=(0, 1)), old.mean(axis=(0, 1)), rtol=5e-3)
    # The same check catches a 2 % brighter image.
    z_off = (blocks(new.image.astype(np.float64)) * 1.02 - blocks(old)) / np.sqrt(noise_new ** 2 * 1.5 + 1e-12)
    assert (np.abs(z_off) < 4).mean() < 0.9


@pytest.mark.slow
def test_the_kernels_load_from_the_cache_in_a_fresh_process_without_compiling(tmp_path):
    import os
    import subprocess
    import sys

    probe = ("import time; t = time.perf_counter()\n"
             "from troupe.backend.render import kernel\n"
             "from troupe.backend.render.tracer import PathTracer\n"
             "PathTracer.warm()\n"
             "stats = kernel.trace_unit.stats\n"
             "print('KERNEL', sum(stats.cache_hits.values()), sum(stats.cache_misses.values()), "
             "time.perf_counter() - t)\n")
    env = {**os.environ, "TROUPE_KERNEL_CACHE": str(tmp_path)}

    def run():
        done = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True, text=True, timeout=600)
        assert done.returncode == 0, done.stderr
        hits, misses, seconds = next(line for line in done.stdout.splitlines() if line.startswith("KERNEL")).split()[1:]
        return int(hits), int(misses), float(seconds)

    cold, warm = run(), run()
    assert cold[0] == 0 and cold[1] == 1  # an empty cache: the kernel compiles
    assert warm[0] == 1 and warm[1] == 0  # a fresh process finds it there and compiles nothing
    assert warm[2] < cold[2] / 4
    from troupe.backend.render.jit import source_hash

    assert [p.name for p in tmp_path.iterdir()] == [source_hash()]  # one folder, named by the sources
