"""Colour attributes (vertex colours) from Blender (bpy 5.0.1), as artists paint and use them: a Color Attribute node
or an Attribute node feeding a Base Color, exported as a UsdPrimvarReader_float3 of the mesh's colour primvar, and
rendered as Cycles renders them, through Blender's render loop.

The scene: a floor of 8 × 8 faces whose render colour attribute (float, per point) holds random colours, read by a
Diffuse BSDF through a Color Attribute node naming none; and a ball whose byte colour attribute "Tint" (per face
corner, a gradient from blue at the bottom to orange at the top) a Principled BSDF reads through an Attribute node.
Lit by a sun; direct light only, 256 spp, each 16 × 12 region's mean within 3 % of Cycles'. Control: the floor's
Color Attribute node unlinked (its Base Color's own grey), and the ball's Attribute node unlinked, each of which
moves a region by more than twice that. (Measured: the worst region 2.2 %, the whole image's mean 0.06 % from
Cycles'; the controls 46 % and 77 %.)
"""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_blender_export import add_camera, add_light, new_material, new_scene  # noqa: E402
from test_blender_render import blender_and_troupe_render, direct_light_renders, render_still, troupe_settings  # noqa: E402
from test_blender_textures import worst_region  # noqa: E402
from pxr import UsdGeom, UsdShade  # noqa: E402
from troupe.addon.export import export_depsgraph  # noqa: E402
from troupe.backend.scene.usd_loader import load_stage  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def addon():
    import troupe.addon

    troupe.addon.register()
    yield
    troupe.addon.unregister()


def painted(name, shader, node_type, attribute=""):
    """A material whose `shader` reads its colour from a Color Attribute node (ShaderNodeVertexColor) or an
    Attribute node naming `attribute`."""
    material = new_material(name)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new(shader)
    colour = "Color" if shader == "ShaderNodeBsdfDiffuse" else "Base Color"
    bsdf.inputs[colour].default_value = (0.5, 0.5, 0.5, 1.0)
    if shader == "ShaderNodeBsdfPrincipled":
        bsdf.distribution = "GGX"
        bsdf.inputs["Roughness"].default_value = 0.6
    node = nodes.new(node_type)
    if node_type == "ShaderNodeVertexColor":
        node.layer_name = attribute
    else:
        node.attribute_name = attribute
    links.new(node.outputs["Color"], bsdf.inputs[colour])
    links.new(bsdf.outputs[0], output.inputs["Surface"])
    return material


def colour_attribute_scene():
    scene = new_scene((64, 48))
    bpy.ops.mesh.primitive_grid_add(x_subdivisions=9, y_subdivisions=9, size=8)
    floor = bpy.context.object
    floor.name = "Floor"
    points = floor.data.color_attributes.new("Paint", "FLOAT_COLOR", "POINT")
    rng = np.random.default_rng(4)
    colours = np.concatenate([rng.uniform(0.05, 0.9, (len(points.data), 3)), np.ones((len(points.data), 1))], 1)
    points.data.foreach_set("color", colours.astype(np.float32).ravel())
    floor.data.color_attributes.render_color_index = floor.data.color_attributes.find("Paint")
    floor.data.materials.append(painted("Floor", "ShaderNodeBsdfDiffuse", "ShaderNodeVertexColor"))

    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.9, location=(0.6, 0.8, 0.9), segments=48, ring_count=24)
    bpy.ops.object.shade_smooth()
    ball = bpy.context.object
    ball.name = "Ball"
    tint = ball.data.color_attributes.new("Tint", "BYTE_COLOR", "CORNER")
    heights = np.empty(len(ball.data.vertices) * 3, np.float32)
    ball.data.vertices.foreach_get("co", heights)
    loop_vertices = np.empty(len(ball.data.loops), np.int32)
    ball.data.loops.foreach_get("vertex_index", loop_vertices)
    up = (heights.reshape(-1, 3)[loop_vertices, 2] + 0.9) / 1.8
    blue, orange = np.array([0.05, 0.1, 0.8]), np.array([0.9, 0.4, 0.05])
    corner = up[:, None] * orange + (1 - up[:, None]) * blue
    tint.data.foreach_set("color", np.concatenate([corner, np.ones((len(corner), 1))], 1).astype(np.float32).ravel())
    ball.data.materials.append(painted("Ball", "ShaderNodeBsdfPrincipled", "ShaderNodeAttribute", "Tint"))

    add_light("SUN", energy=3.0, rotation_deg=(30, 20, 0), angle=0.0)
    add_camera((0, -7, 5.5), (48, 0, 0), lens=32.0)
    return scene


def test_the_export_reads_each_colour_attribute_through_a_primvar_reader():
    colour_attribute_scene()
    stage = export_depsgraph(bpy.context.evaluated_depsgraph_get()).stage
    reader = UsdShade.Shader(stage.GetPrimAtPath("/World/Looks/Floor/Attribute_diffuseColor"))
    assert reader.GetIdAttr().Get() == "UsdPrimvarReader_float3"
    assert reader.GetInput("varname").Get() == "displayColor"
    assert UsdShade.Shader(stage.GetPrimAtPath("/World/Looks/Ball/Attribute_diffuseColor")).GetInput(
        "varname").Get() == "Tint"
    floor_mesh = next(p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh) and "Floor" in str(p.GetPath()))
    primvars = UsdGeom.PrimvarsAPI(floor_mesh)
    display, paint = primvars.GetPrimvar("displayColor"), primvars.GetPrimvar("Paint")
    assert display.GetInterpolation() == UsdGeom.Tokens.faceVarying
    assert np.array_equal(np.array(display.Get()), np.array(paint.Get()))
    scene = load_stage(stage, "export")
    assert scene.corner_values is not None and not [w for w in scene.warnings if "not supported" in w]
    # The ball's corners hold its gradient: blue at the bottom, orange at the top.
    ball = np.array([("Ball" in scene.material_names[m]) for m in scene.material_ids])
    heights = scene.triangles[ball][:, :, 2].ravel()
    red = scene.corner_values[ball][:, :, 0].ravel()
    assert red[heights > 1.6].mean() > 0.8 and red[heights < 0.2].mean() < 0.1


@pytest.mark.slow
def test_colour_attributes_match_cycles(tmp_path):
    scene = colour_attribute_scene()
    cycles, troupe = direct_light_renders(scene, tmp_path)
    assert np.isfinite(troupe).all() and worst_region(troupe, cycles) < 0.03
    tree = bpy.data.materials["Floor"].node_tree
    tree.links.remove(tree.nodes["Diffuse BSDF"].inputs["Color"].links[0])
    troupe_settings(scene, samples=256, bounces=0, seed=1)
    assert worst_region(render_still(scene, tmp_path / "unlinked.exr"), cycles) > 0.06
    scene = colour_attribute_scene()
    tree = bpy.data.materials["Ball"].node_tree
    tree.links.remove(tree.nodes["Principled BSDF"].inputs["Base Color"].links[0])
    troupe_settings(scene, samples=256, bounces=0, seed=1)
    assert worst_region(render_still(scene, tmp_path / "ball-unlinked.exr"), cycles) > 0.06


def test_colour_attributes_render_bitwise_as_troupe_render_of_the_export(tmp_path):
    image, reference, messages = blender_and_troupe_render(colour_attribute_scene(), tmp_path, spp=8)
    assert "not supported" not in messages, messages
    assert np.isfinite(image).all() and image.mean() > 0.01
    assert np.array_equal(image, reference)
