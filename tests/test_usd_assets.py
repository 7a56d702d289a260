"""USD files as people have them: no camera, a camera named on the command line, payloads, variants, and materials
that are not UsdPreviewSurface (issue 12, item 6)."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdShade

from troupe.backend.cli import main
from troupe.backend.frame.image_io import read_exr
from troupe.backend.scene.usd_loader import SceneError, load_stage, load_usd

from test_usd_loader import add_mesh, add_quad, areas, load, new_stage, own_warnings, preview_material


def add_box(stage, path, lo, hi) -> UsdGeom.Mesh:
    corners = [(x, y, z) for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])]
    faces = [0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6, 0, 2, 6, 4, 1, 5, 7, 3]
    return add_mesh(stage, path, corners, [4] * 6, faces)


def project(camera, point) -> tuple[float, float, float]:
    """(x, y) on the camera's aperture, -1..1 edge to edge, and the depth in front of it."""
    p = np.linalg.inv(camera.to_world) @ np.array([*point, 1.0])
    depth = -p[2]
    return p[0] / depth / camera.tan_half_x, p[1] / depth / camera.tan_half_y, depth


def centred_quad(stage, path, centre, size) -> UsdGeom.Mesh:
    """A square facing +Z around `centre`."""
    x, y, z = centre
    h = size / 2
    return add_mesh(stage, path, [(x - h, y - h, z), (x + h, y - h, z), (x + h, y + h, z), (x - h, y + h, z)],
                    [4], [0, 1, 2, 3])


def bind(prim_or_mesh, material) -> None:
    UsdShade.MaterialBindingAPI.Apply(prim_or_mesh.GetPrim()).Bind(material)


# --- no camera -------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("up_axis, lo, hi", [
    ("Y", (2, -2, 3), (6, 2, 7)),  # a cube: deep enough that usdview's distance alone would crop its front face
    ("Z", (2, 3, -2), (6, 7, 2)),
])
def test_no_camera_frames_the_whole_bounds_from_the_front(tmp_path, up_axis, lo, hi):
    stage = new_stage(tmp_path, camera=False)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    add_box(stage, "/W/Box", lo, hi)
    scene = load(stage)
    cam = scene.camera
    centre = (np.array(lo) + np.array(hi)) / 2
    x, y, depth = project(cam, centre)
    assert (x, y) == pytest.approx((0, 0), abs=1e-9) and depth > 0
    for corner in [(a, b, c) for a in (lo[0], hi[0]) for b in (lo[1], hi[1]) for c in (lo[2], hi[2])]:
        x, y, depth = project(cam, corner)
        assert abs(x) <= 1 / 1.1 + 1e-9 and abs(y) <= 1 / 1.1 + 1e-9 and depth > cam.near, corner
    back, up = cam.to_world[:3, 2], cam.to_world[:3, 1]
    if up_axis == "Y":  # usdview: from +Z, Y up
        assert np.allclose(back, [0, 0, 1]) and np.allclose(up, [0, 1, 0])
    else:  # from -Y, Z up
        assert np.allclose(back, [0, -1, 0]) and np.allclose(up, [0, 0, 1])
    assert cam.tan_half_y == pytest.approx(math.tan(math.radians(30)))
    assert cam.resolution == (640, 467)  # the loader's 640 wide at UsdGeomCamera's fallback aperture aspect
    warning, = [w for w in scene.warnings if "no camera" in w]
    assert f"({lo[0]}, {lo[1]}, {lo[2]}) to ({hi[0]}, {hi[1]}, {hi[2]})" in warning
    assert "--camera PRIM" in warning and "default and render" in warning


@pytest.mark.parametrize("up_axis", ["Y", "Z"])
def test_no_camera_distance_is_usdviews_for_flat_bounds(tmp_path, up_axis):
    """A square facing the camera: usdview's frameSelection distance, size x 1.1 / 2 / atan(radians(30))."""
    stage = new_stage(tmp_path, camera=False)
    UsdGeom.SetStageUpAxis(stage, up_axis)
    quad = centred_quad(stage, "/W/Q", (1, 2, 0), 3.0)
    if up_axis == "Z":  # stand it up to face -Y, where a Z-up free camera looks from
        UsdGeom.Xformable(quad).AddRotateXOp().Set(90.0)
    scene = load(stage)
    centre = (1, 2, 0) if up_axis == "Y" else (1, 0, 2)
    distance = np.linalg.norm(scene.camera.to_world[:3, 3] - centre)
    assert distance == pytest.approx(3.0 * 1.1 * 0.5 / math.atan(math.radians(30)), rel=1e-9)
    assert scene.camera.focus_distance == pytest.approx(distance)


def test_render_settings_resolution_still_applies_to_the_free_camera(tmp_path):
    from pxr import UsdRender

    stage = new_stage(tmp_path, camera=False)
    add_quad(stage, "/W/Q")
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(200, 100))
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")
    assert load(stage).camera.resolution == (200, 100)


def test_no_camera_and_nothing_to_frame_is_an_error_but_a_lights_only_stage_is_framed(tmp_path):
    stage = new_stage(tmp_path, camera=False)
    with pytest.raises(SceneError, match=r"scene\.usda: no camera, and nothing to frame"):
        load(stage)
    UsdLux.DomeLight.Define(stage, "/W/Sky")  # a light without bounds: usdview's default box, -10..10
    scene = load(stage)
    assert "(-10, -10, -10) to (10, 10, 10)" in "\n".join(scene.warnings)
    assert project(scene.camera, (0, 0, 0))[:2] == pytest.approx((0, 0), abs=1e-9)


# --- a camera named by the caller ------------------------------------------------------------------------------
def two_camera_stage(tmp_path) -> str:
    """/W/Cam sees a red emitter, /W/Other (100 units along x) a green one."""
    stage = new_stage(tmp_path)
    other = UsdGeom.Camera.Define(stage, "/W/Other")
    UsdGeom.Xformable(other).AddTranslateOp().Set(Gf.Vec3d(100, 0, 0))
    for name, x, colour in (("Red", 0, (1.0, 0.0, 0.0)), ("Green", 100, (0.0, 1.0, 0.0))):
        bind(centred_quad(stage, f"/W/{name}", (x, 0, -5), 20.0),
             preview_material(stage, f"/W/Looks/{name}", diffuseColor=(0.0, 0.0, 0.0), emissiveColor=colour))
    stage.GetRootLayer().Save()
    return stage.GetRootLayer().realPath


def test_camera_option_picks_the_named_camera(tmp_path):
    path = two_camera_stage(tmp_path)
    common = ["--spp", "1", "--resolution", "8x6", "--actors", "1", "--max-depth", "1"]
    assert main(["render", path, "-o", str(tmp_path / "default.exr"), *common]) == 0
    assert main(["render", path, "-o", str(tmp_path / "other.exr"), "--camera", "/W/Other", *common]) == 0
    default, other = read_exr(tmp_path / "default.exr")[0], read_exr(tmp_path / "other.exr")[0]
    assert default[..., 0].min() > 0.9 and default[..., 1].max() < 0.1  # the first camera: red
    assert other[..., 1].min() > 0.9 and other[..., 0].max() < 0.1  # the named one: green
    assert np.allclose(load_usd(path, camera="/W/Other").camera.to_world[:3, 3], [100, 0, 0])


def test_a_path_that_is_not_a_camera_lists_the_cameras(tmp_path, capsys):
    path = two_camera_stage(tmp_path)
    assert main(["render", path, "-o", str(tmp_path / "x.exr"), "--camera", "/W/Nope", "--spp", "1"]) == 2
    err = capsys.readouterr().err.strip()
    assert "'/W/Nope' is not a prim of the stage" in err and "its cameras are /W/Cam, /W/Other" in err
    assert "\n" not in err and not (tmp_path / "x.exr").exists()
    with pytest.raises(SceneError, match=r"scene\.usda: camera '/W/Red' is a Mesh, not a Camera; its cameras are "
                                         r"/W/Cam, /W/Other"):
        load_usd(path, camera="/W/Red")


# --- payloads and variants -------------------------------------------------------------------------------------
def test_payloads_are_loaded(tmp_path):
    asset = new_stage(tmp_path, "asset.usda", camera=False)
    add_quad(asset, "/W/Q", size=2.0)
    asset.SetDefaultPrim(asset.GetPrimAtPath("/W"))
    asset.GetRootLayer().Save()
    stage = new_stage(tmp_path)
    thing = UsdGeom.Xform.Define(stage, "/W/Thing")
    thing.AddTranslateOp().Set(Gf.Vec3d(5, 0, 0))
    thing.GetPrim().GetPayloads().AddPayload("./asset.usda")
    scene = load(stage)
    assert len(scene.triangles) == 2 and areas(scene.triangles).sum() == pytest.approx(4.0)
    assert scene.triangles[..., 0].min() == pytest.approx(5.0)
    unloaded = Usd.Stage.Open(stage.GetRootLayer().realPath, Usd.Stage.LoadNone)  # it is a payload: unloaded,
    with pytest.raises(SceneError, match="no triangles"):  # nothing is left
        load_stage(unloaded, "unloaded")


def test_the_authored_variant_selection_decides_the_geometry(tmp_path):
    stage = new_stage(tmp_path)
    thing = UsdGeom.Xform.Define(stage, "/W/Thing").GetPrim()
    sizes = thing.GetVariantSets().AddVariantSet("size")
    for name, size in (("small", 1.0), ("big", 3.0)):
        sizes.AddVariant(name)
        sizes.SetVariantSelection(name)
        with sizes.GetVariantEditContext():
            add_quad(stage, f"/W/Thing/{name.title()}", size)
    sizes.SetVariantSelection("big")
    scene = load(stage)
    assert len(scene.triangles) == 2 and areas(scene.triangles).sum() == pytest.approx(9.0)
    text = (tmp_path / "scene.usda").read_text()
    assert text.count('string size = "big"') == 1
    switched = tmp_path / "switched.usda"
    switched.write_text(text.replace('string size = "big"', 'string size = "small"'))
    scene = load_usd(switched)
    assert len(scene.triangles) == 2 and areas(scene.triangles).sum() == pytest.approx(1.0)


# --- materials that are not UsdPreviewSurface ------------------------------------------------------------------
@pytest.mark.parametrize("context, shader_id", [("mtlx", "ND_standard_surface_surfaceshader"),
                                                (None, "arnold:standard_surface")])
def test_other_surfaces_warn_once_and_use_display_color(tmp_path, context, shader_id):
    stage = new_stage(tmp_path)
    material = UsdShade.Material.Define(stage, "/W/Looks/Other")
    shader = UsdShade.Shader.Define(stage, "/W/Looks/Other/Surface")
    shader.CreateIdAttr(shader_id)
    shader.CreateInput("base_color", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(0.9, 0.9, 0.9))
    output = shader.CreateOutput("out", Sdf.ValueTypeNames.Token)
    material.CreateSurfaceOutput(context or UsdShade.Tokens.universalRenderContext).ConnectToSource(output)
    red = centred_quad(stage, "/W/Red", (0, 0, -5), 20.0)
    red.CreateDisplayColorAttr([Gf.Vec3f(0.8, 0.1, 0.1)])
    plain = centred_quad(stage, "/W/Plain", (0, 0, -50), 1.0)
    for mesh in (red, plain):
        bind(mesh, material)
    scene = load(stage)
    warnings = own_warnings(scene)
    assert len(warnings) == 1, warnings
    assert "/W/Looks/Other" in warnings[0] and repr(shader_id) in warnings[0]
    if context:
        assert "outputs:mtlx:surface" in warnings[0]
    colors = scene.base_color[scene.material_ids]
    assert np.allclose(colors[:2], [0.8, 0.1, 0.1]) and np.allclose(colors[2:], 0.18)
    if context:  # and it renders so: the albedo pass of the view, which the red quad fills
        out = tmp_path / "out.exr"
        assert main(["render", stage.GetRootLayer().realPath, "-o", str(out), "--spp", "1", "--resolution", "8x6",
                     "--actors", "1", "--max-depth", "1", "--passes"]) == 0
        import OpenEXR

        with OpenEXR.File(str(out), separate_channels=True) as exr:
            albedo = np.stack([np.array(exr.channels()[f"albedo.{c}"].pixels) for c in "RGB"], axis=-1)
        assert (albedo[..., 0] > 4 * albedo[..., 1]).all() and albedo[..., 0].min() > 0.5
