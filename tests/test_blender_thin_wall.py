"""Thin glass from Blender: the Principled BSDF's Thin Wall (Blender 5.3; Blender 5.0 has no such input, so this
file runs only in .venv-bpy53, through tests/test_blender_bpy53.py) exported as troupe:thinWalled, and rendered
through Blender's render loop against Cycles."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_blender_export import add_camera  # noqa: E402
from test_blender_render import _glass, _hdri, _hdri_world, _white_floor_and_ball, addon, \
    worst_region_against_cycles  # noqa: E402,F401
from troupe.addon.export import export_depsgraph  # noqa: E402
from troupe.backend.scene.usd_loader import load_stage  # noqa: E402


def thin_glass(name, tint=(1.0, 1.0, 1.0)):
    material = _glass(name, 0.0)
    principled = material.node_tree.nodes["Principled BSDF"]
    principled.inputs["Thin Wall"].default_value = True
    principled.inputs["Base Color"].default_value = (*tint, 1.0)
    return material


def bubble_scene(tmp_path, tint):
    """The glass ball test's scene (test_blender_render.py) with a thin-walled ball: a bubble of glass."""
    _hdri(tmp_path / "sky.exr", sun=False)
    scene = _white_floor_and_ball((64, 48), (0, 0, 1))
    bpy.data.objects["Sphere"].data.materials[0] = thin_glass("Bubble", tint)
    add_camera((0, -4.5, 1.6), (85, 0, 0), lens=35.0)
    _hdri_world(tmp_path / "sky.exr")
    return scene


def test_thin_wall_is_exported_as_a_thin_sheet(tmp_path):
    scene = bubble_scene(tmp_path, (0.9, 0.7, 0.5))
    data = load_stage(export_depsgraph(bpy.context.evaluated_depsgraph_get()).stage, "bubble")
    row = next(i for i, name in enumerate(data.material_names) if name.endswith("Bubble"))
    assert data.thin_walled[row] and data.transmission[row] == 1.0
    assert np.allclose(data.transmission_color[row], (0.9, 0.7, 0.5)) and data.ior[row] == pytest.approx(1.45)
    assert scene is bpy.context.scene


@pytest.mark.slow
def test_a_thin_walled_ball_under_an_hdri_matches_cycles_region_by_region(tmp_path):
    """Cycles' Thin Wall is the same sheet (measured in Cycles 5.3 at normal incidence: a clear one lets through
    (1 − r) / (1 + r), 0.923 at IOR 1.5, and a tinted one the series of bsdfs/thin_dielectric.py, 0.7375, 0.4603
    and 0.1838 for tints 0.8, 0.5 and 0.2), its tint longer on an oblique path, so the tinted bubble and the floor
    seen through it and lit through it agree in a 4 × 4 grid of regions within 3 % (512 spp each, 16 bounces; at
    256 spp all but one region, the sky's blue in a corner, came out within 0.5 %). A sheet is no caustic: what it
    lets through goes on in its own direction, so the noise is the floor's. Measured controls: rendered by Troupe as
    a solid glass ball, 6 regions are 18–100 % off; with the tint the same at every angle (the first draft), 2–7 %."""
    scene = bubble_scene(tmp_path, (0.9, 0.7, 0.5))
    assert worst_region_against_cycles(scene, tmp_path) < 0.03
