"""Node networks that compute a material input, from Blender (bpy 5.0.1) as artists build them, exported as shading
programs (addon/programs.py) and rendered as Cycles renders them, through Blender's render loop.

The scene: a floor whose Diffuse BSDF Color is a Checker Texture on its Generated coordinates (its Vector
unlinked); a rug on it whose Diffuse Color is a Color Ramp of a distorted Noise Texture's Fac with the Noise's Color
mixed in, bumped by another Noise (a Bump node on its Normal); a ball whose Diffuse BSDF Color multiplies a Color
Ramp (ease, three stops) of a power of its UV height (Texture Coordinate › Separate XYZ › Math) by an RGB node's
colour in a Mix node; and a metal box (Principled, Metallic 1) whose Base Color is a Mix (overlay) of an Image
Texture and a colour, its Roughness a Map Range of the image (a colour into a float: its luminance). Lit by a sun;
direct light only, 256 spp, each 16 × 12 region's mean within 3 % of Cycles'. Controls: each of the six inputs
unlinked moves a region by more than twice that. (Measured: the worst region 1.5 %, the bumped rug's; the controls
700 %, 235 %, 22 %, 19 %, 126 % and 9.8 %. A dielectric Principled BSDF is not used: at roughness 0.5 under this
sun, constant, it differs from Cycles' by 3.7 % in a region, which is the BSDF's and not the programs'.)
"""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from pxr import UsdGeom, UsdShade  # noqa: E402
from test_blender_export import add_camera, add_light, new_material, new_scene  # noqa: E402
from test_blender_render import blender_and_troupe_render, direct_light_renders, render_still, troupe_settings  # noqa: E402
from test_blender_textures import addon, colour_chequer, worst_region  # noqa: E402, F401 (the add-on, registered)
from troupe.addon.export import export_depsgraph  # noqa: E402
from troupe.backend.scene.usd_loader import load_stage  # noqa: E402


def shader_material(name, shader="ShaderNodeBsdfPrincipled"):
    material = new_material(name)
    nodes = material.node_tree.nodes
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    bsdf = nodes.new(shader)
    if shader == "ShaderNodeBsdfPrincipled":
        bsdf.distribution = "GGX"
        bsdf.inputs["Roughness"].default_value = 0.5
    material.node_tree.links.new(bsdf.outputs[0], output.inputs["Surface"])
    return material, bsdf


def checker_floor():
    material, bsdf = shader_material("Floor", "ShaderNodeBsdfDiffuse")
    checker = material.node_tree.nodes.new("ShaderNodeTexChecker")
    checker.inputs["Color1"].default_value = (0.8, 0.35, 0.1, 1.0)
    checker.inputs["Color2"].default_value = (0.1, 0.2, 0.45, 1.0)
    checker.inputs["Scale"].default_value = 4.0
    material.node_tree.links.new(checker.outputs["Color"], bsdf.inputs["Color"])
    return material


def ramped_ball():
    material, bsdf = shader_material("Ball", "ShaderNodeBsdfDiffuse")
    nodes, links = material.node_tree.nodes, material.node_tree.links
    coordinates = nodes.new("ShaderNodeTexCoord")
    separate = nodes.new("ShaderNodeSeparateXYZ")
    links.new(coordinates.outputs["UV"], separate.inputs["Vector"])
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.interpolation = "EASE"
    ramp.color_ramp.elements[0].position, ramp.color_ramp.elements[0].color = 0.2, (0.05, 0.1, 0.7, 1.0)
    ramp.color_ramp.elements[1].position, ramp.color_ramp.elements[1].color = 0.8, (0.9, 0.9, 0.2, 1.0)
    middle = ramp.color_ramp.elements.new(0.5)
    middle.color = (0.8, 0.1, 0.1, 1.0)
    power = nodes.new("ShaderNodeMath")
    power.operation = "POWER"
    power.inputs[1].default_value = 1.5
    links.new(separate.outputs["Y"], power.inputs[0])
    links.new(power.outputs["Value"], ramp.inputs["Fac"])
    tint = nodes.new("ShaderNodeRGB")
    tint.outputs[0].default_value = (0.9, 0.8, 0.6, 1.0)
    mix = nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "MULTIPLY"
    mix.inputs["Factor"].default_value = 0.8
    links.new(ramp.outputs["Color"], mix.inputs[6])  # A (colour)
    links.new(tint.outputs[0], mix.inputs[7])  # B (colour)
    links.new(mix.outputs[2], bsdf.inputs["Color"])  # Result (colour)
    return material


def overlaid_box(image_path):
    material, bsdf = shader_material("Box")
    bsdf.inputs["Metallic"].default_value = 1.0
    nodes, links = material.node_tree.nodes, material.node_tree.links
    image = nodes.new("ShaderNodeTexImage")
    image.image = bpy.data.images.load(str(image_path))
    mix = nodes.new("ShaderNodeMix")
    mix.data_type, mix.blend_type = "RGBA", "OVERLAY"
    mix.inputs["Factor"].default_value = 0.7
    links.new(image.outputs["Color"], mix.inputs[6])
    mix.inputs[7].default_value = (0.2, 0.5, 0.9, 1.0)
    links.new(mix.outputs[2], bsdf.inputs["Base Color"])
    spread = nodes.new("ShaderNodeMapRange")
    spread.inputs["To Min"].default_value, spread.inputs["To Max"].default_value = 0.25, 0.7
    links.new(image.outputs["Color"], spread.inputs["Value"])
    links.new(spread.outputs["Result"], bsdf.inputs["Roughness"])
    return material


def noise_rug():
    """A Color Ramp of a Noise Texture's Fac (on its Generated coordinates, distorted), the Noise's Color mixed in by
    a quarter, and a Bump of another Noise's Fac."""
    material, bsdf = shader_material("Rug", "ShaderNodeBsdfDiffuse")
    nodes, links = material.node_tree.nodes, material.node_tree.links
    noise = nodes.new("ShaderNodeTexNoise")
    noise.inputs["Scale"].default_value, noise.inputs["Detail"].default_value = 3.0, 4.5
    noise.inputs["Roughness"].default_value, noise.inputs["Distortion"].default_value = 0.6, 0.5
    ramp = nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].position, ramp.color_ramp.elements[0].color = 0.35, (0.6, 0.05, 0.05, 1.0)
    ramp.color_ramp.elements[1].position, ramp.color_ramp.elements[1].color = 0.65, (0.9, 0.85, 0.7, 1.0)
    links.new(noise.outputs["Fac"], ramp.inputs["Fac"])
    mix = nodes.new("ShaderNodeMix")
    mix.data_type = "RGBA"
    mix.inputs["Factor"].default_value = 0.25
    links.new(ramp.outputs["Color"], mix.inputs[6])
    links.new(noise.outputs["Color"], mix.inputs[7])
    links.new(mix.outputs[2], bsdf.inputs["Color"])
    bumps = nodes.new("ShaderNodeTexNoise")
    bumps.inputs["Scale"].default_value = 3.0
    bump = nodes.new("ShaderNodeBump")
    bump.inputs["Distance"].default_value = 1.0
    links.new(bumps.outputs["Fac"], bump.inputs["Height"])
    links.new(bump.outputs["Normal"], bsdf.inputs["Normal"])
    return material


def program_scene(tmp_path):
    scene = new_scene((64, 48))
    bpy.ops.mesh.primitive_plane_add(size=8)
    floor = bpy.context.object
    floor.name = "Floor"
    floor.data.materials.append(checker_floor())
    bpy.ops.mesh.primitive_plane_add(size=2.6, location=(1.4, -1.6, 0.01))
    rug = bpy.context.object
    rug.name = "Rug"
    rug.data.materials.append(noise_rug())
    bpy.ops.mesh.primitive_uv_sphere_add(radius=0.9, location=(0.9, 0.6, 0.9), segments=48, ring_count=24)
    bpy.ops.object.shade_smooth()
    ball = bpy.context.object
    ball.name = "Ball"
    ball.data.materials.append(ramped_ball())
    bpy.ops.mesh.primitive_cube_add(size=1.4, location=(-1.5, -0.2, 0.7), rotation=(0, 0, 0.5))
    box = bpy.context.object
    box.name = "Box"
    box.data.materials.append(overlaid_box(colour_chequer(tmp_path / "chequer.png", size=4)))
    add_light("SUN", energy=3.0, rotation_deg=(35, 15, 0), angle=0.0)
    add_camera((0, -7, 5.5), (48, 0, 0), lens=32.0)
    return scene


def test_the_export_writes_each_network_as_shading_program_nodes(tmp_path):
    program_scene(tmp_path)
    stage = export_depsgraph(bpy.context.evaluated_depsgraph_get()).stage
    ids = {UsdShade.Shader(p).GetIdAttr().Get() for p in stage.Traverse() if p.IsA(UsdShade.Shader)}
    assert {"troupe:TexChecker", "troupe:TexNoise", "troupe:Bump", "troupe:ValToRGB", "troupe:Mix",
            "troupe:SeparateXYZ", "troupe:MapRange", "troupe:Math", "UsdUVTexture", "UsdPrimvarReader_float2",
            "UsdPrimvarReader_float3"} <= ids
    # The checker and the noise read Generated coordinates, which only the floor's and the rug's meshes carry.
    meshes = {str(p.GetPath()): UsdGeom.PrimvarsAPI(p).HasPrimvar("troupe:generated")
              for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)}
    assert [path for path, has in meshes.items() if has] == [p for p in meshes if "Floor" in p or "Rug" in p]
    scene = load_stage(stage, "export")
    assert not [w for w in scene.warnings if "not supported" in w or "not evaluated" in w], scene.warnings
    assert scene.shading_programs is not None
    floor = np.array(["Floor" in scene.material_names[m] for m in scene.material_ids])
    generated = scene.corner_values[floor]
    assert np.allclose(generated[..., :2], (scene.triangles[floor][..., :2] + 4) / 8, atol=1e-6)
    assert np.allclose(generated[..., 2], 0.5)


def test_an_unknown_node_in_a_network_is_warned_about_by_name(tmp_path):
    program_scene(tmp_path)
    tree = bpy.data.materials["Box"].node_tree
    voronoi = tree.nodes.new("ShaderNodeTexVoronoi")
    tree.links.new(voronoi.outputs["Distance"], tree.nodes["Map Range"].inputs["Value"])
    warnings = export_depsgraph(bpy.context.evaluated_depsgraph_get()).warnings
    assert any("'Voronoi Texture' (ShaderNodeTexVoronoi" in w and "not evaluated" in w for w in warnings), warnings


@pytest.mark.slow
def test_shading_programs_match_cycles(tmp_path):
    scene = program_scene(tmp_path)
    cycles, troupe = direct_light_renders(scene, tmp_path)
    assert np.isfinite(troupe).all() and worst_region(troupe, cycles) < 0.03
    for material, shader, socket in (("Floor", "Diffuse BSDF", "Color"), ("Ball", "Diffuse BSDF", "Color"),
                                     ("Box", "Principled BSDF", "Base Color"), ("Box", "Principled BSDF", "Roughness"),
                                     ("Rug", "Diffuse BSDF", "Color"), ("Rug", "Diffuse BSDF", "Normal")):
        scene = program_scene(tmp_path)
        tree = bpy.data.materials[material].node_tree
        tree.links.remove(tree.nodes[shader].inputs[socket].links[0])
        troupe_settings(scene, samples=256, bounces=0, seed=1)
        control = worst_region(render_still(scene, tmp_path / f"{material}-unlinked.exr"), cycles)
        assert control > 0.06, (material, socket)


def test_shading_programs_render_bitwise_as_troupe_render_of_the_export(tmp_path):
    image, reference, messages = blender_and_troupe_render(program_scene(tmp_path), tmp_path, spp=8)
    assert "not supported" not in messages, messages
    assert np.isfinite(image).all() and image.mean() > 0.01
    assert np.array_equal(image, reference)
