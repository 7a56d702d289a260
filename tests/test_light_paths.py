"""Cycles' Light Paths in the tracer (bounce limits by type, clamping) and its Film › Transparent (alpha), through
the frame's wire, the rasterizer and `troupe render`. Against Cycles itself: tests/test_blender_light_paths.py."""
from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import OpenEXR
import pytest
from pxr import Gf, UsdGeom, UsdLux

from test_environment_render import dome, uv_sphere
from test_glass_render import glass_ball
from test_textures_render import _card_over_floor
from test_thin_glass import bind, camera_at, plane, sheet_material
from test_usd_loader import add_mesh, load, new_stage, preview_material
from troupe.backend.frame.payloads import (PayloadError, settings_from_wire, settings_to_wire, tile_from_wire,
                                           tile_to_wire)
from troupe.backend.frame.rasterizer import Rasterizer
from troupe.backend.render.tracer import PathTracer
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.backend.scene.usd_loader import load_usd
from troupe.scenes.catalog import scene_path

TROUPE = Path(sys.executable).with_name("troupe")


def trace(scene, window=None, spp=16, max_depth=6, resolution=None, **settings):
    """A TileResult of `window` (x0, y0, x1, y1; default the whole image) of the scene."""
    width, height = resolution or scene.camera.resolution
    tracer = PathTracer(scene, RenderSettings(width, height, spp=spp, max_depth=max_depth, seed=3, **settings))
    x0, y0, x1, y1 = window or (0, 0, width, height)
    return tracer.trace(WorkUnit(0, 0, x0, y0, x1, y1, 0, spp))


def mean(tile) -> np.ndarray:
    return (tile.even.astype(np.float64) + tile.odd) / tile.unit.samples


@pytest.fixture(scope="module")
def cornell():
    return load_usd(scene_path("cornell"))


CORNELL_WINDOW = (96, 96, 160, 160)


# --- bounce limits by type ----------------------------------------------------------------------------------------
def test_in_an_all_diffuse_scene_a_diffuse_limit_ends_paths_where_the_total_does(cornell):
    # The Cornell box is Lambertian only: Cycles' diffuse limit N is then its total limit N, max_depth N + 2, and
    # the paths are the same, random numbers and all.
    for n in (0, 1):
        limited = trace(cornell, CORNELL_WINDOW, max_depth=8, diffuse_bounces=n)
        assert np.array_equal(limited.sums, trace(cornell, CORNELL_WINDOW, max_depth=n + 2).sums)
    # Limits of kinds the scene has none of change nothing; nor does a limit the total reaches first.
    default = trace(cornell, CORNELL_WINDOW).sums
    other_kinds = trace(cornell, CORNELL_WINDOW, glossy_bounces=0, transmission_bounces=0, transparent_bounces=0)
    assert np.array_equal(other_kinds.sums, default)
    assert np.array_equal(trace(cornell, CORNELL_WINDOW, diffuse_bounces=4).sums, default)
    assert not np.array_equal(trace(cornell, CORNELL_WINDOW, diffuse_bounces=3).sums, default)


def mirror_ball(tmp_path):
    """A mirror ball seen head on, reflecting a white wall behind the camera that a sun lights: the ball's
    middle shows only the wall's reflection (nothing there emits, and the sky is black)."""
    stage = new_stage(tmp_path, "mirror.usda")
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 0, 4))
    camera.CreateFocalLengthAttr(50.0)
    camera.CreateHorizontalApertureAttr(5.0)  # a view 0.4 wide at the ball's front
    camera.CreateVerticalApertureAttr(5.0)
    ball = uv_sphere(stage, "/W/Ball", rings=48, segments=96)
    bind(ball, preview_material(stage, "/W/Mirror", diffuseColor=(0.9, 0.9, 0.9), metallic=1.0, roughness=0.0))
    s = 40.0
    wall = add_mesh(stage, "/W/Wall", [(-s, -s, 8), (s, -s, 8), (s, s, 8), (-s, s, 8)], [4], [0, 1, 2, 3])
    bind(wall, preview_material(stage, "/W/White", diffuseColor=(0.8, 0.8, 0.8), useSpecularWorkflow=1,
                                specularColor=(0.0, 0.0, 0.0)))
    sun = UsdLux.DistantLight.Define(stage, "/W/Sun")
    sun.CreateIntensityAttr(math.pi)
    sun.CreateAngleAttr(0.0)
    # Along (1, 0, 1) / √2, onto the wall's side that faces the ball, and the ball's shadow far from what it reflects.
    sun.AddRotateYOp().Set(-135.0)
    return load(stage)


def test_glossy_0_removes_a_mirror_balls_reflections_and_glossy_1_brings_them_back(tmp_path):
    scene = mirror_ball(tmp_path)
    window = (0, 0, 16, 16)
    free = mean(trace(scene, window, resolution=(16, 16)))
    assert free.mean() > 0.3  # the lit wall, in the mirror
    assert mean(trace(scene, window, resolution=(16, 16), glossy_bounces=0)).max() == 0.0
    again = mean(trace(scene, window, resolution=(16, 16), glossy_bounces=1))
    assert again.mean() == pytest.approx(free.mean(), rel=0.02)


def test_transmission_0_leaves_a_glass_ball_only_its_reflection(tmp_path):
    # A clear ball in a white furnace is invisible; with no refraction past the first, a path into the ball ends
    # at its far side, which emits nothing: the ball's middle keeps only its Fresnel reflection of the sky.
    scene = glass_ball(tmp_path)
    window = (12, 12, 20, 20)
    assert mean(trace(scene, window, resolution=(32, 32))).mean() == pytest.approx(1.0, abs=0.02)
    assert mean(trace(scene, window, resolution=(32, 32), transmission_bounces=0)).mean() < 0.15
    assert mean(trace(scene, window, resolution=(32, 32), transmission_bounces=1)).mean() > 0.9


def two_sheets_under_the_sky(tmp_path):
    stage = new_stage(tmp_path, "sheets.usda")
    camera_at(stage, (0, 0.5, 0)).AddRotateXOp().Set(90.0)  # looking up, through both sheets
    bind(plane(stage, "/W/Low", 1.0, facing_up=False), sheet_material(stage, "/W/Glass"))
    bind(plane(stage, "/W/High", 2.0, facing_up=False), sheet_material(stage, "/W/Glass2"))
    dome(stage)
    return load(stage)


def test_a_transparent_limit_of_0_or_1_lets_a_path_through_one_sheet_and_2_through_two(tmp_path):
    # Cycles' transparent limit N ends a path at the surface after its N-th transparent pass (0 as 1): with 0 or 1
    # the second sheet is that surface, and only the first sheet's reflection of the sky is left.
    scene = two_sheets_under_the_sky(tmp_path)
    free = mean(trace(scene, resolution=(8, 8), max_depth=8))
    assert free.mean() == pytest.approx(1.0, abs=1e-6)
    for limit in (0, 1):
        assert mean(trace(scene, resolution=(8, 8), max_depth=8, transparent_bounces=limit)).mean() < 0.2
    assert mean(trace(scene, resolution=(8, 8), max_depth=8, transparent_bounces=2)).mean() > 0.9


def card_over_floor(tmp_path, floor=True):
    """tests/test_textures_render.py's card over a floor, its left half masked away, with the camera's near plane
    moved from the card's (1 from the camera) to just in front of the camera, so that camera rays meet the card."""
    stage = _card_over_floor(tmp_path, alpha_left=0.4, alpha_right=0.6)
    UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam")).CreateClippingRangeAttr(Gf.Vec2f(0.01, 1e6))
    if not floor:
        stage.RemovePrim("/W/Floor")
        dome(stage)
    return load(stage)


def test_a_transparent_limit_counts_a_cut_outs_masked_part_as_a_pass(tmp_path):
    scene = card_over_floor(tmp_path)
    free = mean(trace(scene, resolution=(16, 16), spp=4, max_depth=2))
    assert np.abs(free[:, :7] - 0.8).max() < 1e-4  # the lit floor through the card's masked half
    # With a limit of 0 or 1 (Cycles' 0 and 1 alike), the floor behind the card is the surface after the path's
    # last pass: it adds no light; with 2 the path goes on from the floor as without a limit.
    for limit in (0, 1):
        assert mean(trace(scene, resolution=(16, 16), spp=4, max_depth=2, transparent_bounces=limit)).max() == 0.0
    assert np.array_equal(trace(scene, resolution=(16, 16), spp=4, max_depth=2, transparent_bounces=2).sums,
                          trace(scene, resolution=(16, 16), spp=4, max_depth=2).sums)


# --- clamping -----------------------------------------------------------------------------------------------------
def firefly_room(tmp_path):
    """A white floor seen from above, and beside it a white wall with a tiny bright light almost on it: the floor
    is lit directly and, through the wall's hot spot, by rare indirect paths of great weight (fireflies)."""
    stage = new_stage(tmp_path, "fireflies.usda")
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 0, 3))
    camera.CreateFocalLengthAttr(50.0)
    camera.CreateHorizontalApertureAttr(30.0)
    camera.CreateVerticalApertureAttr(30.0)
    white = preview_material(stage, "/W/White", diffuseColor=(0.8, 0.8, 0.8), useSpecularWorkflow=1,
                             specularColor=(0.0, 0.0, 0.0))
    s = 10.0
    bind(add_mesh(stage, "/W/Floor", [(-s, -s, 0), (s, -s, 0), (s, s, 0), (-s, s, 0)], [4], [0, 1, 2, 3]), white)
    bind(add_mesh(stage, "/W/Wall", [(2, -s, 0), (2, -s, s), (2, s, s), (2, s, 0)], [4], [0, 1, 2, 3]), white)
    bulb = UsdLux.SphereLight.Define(stage, "/W/Bulb")
    bulb.CreateRadiusAttr(0.0)
    bulb.CreateIntensityAttr(20.0)
    bulb.AddTranslateOp().Set(Gf.Vec3d(1.98, 0, 0.5))
    return load(stage)


def test_clamp_indirect_1_removes_the_fireflies_energy_and_leaves_direct_light_alone(tmp_path):
    scene = firefly_room(tmp_path)
    size, spp = (16, 16), 64
    direct = mean(trace(scene, resolution=size, spp=spp, max_depth=2))
    free = mean(trace(scene, resolution=size, spp=spp, max_depth=3))
    clamped = trace(scene, resolution=size, spp=spp, max_depth=3, clamp_indirect=1.0)
    # One bounce of indirect light: per path a light sample at the wall and the emitters its BSDF sample finds,
    # each clamped to 1 (the light is white: each channel), so no pixel's indirect light can exceed 2; unclamped,
    # the hot spot's paths put far more into some pixels.
    assert (mean(clamped) - direct).max() <= 2.0 + 1e-5
    assert (free - direct).max() > 20.0
    assert (mean(clamped) - direct).mean() < 0.5 * (free - direct).mean()
    # Direct light is never clamped by the indirect clamp, and a clamp above every contribution is none.
    assert np.array_equal(trace(scene, resolution=size, spp=spp, max_depth=2, clamp_indirect=1e-3).sums,
                          trace(scene, resolution=size, spp=spp, max_depth=2).sums)
    assert np.array_equal(trace(scene, resolution=size, spp=spp, max_depth=3, clamp_indirect=1e30,
                                clamp_direct=1e30).sums, trace(scene, resolution=size, spp=spp, max_depth=3).sums)


def test_clamp_direct_scales_an_emitter_seen_by_the_camera_down_to_a_channel_mean_of_the_clamp(cornell):
    # One sample a pixel of what the camera sees of emitters: the Cornell box's light, whose radiance's channels
    # average over 1, comes out scaled to a mean of exactly 1 (Cycles: their sum to 3), its colour kept.
    seen = mean(trace(cornell, spp=1, max_depth=1))
    lit = seen.mean(axis=-1) > 1.0
    assert lit.sum() > 100
    clamped = mean(trace(cornell, spp=1, max_depth=1, clamp_direct=1.0))
    np.testing.assert_allclose(clamped[lit], seen[lit] / seen[lit].mean(axis=-1, keepdims=True), rtol=1e-6)
    assert np.array_equal(clamped[~lit], seen[~lit])


# --- a transparent film ---------------------------------------------------------------------------------------------
def ball_in_the_sky(tmp_path):
    """A white ball under a white sky, seen whole: the sky shows around it."""
    stage = new_stage(tmp_path, "ball.usda")
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 0, 4))
    camera.CreateFocalLengthAttr(50.0)
    camera.CreateHorizontalApertureAttr(36.0)
    camera.CreateVerticalApertureAttr(36.0)
    bind(uv_sphere(stage, "/W/Ball"), preview_material(stage, "/W/Grey", diffuseColor=(0.5, 0.5, 0.5)))
    dome(stage, color=(0.4, 0.6, 0.8))
    return load(stage)


def test_a_transparent_film_makes_the_sky_alpha_0_and_leaves_the_ball_as_it_was(tmp_path):
    scene = ball_in_the_sky(tmp_path)
    opaque = trace(scene, resolution=(32, 32), spp=16)
    film = trace(scene, resolution=(32, 32), spp=16, film_transparent=True)
    assert opaque.alpha is None and film.alpha.shape == (32, 32) and film.alpha.dtype == np.float32
    alpha = film.alpha / 16
    sky, ball = alpha == 0.0, alpha == 1.0
    assert sky[0, 0] and ball[16, 16] and 0.2 < sky.mean() < 0.8
    # The sky is left out of the colour (premultiplied: 0 where alpha is 0) and still lights the ball, whose
    # paths are the same: its pixels are bitwise the opaque film's.
    assert (film.sums[sky] == 0.0).all() and (opaque.sums[sky] > 0.0).all()
    assert np.array_equal(film.sums[ball], opaque.sums[ball])
    edge = ~(sky | ball)
    assert edge.any() and ((alpha[edge] > 0.0) & (alpha[edge] < 1.0)).all()


def test_a_cut_outs_masked_part_lets_alpha_through_and_glass_does_not(tmp_path):
    scene = card_over_floor(tmp_path, floor=False)
    alpha = trace(scene, resolution=(16, 16), spp=4, max_depth=2, film_transparent=True).alpha / 4
    assert (alpha[:, :7] == 0.0).all() and (alpha[:, 9:] == 1.0).all()
    glass = trace(two_sheets_under_the_sky(tmp_path), resolution=(8, 8), max_depth=8, film_transparent=True)
    assert (glass.alpha == glass.unit.samples).all()  # Cycles' Transparent Glass is off by default


def test_alpha_travels_on_the_wire_and_the_rasterizer_sums_it_in_order(tmp_path):
    settings = RenderSettings(32, 32, spp=8, film_transparent=True, diffuse_bounces=1, clamp_indirect=2.5)
    assert settings_from_wire(settings_to_wire(settings)) == settings
    assert settings_from_wire({**settings_to_wire(RenderSettings(4, 4)), "film_transparent": False}) == \
        RenderSettings(4, 4)
    wire = settings_to_wire(RenderSettings(4, 4))
    for field, bad in (("diffuse_bounces", -2), ("glossy_bounces", "4"), ("clamp_direct", float("nan")),
                       ("clamp_indirect", -1.0), ("clamp_direct", True), ("film_transparent", 1)):
        with pytest.raises(PayloadError, match=field):
            settings_from_wire({**wire, field: bad})
    scene = ball_in_the_sky(tmp_path)
    tracer = PathTracer(scene, settings)
    units = [WorkUnit(i, 0, 0, 0, 32, 32, 4 * i, 4 * i + 4) for i in range(2)]
    tiles = [tile_from_wire(tile_to_wire(tracer.trace(u))) for u in units]
    assert tiles[0].alpha.shape == (32, 32)
    rasterizer = Rasterizer(32, 32, 8, units)
    for tile in reversed(tiles):
        rasterizer.add(tile)
    image = rasterizer.result()
    np.testing.assert_array_equal(image.alpha, ((tiles[0].alpha.astype(np.float64) + tiles[1].alpha) / 8)
                                  .astype(np.float32))
    np.testing.assert_array_equal(rasterizer.tile_alpha(units[0]), image.alpha)
    assert Rasterizer(32, 32, 8, units).tile_alpha(units[0]) is None  # no tile with alpha yet: an opaque frame


def test_troupe_render_transparent_writes_rgba_exr_and_png(tmp_path):
    ball_in_the_sky(tmp_path)  # saved as ball.usda
    done = subprocess.run([str(TROUPE), "render", str(tmp_path / "ball.usda"), "-o", str(tmp_path / "out.exr"), "--png",
                           str(tmp_path / "out.png"), "--resolution", "32x32", "--spp", "4", "--actors", "1",
                           "--transparent", "--diffuse-bounces", "2", "--clamp-indirect", "5"],
                          capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    with OpenEXR.File(str(tmp_path / "out.exr")) as exr:
        rgba = np.array(exr.channels()["RGBA"].pixels)
    assert rgba.shape == (32, 32, 4) and rgba[0, 0, 3] == 0.0 and rgba[16, 16, 3] == 1.0
    import OpenImageIO as oiio

    png = oiio.ImageInput.open(str(tmp_path / "out.png"))
    assert png.spec().nchannels == 4
    pixels = png.read_image("uint8")
    png.close()
    assert pixels[0, 0, 3] == 0 and pixels[16, 16, 3] == 255
