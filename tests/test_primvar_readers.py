"""UsdPrimvarReader_float / _float3 networks: a UsdPreviewSurface input read from the mesh's primvar at the hit
(a displayColor network, Blender's Color Attribute node), interpolated as USD interpolates the primvar.

The renders light a flat Lambertian quad (a UsdPreviewSurface of specular workflow with a black specularColor) with a
uniform white dome and nothing else, so that a pixel's radiance is exactly the albedo the kernel read there (any light reaching the quad comes straight from the dome): the image is
the interpolated primvar itself, which these tests compute independently of the kernel.
"""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdShade

from test_environment_render import dome, render
from test_textures_render import add_plane, bind
from test_usd_loader import load, new_stage, preview_material
from troupe.backend.scene import texture_bindings as layout

LAMBERTIAN = {"useSpecularWorkflow": 1, "specularColor": (0.0, 0.0, 0.0)}
CORNERS = [(1.0, 0.0, 0.0), (0.0, 1.0, 0.0), (0.0, 0.0, 1.0), (1.0, 1.0, 1.0)]  # at (-1,-1), (1,-1), (1,1), (-1,1)


def reading_material(stage, path, varname="displayColor", input_name="diffuseColor", reader="float3",
                     fallback=None, **constants):
    material = preview_material(stage, path, **constants)
    surface = UsdShade.Shader(stage.GetPrimAtPath(path + "/Surface"))
    node = UsdShade.Shader.Define(stage, path + "/Reader")
    node.CreateIdAttr(f"UsdPrimvarReader_{reader}")
    node.CreateInput("varname", Sdf.ValueTypeNames.String).Set(varname)
    value_type = Sdf.ValueTypeNames.Float3 if reader == "float3" else Sdf.ValueTypeNames.Float
    if fallback is not None:
        node.CreateInput("fallback", value_type).Set(fallback)
    output = node.CreateOutput("result", value_type)
    input_type = Sdf.ValueTypeNames.Color3f if input_name.endswith("Color") else Sdf.ValueTypeNames.Float
    surface.CreateInput(input_name, input_type).ConnectToSource(output)
    return material


def facing_camera(stage):
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 0, 4))
    camera.CreateHorizontalApertureAttr(20.0)
    camera.CreateVerticalApertureAttr(20.0)
    camera.CreateFocalLengthAttr(40.0)  # the view spans ±1 at the quad: the quad fills the frame
    dome(stage)


def coloured_quad(stage, path="/W/Quad", interpolation="vertex", colours=CORNERS):
    mesh = add_plane(stage, path)
    primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("displayColor", Sdf.ValueTypeNames.Color3fArray,
                                                      getattr(UsdGeom.Tokens, interpolation))
    primvar.Set([Gf.Vec3f(*c) for c in colours])
    return mesh


def bilinear_on_triangles(n: int) -> np.ndarray:
    """The quad's corner colours interpolated across the triangles (0,1,2) and (0,2,3) the loader makes of it, at
    the centres of an n × n image of the quad (image row 0 at y = +1)."""
    c = np.array(CORNERS)
    x = (np.arange(n) + 0.5) / n * 2 - 1
    X, Y = np.meshgrid(x, -x)
    u, v = (X + 1) / 2, (Y + 1) / 2
    lower = u >= v  # triangle (0, 1, 2): weights (1 - u, u - v, v)
    out = np.where(lower[..., None], (1 - u)[..., None] * c[0] + (u - v)[..., None] * c[1] + v[..., None] * c[2],
                   (1 - v)[..., None] * c[0] + (v - u)[..., None] * c[3] + u[..., None] * c[2])
    return out


def test_a_displaycolor_network_renders_the_interpolated_vertex_colours(tmp_path):
    stage = new_stage(tmp_path)
    facing_camera(stage)
    coloured_quad(stage)
    bind(stage, "/W/Quad", reading_material(stage, "/W/Looks/Painted", **LAMBERTIAN))
    scene = load(stage)
    assert not [w for w in scene.warnings if "not supported" in w], scene.warnings
    inside = (slice(1, -1), slice(1, -1))  # a pixel's filter reaches past the quad at the frame's edge
    error = np.abs(render(scene, 16, 16, spp=64, max_depth=2) - bilinear_on_triangles(16))[inside]
    assert error.max() < 0.03, error.max()
    # The control: the material's own colour where the reader is ignored.
    plain = render(load_plain(tmp_path), 16, 16, spp=64, max_depth=2)
    assert np.abs(plain - bilinear_on_triangles(16))[inside].max() > 0.3


def load_plain(tmp_path):
    stage = new_stage(tmp_path, "plain.usda")
    facing_camera(stage)
    coloured_quad(stage)
    bind(stage, "/W/Quad", preview_material(stage, "/W/Looks/Plain", diffuseColor=(0.5, 0.5, 0.5), **LAMBERTIAN))
    return load(stage)


@pytest.mark.parametrize("interpolation", ["faceVarying", "uniform", "constant"])
def test_each_interpolation_of_the_primvar_is_read_per_corner(tmp_path, interpolation):
    stage = new_stage(tmp_path)
    colours = {"faceVarying": CORNERS, "uniform": [(0.2, 0.4, 0.6)], "constant": [(0.7, 0.1, 0.3)]}[interpolation]
    coloured_quad(stage, interpolation=interpolation, colours=colours)
    bind(stage, "/W/Quad", reading_material(stage, "/W/Looks/Painted"))
    values = load(stage).corner_values
    expected = np.array(CORNERS)[[[0, 1, 2], [0, 2, 3]]] if interpolation == "faceVarying" \
        else np.broadcast_to(colours[0], (2, 3, 3))
    np.testing.assert_allclose(values, expected, atol=1e-6)


def test_a_float_reader_feeds_roughness_and_a_mesh_without_the_primvar_reads_the_fallback(tmp_path):
    stage = new_stage(tmp_path)
    coloured_quad(stage)
    mesh = add_plane(stage, "/W/Bare", z=-1.0)
    UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("rough", Sdf.ValueTypeNames.FloatArray,
                                            UsdGeom.Tokens.constant).Set([0.35])
    material = reading_material(stage, "/W/Looks/Rough", varname="rough", input_name="roughness", reader="float",
                                fallback=0.8)
    bind(stage, "/W/Bare", material)
    bind(stage, "/W/Quad", material)  # has displayColor, not "rough": the fallback
    scene = load(stage)
    row = scene.material_names.index("/W/Looks/Rough")
    assert scene.material_textures[row, layout.ROUGHNESS, layout.IMAGE] == layout.PRIMVAR
    np.testing.assert_allclose(scene.corner_values[:2], 0.8)
    np.testing.assert_allclose(scene.corner_values[2:], 0.35)
    assert any("/W/Quad" in w and "'rough'" in w and "fallback" in w for w in scene.warnings)


def test_a_reader_on_an_input_that_cannot_read_one_is_warned_and_keeps_its_value(tmp_path):
    stage = new_stage(tmp_path)
    coloured_quad(stage)
    material = reading_material(stage, "/W/Looks/Glow", input_name="emissiveColor")
    bind(stage, "/W/Quad", material)
    scene = load(stage)
    assert scene.corner_values is None
    assert any("emissiveColor reads 'result'" in w and "not supported" in w for w in scene.warnings)
