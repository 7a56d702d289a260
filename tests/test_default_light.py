"""A stage without lights renders as usdview shows it, lit from the camera, with a warning saying so; and `troupe
render` says each of the loader's warnings once, with the file's name."""
from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdShade

from test_usd_loader import add_mesh, load, new_stage, preview_material
from troupe.backend.frame.image_io import read_exr
from troupe.backend.scene.scene_data import DISTANT

TROUPE = str(Path(sys.executable).with_name("troupe"))
DEFAULT_LIGHT = "no lights in the stage and nothing emits: lit by a default light from the camera"


def unlit_stage(tmp_path, emissive=False):
    """A white Lambertian square facing a camera that looks down −Z at it (the camera at z = 3), no light; and a
    UsdPreviewSurface clearcoat, which the loader warns about, for a second warning."""
    stage = new_stage(tmp_path, "unlit.usda")
    UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam")).AddTranslateOp().Set(Gf.Vec3d(0, 0, 3))
    square = add_mesh(stage, "/W/Square", [(-4, -4, 0), (4, -4, 0), (4, 4, 0), (-4, 4, 0)], [4], [0, 1, 2, 3])
    inputs = dict(diffuseColor=(1.0, 1.0, 1.0), roughness=1.0, specularColor=(0.0, 0.0, 0.0), useSpecularWorkflow=1,
                  clearcoat=0.5)
    if emissive:
        inputs["emissiveColor"] = (0.5, 0.5, 0.5)
    UsdShade.MaterialBindingAPI.Apply(square.GetPrim()).Bind(preview_material(stage, "/W/White", **inputs))
    stage.GetRootLayer().Save()
    return stage


def test_troupe_render_lights_a_stage_without_lights_from_the_camera_and_says_each_warning_once(tmp_path):
    unlit_stage(tmp_path)
    exr = tmp_path / "out.exr"
    done = subprocess.run([TROUPE, "render", str(tmp_path / "unlit.usda"), "-o", str(exr), "--spp", "4",
                           "--resolution", "16x16", "--actors", "1", "--max-depth", "2"], capture_output=True,
                          text=True)
    assert done.returncode == 0, done.stderr
    image, _ = read_exr(exr)
    # A white surface facing the camera, lit along the view with irradiance π, shows white: as in usdview.
    assert np.abs(image - 1.0).max() < 1e-5
    lines = [line for line in done.stderr.splitlines() if "WARNING" in line]
    assert sum(DEFAULT_LIGHT in line for line in lines) == 1
    assert sum("clearcoat" in line for line in lines) == 1
    assert all(f"{tmp_path / 'unlit.usda'}: " in line for line in lines)  # each names the file
    assert len(lines) == len(set(lines)) == 2


def test_the_default_light_is_a_distant_light_along_the_view_and_only_where_nothing_lights_the_stage(tmp_path):
    scene = load(unlit_stage(tmp_path))
    assert list(scene.light_kind) == [DISTANT]
    light_z = scene.light_to_world[0][:3, 2]  # a distant light emits along its −Z, as the camera looks
    assert light_z == pytest.approx(scene.camera.to_world[:3, 2])
    assert any(DEFAULT_LIGHT in w for w in scene.warnings)
    (tmp_path / "dark").mkdir()
    dark = unlit_stage(tmp_path / "dark")  # a stage that asks for none, as Blender's, whose Cycles renders it black
    dark.SetDefaultPrim(dark.GetPrimAtPath("/W"))
    dark.GetPrimAtPath("/W").CreateAttribute("troupe:defaultLight", Sdf.ValueTypeNames.Bool).Set(False)
    assert len(load(dark).light_kind) == 0
    (tmp_path / "glowing").mkdir()
    glowing = load(unlit_stage(tmp_path / "glowing", emissive=True))  # an emitting surface lights the stage
    assert len(glowing.light_kind) == 0 and not any(DEFAULT_LIGHT in w for w in glowing.warnings)
