"""Image textures in the compiled tracer: UsdUVTexture networks read from USD and rendered, checked against what
the texels and a few closed forms say (base colour, emission, roughness, metallic, cut-outs, normal maps, mip
levels), and the loader's reading of the network (st primvars and transforms, scale, bias, outputs, wraps, errors).
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

from test_environment_render import dome, render
from test_images import write_image
from test_usd_loader import add_mesh, load, new_stage, preview_material
from troupe.backend.scene import texture_bindings as layout
from troupe.backend.scene.images import srgb_decode
from troupe.backend.scene.usd_loader import SceneError

N = 16  # image side in pixels; the camera sees the plane's st square exactly, a texel per pixel


def plane_stage(tmp_path, name="scene.usda", z=0.0, path="/W/Plane", size=1.0, camera=True):
    """A square of side 2·size at height z facing +Z with st over [0, 1]², and the camera 2 above the origin looking
    down with a view exactly 2 wide at z = 0."""
    stage = new_stage(tmp_path, name, camera=camera)
    if camera:
        cam = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
        cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, 2))
        cam.CreateFocalLengthAttr(50.0)
        cam.CreateHorizontalApertureAttr(50.0)
        cam.CreateVerticalApertureAttr(50.0)
    add_plane(stage, path, z, size)
    return stage


def add_plane(stage, path, z=0.0, size=1.0):
    s = size
    mesh = add_mesh(stage, path, [(-s, -s, z), (s, -s, z), (s, s, z), (-s, s, z)], [4], [0, 1, 2, 3])
    st = UsdGeom.PrimvarsAPI(mesh).CreatePrimvar("st", Sdf.ValueTypeNames.TexCoord2fArray,
                                                 UsdGeom.Tokens.faceVarying)
    st.Set([(0, 0), (1, 0), (1, 1), (0, 1)])
    return mesh


def textured(stage, material_path, bindings: dict, transform=None, **constants) -> UsdShade.Material:
    """A UsdPreviewSurface whose inputs in `bindings` read textures: input name → dict(file=, output="rgb",
    colour_space="raw", scale=None, bias=None, wrap="repeat")."""
    material = preview_material(stage, material_path, **constants)
    surface = UsdShade.Shader(stage.GetPrimAtPath(material_path + "/Surface"))
    reader = UsdShade.Shader.Define(stage, material_path + "/Reader")
    reader.CreateIdAttr("UsdPrimvarReader_float2")
    reader.CreateInput("varname", Sdf.ValueTypeNames.Token).Set("st")
    st_source = reader.ConnectableAPI()
    if transform is not None:
        node = UsdShade.Shader.Define(stage, material_path + "/Transform")
        node.CreateIdAttr("UsdTransform2d")
        node.CreateInput("in", Sdf.ValueTypeNames.Float2).ConnectToSource(st_source, "result")
        for key, value in transform.items():
            node.CreateInput(key, Sdf.ValueTypeNames.Float if key == "rotation" else Sdf.ValueTypeNames.Float2
                             ).Set(value)
        st_source = node.ConnectableAPI()
    for k, (input_name, spec) in enumerate(bindings.items()):
        tex = UsdShade.Shader.Define(stage, f"{material_path}/Texture{k}")
        tex.CreateIdAttr("UsdUVTexture")
        tex.CreateInput("file", Sdf.ValueTypeNames.Asset).Set(str(spec["file"]))
        tex.CreateInput("sourceColorSpace", Sdf.ValueTypeNames.Token).Set(spec.get("colour_space", "raw"))
        tex.CreateInput("st", Sdf.ValueTypeNames.Float2).ConnectToSource(st_source, "result")
        for wrap in ("wrapS", "wrapT"):
            tex.CreateInput(wrap, Sdf.ValueTypeNames.Token).Set(spec.get("wrap", "repeat"))
        for key in ("scale", "bias"):
            if spec.get(key) is not None:
                tex.CreateInput(key, Sdf.ValueTypeNames.Float4).Set(Gf.Vec4f(*spec[key]))
        output = spec.get("output", "rgb")
        value_type = Sdf.ValueTypeNames.Float3 if output == "rgb" else Sdf.ValueTypeNames.Float
        tex.CreateOutput(output, value_type)
        input_type = {"diffuseColor": Sdf.ValueTypeNames.Color3f, "emissiveColor": Sdf.ValueTypeNames.Color3f,
                      "normal": Sdf.ValueTypeNames.Normal3f}.get(input_name, Sdf.ValueTypeNames.Float)
        surface.CreateInput(input_name, input_type).ConnectToSource(tex.ConnectableAPI(), output)
    return material


def bind(stage, prim_path, material):
    UsdShade.MaterialBindingAPI.Apply(stage.GetPrimAtPath(prim_path)).Bind(material)


def blocks(values: np.ndarray, block: int) -> np.ndarray:
    """Each texel of `values` (h, w, c) repeated into block × block texels."""
    return np.repeat(np.repeat(values, block, axis=0), block, axis=1)


def block_interiors(image: np.ndarray, block: int) -> np.ndarray:
    """The pixels of each block × block square away from its edges (where bilinear filtering mixes blocks)."""
    keep = np.zeros(image.shape[0], bool)
    for start in range(0, image.shape[0], block):
        keep[start + 1:start + block - 1] = True
    return image[keep][:, keep]


def _chequer(tmp_path, name="tex.png"):
    rng = np.random.default_rng(3)
    levels = rng.integers(0, 256, (N // 4, N // 4, 3)).astype(np.uint8)
    write_image(tmp_path / name, blocks(levels, 4), "uint8")
    return levels


def colour_levels(tmp_path, name="tex.png"):
    """A PNG of random colours in 4 × 4 texel squares; its path."""
    _chequer(tmp_path, name)
    return tmp_path / name


# --- base colour ----------------------------------------------------------------------------------------------
def test_a_textured_plane_under_a_white_sky_shows_its_texels_decoded_from_srgb(tmp_path):
    levels = _chequer(tmp_path)
    stage = plane_stage(tmp_path)
    bind(stage, "/W/Plane", textured(stage, "/W/Mat", {"diffuseColor": dict(file=tmp_path / "tex.png",
                                                                            colour_space="sRGB")},
                                     roughness=1.0, useSpecularWorkflow=1, specularColor=(0.0, 0.0, 0.0)))
    dome(stage)
    scene = load(stage)
    # BSDF sampling of a Lambertian plane under a sky of radiance 1: every path carries exactly the albedo.
    image = render(scene, N, N, spp=8, strategy="bsdf", max_depth=2)
    expected = srgb_decode(blocks(levels, 4) / 255.0)
    # Image rows run from the top, as the file's do: st's t runs up the image, and the camera sees it upright.
    assert np.abs(block_interiors(image, 4) - block_interiors(expected, 4)).max() < 1e-5
    flipped = np.abs(block_interiors(image, 4) - block_interiors(expected[::-1], 4)).max()
    assert flipped > 0.05  # the control: the texture upside down would not pass


def _same_as_constant(tmp_path, input_name, value, **constants):
    """Render a plane whose input reads a constant texture, and the plane with the constant itself."""
    pixels = np.full((4, 4, 3), value, np.float32)
    write_image(tmp_path / "constant.exr", pixels, "float")
    images = []
    for texture in (True, False):
        stage = plane_stage(tmp_path, f"{input_name}{texture}.usda")
        if texture:
            output = "rgb" if input_name in ("diffuseColor", "emissiveColor") else "r"
            material = textured(stage, "/W/Mat", {input_name: dict(file=tmp_path / "constant.exr", output=output)},
                                **constants)
        else:
            own = (value,) * 3 if input_name in ("diffuseColor", "emissiveColor") else value
            material = preview_material(stage, "/W/Mat", **{input_name: own}, **constants)
        bind(stage, "/W/Plane", material)
        dome(stage, color=(0.6, 0.7, 0.8))
        images.append(render(load(stage), 8, 8, spp=16, max_depth=4))
    return images


@pytest.mark.parametrize("input_name, value, constants", [
    ("diffuseColor", 0.3, dict(roughness=0.4, metallic=0.5)),
    ("roughness", 0.25, dict(diffuseColor=(0.5, 0.4, 0.3), metallic=0.7)),
    ("metallic", 0.6, dict(diffuseColor=(0.9, 0.5, 0.2), roughness=0.3)),
    ("emissiveColor", 2.5, dict(diffuseColor=(0.2, 0.2, 0.2))),
])
def test_a_constant_texture_renders_as_the_constant_it_holds(tmp_path, input_name, value, constants):
    with_texture, without = _same_as_constant(tmp_path, input_name, value, **constants)
    # The same random numbers through the textured copy of the material: the same image, to rounding.
    assert np.allclose(with_texture, without, rtol=1e-6, atol=1e-7)
    assert with_texture.std() > 0 or input_name == "emissiveColor"  # the paths did scatter


# --- emission -------------------------------------------------------------------------------------------------
def _emitter_stage(tmp_path, levels, name="emitter.usda"):
    write_image(tmp_path / "glow.exr", blocks(levels, 4), "float")
    stage = plane_stage(tmp_path, name)
    bind(stage, "/W/Plane", textured(stage, "/W/Glow", {"emissiveColor": dict(file=tmp_path / "glow.exr",
                                                                             scale=(2.0, 2.0, 2.0, 1.0))},
                                     diffuseColor=(0.0, 0.0, 0.0)))
    return stage


def test_a_textured_emitter_seen_directly_shows_its_texels_times_the_scale(tmp_path):
    levels = np.random.default_rng(4).random((N // 4, N // 4, 3)).astype(np.float32)
    image = render(load(_emitter_stage(tmp_path, levels)), N, N, spp=4, max_depth=1)
    assert np.abs(block_interiors(image, 4) - block_interiors(2.0 * blocks(levels, 4), 4)).max() < 1e-5


def test_light_sampling_of_a_textured_emitter_agrees_with_bsdf_sampling(tmp_path):
    levels = np.zeros((N // 4, N // 4, 3), np.float32)
    levels[:, :2] = (4.0, 1.0, 0.5)  # one half glows, the other is dark: the texture, not the mean, must light
    stage = _emitter_stage(tmp_path, levels)
    # The emitter turned face down just above the camera (which sees only the floor below), lighting a white floor.
    UsdGeom.Xformable(stage.GetPrimAtPath("/W/Plane")).AddTranslateOp().Set(Gf.Vec3d(0, 0, 0.6))
    UsdGeom.Xformable(stage.GetPrimAtPath("/W/Plane")).AddScaleOp().Set(Gf.Vec3f(1, 1, -1))
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.GetPrim().GetAttribute("xformOp:translate").Set(Gf.Vec3d(0, 0, 0.5))
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.01, 100.0))
    add_plane(stage, "/W/Floor", z=0.0, size=1.0)
    bind(stage, "/W/Floor", preview_material(stage, "/W/White", diffuseColor=(0.8, 0.8, 0.8), roughness=1.0,
                                             useSpecularWorkflow=1, specularColor=(0.0, 0.0, 0.0)))
    scene = load(stage)
    mis = render(scene, 8, 8, spp=512, max_depth=2)
    bsdf = render(scene, 8, 8, spp=512, strategy="bsdf", max_depth=2)
    left, right = mis[:, :4].mean(), mis[:, 4:].mean()
    assert left > 1.3 * right  # the floor under the glowing half is the brighter
    # Both strategies are unbiased only if a light sample reads the texture where it lands (the mean would not do).
    assert left == pytest.approx(bsdf[:, :4].mean(), rel=0.03) and right == pytest.approx(bsdf[:, 4:].mean(),
                                                                                           rel=0.05)


# --- cut-outs ---------------------------------------------------------------------------------------------------
def _card_over_floor(tmp_path, alpha_left, alpha_right, threshold=0.5):
    """A black card at z = 1 whose alpha is `alpha_left` on its left half and `alpha_right` on its right, over a
    white floor at z = 0, with the sun straight above: the camera sees the card, or the floor through it."""
    pixels = np.zeros((4, 4, 4), np.float32)
    pixels[:, :2, 3], pixels[:, 2:, 3] = alpha_left, alpha_right
    name = f"card{alpha_left}-{alpha_right}"
    write_image(tmp_path / f"{name}.exr", pixels, "float")
    stage = plane_stage(tmp_path, f"{name}.usda", path="/W/Card", z=1.0, size=2.0)
    bind(stage, "/W/Card", textured(stage, "/W/CardMat", {"opacity": dict(file=tmp_path / f"{name}.exr", output="a",
                                                                          wrap="clamp")},
                                    diffuseColor=(0.0, 0.0, 0.0), opacityThreshold=threshold,
                                    useSpecularWorkflow=1, specularColor=(0.0, 0.0, 0.0)))
    add_plane(stage, "/W/Floor", z=0.0, size=4.0)
    bind(stage, "/W/Floor", preview_material(stage, "/W/White", diffuseColor=(0.8, 0.8, 0.8), roughness=1.0,
                                             useSpecularWorkflow=1, specularColor=(0.0, 0.0, 0.0)))
    sun = UsdLux.DistantLight.Define(stage, "/W/Sun")  # shines along its −Z: straight down
    sun.CreateIntensityAttr(math.pi)
    sun.CreateAngleAttr(0.0)  # irradiance π
    return stage


def test_camera_and_shadow_rays_pass_a_cut_outs_masked_part(tmp_path):
    scene = load(_card_over_floor(tmp_path, alpha_left=0.4, alpha_right=0.6))
    assert scene.opacity_threshold is not None and scene.transmission is None  # a mask, not glass
    image = render(scene, N, N, spp=4, max_depth=2)
    # The camera's view is the card's middle half (it is 4 wide, 1 below the camera). Through its masked left half
    # the floor is lit by the sun through that half: 0.8 · π / π. Its right half is opaque and black.
    left, right = image[:, :N // 2 - 1], image[:, N // 2 + 1:]
    assert np.abs(left - 0.8).max() < 1e-4
    assert np.abs(right).max() == 0.0


def test_a_cut_out_below_its_threshold_everywhere_casts_no_shadow_and_above_it_is_solid(tmp_path):
    masked = render(load(_card_over_floor(tmp_path, 0.2, 0.2)), 8, 8, spp=2, max_depth=2)
    solid = render(load(_card_over_floor(tmp_path, 0.9, 0.9)), 8, 8, spp=2, max_depth=2)
    assert np.abs(masked - 0.8).max() < 1e-4 and solid.max() == 0.0


# --- normal maps ------------------------------------------------------------------------------------------------
def _normal_mapped(tmp_path, tangent_normal, sun_direction, name):
    """A grey plane whose normal map holds one tangent-space normal everywhere, lit only by a sun whose light
    travels along −sun_direction (UsdPreviewSurface's normal map convention: rgb · 2 − 1)."""
    encoded = (np.asarray(tangent_normal, np.float32) + 1.0) / 2.0
    write_image(tmp_path / f"{name}.exr", np.tile(encoded, (4, 4, 1)), "float")
    stage = plane_stage(tmp_path, f"{name}.usda")
    bind(stage, "/W/Plane", textured(stage, "/W/Bumpy", {"normal": dict(file=tmp_path / f"{name}.exr",
                                                                        scale=(2, 2, 2, 1), bias=(-1, -1, -1, 0))},
                                     diffuseColor=(0.5, 0.5, 0.5), roughness=1.0, useSpecularWorkflow=1,
                                     specularColor=(0.0, 0.0, 0.0)))
    sun = UsdLux.DistantLight.Define(stage, "/W/Sun")
    sun.CreateIntensityAttr(math.pi)
    sun.CreateAngleAttr(0.0)  # irradiance π
    d = np.asarray(sun_direction, np.float64) / np.linalg.norm(sun_direction)
    # The light's +Z turned onto d, so that its light travels along −d.
    axis = np.cross((0.0, 0.0, 1.0), d)
    angle = math.degrees(math.acos(np.clip(d[2], -1, 1)))
    if np.linalg.norm(axis) > 1e-9:
        rotation = Gf.Rotation(Gf.Vec3d(*axis), angle)
        UsdGeom.Xformable(sun.GetPrim()).AddTransformOp().Set(Gf.Matrix4d().SetRotate(rotation))
    return render(load(stage), 8, 8, spp=2, max_depth=2)


def test_a_flat_normal_map_changes_nothing_and_a_tilted_one_shades_by_its_normal(tmp_path):
    tilt = math.radians(30)
    sun = (0.0, math.sin(math.radians(20)), math.cos(math.radians(20)))
    flat = _normal_mapped(tmp_path, (0.0, 0.0, 1.0), sun, "flat")
    # Lambert under a sun of irradiance π: 0.5 · cos(angle between the shading normal and the sun).
    assert np.abs(flat - 0.5 * math.cos(math.radians(20))).max() < 1e-4
    towards = _normal_mapped(tmp_path, (0.0, math.sin(tilt), math.cos(tilt)), sun, "towards")
    away = _normal_mapped(tmp_path, (0.0, -math.sin(tilt), math.cos(tilt)), sun, "away")
    # Tangent-space +Y is the direction of increasing t, world +Y on this plane: tilting towards the sun by 30°
    # leaves 10° between them, away leaves 50°.
    assert np.abs(towards - 0.5 * math.cos(math.radians(10))).max() < 1e-3
    assert np.abs(away - 0.5 * math.cos(math.radians(50))).max() < 1e-3
    along_s = _normal_mapped(tmp_path, (math.sin(tilt), 0.0, math.cos(tilt)), (1.0, 0.0, 1.0), "along_s")
    assert np.abs(along_s - 0.5 * math.cos(math.radians(15))).max() < 1e-3  # +X is +s: 45° − 30°


# --- mip levels -------------------------------------------------------------------------------------------------
def test_a_fine_chequer_far_below_a_pixel_reads_its_mean_from_the_mip_pyramid(tmp_path):
    size = 16 * N  # 16 texels a pixel, 4 across the texture footprint (a quarter pixel)
    chequer = ((np.indices((size, size)).sum(axis=0) % 2) * 1.0).astype(np.float32)
    write_image(tmp_path / "fine.exr", np.repeat(chequer[..., None], 3, axis=2), "float")
    stage = plane_stage(tmp_path)
    bind(stage, "/W/Plane", textured(stage, "/W/Fine", {"diffuseColor": dict(file=tmp_path / "fine.exr")},
                                     roughness=1.0, useSpecularWorkflow=1, specularColor=(0.0, 0.0, 0.0)))
    dome(stage)
    image = render(load(stage), N, N, spp=1, strategy="bsdf", max_depth=2)
    # Level 2 averages each 4 × 4 block of the chequer: 0.5 exactly, whatever the jitter; level 0 alone would
    # give 0 or 1 (or a bilinear mix of them) at each sample.
    assert np.abs(image - 0.5).max() < 1e-4


# --- the loader -------------------------------------------------------------------------------------------------
def test_the_loader_reads_outputs_scale_bias_wraps_and_a_uv_transform(tmp_path):
    write_image(tmp_path / "rough.png", np.zeros((2, 2, 3), np.uint8), "uint8")
    stage = plane_stage(tmp_path)
    material = textured(stage, "/W/Mat", {"roughness": dict(file=tmp_path / "rough.png", output="g",
                                                            scale=(1, 0.5, 1, 1), bias=(0, 0.25, 0, 0),
                                                            wrap="mirror")},
                        transform=dict(scale=(2.0, 3.0), rotation=90.0, translation=(0.5, 0.25)))
    bind(stage, "/W/Plane", material)
    scene = load(stage)
    row = scene.material_names.index("/W/Mat")
    binding = scene.material_textures[row, layout.ROUGHNESS]
    assert binding[layout.IMAGE] == 0 and binding[layout.OUTPUT] == layout.OUTPUTS["g"]
    assert list(binding[layout.SCALE:layout.SCALE + 4]) == [1, 0.5, 1, 1]
    assert list(binding[layout.BIAS:layout.BIAS + 4]) == [0, 0.25, 0, 0]
    assert binding[layout.WRAP_S] == binding[layout.WRAP_T] == layout.WRAP_MIRROR
    # UsdTransform2d: scale, then rotate, then translate: (s, t) = (1, 0) → (2, 0) → (0, 2) → (0.5, 2.25).
    st_map = binding[layout.ST:layout.ST + 6].reshape(2, 3)
    assert np.allclose(st_map @ (1.0, 0.0, 1.0), (0.5, 2.25))
    assert (scene.material_textures[row, [layout.BASE_COLOR, layout.NORMAL], layout.IMAGE] == -1).all()
    assert scene.texcoords.shape == (2, 3, 2) and scene.texture_texels.shape[1] == 4
    assert not any("not supported" in w for w in scene.warnings)


def test_the_same_image_in_two_materials_is_held_once(tmp_path):
    write_image(tmp_path / "a.png", np.full((2, 2, 3), 100, np.uint8), "uint8")
    (tmp_path / "copy").mkdir()
    write_image(tmp_path / "copy" / "a.png", np.full((2, 2, 3), 100, np.uint8), "uint8")
    stage = plane_stage(tmp_path)
    add_plane(stage, "/W/Other", z=-1.0)
    bind(stage, "/W/Plane", textured(stage, "/W/A", {"diffuseColor": dict(file=tmp_path / "a.png")}))
    bind(stage, "/W/Other", textured(stage, "/W/B", {"diffuseColor": dict(file=tmp_path / "copy" / "a.png")}))
    scene = load(stage)
    assert len(scene.texture_table) == 1


def test_an_unreadable_image_is_an_error_naming_the_file_and_the_material(tmp_path):
    (tmp_path / "broken.png").write_bytes(b"not a png")
    stage = plane_stage(tmp_path)
    bind(stage, "/W/Plane", textured(stage, "/W/Broken", {"diffuseColor": dict(file=tmp_path / "broken.png")}))
    with pytest.raises(SceneError, match=r"broken\.png.*/W/Broken"):
        load(stage)
    stage = plane_stage(tmp_path, "missing.usda")
    bind(stage, "/W/Plane", textured(stage, "/W/Missing", {"diffuseColor": dict(file=tmp_path / "nowhere.png")}))
    with pytest.raises(SceneError, match=r"nowhere\.png.*/W/Missing"):
        load(stage)


def test_scenes_without_textures_carry_no_texture_arrays(tmp_path):
    stage = plane_stage(tmp_path)
    bind(stage, "/W/Plane", preview_material(stage, "/W/Plain", diffuseColor=(0.5, 0.5, 0.5)))
    scene = load(stage)
    assert scene.texcoords is None and scene.texture_texels is None and scene.material_textures is None
    assert scene.opacity_threshold is None


def test_an_undecodable_image_reads_as_one_magenta_texel_when_the_loader_is_asked_to(tmp_path):
    (tmp_path / "broken.png").write_bytes(b"not a png")
    stage = plane_stage(tmp_path)
    bind(stage, "/W/Plane", textured(stage, "/W/Broken", {"diffuseColor": dict(file=tmp_path / "broken.png"),
                                                          "roughness": dict(file=tmp_path / "gone.exr",
                                                                            output="r")}))
    stage.GetRootLayer().Save()
    from troupe.backend.scene.usd_loader import load_usd

    scene = load_usd(stage.GetRootLayer().realPath, missing_textures="magenta")
    # Both inputs read the one magenta texel: a single image of a single level, 1 × 1.
    assert scene.texture_table.tolist() == [[1, 0, 1, 1]]
    np.testing.assert_array_equal(scene.texture_texels, [[1.0, 0.0, 1.0, 1.0]])
    warned = [w for w in scene.warnings if "magenta" in w]
    assert len(warned) == 2 and all("/W/Broken" in w for w in warned)
    assert any("broken.png" in w and "cannot be read" in w for w in warned)
    assert any("gone.exr" in w and "does not exist" in w for w in warned)
    with pytest.raises(SceneError, match=r"broken\.png.*/W/Broken"):
        load_usd(stage.GetRootLayer().realPath, missing_textures="error")
