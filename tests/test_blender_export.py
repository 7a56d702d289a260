"""The Blender add-on's export, with bpy 5.0.1: scenes built in code → the USD stage, asserted prim by prim.

The scene builders here are shared with the other Blender tests (test_blender_render.py imports them).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
from bpy_extras.object_utils import world_to_camera_view  # noqa: E402
from mathutils import Matrix, Vector  # noqa: E402
from pxr import Usd, UsdGeom, UsdLux, UsdShade  # noqa: E402

from troupe.addon.export import ExportError, export_depsgraph  # noqa: E402
from troupe.backend.scene.scene_data import DISK, DISTANT, DOME, RECT, SPHERE  # noqa: E402
from troupe.backend.scene.usd_loader import SceneError, load_stage  # noqa: E402


# --- scene builders ------------------------------------------------------------------------------------------
def new_scene(resolution=(64, 48)):
    bpy.ops.wm.read_factory_settings(use_empty=True)
    scene = bpy.context.scene
    scene.render.resolution_x, scene.render.resolution_y = resolution
    scene.render.resolution_percentage = 100
    return scene


def link(obj):
    bpy.context.scene.collection.objects.link(obj)
    return obj


def new_material(name):
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):  # Blender 5 always uses nodes and deprecates the switch
        material.use_nodes = True
    return material


def new_world(name):
    world = bpy.data.worlds.new(name)
    if bpy.app.version < (5, 0, 0):
        world.use_nodes = True
    return world


def diffuse(name, color):
    material = new_material(name)
    nodes = material.node_tree.nodes
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new("ShaderNodeBsdfDiffuse")
    bsdf.inputs["Color"].default_value = (*color, 1.0)
    material.node_tree.links.new(bsdf.outputs[0], output.inputs["Surface"])
    return material


def emission(name, color, strength):
    material = new_material(name)
    nodes = material.node_tree.nodes
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    node = nodes.new("ShaderNodeEmission")
    node.inputs["Color"].default_value = (*color, 1.0)
    node.inputs["Strength"].default_value = strength
    material.node_tree.links.new(node.outputs[0], output.inputs["Surface"])
    return material


def principled(name, **inputs):
    material = new_material(name)
    node = material.node_tree.nodes["Principled BSDF"]
    for key, value in inputs.items():
        node.inputs[key].default_value = value
    return material


def mesh_object(name, vertices, faces, material=None, location=(0, 0, 0)):
    mesh = bpy.data.meshes.new(name)
    mesh.from_pydata(vertices, [], faces)
    if material is not None:
        mesh.materials.append(material)
    obj = link(bpy.data.objects.new(name, mesh))
    obj.location = location
    return obj


def add_camera(location, rotation_deg, lens=50.0, name="Camera"):
    data = bpy.data.cameras.new(name)
    data.lens = lens
    cam = link(bpy.data.objects.new(name, data))
    cam.location = location
    cam.rotation_euler = [math.radians(a) for a in rotation_deg]
    bpy.context.scene.camera = cam
    return cam


def add_light(kind, name=None, energy=10.0, location=(0, 0, 3), rotation_deg=(0, 0, 0), **settings):
    data = bpy.data.lights.new(name or kind, kind)
    data.energy = energy
    for key, value in settings.items():
        setattr(data, key, value)
    obj = link(bpy.data.objects.new(name or kind, data))
    obj.location = location
    obj.rotation_euler = [math.radians(a) for a in rotation_deg]
    return obj


def cornell_box(resolution=(64, 64)):
    """The Cornell box from Blender primitives: five walls (planes), two boxes (cubes) and a ceiling lamp (an
    emissive plane facing down), in metres."""
    scene = new_scene(resolution)
    white, red, green = diffuse("White", (0.73, 0.73, 0.73)), diffuse("Red", (0.63, 0.065, 0.05)), \
        diffuse("Green", (0.14, 0.45, 0.091))
    walls = {  # name: (location, rotation in degrees, material)
        "Floor": ((0, 0, 0), (0, 0, 0), white),
        "Ceiling": ((0, 0, 2), (180, 0, 0), white),
        "Back": ((0, 1, 1), (90, 0, 0), white),
        "Left": ((-1, 0, 1), (0, 90, 0), red),
        "Right": ((1, 0, 1), (0, -90, 0), green),
    }
    for name, (location, rotation, material) in walls.items():
        bpy.ops.mesh.primitive_plane_add(size=2, location=location, rotation=[math.radians(a) for a in rotation])
        bpy.context.object.name = name
        bpy.context.object.data.materials.append(material)
    for name, location, scale, angle in (("Short", (0.33, -0.3, 0.3), (0.3, 0.3, 0.3), -17),
                                         ("Tall", (-0.33, 0.3, 0.6), (0.3, 0.3, 0.6), 17)):
        bpy.ops.mesh.primitive_cube_add(size=2, location=location, rotation=(0, 0, math.radians(angle)))
        bpy.context.object.name = name
        bpy.context.object.scale = scale
        bpy.context.object.data.materials.append(white)
    bpy.ops.mesh.primitive_plane_add(size=0.5, location=(0, 0, 1.99), rotation=(math.pi, 0, 0))
    bpy.context.object.name = "Lamp"
    bpy.context.object.data.materials.append(emission("Lamp", (1.0, 0.85, 0.6), 15.0))
    cam = add_camera((0, -3.9, 1), (90, 0, 0), lens=35.0)
    cam.data.sensor_width = 36.0
    return scene


def instances_scene():
    """Modifiers, a collection instanced twice and geometry-nodes instances on a grid's points."""
    scene = new_scene()
    bpy.ops.mesh.primitive_cube_add(size=1, location=(0, 0, 0.5))
    cube = bpy.context.object
    cube.name = "Smooth"
    cube.modifiers.new("Subdivision", "SUBSURF").levels = 2
    cube.modifiers.new("Array", "ARRAY").count = 3
    bpy.ops.object.shade_smooth()
    collection = bpy.data.collections.new("Props")
    scene.collection.children.link(collection)
    bpy.ops.mesh.primitive_ico_sphere_add(subdivisions=1, radius=0.25, location=(0, 0, 0.25))
    ball = bpy.context.object
    ball.name = "Ball"
    scene.collection.objects.unlink(ball)
    collection.objects.link(ball)
    bpy.context.view_layer.layer_collection.children["Props"].exclude = True
    for i, x in enumerate((-2.0, 2.0)):
        empty = link(bpy.data.objects.new(f"Props{i}", None))
        empty.instance_type = "COLLECTION"
        empty.instance_collection = collection
        empty.location = (x, 2.0, 0.0)
        empty.rotation_euler = (0, 0, math.radians(30 * i))
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=2, y_subdivisions=2, size=2, location=(0, -3, 0))
    grid = bpy.context.object
    grid.name = "Scatter"
    tree = bpy.data.node_groups.new("Scatter", "GeometryNodeTree")
    tree.interface.new_socket("Geometry", in_out="INPUT", socket_type="NodeSocketGeometry")
    tree.interface.new_socket("Geometry", in_out="OUTPUT", socket_type="NodeSocketGeometry")
    group_in, group_out = tree.nodes.new("NodeGroupInput"), tree.nodes.new("NodeGroupOutput")
    on_points, cone = tree.nodes.new("GeometryNodeInstanceOnPoints"), tree.nodes.new("GeometryNodeMeshCone")
    tree.links.new(group_in.outputs[0], on_points.inputs["Points"])
    tree.links.new(cone.outputs[0], on_points.inputs["Instance"])
    tree.links.new(on_points.outputs[0], group_out.inputs[0])
    grid.modifiers.new("Scatter", "NODES").node_group = tree
    add_light("SUN", energy=3.0, rotation_deg=(30, 0, 0))
    add_camera((0, -10, 4), (70, 0, 0))
    return scene


def export(scene=None):
    return export_depsgraph(bpy.context.evaluated_depsgraph_get())


def objects(stage):
    return [p for p in stage.GetPrimAtPath("/World/Objects").GetChildren()]


def world_matrix(prim) -> np.ndarray:
    """A prim's local-to-world transform in Blender's column-vector convention."""
    return np.array(UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(Usd.TimeCode.Default())).T


def bound_surface(prim):
    material = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
    shader = material.ComputeSurfaceSource()[0]
    return {i.GetBaseName(): i.Get() for i in shader.GetInputs()}


# --- stage and metadata --------------------------------------------------------------------------------------
def test_stage_is_in_metres_with_z_up_and_a_default_prim():
    cornell_box()
    stage = export().stage
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    assert stage.GetDefaultPrim().GetPath() == "/World"


def test_a_scene_without_camera_is_an_export_error():
    new_scene()
    mesh_object("Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    with pytest.raises(ExportError, match="no active camera"):
        export()


# --- the Cornell box -----------------------------------------------------------------------------------------
def test_cornell_box_objects_transforms_and_materials():
    cornell_box()
    stage = export().stage
    prims = {p.GetName(): p for p in objects(stage)}
    assert set(prims) == {"Floor", "Ceiling", "Back", "Left", "Right", "Short", "Tall", "Lamp"}
    for name, prim in prims.items():
        blender = np.array(bpy.data.objects[name].matrix_world)
        np.testing.assert_allclose(world_matrix(prim), blender, atol=1e-6, err_msg=name)
    left = bound_surface(prims["Left"].GetChild("slot0"))
    np.testing.assert_allclose(left["diffuseColor"], (0.63, 0.065, 0.05), rtol=1e-6)
    assert left["useSpecularWorkflow"] == 1 and tuple(left["specularColor"]) == (0, 0, 0)
    lamp = bound_surface(prims["Lamp"].GetChild("slot0"))
    np.testing.assert_allclose(lamp["emissiveColor"], (15.0, 12.75, 9.0), rtol=1e-6)
    np.testing.assert_allclose(lamp["diffuseColor"], (0, 0, 0))
    # One material prim per Blender material, shared by the objects that use it.
    assert sorted(p.GetName() for p in stage.GetPrimAtPath("/World/Looks").GetChildren()) == \
        ["Green", "Lamp", "Red", "White"]


def test_cornell_box_loads_into_world_space_triangles():
    cornell_box()
    scene = load_stage(export().stage, "cornell")
    # 6 planes × 2 triangles + 2 cubes × 12 triangles.
    assert scene.triangles.shape == (6 * 2 + 2 * 12, 3, 3)
    tall = bpy.data.objects["Tall"]
    corners = np.array([tall.matrix_world @ Vector(c) for c in tall.bound_box])
    tall_id = scene.material_names.index("/World/Looks/White")
    points = scene.triangles.reshape(-1, 3)
    assert np.isclose(points[:, 2].max(), 2.0) and np.isclose(points[:, 2].min(), 0.0)
    # The tall box's top corners are among the triangles' vertices.
    for corner in corners:
        assert np.min(np.linalg.norm(points - corner, axis=1)) < 1e-5
    assert (scene.material_ids == tall_id).sum() == 3 * 2 + 2 * 12
    lamp = scene.emission[scene.material_ids].max(axis=1) > 0
    assert lamp.sum() == 2 and scene.double_sided[lamp].all()
    assert not scene.warnings


# --- meshes: modifiers, smooth shading, instances --------------------------------------------------------------
def test_modifiers_are_applied_and_smooth_faces_carry_corner_normals():
    instances_scene()
    stage = export().stage
    smooth = stage.GetPrimAtPath("/World/Objects/Smooth/slot0")
    mesh = UsdGeom.Mesh(smooth)
    # Subdivision level 2 turns each of the cube's 6 quads into 16, an array of 3 triples them; 2 triangles each.
    counts = np.array(mesh.GetFaceVertexCountsAttr().Get())
    assert len(counts) == 6 * 16 * 3 * 2 and (counts == 3).all()
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none
    normals = np.array(mesh.GetNormalsAttr().Get())
    assert mesh.GetNormalsInterpolation() == UsdGeom.Tokens.faceVarying and len(normals) == 3 * len(counts)
    # Smooth normals vary across a face (flat ones would be equal at its three corners).
    assert np.abs(normals.reshape(-1, 3, 3) - normals.reshape(-1, 3, 3)[:, :1]).max() > 0.05
    ball = stage.GetPrimAtPath("/Prototypes/Ball/slot0")
    assert not UsdGeom.Mesh(ball).GetNormalsAttr().HasAuthoredValue()  # flat shaded: face normals


def test_collection_instances_share_one_prototype_at_their_own_transforms():
    instances_scene()
    stage = export().stage
    props = [p for p in objects(stage) if p.GetName().startswith("Props")]
    assert len(props) == 2
    for i, prim in enumerate(sorted(props, key=lambda p: p.GetName())):
        references = prim.GetMetadata("references").GetAddedOrExplicitItems()
        assert [r.primPath for r in references] == ["/Prototypes/Ball"]
        empty = bpy.data.objects[f"Props{i}"]
        expected = np.array(empty.matrix_world) @ np.array(Matrix.Translation((0, 0, 0.25)))
        np.testing.assert_allclose(world_matrix(prim), expected, atol=1e-6)


def test_geometry_nodes_instances_are_exported_one_per_point():
    instances_scene()
    stage = export().stage
    cones = [p for p in objects(stage) if p.GetName().startswith("Scatter_")]
    assert len(cones) == 9  # a 3 × 3 grid of points
    prototypes = {r.primPath for p in cones for r in p.GetMetadata("references").GetAddedOrExplicitItems()}
    assert len(prototypes) == 1
    origins = sorted((round(m[0, 3], 6), round(m[1, 3], 6)) for m in map(world_matrix, cones))
    assert origins == sorted((x, y) for x in (-1.0, 0.0, 1.0) for y in (-4.0, -3.0, -2.0))
    scene = load_stage(stage, "instances")
    cone_triangles = len(UsdGeom.Mesh(stage.GetPrimAtPath(f"{prototypes.pop()}/slot0")).GetFaceVertexCountsAttr()
                         .Get())
    smooth = 6 * 16 * 3 * 2
    ball = 20
    assert len(scene.triangles) == smooth + 2 * ball + 9 * cone_triangles


def test_material_slots_split_a_mesh_by_material():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    obj = mesh_object("Two", [(0, 0, 0), (1, 0, 0), (1, 1, 0), (0, 1, 0), (2, 0, 0), (2, 1, 0)],
                      [(0, 1, 2, 3), (1, 4, 5, 2)], diffuse("A", (1, 0, 0)))
    obj.data.materials.append(diffuse("B", (0, 0, 1)))
    obj.data.polygons[1].material_index = 1
    stage = export().stage
    parts = stage.GetPrimAtPath("/World/Objects/Two").GetChildren()
    colors = sorted(tuple(bound_surface(p)["diffuseColor"]) for p in parts)
    assert colors == [(0, 0, 1), (1, 0, 0)]
    assert all(len(UsdGeom.Mesh(p).GetFaceVertexIndicesAttr().Get()) == 6 for p in parts)


# --- materials -----------------------------------------------------------------------------------------------
def test_principled_bsdf_values_and_unsupported_inputs_are_named():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    material = principled("Gold", **{"Base Color": (1.0, 0.8, 0.3, 1.0), "Metallic": 0.9, "Roughness": 0.25,
                                     "Emission Color": (0.5, 1.0, 0.0, 1.0), "Emission Strength": 4.0,
                                     "IOR": 1.5, "Specular IOR Level": 0.25, "Subsurface Weight": 0.5})
    texture = material.node_tree.nodes.new("ShaderNodeTexVoronoi")  # a node no shading program runs yet
    material.node_tree.links.new(texture.outputs["Distance"],
                                 material.node_tree.nodes["Principled BSDF"].inputs["Roughness"])
    mesh_object("Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)], material)
    result = export()
    surface = bound_surface(result.stage.GetPrimAtPath("/World/Objects/Tri/slot0"))
    np.testing.assert_allclose(surface["diffuseColor"], (1.0, 0.8, 0.3), rtol=1e-6)
    np.testing.assert_allclose(surface["emissiveColor"], (2.0, 4.0, 0.0), rtol=1e-6)
    assert surface["metallic"] == pytest.approx(0.9) and surface["roughness"] == pytest.approx(0.25)
    # Specular IOR Level 0.25 halves the dielectric reflectance of IOR 1.5 (0.04): an IOR whose F0 is 0.02.
    f0 = ((surface["ior"] - 1) / (surface["ior"] + 1)) ** 2
    assert f0 == pytest.approx(0.02, rel=1e-5)
    assert any("'Gold'" in w and "subsurface" in w for w in result.warnings)
    assert any("'Gold'" in w and "'Roughness'" in w and "Voronoi Texture" in w for w in result.warnings)


def test_rgb_and_value_nodes_are_read_as_the_constants_they_are():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    material = principled("Painted")
    nodes, links = material.node_tree.nodes, material.node_tree.links
    bsdf = nodes["Principled BSDF"]
    colour, value, grey = nodes.new("ShaderNodeRGB"), nodes.new("ShaderNodeValue"), nodes.new("ShaderNodeRGB")
    colour.outputs[0].default_value = (0.1, 0.5, 0.9, 1.0)
    value.outputs[0].default_value = 0.35
    grey.outputs[0].default_value = (1.0, 0.0, 0.0, 1.0)
    links.new(colour.outputs[0], bsdf.inputs["Base Color"])
    links.new(value.outputs[0], bsdf.inputs["Roughness"])
    links.new(grey.outputs[0], bsdf.inputs["Metallic"])  # a colour into a float: its luminance, as Blender links it
    mesh_object("Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)], material)
    result = export()
    surface = bound_surface(result.stage.GetPrimAtPath("/World/Objects/Tri/slot0"))
    np.testing.assert_allclose(surface["diffuseColor"], (0.1, 0.5, 0.9), rtol=1e-6)
    assert surface["roughness"] == pytest.approx(0.35) and surface["metallic"] == pytest.approx(0.2126)
    assert not any("'Painted'" in w for w in result.warnings)


def test_transmissive_principled_and_glass_bsdfs_export_as_glass():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    half = principled("Half", **{"Base Color": (0.9, 0.7, 0.5, 1.0), "Roughness": 0.1, "IOR": 1.33,
                                 "Transmission Weight": 0.75})
    mesh_object("A", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)], half)
    glass = new_material("Clear")
    nodes = glass.node_tree.nodes
    nodes.clear()
    node = nodes.new("ShaderNodeBsdfGlass")
    node.inputs["Color"].default_value = (0.2, 0.4, 0.6, 1.0)
    node.inputs["IOR"].default_value = 1.6
    node.inputs["Roughness"].default_value = 0.0
    glass.node_tree.links.new(node.outputs[0], nodes.new("ShaderNodeOutputMaterial").inputs["Surface"])
    mesh_object("B", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)], glass)
    result = export()
    a = bound_surface(result.stage.GetPrimAtPath("/World/Objects/A/slot0"))
    b = bound_surface(result.stage.GetPrimAtPath("/World/Objects/B/slot0"))
    # Cycles refracts with the IOR input and tints what passes by the base colour (the Glass BSDF by its colour).
    assert a["opacity"] == pytest.approx(0.25) and a["ior"] == pytest.approx(1.33)
    np.testing.assert_allclose(a["troupe:transmissionColor"], (0.9, 0.7, 0.5), rtol=1e-6)
    assert b["opacity"] == 0.0 and b["ior"] == pytest.approx(1.6) and b["roughness"] == 0.0
    np.testing.assert_allclose(b["troupe:transmissionColor"], (0.2, 0.4, 0.6), rtol=1e-6)
    assert not any("transmission" in w or "Glass BSDF" in w for w in result.warnings)
    scene = load_stage(result.stage, "glass")
    assert sorted(scene.transmission.tolist()) == pytest.approx([0.75, 1.0])


def test_unsupported_shader_and_world_nodes_are_warned_by_name():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    velvet = new_material("Velvet")
    nodes = velvet.node_tree.nodes
    nodes.remove(nodes["Principled BSDF"])
    bsdf = nodes.new("ShaderNodeBsdfSheen")
    velvet.node_tree.links.new(bsdf.outputs[0], nodes["Material Output"].inputs["Surface"])
    mesh_object("Cushion", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)], velvet)
    world = new_world("Sky")
    sky = world.node_tree.nodes.new("ShaderNodeTexSky")
    world.node_tree.links.new(sky.outputs[0], world.node_tree.nodes["Background"].inputs["Color"])
    bpy.context.scene.world = world
    warnings = export().warnings
    assert any("'Velvet'" in w and "ShaderNodeBsdfSheen" in w for w in warnings)
    assert any("'Sky'" in w and "ShaderNodeTexSky" in w for w in warnings)


def test_world_colour_times_strength_is_a_dome_light():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    world = new_world("Grey")
    background = world.node_tree.nodes["Background"]
    background.inputs["Color"].default_value = (0.2, 0.4, 0.6, 1.0)
    background.inputs["Strength"].default_value = 2.5
    bpy.context.scene.world = world
    stage = export().stage
    dome = UsdLux.DomeLight(stage.GetPrimAtPath("/World/Environment"))
    np.testing.assert_allclose(np.array(dome.GetColorAttr().Get()) * dome.GetIntensityAttr().Get(),
                               (0.5, 1.0, 1.5), rtol=1e-6)
    scene = load_stage(stage, "world")
    assert list(scene.light_kind) == [DOME]
    np.testing.assert_allclose(scene.light_radiance[0], (0.5, 1.0, 1.5), rtol=1e-6)


# --- lights --------------------------------------------------------------------------------------------------
def test_every_light_type_in_cycles_units():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    add_light("POINT", "Bulb", energy=100.0, shadow_soft_size=0.0)
    add_light("POINT", "Globe", energy=100.0, shadow_soft_size=0.5)
    add_light("SPOT", "Spot", energy=100.0, shadow_soft_size=0.0, spot_size=math.radians(60), spot_blend=0.2)
    add_light("SUN", "Sun", energy=3.0, angle=math.radians(2.0), rotation_deg=(45, 0, 0))
    add_light("AREA", "Square", energy=100.0, size=0.5)
    add_light("AREA", "Rectangle", energy=100.0, shape="RECTANGLE", size=0.5, size_y=2.0)
    add_light("AREA", "Disk", energy=100.0, shape="DISK", size=0.5)
    scaled = add_light("AREA", "Scaled", energy=100.0, size=0.5)
    scaled.scale = (2.0, 3.0, 1.0)
    stage = export().stage

    def light(name):
        return stage.GetPrimAtPath(f"/World/Lights/{name}")

    point_intensity = 100.0 / (4 * math.pi)
    assert light("Bulb").GetTypeName() == "SphereLight"
    assert UsdLux.SphereLight(light("Bulb")).GetIntensityAttr().Get() == pytest.approx(point_intensity)
    globe = UsdLux.SphereLight(light("Globe"))
    assert globe.GetRadiusAttr().Get() == 0.5
    assert globe.GetIntensityAttr().Get() == pytest.approx(point_intensity / (math.pi * 0.25))
    spot = light("Spot")
    assert spot.HasAPI(UsdLux.ShapingAPI)
    assert UsdLux.ShapingAPI(spot).GetShapingConeAngleAttr().Get() == pytest.approx(30.0)
    assert UsdLux.ShapingAPI(spot).GetShapingConeSoftnessAttr().Get() == pytest.approx(0.2)
    sun = UsdLux.DistantLight(light("Sun"))
    assert sun.GetIntensityAttr().Get() == pytest.approx(3.0) and sun.GetAngleAttr().Get() == pytest.approx(2.0)
    assert UsdLux.RectLight(light("Square")).GetIntensityAttr().Get() == pytest.approx(100 / (math.pi * 0.25))
    rectangle = UsdLux.RectLight(light("Rectangle"))
    assert (rectangle.GetWidthAttr().Get(), rectangle.GetHeightAttr().Get()) == (0.5, 2.0)
    assert rectangle.GetIntensityAttr().Get() == pytest.approx(100 / (math.pi * 1.0))
    disk = UsdLux.DiskLight(light("Disk"))
    assert disk.GetRadiusAttr().Get() == 0.25
    assert disk.GetIntensityAttr().Get() == pytest.approx(100 / (math.pi * math.pi * 0.0625))
    # The object's scale enlarges the light in Cycles with its power unchanged: the sizes carry the scale.
    scaled_rect = UsdLux.RectLight(light("Scaled"))
    assert (scaled_rect.GetWidthAttr().Get(), scaled_rect.GetHeightAttr().Get()) == (1.0, 1.5)
    assert scaled_rect.GetIntensityAttr().Get() == pytest.approx(100 / (math.pi * 1.5))
    np.testing.assert_allclose(np.linalg.norm(world_matrix(light("Scaled"))[:3, :3], axis=0), 1.0)

    scene = load_stage(stage, "lights")
    kinds = dict(zip([p.GetName() for p in stage.GetPrimAtPath("/World/Lights").GetChildren()], scene.light_kind))
    assert kinds == {"Bulb": SPHERE, "Globe": SPHERE, "Spot": SPHERE, "Sun": DISTANT, "Square": RECT,
                     "Rectangle": RECT, "Disk": DISK, "Scaled": RECT}
    rows = {name: i for i, name in enumerate(kinds)}
    assert scene.light_radiance[rows["Bulb"], 0] == pytest.approx(point_intensity, rel=1e-6)
    assert scene.light_radiance[rows["Sun"], 0] == pytest.approx(3.0, rel=1e-6)  # irradiance
    assert scene.light_size[rows["Sun"], 0] == pytest.approx(math.radians(1.0), rel=1e-5)  # half angle
    # Sun, spot and area lights shine along their local -Z, as in Blender.
    sun_direction = -world_matrix(light("Sun"))[:3, 2]
    blender_direction = bpy.data.objects["Sun"].matrix_world.to_3x3() @ Vector((0, 0, -1))
    np.testing.assert_allclose(sun_direction, blender_direction, atol=1e-6)


def test_light_exposure_and_unnormalized_power():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    add_light("AREA", "Panel", energy=10.0, size=2.0, exposure=1.0, normalize=False)
    stage = export().stage
    # Not normalised, the power is per unit area; exposure 1 doubles it.
    assert UsdLux.RectLight(stage.GetPrimAtPath("/World/Lights/Panel")).GetIntensityAttr().Get() == \
        pytest.approx(20.0 / math.pi)


# --- the camera ----------------------------------------------------------------------------------------------
def _project(camera, point, width, height):
    """Where Troupe's camera (as loaded) sees a world point, in Blender's normalised frame (0..1, from bottom-left)."""
    local = np.linalg.inv(camera.to_world) @ np.append(point, 1.0)
    x, y = local[0] / -local[2], local[1] / -local[2]
    tan_x, tan_y = camera.tan_half_x, camera.tan_half_y
    if width / height > tan_x / tan_y:
        tan_x = tan_y * width / height
    else:
        tan_y = tan_x * height / width
    return ((x - camera.shift_x) / tan_x + 1) / 2, ((y - camera.shift_y) / tan_y + 1) / 2


@pytest.mark.parametrize("fit, resolution", [("AUTO", (64, 48)), ("AUTO", (48, 64)), ("HORIZONTAL", (48, 64)),
                                             ("VERTICAL", (64, 48))])
def test_camera_frames_the_scene_as_blender_does(fit, resolution):
    scene = new_scene(resolution)
    cam = add_camera((1.0, -6.0, 2.0), (80, 5, 10), lens=42.0)
    cam.data.sensor_fit = fit
    cam.data.sensor_width, cam.data.sensor_height = 32.0, 20.0
    cam.data.shift_x, cam.data.shift_y = 0.1, -0.05
    mesh_object("Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    loaded = load_stage(export().stage, "camera").camera
    assert loaded.resolution == resolution
    rng = np.random.default_rng(3)
    for point in rng.uniform(-2, 2, (20, 3)):
        expected = world_to_camera_view(scene, cam, Vector(point))
        u, v = _project(loaded, point, *resolution)
        assert (u, v) == pytest.approx((expected.x, expected.y), abs=1e-5)


def test_camera_depth_of_field_and_clipping():
    new_scene()
    cam = add_camera((0, -6, 1), (90, 0, 0), lens=50.0)
    cam.data.clip_start, cam.data.clip_end = 0.05, 250.0
    cam.data.dof.use_dof = True
    cam.data.dof.aperture_fstop = 2.0
    target = link(bpy.data.objects.new("Target", None))
    target.location = (0.5, -2.0, 1.0)
    mesh_object("Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    cam.data.dof.focus_object = target
    cam.data.dof.aperture_blades = 6
    result = export()
    usd = UsdGeom.Camera(result.stage.GetPrimAtPath("/World/Camera"))
    assert usd.GetFocalLengthAttr().Get() == pytest.approx(0.5)  # 50 mm in tenths of a metre
    assert usd.GetFStopAttr().Get() == pytest.approx(2.0)
    assert usd.GetFocusDistanceAttr().Get() == pytest.approx(4.0)  # along the view axis, not to the target
    assert tuple(usd.GetClippingRangeAttr().Get()) == pytest.approx((0.05, 250.0))
    assert any("6-bladed" in w for w in result.warnings)
    loaded = load_stage(result.stage, "dof").camera
    assert loaded.lens_radius == pytest.approx(0.050 / (2 * 2.0))  # Cycles: focal length / (2 f-stop), metres
    assert loaded.focus_distance == pytest.approx(4.0) and loaded.near == pytest.approx(0.05)


def test_without_dof_the_camera_is_a_pinhole():
    cornell_box()
    assert load_stage(export().stage, "pinhole").camera.lens_radius == 0.0


# --- what cannot be rendered ---------------------------------------------------------------------------------
def test_unsupported_object_types_are_warned_by_name():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    mesh_object("Tri", [(0, 0, 0), (1, 0, 0), (0, 1, 0)], [(0, 1, 2)])
    link(bpy.data.objects.new("Dust", bpy.data.pointclouds.new("Dust")))
    assert any("'Dust'" in w and "POINTCLOUD" in w for w in export().warnings)


def test_a_scene_with_nothing_to_render_is_a_scene_error():
    new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    with pytest.raises(SceneError, match="no triangles and no lights"):
        load_stage(export().stage, "empty")


def test_volumes_and_hair_are_warned_by_name():
    scene = new_scene()
    add_camera((0, -5, 0), (90, 0, 0))
    material = diffuse("Smoky", (0.8, 0.8, 0.8))
    nodes = material.node_tree.nodes
    output = next(n for n in nodes if n.bl_idname == "ShaderNodeOutputMaterial")
    material.node_tree.links.new(nodes.new("ShaderNodeVolumePrincipled").outputs[0], output.inputs["Volume"])
    bpy.ops.mesh.primitive_cube_add()
    cube = bpy.context.object
    cube.data.materials.append(material)
    cube.modifiers.new("Fur", "PARTICLE_SYSTEM")
    cube.particle_systems[0].settings.type = "HAIR"
    world = new_world("Foggy")
    world_output = next(n for n in world.node_tree.nodes if n.bl_idname == "ShaderNodeOutputWorld")
    world.node_tree.links.new(world.node_tree.nodes.new("ShaderNodeVolumeScatter").outputs[0],
                              world_output.inputs["Volume"])
    scene.world = world
    warnings = export().warnings
    assert any("material 'Smoky'" in w and "volume" in w for w in warnings)
    assert any("world 'Foggy'" in w and "volume" in w for w in warnings)
    assert any(f"object '{cube.name}'" in w and "hair" in w and "particle system" in w for w in warnings)
