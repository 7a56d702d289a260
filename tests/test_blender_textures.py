"""Image textures from Blender (bpy 5.0.1) against Cycles through Blender's render loop, one scene per feature built
in code as a user builds it (Image Texture nodes on UV maps, a Mapping node, an Emission shader's texture, a
Principled BSDF's Alpha from a PNG, a Normal Map node) and one with all of them under an HDRI with glass; and each
scene's exported stage through `troupe render` bitwise equal to Blender's render.

The per-feature scenes are lit directly (Cycles' 0 bounces, Troupe's max depth 2) so that what is compared is the
texture's reading, not two integrators' indirect light; the shaders are Cycles' Diffuse BSDF (exactly Lambertian in
both). Each 16 × 12 region's mean is within 3 % of Cycles' (the issue's bound for bright regions): at 256 spp a
region's mean moves by under 0.5 % between seeds, while a texture upside down, mirrored, read in the wrong colour
space, mapped without its Mapping node or lit without its normal map moves regions by tens of per cent (each test
has such a control).
"""
from __future__ import annotations

import math

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_blender_export import add_camera, add_light, diffuse, new_material, new_scene  # noqa: E402
from test_blender_render import _glass, _hdri, _hdri_world, blender_and_troupe_render, direct_light_renders, \
    render_still, troupe_settings  # noqa: E402
from test_images import write_image  # noqa: E402

REGIONS = [(slice(r * 12, (r + 1) * 12), slice(c * 16, (c + 1) * 16)) for r in range(4) for c in range(4)]


@pytest.fixture(scope="module", autouse=True)
def addon():
    import troupe.addon

    troupe.addon.register()
    yield
    troupe.addon.unregister()


def worst_region(troupe: np.ndarray, cycles: np.ndarray, floor: float = 0.05) -> float:
    """The largest relative difference of a region's mean, over the regions whose Cycles mean is above `floor`
    (dark regions are compared absolutely, against `floor`)."""
    worst = 0.0
    for region in REGIONS:
        ours, theirs = troupe[region].mean(axis=(0, 1)), cycles[region].mean(axis=(0, 1))
        worst = max(worst, float(np.max(np.abs(ours - theirs) / np.maximum(theirs, floor))))
    return worst


# --- images and materials, as a user makes them -------------------------------------------------------------------
def colour_chequer(path, size=8, seed=5, texels=32):
    """An 8-bit sRGB PNG of size × size squares of random colours, each `texels` wide.

    Squares many texels wide, not one texel each: Cycles interpolates an 8-bit sRGB texture before decoding it,
    Troupe decodes first (the order that averages light, not its encoding), and where one texel spreads over many
    pixels between very different neighbours the two differ (measured on this floor with 8 × 8 single texels:
    Cycles up to 28 % darker between texels); within the squares, and wherever a pixel covers a texel or more,
    they agree."""
    levels = np.random.default_rng(seed).integers(20, 256, (size, size, 3)).astype(np.uint8)
    write_image(path, np.repeat(np.repeat(levels, texels, axis=0), texels, axis=1), "uint8")
    return path


def leaf(path, size=64):
    """An RGBA PNG: a green disc (alpha 1) on a transparent ground (alpha 0), hard-edged as a cut-out is."""
    y, x = np.mgrid[0:size, 0:size] + 0.5
    inside = (x - size / 2) ** 2 + (y - size / 2) ** 2 < (0.4 * size) ** 2
    pixels = np.zeros((size, size, 4), np.uint8)
    pixels[..., 1] = 180
    pixels[..., 3] = np.where(inside, 255, 0)
    write_image(path, pixels, "uint8")
    return path


def ridges(path, size=64, slope=0.6):
    """A tangent-space normal map (Non-Color): ridges along t, the normal tilting ±slope towards ±s."""
    s = (np.arange(size) + 0.5) / size
    tilt = slope * np.sin(2 * np.pi * 4 * s)
    normal = np.stack([tilt, np.zeros_like(tilt), np.ones_like(tilt)], axis=-1)
    normal /= np.linalg.norm(normal, axis=-1, keepdims=True)
    pixels = np.repeat(((normal + 1.0) / 2.0)[None], size, axis=0).astype(np.float32)
    write_image(path, pixels, "float")
    return path


def image_node(material, path, colour_space="sRGB", extension="REPEAT"):
    node = material.node_tree.nodes.new("ShaderNodeTexImage")
    node.image = bpy.data.images.load(str(path))
    node.image.colorspace_settings.name = colour_space
    node.extension = extension
    return node


def textured_diffuse(name, path, mapping=None, colour_space="sRGB"):
    """A Diffuse BSDF whose Color is an Image Texture, on the UV map, through a Mapping node if given
    (location, rotation in degrees, scale)."""
    material = diffuse(name, (0.8, 0.8, 0.8))
    tree = material.node_tree
    texture = image_node(material, path, colour_space)
    tree.links.new(texture.outputs["Color"], tree.nodes["Diffuse BSDF"].inputs["Color"])
    if mapping is not None:
        node = tree.nodes.new("ShaderNodeMapping")
        location, rotation, scale = mapping
        node.inputs["Location"].default_value = location
        node.inputs["Rotation"].default_value = [math.radians(a) for a in rotation]
        node.inputs["Scale"].default_value = scale
        uv = tree.nodes.new("ShaderNodeTexCoord")
        tree.links.new(uv.outputs["UV"], node.inputs["Vector"])
        tree.links.new(node.outputs["Vector"], texture.inputs["Vector"])
    return material


def textured_emission(name, path, strength, extension="REPEAT"):
    material = new_material(name)
    nodes, links = material.node_tree.nodes, material.node_tree.links
    nodes.clear()
    output = nodes.new("ShaderNodeOutputMaterial")
    shader = nodes.new("ShaderNodeEmission")
    shader.inputs["Strength"].default_value = strength
    links.new(shader.outputs[0], output.inputs["Surface"])
    links.new(image_node(material, path, extension=extension).outputs["Color"], shader.inputs["Color"])
    return material


def cut_out(name, path):
    """A Principled BSDF whose Base Color and Alpha come from one RGBA image (Blender's leaf-card set-up)."""
    material = new_material(name)
    tree = material.node_tree
    principled = tree.nodes["Principled BSDF"]
    principled.inputs["Roughness"].default_value = 1.0
    principled.inputs["Specular IOR Level"].default_value = 0.0
    texture = image_node(material, path)
    tree.links.new(texture.outputs["Color"], principled.inputs["Base Color"])
    tree.links.new(texture.outputs["Alpha"], principled.inputs["Alpha"])
    return material


def normal_mapped(name, path, base=(0.8, 0.8, 0.8)):
    material = diffuse(name, base)
    tree = material.node_tree
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(image_node(material, path, "Non-Color").outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], tree.nodes["Diffuse BSDF"].inputs["Normal"])
    return material


def plane(size, location=(0, 0, 0), rotation_deg=(0, 0, 0), material=None):
    bpy.ops.mesh.primitive_plane_add(size=size, location=location,
                                     rotation=[math.radians(a) for a in rotation_deg])
    obj = bpy.context.object
    if material is not None:
        obj.data.materials.append(material)
    return obj


def _sky(color=(0.3, 0.35, 0.4)):
    from test_blender_export import new_world

    world = new_world("Sky")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (*color, 1.0)
    bpy.context.scene.world = world


# --- the scenes ---------------------------------------------------------------------------------------------------
def textured_floor_scene(tmp_path, mapped=True):
    scene = new_scene((64, 48))
    mapping = ((0.1, -0.2, 0.0), (0.0, 0.0, 30.0), (2.0, 1.5, 1.0)) if mapped else None
    plane(6, material=textured_diffuse("Chequer", colour_chequer(tmp_path / "chequer.png"), mapping))
    add_camera((0, -3.5, 5), (35, 0, 0), lens=30.0)
    add_light("SUN", energy=3.0, rotation_deg=(25, 15, 0), angle=0.0)
    _sky()
    return scene


def textured_lamp_scene(tmp_path):
    scene = new_scene((64, 48))
    plane(8, material=diffuse("White", (0.8, 0.8, 0.8)))
    plane(2.0, location=(0, 1.5, 1.2), rotation_deg=(70, 0, 0),
          # A screen's picture does not repeat past its edges (a repeating one would, over a pixel's footprint).
          material=textured_emission("Screen", colour_chequer(tmp_path / "screen.png", size=4, seed=8), 4.0,
                                     extension="EXTEND"))
    add_camera((0, -4, 3.2), (58, 0, 0), lens=28.0)
    return scene


def cut_out_scene(tmp_path):
    scene = new_scene((64, 48))
    plane(8, material=diffuse("White", (0.8, 0.8, 0.8)))
    plane(2.0, location=(0, 0.5, 1.2), rotation_deg=(90, 0, 0), material=cut_out("Leaf", leaf(tmp_path / "leaf.png")))
    add_camera((1.2, -4, 2.2), (75, 0, 15), lens=30.0)
    add_light("SUN", energy=3.0, rotation_deg=(-40, 0, 0), angle=0.0)  # the leaf's shadow falls towards the camera
    _sky()
    return scene


def normal_map_scene(tmp_path):
    scene = new_scene((64, 48))
    plane(4, material=normal_mapped("Ridged", ridges(tmp_path / "ridges.exr")))
    add_camera((0, -2.5, 3.5), (35, 0, 0), lens=30.0)
    add_light("SUN", energy=3.0, rotation_deg=(0, 50, 0), angle=0.0)  # low from +X: ridges lit on one flank
    return scene


def metal_panel(name, path):
    """A Principled metal (single-scattering GGX, as Troupe's) bumped by a Normal Map node."""
    material = new_material(name)
    tree = material.node_tree
    principled = tree.nodes["Principled BSDF"]
    principled.distribution = "GGX"
    principled.inputs["Base Color"].default_value = (0.9, 0.6, 0.3, 1.0)
    principled.inputs["Metallic"].default_value = 1.0
    principled.inputs["Roughness"].default_value = 0.35
    normal_map = tree.nodes.new("ShaderNodeNormalMap")
    tree.links.new(image_node(material, path, "Non-Color").outputs["Color"], normal_map.inputs["Color"])
    tree.links.new(normal_map.outputs["Normal"], principled.inputs["Normal"])
    return material


def everything_scene(tmp_path):
    """Every feature at once under a sunless HDRI: a textured floor, a clear and a rough glass ball, a cut-out leaf
    and its shadow, a normal-mapped metal panel and a lamp emitting a texture."""
    _hdri(tmp_path / "sky.exr", sun=False)
    scene = new_scene((64, 48))
    plane(8, material=textured_diffuse("Chequer", colour_chequer(tmp_path / "chequer.png"),
                                       ((0.0, 0.0, 0.0), (0.0, 0.0, 20.0), (3.0, 3.0, 1.0))))
    for x, roughness in ((-1.3, 0.0), (1.3, 0.3)):
        bpy.ops.mesh.primitive_uv_sphere_add(radius=0.6, location=(x, -0.5, 0.6), segments=48, ring_count=24)
        bpy.ops.object.shade_smooth()
        bpy.context.object.data.materials.append(_glass(f"Glass{roughness}", roughness))
    plane(1.4, location=(0.0, 0.3, 0.9), rotation_deg=(90, 0, 0), material=cut_out("Leaf", leaf(tmp_path / "l.png")))
    plane(1.6, location=(-2.0, 1.8, 0.9), rotation_deg=(80, 0, 30),
          material=metal_panel("Panel", ridges(tmp_path / "ridges.exr")))
    plane(1.6, location=(2.0, 1.8, 0.9), rotation_deg=(80, 0, -30),
          material=textured_emission("Screen", colour_chequer(tmp_path / "screen.png", size=4, seed=8), 3.0,
                                     extension="EXTEND"))
    add_camera((0, -5.5, 2.4), (72, 0, 0), lens=30.0)
    _hdri_world(tmp_path / "sky.exr")
    return scene


# --- against Cycles, one feature a scene ---------------------------------------------------------------------------
@pytest.mark.slow
def test_a_textured_floor_through_a_mapping_node_matches_cycles(tmp_path):
    cycles, troupe = direct_light_renders(textured_floor_scene(tmp_path), tmp_path)
    assert worst_region(troupe, cycles) < 0.03
    # Control: the same texture without its Mapping node is far off.
    unmapped = direct_light_renders(textured_floor_scene(tmp_path, mapped=False), tmp_path)[1]
    assert worst_region(unmapped, cycles) > 0.15


@pytest.mark.slow
def test_a_lamp_emitting_a_texture_matches_cycles_seen_and_in_what_it_lights(tmp_path):
    cycles, troupe = direct_light_renders(textured_lamp_scene(tmp_path), tmp_path)
    assert worst_region(troupe, cycles) < 0.03


@pytest.mark.slow
def test_a_cut_out_leaf_and_its_shadow_match_cycles(tmp_path):
    scene = cut_out_scene(tmp_path)
    scene.cycles.transparent_max_bounces = 8
    cycles, troupe = direct_light_renders(scene, tmp_path)
    assert worst_region(troupe, cycles) < 0.03
    # Control: the card without its alpha (an opaque square) casts a square shadow and hides the floor.
    bpy.data.materials["Leaf"].node_tree.links.remove(
        bpy.data.materials["Leaf"].node_tree.nodes["Principled BSDF"].inputs["Alpha"].links[0])
    troupe_settings(scene, samples=256, bounces=0, seed=1)
    opaque = render_still(scene, tmp_path / "opaque.exr")
    assert worst_region(opaque, cycles) > 0.15


@pytest.mark.slow
def test_a_normal_mapped_floor_matches_cycles(tmp_path):
    scene = normal_map_scene(tmp_path)
    cycles, troupe = direct_light_renders(scene, tmp_path)
    assert worst_region(troupe, cycles) < 0.03
    # Control: the floor without its normal map (the Normal Map node unlinked) is far off.
    tree = bpy.data.materials["Ridged"].node_tree
    tree.links.remove(tree.nodes["Diffuse BSDF"].inputs["Normal"].links[0])
    troupe_settings(scene, samples=256, bounces=0, seed=1)
    assert worst_region(render_still(scene, tmp_path / "flat.exr"), cycles) > 0.15


# --- bitwise: the Blender render is `troupe render` of the exported stage ------------------------------------------
@pytest.mark.parametrize("build", [textured_floor_scene, textured_lamp_scene, cut_out_scene, normal_map_scene,
                                   everything_scene], ids=["floor", "lamp", "cut-out", "normal-map", "everything"])
def test_a_textured_scene_renders_bitwise_as_troupe_render_of_its_export(build, tmp_path):
    image, reference, messages = blender_and_troupe_render(build(tmp_path), tmp_path, spp=8)
    assert "not supported" not in messages, messages
    assert np.isfinite(image).all() and image.mean() > 0.01
    assert np.array_equal(image, reference)


@pytest.mark.slow
def test_a_scene_with_every_feature_at_once_matches_cycles(tmp_path):
    """All of the above under the HDRI, with every bounce (16 in both, caustics through the glass included), 256
    spp: each region within 3 % (measured: 1.6 % at worst, most within 0.5 %)."""
    scene = everything_scene(tmp_path)
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device, cycles.samples, cycles.use_denoising, cycles.use_adaptive_sampling = "CPU", 256, False, False
    for bounces in ("max_bounces", "transmission_bounces", "glossy_bounces", "diffuse_bounces"):
        setattr(cycles, bounces, 16)
    cycles.transparent_max_bounces = 16
    cycles.filter_width, cycles.pixel_filter_type = 1.0, "BOX"
    cycles.caustics_reflective = cycles.caustics_refractive = True
    cycles.blur_glossy = 0.0
    scene.render.threads_mode, scene.render.threads = "FIXED", 2
    reference = render_still(scene, tmp_path / "cycles.exr")
    troupe_settings(scene, samples=256, bounces=16, seed=1)
    troupe = render_still(scene, tmp_path / "troupe.exr")
    assert worst_region(troupe, reference) < 0.03


# --- an image Blender cannot read ----------------------------------------------------------------------------------
def unreadable_images_scene(tmp_path):
    """A floor whose Image Texture's file was deleted after loading, and a card whose packed image is bytes that
    decode as nothing: Cycles renders both magenta."""
    scene = new_scene((64, 48))
    floor = textured_diffuse("Lost", colour_chequer(tmp_path / "lost.png"))
    plane(6, material=floor)
    (tmp_path / "lost.png").unlink()
    floor.node_tree.nodes["Image Texture"].image.reload()
    card = textured_diffuse("Garbled", colour_chequer(tmp_path / "garbled.png", seed=9))
    garbage = b"not a png at all " * 64
    card.node_tree.nodes["Image Texture"].image.pack(data=garbage, data_len=len(garbage))
    plane(1.5, location=(1.2, 0.8, 0.6), rotation_deg=(70, 0, 0), material=card)
    add_camera((0, -3.5, 5), (35, 0, 0), lens=30.0)
    add_light("SUN", energy=3.0, rotation_deg=(25, 15, 0), angle=0.0)
    _sky()
    return scene


@pytest.mark.slow
def test_missing_and_undecodable_images_render_magenta_as_in_cycles_with_a_warning(tmp_path, capfd):
    cycles, troupe = direct_light_renders(unreadable_images_scene(tmp_path), tmp_path)
    out = capfd.readouterr().out
    warned = [line for line in out.splitlines() if "Troupe:" in line and "magenta" in line]
    assert any("lost.png" in w and "/World/Looks/Lost" in w and "does not exist" in w for w in warned), out
    assert any("garbled.png" in w and "/World/Looks/Garbled" in w and "cannot be read" in w for w in warned), out
    worst = worst_region(troupe, cycles)
    print(f"worst region {worst:.4f}; ratios", np.round([troupe[r].mean((0, 1)) / np.maximum(
        cycles[r].mean((0, 1)), 0.05) for r in REGIONS], 3).tolist())
    assert worst < 0.03
    # Most of the image is a magenta surface in Cycles (red and blue lit, no green), and so in Troupe.
    magenta = (cycles[..., 0] > 0.05) & (cycles[..., 1] < 0.02 * cycles[..., 0])
    assert magenta.mean() > 0.5 and np.all(troupe[..., 1][magenta] < 0.02 * troupe[..., 0][magenta])
