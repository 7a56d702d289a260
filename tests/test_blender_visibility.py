"""Ray visibility from Blender (bpy 5.0.1): Object › Visibility › Ray Visibility on objects and lights, exported as
`troupe:visibility:<kind>` and rendered as Cycles renders it, through Blender's render loop.

The scene: a white floor, a white ball, a red ball whose camera visibility is off (not seen, but it still casts its
shadow), and a sphere light in view whose camera visibility is off (not seen, but it still lights everything).
Direct light only (Cycles' 0 bounces), 256 spp, each 16 × 12 region's mean within 3 % of Cycles'; the same scene
with both seen by the camera moves regions by far more.
"""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_blender_export import add_camera, add_light, diffuse, new_scene  # noqa: E402
from test_blender_render import direct_light_renders, render_still, troupe_settings  # noqa: E402
from test_blender_textures import plane, worst_region  # noqa: E402
from troupe.addon.export import export_depsgraph  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def addon():
    import troupe.addon

    troupe.addon.register()
    yield
    troupe.addon.unregister()


def ball(name, location, colour):
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.6, location=location, segments=48, ring_count=24)
    bpy.ops.object.shade_smooth()
    obj = bpy.context.object
    obj.name = name
    obj.data.materials.append(diffuse(name, colour))
    return obj


def hidden_from_camera_scene():
    scene = new_scene((64, 48))
    plane(12, material=diffuse("Floor", (0.8, 0.8, 0.8)))
    ball("White", (-1.2, 0.0, 0.6), (0.8, 0.8, 0.8))
    ball("Red", (1.2, 0.0, 0.6), (0.8, 0.1, 0.1)).visible_camera = False
    # A bulb of radius 0.3 (a SphereLight in the stage), high in the view, behind the balls.
    add_light("POINT", name="Bulb", energy=400.0, location=(0.3, 1.5, 2.2), shadow_soft_size=0.3,
              use_soft_falloff=False).visible_camera = False
    add_camera((0, -6, 2.6), (76, 0, 0), lens=30.0)
    return scene


def test_the_export_marks_what_the_camera_does_not_see():
    hidden_from_camera_scene()
    bpy.data.objects["White"].visible_shadow = False
    stage = export_depsgraph(bpy.context.evaluated_depsgraph_get()).stage
    attribute = "troupe:visibility:{}".format
    red, white = stage.GetPrimAtPath("/World/Objects/Red"), stage.GetPrimAtPath("/World/Objects/White")
    bulb = stage.GetPrimAtPath("/World/Lights/Bulb")
    assert red.GetAttribute(attribute("camera")).Get() is False
    assert not red.GetAttribute(attribute("shadow")).IsValid()  # only what is off is authored
    assert white.GetAttribute(attribute("shadow")).Get() is False
    assert bulb.GetAttribute(attribute("camera")).Get() is False
    # A Blender scene without lights is black in Cycles: the stage asks for no default light.
    assert stage.GetDefaultPrim().GetAttribute("troupe:defaultLight").Get() is False


@pytest.mark.slow
def test_an_object_and_a_light_hidden_from_the_camera_match_cycles(tmp_path):
    scene = hidden_from_camera_scene()
    cycles, troupe = direct_light_renders(scene, tmp_path)
    assert worst_region(troupe, cycles) < 0.03
    # Control: seen by the camera, the red ball and the bulb change the image far beyond that.
    bpy.data.objects["Red"].visible_camera = True
    bpy.data.objects["Bulb"].visible_camera = True
    troupe_settings(scene, samples=256, bounces=0, seed=1)
    seen = render_still(scene, tmp_path / "seen.exr")
    assert worst_region(seen, cycles) > 0.15
    assert np.isfinite(troupe).all()
