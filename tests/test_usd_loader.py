"""USD loading: geometry, transforms, instancing, materials, lights, camera, invalid input, and the scene scripts."""
from __future__ import annotations

import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdShade

from troupe.backend.scene.scene_data import DISK, DISTANT, DOME, RECT, SPHERE, SceneData
from troupe.backend.scene.usd_loader import SceneError, load_stage, load_usd
from troupe.scenes import analytic, cornell
from troupe.scenes.catalog import scene_path, transformed_copy

CORNELL_SRC = cornell.DEFAULT_SRC


# --- helpers -------------------------------------------------------------------------------------------------
def new_stage(tmp_path: Path, name: str = "scene.usda", camera: bool = True) -> Usd.Stage:
    stage = Usd.Stage.CreateNew(str(tmp_path / name))
    UsdGeom.Xform.Define(stage, "/W")
    if camera:
        UsdGeom.Camera.Define(stage, "/W/Cam")
    return stage


def add_mesh(stage, path, points, counts, indices, **attrs) -> UsdGeom.Mesh:
    mesh = UsdGeom.Mesh.Define(stage, path)
    mesh.CreatePointsAttr([Gf.Vec3f(*map(float, p)) for p in points])
    mesh.CreateFaceVertexCountsAttr(counts)
    mesh.CreateFaceVertexIndicesAttr(indices)
    for name, value in attrs.items():
        mesh.GetPrim().GetAttribute(name).Set(value)
    return mesh


def add_quad(stage, path, size=1.0) -> UsdGeom.Mesh:
    s = size
    return add_mesh(stage, path, [(0, 0, 0), (s, 0, 0), (s, s, 0), (0, s, 0)], [4], [0, 1, 2, 3])


def own_warnings(scene: SceneData) -> list[str]:
    """The scene's warnings but the one that a stage without lights gets (a default light, test_default_light)."""
    return [w for w in scene.warnings if not w.startswith("no lights in the stage")]


def load(stage: Usd.Stage) -> SceneData:
    stage.GetRootLayer().Save()
    return load_usd(stage.GetRootLayer().realPath)


def areas(tris: np.ndarray) -> np.ndarray:
    t = tris.astype(np.float64)
    return 0.5 * np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1)


def front_normals(tris: np.ndarray) -> np.ndarray:
    t = tris.astype(np.float64)
    n = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    return n / np.linalg.norm(n, axis=1, keepdims=True)


def preview_material(stage, path, **inputs) -> UsdShade.Material:
    material = UsdShade.Material.Define(stage, path)
    shader = UsdShade.Shader.Define(stage, path + "/Surface")
    shader.CreateIdAttr("UsdPreviewSurface")
    types = {"useSpecularWorkflow": Sdf.ValueTypeNames.Int}
    for name, value in inputs.items():
        value_type = types.get(name, Sdf.ValueTypeNames.Color3f if isinstance(value, tuple)
                               else Sdf.ValueTypeNames.Float)
        shader.CreateInput(name, value_type).Set(value)
    material.CreateSurfaceOutput().ConnectToSource(shader.ConnectableAPI(), "surface")
    return material


# --- geometry --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("sides", [3, 4, 5, 6])
def test_polygons_are_triangulated_with_their_area(tmp_path, sides):
    stage = new_stage(tmp_path)
    angles = 2 * np.pi * np.arange(sides) / sides
    radius = 2.0
    points = np.stack([radius * np.cos(angles), radius * np.sin(angles), np.zeros(sides)], axis=1)
    add_mesh(stage, "/W/Poly", points, [sides], list(range(sides)))
    scene = load(stage)
    assert len(scene.triangles) == sides - 2
    expected = sides / 2 * radius ** 2 * math.sin(2 * math.pi / sides)
    assert areas(scene.triangles).sum() == pytest.approx(expected, rel=1e-6)
    assert np.allclose(front_normals(scene.triangles), [0, 0, 1], atol=1e-6)
    assert scene.triangles.dtype == np.float32 and scene.normals.shape == (sides - 2, 3, 3)


def test_mixed_polygon_sizes_in_one_mesh(tmp_path):
    stage = new_stage(tmp_path)
    points = [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (3, 0, 0), (3, 1, 0), (2.5, 1.5, 0), (2, 1, 0)]
    add_mesh(stage, "/W/M", points, [4, 5], [0, 1, 2, 3, 4, 5, 6, 7, 8])
    scene = load(stage)
    assert len(scene.triangles) == 2 + 3
    assert areas(scene.triangles).sum() == pytest.approx(1.0 + 1.25, rel=1e-6)


def test_nested_transforms_scale_and_rotate(tmp_path):
    stage = new_stage(tmp_path)
    parent = UsdGeom.Xform.Define(stage, "/W/Parent")
    parent.AddTranslateOp().Set(Gf.Vec3d(10, 0, 0))
    parent.AddRotateZOp().Set(90.0)
    child = UsdGeom.Xform.Define(stage, "/W/Parent/Child")
    child.AddScaleOp().Set(Gf.Vec3f(2, 3, 1))
    add_mesh(stage, "/W/Parent/Child/Tri", [(1, 0, 0), (0, 1, 0), (0, 0, 1)], [3], [0, 1, 2])
    scene = load(stage)
    # scale (2,3,1), then rotate z by 90 (x -> y, y -> -x), then translate x by 10
    expected = np.array([[10, 2, 0], [7, 0, 0], [10, 0, 1]], dtype=np.float64)
    assert np.allclose(scene.triangles[0], expected, atol=1e-5)


def test_normals_use_the_inverse_transpose(tmp_path):
    stage = new_stage(tmp_path)
    xform = UsdGeom.Xform.Define(stage, "/W/S")
    xform.AddScaleOp().Set(Gf.Vec3f(1, 4, 1))
    mesh = add_mesh(stage, "/W/S/Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    n = np.array([1.0, 1.0, 0.0]) / math.sqrt(2)
    mesh.CreateNormalsAttr([Gf.Vec3f(*n)] * 3)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    scene = load(stage)
    expected = np.array([1.0, 0.25, 0.0]) / np.linalg.norm([1.0, 0.25, 0.0])
    assert np.allclose(scene.normals[0], expected, atol=1e-6)


@pytest.mark.parametrize("interpolation, values, expected_first_triangle", [
    ("uniform", [(0, 0, 1), (0, 1, 0)], [(0, 0, 1)] * 3),
    ("faceVarying", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 0, 0), (0, 1, 0), (0, 0, 1)],
     [(1, 0, 0), (0, 1, 0), (0, 0, 1)]),
    ("vertex", [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 0, 0)], [(1, 0, 0), (0, 1, 0), (0, 0, 1)]),
    ("constant", [(0, 1, 0)], [(0, 1, 0)] * 3),
])
def test_normal_interpolations(tmp_path, interpolation, values, expected_first_triangle):
    stage = new_stage(tmp_path)
    mesh = add_mesh(stage, "/W/M", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (1, 1, 0)], [3, 3], [0, 1, 2, 1, 3, 2])
    primvar = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("normals", Sdf.ValueTypeNames.Normal3fArray, interpolation)
    primvar.Set([Gf.Vec3f(*v) for v in values])
    scene = load(stage)
    assert np.allclose(scene.normals[0], expected_first_triangle, atol=1e-6)


def test_flat_normals_without_authored_normals(tmp_path):
    stage = new_stage(tmp_path)
    add_mesh(stage, "/W/M", [(0, 0, 0), (0, 0, 1), (0, 1, 0)], [3], [0, 1, 2])
    scene = load(stage)
    assert np.allclose(scene.normals[0], [(-1, 0, 0)] * 3)


def test_left_handed_orientation_flips_the_winding(tmp_path):
    stage = new_stage(tmp_path)
    add_mesh(stage, "/W/R", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    add_mesh(stage, "/W/L", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2], orientation="leftHanded")
    scene = load(stage)
    assert np.allclose(front_normals(scene.triangles), [[0, 0, 1], [0, 0, -1]])
    assert np.allclose(scene.normals[1], [(0, 0, -1)] * 3)


def test_mirroring_transform_keeps_the_front_face_outward(tmp_path):
    stage = new_stage(tmp_path)
    mirror = UsdGeom.Xform.Define(stage, "/W/Mirror")
    mirror.AddScaleOp().Set(Gf.Vec3f(1, 1, -1))
    mesh = add_mesh(stage, "/W/Mirror/Tri", [(0, 0, 1), (1, 0, 1), (0, 1, 1)], [3], [0, 1, 2])
    mesh.CreateNormalsAttr([Gf.Vec3f(0, 0, 1)] * 3)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    scene = load(stage)
    # The surface faced +z, away from the origin; mirrored it sits at z = -1 and must face -z.
    assert np.allclose(front_normals(scene.triangles), [[0, 0, -1]])
    assert np.allclose(scene.normals[0], [(0, 0, -1)] * 3)


def test_invisible_and_guide_prims_are_skipped(tmp_path):
    stage = new_stage(tmp_path)
    add_quad(stage, "/W/Shown")
    hidden = UsdGeom.Xform.Define(stage, "/W/Hidden")
    hidden.CreateVisibilityAttr(UsdGeom.Tokens.invisible)
    add_quad(stage, "/W/Hidden/Q")
    add_quad(stage, "/W/Guide").CreatePurposeAttr(UsdGeom.Tokens.guide)
    add_quad(stage, "/W/Proxy").CreatePurposeAttr(UsdGeom.Tokens.proxy)
    add_quad(stage, "/W/Render").CreatePurposeAttr(UsdGeom.Tokens.render)
    scene = load(stage)
    assert len(scene.triangles) == 4


# --- instancing ----------------------------------------------------------------------------------------------
def test_instanceable_references_are_expanded(tmp_path):
    proto_stage = new_stage(tmp_path, "proto.usda", camera=False)
    add_quad(proto_stage, "/W/Q")
    proto_stage.SetDefaultPrim(proto_stage.GetPrimAtPath("/W"))
    proto_stage.GetRootLayer().Save()
    stage = new_stage(tmp_path)
    for i, x in enumerate((0.0, 5.0, 10.0)):
        inst = UsdGeom.Xform.Define(stage, f"/W/I{i}")
        inst.AddTranslateOp().Set(Gf.Vec3d(x, 0, 0))
        inst.GetPrim().GetReferences().AddReference("proto.usda")
        inst.GetPrim().SetInstanceable(True)
    scene = load(stage)
    assert len(scene.triangles) == 6
    lows = sorted(scene.triangles.reshape(-1, 3)[:, 0].reshape(3, -1).min(axis=1))
    assert lows == pytest.approx([0.0, 5.0, 10.0])


def test_point_instancer_positions_masks_and_prototype_transforms(tmp_path):
    stage = new_stage(tmp_path)
    instancer = UsdGeom.PointInstancer.Define(stage, "/W/Scatter")
    instancer.AddTranslateOp().Set(Gf.Vec3d(0, 100, 0))
    quad_root = UsdGeom.Xform.Define(stage, "/W/Scatter/Protos/Quad")
    quad_root.AddTranslateOp().Set(Gf.Vec3d(0, 0, 7))  # the prototype root's own transform applies too
    add_quad(stage, "/W/Scatter/Protos/Quad/Mesh")
    add_mesh(stage, "/W/Scatter/Protos/Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    instancer.CreatePrototypesRel().SetTargets(["/W/Scatter/Protos/Quad", "/W/Scatter/Protos/Tri"])
    instancer.CreateProtoIndicesAttr([0, 1, 0, 1])
    instancer.CreatePositionsAttr([(1, 0, 0), (2, 0, 0), (3, 0, 0), (4, 0, 0)])
    instancer.CreateIdsAttr([10, 11, 12, 13])
    instancer.CreateInvisibleIdsAttr([12])
    scene = load(stage)
    assert len(scene.triangles) == 2 + 1 + 1  # a quad, a triangle, (hidden quad), a triangle
    corners = scene.triangles.reshape(-1, 3)
    assert corners[:, 1].min() == pytest.approx(100.0)
    origins = {tuple(np.round(t.min(axis=0), 4)) for t in scene.triangles}
    assert origins == {(1.0, 100.0, 7.0), (2.0, 100.0, 0.0), (4.0, 100.0, 0.0)}


def test_nested_point_instancers_multiply(tmp_path):
    stage = new_stage(tmp_path)
    outer = UsdGeom.PointInstancer.Define(stage, "/W/Outer")
    inner = UsdGeom.PointInstancer.Define(stage, "/W/Outer/Protos/Inner")
    add_mesh(stage, "/W/Outer/Protos/Inner/Protos/Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    inner.CreatePrototypesRel().SetTargets(["/W/Outer/Protos/Inner/Protos/Tri"])
    inner.CreateProtoIndicesAttr([0, 0])
    inner.CreatePositionsAttr([(0, 0, 0), (0, 0, 1)])
    outer.CreatePrototypesRel().SetTargets(["/W/Outer/Protos/Inner"])
    outer.CreateProtoIndicesAttr([0, 0, 0])
    outer.CreatePositionsAttr([(0, 0, 0), (10, 0, 0), (20, 0, 0)])
    scene = load(stage)
    origins = {tuple(np.round(t.min(axis=0), 4)) for t in scene.triangles}
    assert origins == {(x, 0.0, z) for x in (0.0, 10.0, 20.0) for z in (0.0, 1.0)}


def test_point_instancer_with_bad_proto_indices_names_the_prim(tmp_path):
    stage = new_stage(tmp_path)
    instancer = UsdGeom.PointInstancer.Define(stage, "/W/Bad")
    add_quad(stage, "/W/Bad/P")
    instancer.CreatePrototypesRel().SetTargets(["/W/Bad/P"])
    instancer.CreateProtoIndicesAttr([0, 3])
    instancer.CreatePositionsAttr([(0, 0, 0), (1, 0, 0)])
    with pytest.raises(SceneError, match="/W/Bad"):
        load(stage)


# --- materials -----------------------------------------------------------------------------------------------
def test_material_binding_and_geom_subsets(tmp_path):
    stage = new_stage(tmp_path)
    mesh = add_mesh(stage, "/W/M", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)],
                    [4, 4], [0, 1, 2, 3, 1, 4, 5, 2])
    red = preview_material(stage, "/W/Looks/Red", diffuseColor=(1.0, 0.0, 0.0))
    blue = preview_material(stage, "/W/Looks/Blue", diffuseColor=(0.0, 0.0, 1.0), metallic=0.75, roughness=0.2,
                            ior=2.0)
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(red)
    subset = UsdGeom.Subset.CreateGeomSubset(mesh, "right", UsdGeom.Tokens.face, [1],
                                             UsdShade.Tokens.materialBind)
    UsdShade.MaterialBindingAPI.Apply(subset.GetPrim()).Bind(blue)
    scene = load(stage)
    colors = scene.base_color[scene.material_ids]
    assert np.allclose(colors[:2], [1, 0, 0]) and np.allclose(colors[2:], [0, 0, 1])
    b = scene.material_names.index("/W/Looks/Blue")
    assert scene.metallic[b] == pytest.approx(0.75) and scene.roughness[b] == pytest.approx(0.2)
    assert np.allclose(scene.specular_f0[b], (1.0 / 3.0) ** 2)
    r = scene.material_names.index("/W/Looks/Red")
    assert np.allclose(scene.specular_f0[r], 0.04) and scene.roughness[r] == pytest.approx(0.5)


def test_specular_workflow_uses_specular_color_and_ignores_metallic(tmp_path):
    stage = new_stage(tmp_path)
    mesh = add_quad(stage, "/W/Q")
    material = preview_material(stage, "/W/Looks/Spec", useSpecularWorkflow=1, specularColor=(0.2, 0.3, 0.4),
                                metallic=1.0, emissiveColor=(5.0, 6.0, 7.0))
    UsdShade.MaterialBindingAPI.Apply(mesh.GetPrim()).Bind(material)
    scene = load(stage)
    assert np.allclose(scene.specular_f0[0], [0.2, 0.3, 0.4]) and scene.metallic[0] == 0.0
    assert np.allclose(scene.emission[0], [5, 6, 7])


def test_unbound_meshes_use_display_color_or_default_grey(tmp_path):
    stage = new_stage(tmp_path)
    add_quad(stage, "/W/Plain")
    colored = add_quad(stage, "/W/Colored")
    colored.CreateDisplayColorAttr([Gf.Vec3f(0.1, 0.2, 0.3)])
    scene = load(stage)
    colors = scene.base_color[scene.material_ids]
    assert np.allclose(colors[:2], 0.18) and np.allclose(colors[2:], [0.1, 0.2, 0.3])
    assert own_warnings(scene) == []


def test_unsupported_shading_gives_one_warning_each_by_name(tmp_path):
    stage = new_stage(tmp_path)
    material = preview_material(stage, "/W/Looks/Glassy", diffuseColor=(0.5, 0.5, 0.5), opacity=0.5,
                                opacityThreshold=0.5, clearcoat=1.0)
    texture = UsdShade.Shader.Define(stage, "/W/Looks/Glassy/Tex")
    texture.CreateIdAttr("UsdUVTexture")
    texture.CreateOutput("rgb", Sdf.ValueTypeNames.Float3)
    surface = UsdShade.Shader(stage.GetPrimAtPath("/W/Looks/Glassy/Surface"))
    surface.GetInput("diffuseColor").ConnectToSource(texture.ConnectableAPI(), "rgb")
    other = UsdShade.Material.Define(stage, "/W/Looks/Other")
    other_shader = UsdShade.Shader.Define(stage, "/W/Looks/Other/S")
    other_shader.CreateIdAttr("ND_standard_surface_surfaceshader")
    other.CreateSurfaceOutput().ConnectToSource(other_shader.ConnectableAPI(), "surface")
    for name, mat in (("A", material), ("B", other)):
        UsdShade.MaterialBindingAPI.Apply(add_quad(stage, f"/W/{name}").GetPrim()).Bind(mat)
    add_quad(stage, "/W/C").GetPrim()  # a second user of Glassy must not repeat its warnings
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath("/W/C")).Bind(material)
    scene = load(stage)
    assert len(own_warnings(scene)) == 3, scene.warnings
    text = "\n".join(own_warnings(scene))
    for expected in ("Glassy: /W/Looks/Glassy/Tex has no file", "Glassy: clearcoat",
                     "/W/Looks/Other: shader /W/Looks/Other/S"):
        assert expected in text
    assert np.allclose(scene.base_color[scene.material_names.index("/W/Looks/Glassy")], 0.5)
    # Opacity at its cut-out threshold is not below it: solid, and no glass.
    assert scene.transmission is None and scene.material_textures is None


# --- lights --------------------------------------------------------------------------------------------------
def light_scene(tmp_path, define) -> SceneData:
    stage = new_stage(tmp_path)
    define(stage)
    return load(stage)


def test_rect_light_size_from_non_uniform_scale_normalize_and_exposure(tmp_path):
    def define(stage):
        light = UsdLux.RectLight.Define(stage, "/W/Rect")
        light.CreateWidthAttr(1.0)
        light.CreateHeightAttr(2.0)
        light.CreateColorAttr(Gf.Vec3f(1.0, 0.5, 0.25))
        light.CreateIntensityAttr(12.0)
        light.CreateExposureAttr(1.0)
        light.CreateNormalizeAttr(True)
        xform = UsdGeom.Xformable(light)
        xform.AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
        xform.AddRotateXOp().Set(90.0)
        xform.AddScaleOp().Set(Gf.Vec3f(2, 3, 1))
    scene = light_scene(tmp_path, define)
    assert scene.light_kind.tolist() == [RECT]
    assert np.allclose(scene.light_size[0], [2.0, 6.0])
    # 12 x 2^1, over the world-space area 2 x 6
    assert np.allclose(scene.light_radiance[0], np.array([1.0, 0.5, 0.25]) * 24.0 / 12.0)
    m = scene.light_to_world[0]
    assert np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3)) and np.allclose(m[:3, 3], [1, 2, 3])
    assert np.allclose(m[:3, :3] @ [0, 0, -1], [0, 1, 0], atol=1e-9)  # rotateX 90 turns -Z into +Y


def test_disk_sphere_and_point_lights(tmp_path):
    def define(stage):
        disk = UsdLux.DiskLight.Define(stage, "/W/Disk")
        disk.CreateRadiusAttr(0.5)
        disk.CreateIntensityAttr(3.0)
        UsdGeom.Xformable(disk).AddScaleOp().Set(Gf.Vec3f(2, 2, 2))
        sphere = UsdLux.SphereLight.Define(stage, "/W/Sphere")
        sphere.CreateRadiusAttr(2.0)
        sphere.CreateIntensityAttr(5.0)
        sphere.CreateNormalizeAttr(True)
        point = UsdLux.SphereLight.Define(stage, "/W/Point")
        point.CreateRadiusAttr(0.5)
        point.CreateTreatAsPointAttr(True)
        point.CreateIntensityAttr(8.0)
        zero = UsdLux.SphereLight.Define(stage, "/W/Zero")
        zero.CreateRadiusAttr(0.0)
        zero.CreateIntensityAttr(9.0)
    scene = light_scene(tmp_path, define)
    assert scene.light_kind.tolist() == [DISK, SPHERE, SPHERE, SPHERE]
    assert np.allclose(scene.light_size[:, 0], [1.0, 2.0, 0.0, 0.0])
    assert np.allclose(scene.light_radiance[:, 0], [3.0, 5.0 / (4 * math.pi * 4.0), 8.0 * math.pi * 0.25, 9.0])


def test_distant_and_dome_lights(tmp_path):
    def define(stage):
        sun = UsdLux.DistantLight.Define(stage, "/W/Sun")
        sun.CreateIntensityAttr(1000.0)
        sun.CreateAngleAttr(2.0)
        sun.CreateNormalizeAttr(True)
        raw = UsdLux.DistantLight.Define(stage, "/W/Raw")
        raw.CreateIntensityAttr(1000.0)
        raw.CreateAngleAttr(2.0)
        dome = UsdLux.DomeLight.Define(stage, "/W/Sky")
        dome.CreateColorAttr(Gf.Vec3f(0.5, 0.6, 0.7))
        dome.CreateIntensityAttr(2.0)
    scene = light_scene(tmp_path, define)
    assert scene.light_kind.tolist() == [DISTANT, DISTANT, DOME]
    # unnormalized: a disk of radiance 1000 and half angle 1 degree, cosine-weighted over its cone
    assert np.allclose(scene.light_radiance[:2, 0], [1000.0, 1000.0 * math.pi * math.sin(math.radians(1.0)) ** 2],
                       rtol=1e-6)
    assert scene.light_size[0, 0] == pytest.approx(math.radians(1.0))
    assert np.allclose(scene.light_radiance[2], [1.0, 1.2, 1.4])
    assert scene.light_size[2, 0] == 0.0 and scene.light_environment is None  # a dome of constant colour
    assert scene.warnings == []


def test_color_temperature(tmp_path):
    def define(stage):
        for name, kelvin in (("Neutral", 6500.0), ("Warm", 3000.0)):
            light = UsdLux.SphereLight.Define(stage, f"/W/{name}")
            light.CreateEnableColorTemperatureAttr(True)
            light.CreateColorTemperatureAttr(kelvin)
    scene = light_scene(tmp_path, define)
    assert np.allclose(scene.light_radiance[0], 1.0, atol=1e-5)
    assert scene.light_radiance[1, 0] > 1.0 > scene.light_radiance[1, 2]


def test_a_lights_only_scene_is_not_empty(tmp_path):
    scene = light_scene(tmp_path, lambda stage: UsdLux.DomeLight.Define(stage, "/W/Sky"))
    assert len(scene.triangles) == 0 and scene.light_kind.tolist() == [DOME]


# --- camera and stage metrics --------------------------------------------------------------------------------
def test_camera_fields_and_derived_resolution(tmp_path):
    stage = new_stage(tmp_path, camera=False)
    add_quad(stage, "/W/Q")
    UsdGeom.SetStageMetersPerUnit(stage, 0.001)
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    camera = UsdGeom.Camera.Define(stage, "/W/Cam")
    camera.CreateFocalLengthAttr(50.0)
    camera.CreateHorizontalApertureAttr(36.0)
    camera.CreateVerticalApertureAttr(24.0)
    camera.CreateHorizontalApertureOffsetAttr(5.0)
    camera.CreateVerticalApertureOffsetAttr(-2.5)
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.5, 500.0))
    camera.CreateFStopAttr(2.0)
    camera.CreateFocusDistanceAttr(10.0)
    UsdGeom.Xformable(camera).AddTranslateOp().Set(Gf.Vec3d(1, 2, 3))
    scene = load(stage)
    cam = scene.camera
    assert (cam.tan_half_x, cam.tan_half_y) == pytest.approx((0.36, 0.24))
    assert (cam.shift_x, cam.shift_y) == pytest.approx((0.1, -0.05))
    assert (cam.near, cam.far) == pytest.approx((0.5, 500.0))
    assert cam.lens_radius == pytest.approx(50.0 * 0.1 / 2.0 / 2.0)  # focal length in tenths of a unit
    assert cam.focus_distance == pytest.approx(10.0)
    assert cam.resolution == (640, 427)
    assert np.allclose(cam.to_world[:3, 3], [1, 2, 3])
    assert scene.meters_per_unit == pytest.approx(0.001) and scene.up_axis == "Z"


def test_render_settings_choose_the_camera_and_resolution(tmp_path):
    stage = new_stage(tmp_path)  # /W/Cam comes first in traversal
    add_quad(stage, "/W/Q")
    second = UsdGeom.Camera.Define(stage, "/W/Second")
    UsdGeom.Xformable(second).AddTranslateOp().Set(Gf.Vec3d(0, 0, 9))
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(300, 200))
    settings.CreateCameraRel().SetTargets(["/W/Second"])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")
    scene = load(stage)
    assert scene.camera.resolution == (300, 200)
    assert np.allclose(scene.camera.to_world[:3, 3], [0, 0, 9])


def test_default_metrics_are_recorded(tmp_path):
    stage = new_stage(tmp_path)
    add_quad(stage, "/W/Q")
    scene = load(stage)
    assert scene.meters_per_unit == pytest.approx(0.01) and scene.up_axis == "Y"


# --- warnings and invalid input ------------------------------------------------------------------------------
def test_unsupported_prim_gives_exactly_one_warning_naming_it(tmp_path, caplog):
    stage = new_stage(tmp_path)
    add_quad(stage, "/W/Q")
    curves = UsdGeom.BasisCurves.Define(stage, "/W/Hair")
    curves.CreatePointsAttr([(0, 0, 0), (0, 1, 0), (0, 2, 0), (0, 3, 0)])
    curves.CreateCurveVertexCountsAttr([4])
    UsdGeom.Points.Define(stage, "/W/Dust")
    UsdLux.CylinderLight.Define(stage, "/W/Tube")
    UsdLux.LightAPI.Apply(add_quad(stage, "/W/Glowing").GetPrim())
    scene = load(stage)
    hair = [w for w in scene.warnings if "/W/Hair" in w]
    assert len(hair) == 1 and "BasisCurves" in hair[0]
    for name in ("/W/Dust", "/W/Tube", "/W/Glowing"):
        assert sum(name in w for w in scene.warnings) == 1, scene.warnings
    assert len(scene.warnings) == 4 and len(scene.triangles) == 4 and len(scene.light_kind) == 0
    assert any("/W/Hair" in r.getMessage() for r in caplog.records)


def test_nan_points_drop_their_triangles_with_a_counted_warning(tmp_path):
    stage = new_stage(tmp_path)
    nan = float("nan")
    add_mesh(stage, "/W/Broken", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (nan, 0, 0), (2, 0, 0)],
             [3, 3, 3, 3], [0, 1, 2, 0, 2, 3, 1, 4, 2, 4, 5, 2])
    scene = load(stage)
    assert len(scene.triangles) == 2 and np.isfinite(scene.triangles).all() and np.isfinite(scene.normals).all()
    assert any(re.search(r"/W/Broken: 2 triangles with NaN/Inf", w) for w in scene.warnings), scene.warnings


def test_degenerate_triangles_are_dropped_with_a_counted_warning(tmp_path):
    stage = new_stage(tmp_path)
    add_mesh(stage, "/W/Thin", [(0, 0, 0), (1, 0, 0), (0, 1, 0), (2, 0, 0), (3, 0, 0)],
             [3, 3, 3], [0, 1, 2, 0, 1, 3, 2, 2, 4])  # collinear, and a repeated vertex
    scene = load(stage)
    assert len(scene.triangles) == 1
    assert any(re.search(r"/W/Thin: 2 degenerate", w) for w in scene.warnings), scene.warnings


def test_zero_normals_never_reach_the_scene(tmp_path):
    stage = new_stage(tmp_path)
    mesh = add_mesh(stage, "/W/M", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 2])
    mesh.CreateNormalsAttr([Gf.Vec3f(0, 0, 0)] * 3)
    mesh.SetNormalsInterpolation(UsdGeom.Tokens.vertex)
    scene = load(stage)
    assert np.allclose(scene.normals[0], [(0, 0, 1)] * 3)
    assert any("/W/M: 3 zero or non-finite normals" in w for w in scene.warnings)


def test_singular_transforms_are_skipped_with_a_warning(tmp_path):
    stage = new_stage(tmp_path)
    flat = UsdGeom.Xform.Define(stage, "/W/Flat")
    flat.AddScaleOp().Set(Gf.Vec3f(1, 1, 0))
    add_quad(stage, "/W/Flat/Q")
    UsdLux.RectLight.Define(stage, "/W/Flat/L")
    add_quad(stage, "/W/Kept")
    scene = load(stage)
    assert len(scene.triangles) == 2 and len(scene.light_kind) == 0
    assert sum("/W/Flat/" in w for w in scene.warnings) == 2, scene.warnings


def test_out_of_range_indices_name_the_file_and_prim(tmp_path):
    stage = new_stage(tmp_path)
    add_mesh(stage, "/W/Bad", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [3], [0, 1, 7])
    with pytest.raises(SceneError, match=r"scene\.usda: /W/Bad: faceVertexIndices holds 7"):
        load(stage)


def test_empty_scene_is_an_error(tmp_path):
    stage = new_stage(tmp_path)
    with pytest.raises(SceneError, match=r"scene\.usda: the scene has no triangles and no lights"):
        load(stage)


def test_unreadable_files_are_scene_errors(tmp_path):
    bad = tmp_path / "bad.usda"
    bad.write_text("#usda 1.0\ndef Mesh \"M\" {\n")
    with pytest.raises(SceneError, match="bad.usda"):
        load_usd(bad)
    with pytest.raises(SceneError, match="missing.usda"):
        load_usd(tmp_path / "missing.usda")


@pytest.mark.parametrize("suffix", [".usdc", ".usdz"])
def test_binary_and_packaged_files_load_alike(tmp_path, suffix):
    from pxr import UsdUtils

    source = analytic.write_rect_plane(tmp_path / "plane.usda")
    target = tmp_path / f"plane{suffix}"
    if suffix == ".usdz":
        assert UsdUtils.CreateNewUsdzPackage(Sdf.AssetPath(str(source)), str(target))
    else:
        Usd.Stage.Open(str(source)).Export(str(target))
    a, b = load_usd(source), load_usd(target)
    assert np.array_equal(a.triangles, b.triangles) and np.array_equal(a.light_radiance, b.light_radiance)
    assert a.camera.resolution == b.camera.resolution


def test_in_memory_stage_and_transport_round_trip():
    stage = Usd.Stage.CreateInMemory()
    add_quad(stage, "/Q")
    UsdGeom.Camera.Define(stage, "/Cam")
    UsdLux.RectLight.Define(stage, "/L")
    scene = load_stage(stage, "blender-export")
    again = SceneData.from_arrays(*scene.to_arrays())
    assert np.array_equal(again.triangles, scene.triangles) and again.camera.resolution == scene.camera.resolution


# --- project scenes ------------------------------------------------------------------------------------------
needs_cornell_src = pytest.mark.skipif(not (CORNELL_SRC / "cbox-rgb.xml").is_file(),
                                       reason="../shared/scenes-src/cornell is not available")


def _obj_points(path: Path) -> np.ndarray:
    return np.array([[float(v) for v in line.split()[1:4]] for line in path.read_text().splitlines()
                     if line.startswith("v ")])


@needs_cornell_src
def test_cornell_conversion(tmp_path):
    out = cornell.convert(CORNELL_SRC, tmp_path / "cornell.usda")
    stage = Usd.Stage.Open(str(out))
    assert sum(p.IsA(UsdGeom.Mesh) for p in stage.Traverse()) == len(list((CORNELL_SRC / "meshes").glob("*.obj")))
    scene = load_usd(out)
    assert scene.warnings == [] and scene.meters_per_unit == pytest.approx(0.001) and scene.up_axis == "Y"

    # the emitter's radiance and the luminaire's offset, read from the XML independently of the converter
    radiance = [float(v) for v in ET.parse(CORNELL_SRC / "cbox-rgb.xml").find(".//emitter/rgb").get("value")
                .split(",")]
    shapes = ET.parse(CORNELL_SRC / "fragments" / "shapes.xml").getroot()
    luminaire = next(s for s in shapes if "luminaire" in s.find("string").get("value"))
    dy = float(luminaire.find(".//translate").get("y"))
    emissive = np.flatnonzero(scene.emission.max(axis=1) > 0)
    assert len(emissive) == 1 and np.allclose(scene.emission[emissive[0]], radiance)
    light_tris = scene.triangles[scene.material_ids == emissive[0]]
    expected = _obj_points(CORNELL_SRC / "meshes" / "cbox_luminaire.obj") + [0.0, dy, 0.0]
    assert np.allclose(np.sort(np.unique(light_tris.reshape(-1, 3), axis=0), axis=0),
                       np.sort(expected, axis=0), atol=1e-4)
    assert np.allclose(front_normals(light_tris), [0, -1, 0], atol=1e-6)  # it shines down into the box
    assert not scene.double_sided.any()

    cam = scene.camera
    fov = math.degrees(2 * math.atan(min(cam.tan_half_x, cam.tan_half_y)))
    assert fov == pytest.approx(39.3077, abs=1e-4) and cam.tan_half_x == pytest.approx(cam.tan_half_y)
    assert np.allclose(cam.to_world[:3, 3], [278, 273, -800])
    assert np.allclose(cam.to_world[:3, :3] @ [0, 0, -1], [0, 0, 1]) and np.allclose(cam.to_world[:3, 1], [0, 1, 0])
    assert (cam.near, cam.far) == pytest.approx((10, 2800)) and cam.resolution == (256, 256)
    white = scene.material_names.index("/Cornell/Looks/white")
    assert np.allclose(scene.base_color[white], [0.885809, 0.698859, 0.666422]) and not scene.specular_f0.any()


@needs_cornell_src
@pytest.mark.parametrize("scale, translate", [(1e-3, (0, 0, 0)), (1e4, (0, 0, 0)), (1.0, (1e5, 1e5, 1e5))])
def test_transformed_copies_scale_triangles_and_camera(tmp_path, scale, translate):
    src = cornell.convert(CORNELL_SRC, tmp_path / "cornell.usda")
    base = load_usd(src)
    moved = load_usd(transformed_copy(src, tmp_path / "moved.usda", scale=scale, translate=translate))
    offset = np.array(translate, dtype=np.float64)
    magnitude = np.abs(base.triangles.astype(np.float64) * scale + offset).max()
    assert np.allclose(moved.triangles, base.triangles.astype(np.float64) * scale + offset,
                       rtol=0, atol=magnitude * 1e-6)
    assert np.allclose(moved.camera.to_world[:3, 3], base.camera.to_world[:3, 3] * scale + offset)
    assert np.allclose(moved.camera.to_world[:3, :3], base.camera.to_world[:3, :3])
    assert (moved.camera.near, moved.camera.far) == pytest.approx((base.camera.near * scale,
                                                                    base.camera.far * scale))
    assert moved.camera.focus_distance == pytest.approx(base.camera.focus_distance * scale)
    assert moved.camera.tan_half_x == pytest.approx(base.camera.tan_half_x)
    assert moved.camera.resolution == base.camera.resolution and np.array_equal(moved.emission, base.emission)


def test_analytic_scenes(tmp_path):
    furnace = load_usd(analytic.write_furnace(tmp_path / "furnace.usda"))
    t = furnace.triangles.astype(np.float64)
    assert (np.einsum("ij,ij->i", front_normals(t), t.mean(axis=1)) > 0).all()  # wound outward
    assert areas(t).sum() == pytest.approx(4 * math.pi, rel=2e-3)
    assert np.allclose(furnace.base_color, 1.0) and not furnace.specular_f0.any()
    assert furnace.light_kind.tolist() == [DOME] and np.allclose(furnace.light_radiance, 1.0)

    plane = load_usd(analytic.write_rect_plane(tmp_path / "rect_plane.usda"))
    p = analytic.RECT_PLANE
    assert plane.light_kind.tolist() == [RECT] and np.allclose(plane.light_size, [[p["width"], p["height_extent"]]])
    light = plane.light_to_world[0]
    assert np.allclose(light[:3, 3], [0, p["height"], 0]) and np.allclose(light[:3, :3] @ [0, 0, -1], [0, -1, 0])
    cam = plane.camera
    assert np.allclose(cam.to_world[:3, :3] @ [0, 0, -1], [0, -1, 0]) and np.allclose(cam.to_world[[0, 2], 3], 0)


def test_rect_irradiance_matches_numerical_integration():
    width, height, distance, radiance = 2.0, 1.0, 3.0, 10.0
    n = 800
    x = (np.arange(n) + 0.5) / n * width - width / 2
    y = (np.arange(n) + 0.5) / n * height - height / 2
    xx, yy = np.meshgrid(x, y)
    r2 = xx ** 2 + yy ** 2 + distance ** 2
    # E = integral of L cos(theta) cos(theta') / r^2 dA, with both cosines distance / r
    numeric = (radiance * distance ** 2 / r2 ** 2).sum() * (width / n) * (height / n)
    assert analytic.rect_irradiance(width, height, distance, radiance) == pytest.approx(numeric, rel=1e-5)
    assert analytic.rect_plane_expected_radiance() == pytest.approx(
        analytic.RECT_PLANE["albedo"] / math.pi * analytic.rect_irradiance(2.0, 1.0, 3.0, 10.0))


def test_scene_path_resolves_names_and_paths(tmp_path):
    assert scene_path("cornell").name == "cornell.usda"
    assert scene_path("furnace") == scene_path("furnace.usda")
    own = tmp_path / "mine.usda"
    own.write_text("#usda 1.0\n")
    assert scene_path(own) == own
    with pytest.raises(FileNotFoundError, match="nosuchscene"):
        scene_path("nosuchscene")
