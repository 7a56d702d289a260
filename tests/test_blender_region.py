"""Blender's Render Region through F12's code path (`bpy.ops.render.render`, as `blender -b` renders) in bpy 5.0.1:
only the region's work units are traced, its pixels are bitwise those of the whole frame's render, and the image is
cropped to it (Crop to Render Region) or the whole frame with nothing outside it."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
import OpenEXR  # noqa: E402

from test_blender_export import cornell_box  # noqa: E402
from test_blender_passes import composite  # noqa: E402
from test_blender_render import addon, render_still, troupe_settings  # noqa: E402,F401 - addon: the fixture
from troupe.addon import session  # noqa: E402
from troupe.backend.frame.adaptive import plan_region  # noqa: E402

# Off the 32-pixel tile grid on every side, so that the region's tiles are clipped ones.
BORDER = {"border_min_x": 0.3, "border_max_x": 0.8, "border_min_y": 0.25, "border_max_y": 0.9}


def render_rgba(scene, path) -> np.ndarray:
    """The scene rendered to a 32-bit EXR: its RGBA, rows from the top."""
    render_still(scene, path)
    with OpenEXR.File(str(path)) as exr:
        return np.array(exr.channels()["RGBA"].pixels, np.float32)


def region_scene(resolution=(72, 56), samples=8):
    scene = cornell_box(resolution)
    troupe_settings(scene, samples=samples)
    return scene


def set_region(scene, crop: bool) -> tuple[int, int, int, int]:
    """Turn the render region on; its pixels x0, y0, x1, y1 as Blender finds them (rows from the top)."""
    for name, value in BORDER.items():
        setattr(scene.render, name, value)
    scene.render.use_border, scene.render.use_crop_to_border = True, crop
    width, height = scene.render.resolution_x, scene.render.resolution_y
    x0, x1 = int(0.3 * width), int(0.8 * width)
    return x0, height - int(0.9 * height), x1, height - int(0.25 * height)


def test_the_region_is_blenders_pixels_rows_from_the_top():
    scene = region_scene((100, 50))
    assert session.render_region(scene, 100, 50) is None
    set_region(scene, crop=False)
    # Blender's border of 0.3 to 0.8 × 0.25 to 0.9 of 100 × 50: columns 30 to 80, rows 12 to 45 from the bottom.
    assert session.render_region(scene, 100, 50) == (30, 5, 80, 38)


@pytest.mark.parametrize("crop", [False, True], ids=["uncropped", "cropped"])
def test_a_render_region_traces_only_its_units_and_its_pixels_are_the_whole_frames(crop, tmp_path):
    scene = region_scene()
    full = render_rgba(scene, tmp_path / "full.exr")
    x0, y0, x1, y1 = set_region(scene, crop)
    image = render_rgba(scene, tmp_path / "region.exr")
    result = session.session().last_result
    traced = sum(stats["units"] for stats in result.actor_stats.values())
    assert traced == len(plan_region(result.settings, 0, (x0, y0, x1, y1))) < len(plan_region(result.settings, 0))
    inside = (slice(y0, y1), slice(x0, x1))
    if crop:
        assert image.shape == (y1 - y0, x1 - x0, 4)
        assert np.array_equal(image, full[inside])
    else:
        assert image.shape == full.shape
        assert np.array_equal(image[inside], full[inside])
        outside = np.ones(full.shape[:2], bool)
        outside[inside] = False
        assert not image[outside].any()  # nothing at all, alpha included
    assert full[inside][..., :3].mean() > 0.01 and (full[inside][..., 3] == 1).all()


def test_the_region_of_the_denoising_passes_is_the_whole_frames(tmp_path):
    scene = region_scene((48, 40), samples=4)
    scene.view_layers[0].troupe.denoising_store_passes = True
    full = composite(scene, tmp_path / "full.exr", "Denoising Albedo")
    x0, y0, x1, y1 = set_region(scene, crop=True)
    region = composite(scene, tmp_path / "region.exr", "Denoising Albedo")
    assert region.shape == (y1 - y0, x1 - x0, 3) and region.mean() > 0.1
    assert np.array_equal(region, full[y0:y1, x0:x1])


def test_no_warning_names_the_render_region(tmp_path, capfd):
    scene = region_scene((32, 32), samples=1)
    set_region(scene, crop=False)
    render_still(scene, tmp_path / "r.exr")
    assert "region" not in capfd.readouterr().out.lower()
