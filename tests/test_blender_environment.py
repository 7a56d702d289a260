"""Issue 22, point 5: an HDRI world whose small sun is a thousand times its sky (bpy 5.0.1), against Cycles through
Blender's render loop. The sky is seen directly at the map's own resolution (a ray to infinity reads the texel it
points at, not a level blurred by its length) and the sun lights a textured floor and casts a ball's shadow.

Direct light only (Cycles' 0 bounces, Troupe's max depth 2), 256 spp, each 16 × 12 region's mean within 3 % of
Cycles': the sun's energy blurred over the sky would brighten the sky seen directly by 2.8× and move every region.
"""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_blender_export import add_camera, diffuse, new_scene  # noqa: E402
from test_blender_render import _hdri_world, direct_light_renders, render_still, troupe_settings  # noqa: E402
from test_blender_textures import colour_chequer, plane, textured_diffuse, worst_region  # noqa: E402
from test_environment_render import write_image  # noqa: E402

SKY = np.array([0.15, 0.21, 0.33], np.float32)
SUN = 1000.0 * float(SKY.mean())


@pytest.fixture(scope="module", autouse=True)
def addon():
    import troupe.addon

    troupe.addon.register()
    yield
    troupe.addon.unregister()


def sun_sky(path, blurred=False):
    """A 256 × 128 lat-long EXR: a constant sky and a 6 × 6-texel sun 1000× as bright, 45° up and (Cycles'
    equirectangular mapping, u = ½ − atan2(y, x) / 2π) in front of a camera looking along +Y. `blurred`: the
    sun's energy spread evenly over the whole map, as a very coarse mip level of it reads."""
    height, width = 128, 256
    image = np.tile(SKY, (height, width, 1))
    image[29:35, 61:67] = SUN
    if blurred:
        image = np.broadcast_to(image.mean(axis=(0, 1)), image.shape)
    write_image(path, image)
    return path


def sun_sky_scene(tmp_path, sky):
    scene = new_scene((64, 48))
    plane(12, material=textured_diffuse("Chequer", colour_chequer(tmp_path / "chequer.png"),
                                        ((0.0, 0.0, 0.0), (0.0, 0.0, 20.0), (3.0, 3.0, 1.0))))
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.7, location=(0.0, 0.5, 0.7), segments=48, ring_count=24)
    bpy.ops.object.shade_smooth()
    bpy.context.object.data.materials.append(diffuse("White", (0.8, 0.8, 0.8)))
    add_camera((0, -5, 1.6), (78, 0, 0), lens=24.0)  # the horizon across the middle: sky above, floor below
    _hdri_world(sky, strength=1.0)
    return scene


@pytest.mark.slow
def test_an_hdri_with_a_small_bright_sun_matches_cycles_seen_directly_and_on_the_floor(tmp_path):
    scene = sun_sky_scene(tmp_path, sun_sky(tmp_path / "sky.exr"))
    cycles, troupe = direct_light_renders(scene, tmp_path)
    sky_seen = cycles[:6].reshape(-1, 3)
    assert np.abs(sky_seen - SKY).max() < 0.01  # the top rows are sky: Cycles shows the texel itself
    assert np.abs(troupe[:6].reshape(-1, 3) - SKY).max() < 1e-5
    assert worst_region(troupe, cycles) < 0.03
    # Control: the same sun blurred over the map (what a coarse mip level reads) is far off in every region.
    sun_sky(tmp_path / "sky.exr", blurred=True)
    troupe_settings(scene, samples=256, bounces=0, seed=1)
    assert worst_region(render_still(scene, tmp_path / "blurred.exr"), cycles) > 0.3
