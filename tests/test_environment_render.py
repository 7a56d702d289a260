"""A UsdLux DomeLight with a lat-long texture, rendered by the compiled tracer: the map seen where USD puts it, a
white furnace, light and BSDF sampling agreeing on a sun, and a clear error for a map that cannot be read."""
from __future__ import annotations

import numpy as np
import OpenImageIO as oiio
import pytest
from pxr import Gf, UsdLux, UsdShade

from test_usd_loader import add_mesh, load, new_stage, preview_material
from troupe.backend.render.tracer import PathTracer
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.backend.scene.usd_loader import SceneError


def write_image(path, pixels: np.ndarray) -> None:
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(pixels.shape[1], pixels.shape[0], pixels.shape[2], "float"))
    out.write_image(np.ascontiguousarray(pixels, np.float32))
    out.close()


def uv_sphere(stage, path, radius=1.0, rings=24, segments=48):
    points, counts, indices = [], [], []
    for i in range(rings + 1):
        theta = np.pi * i / rings
        for j in range(segments):
            phi = 2 * np.pi * j / segments
            points.append((radius * np.sin(theta) * np.cos(phi), radius * np.cos(theta),
                           radius * np.sin(theta) * np.sin(phi)))
    for i in range(rings):
        for j in range(segments):
            a, b = i * segments + j, i * segments + (j + 1) % segments
            counts.append(4)
            indices += [a, b, b + segments, a + segments]  # outward, counter-clockwise seen from outside
    return add_mesh(stage, path, points, counts, indices)


def dome(stage, texture=None, intensity=1.0, color=(1.0, 1.0, 1.0), rotate_x=0.0):
    light = UsdLux.DomeLight.Define(stage, "/W/Env")
    if texture is not None:
        light.CreateTextureFileAttr(str(texture))
    light.CreateIntensityAttr(intensity)
    light.CreateColorAttr(Gf.Vec3f(*color))
    if rotate_x:
        light.AddRotateXOp().Set(rotate_x)
    return light


def render(scene, width=32, height=32, spp=64, strategy="mis", max_depth=8):
    settings = RenderSettings(width, height, spp=spp, max_depth=max_depth, seed=7)
    tracer = PathTracer(scene, settings, strategy=strategy)
    tile = tracer.trace(WorkUnit(0, 0, 0, 0, width, height, 0, spp))
    return (tile.even.astype(np.float64) + tile.odd) / spp


def look(stage, direction: str, fov_tan=0.05):
    """The camera at the origin looking along `direction` (a USD camera looks down its −Z), a narrow view."""
    from pxr import UsdGeom

    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    rotation = {"+Z": (0, 180, 0), "-Z": (0, 0, 0), "+X": (0, -90, 0), "-X": (0, 90, 0), "+Y": (90, 0, 0),
                "-Y": (-90, 0, 0)}[direction]
    camera.AddRotateXYZOp().Set(Gf.Vec3f(*rotation))
    camera.CreateHorizontalApertureAttr(2 * fov_tan * 50.0)
    camera.CreateVerticalApertureAttr(2 * fov_tan * 50.0)
    camera.CreateFocalLengthAttr(50.0)


@pytest.mark.parametrize("direction, u, v", [("+Z", 0.5, 0.5), ("+X", 0.25, 0.5), ("-X", 0.75, 0.5),
                                             ("-Z", 0.0, 0.5), ("+Y", None, 0.0), ("-Y", None, 1.0)])
def test_the_map_is_seen_where_the_usd_latlong_layout_puts_it(tmp_path, direction, u, v):
    # Each texel's red and green are its own (u, v): the pixel the camera sees says where it looks in the map.
    height, width = 64, 128
    rows, columns = np.mgrid[0:height, 0:width]
    image = np.stack([(columns + 0.5) / width, (rows + 0.5) / height, np.full((height, width), 0.5)], axis=-1)
    write_image(tmp_path / "uv.exr", image)
    stage = new_stage(tmp_path)
    look(stage, direction)
    dome(stage, "uv.exr")
    pixel = render(load(stage), spp=1, max_depth=1)[16, 16]
    seen_u = pixel[0] if direction != "-Z" else min(pixel[0], 1.0 - pixel[0])  # the seam: either edge
    assert pixel[1] == pytest.approx(v, abs=0.03) and pixel[2] == 0.5
    if u is not None:  # at a pole every u is there
        assert seen_u == pytest.approx(u, abs=0.02)


def test_a_rotated_dome_turns_its_map_with_it(tmp_path):
    height, width = 64, 128
    image = np.zeros((height, width, 3), np.float32)
    image[: height // 4] = 1.0  # a bright sky near the map's up, +Y
    write_image(tmp_path / "sky.exr", image)
    stage = new_stage(tmp_path)
    look(stage, "+Z")
    dome(stage, "sky.exr", rotate_x=90.0)  # the light's +Y turned onto the world's +Z
    assert render(load(stage), spp=1, max_depth=1)[16, 16].min() == 1.0


def test_the_sky_seen_directly_is_its_texel_beside_a_sun_a_thousand_times_brighter(tmp_path):
    """Issue 22: a camera ray that leaves the scene reads the map at its own resolution, whatever the ray's length.
    A sun a thousand times the sky, blurred over the map (a coarse mip level), would add about 0.27 to every sky
    texel; the sky away from it must be the texel itself, and the sun where it is, the sun."""
    height, width = 128, 256
    sky = np.array([0.15, 0.21, 0.33], np.float32)
    image = np.tile(sky, (height, width, 1))
    image[30:36, 100:106] = 1000.0 * sky.mean()  # columns around u = 0.40: the sun is not at +Z (u = 0.5)
    write_image(tmp_path / "sun.exr", image)
    for direction, expected in (("+Z", sky), ("-X", sky), ("-Y", sky)):
        stage = new_stage(tmp_path, f"{direction}.usda")
        look(stage, direction, fov_tan=0.004)  # narrower than a texel (1.4 degrees)
        dome(stage, "sun.exr")
        seen = render(load(stage), width=8, height=8, spp=4, max_depth=1)
        assert np.abs(seen - expected).max() < 1e-6, direction
    # Control: looking at the sun's centre, the camera sees the sun, not the sky.
    stage = new_stage(tmp_path, "sun.usda")
    from pxr import UsdGeom

    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    u, v = 103.0 / width, 33.0 / height  # the sun's centre: longitude pi (1 - 2u), colatitude pi v
    camera.AddRotateYOp().Set(float(np.degrees(np.pi * (1.0 - 2.0 * u))) + 180.0)  # its -Z onto that longitude
    camera.AddRotateXOp().Set(float(90.0 - np.degrees(np.pi * v)))  # then up to the sun's latitude
    camera.CreateHorizontalApertureAttr(0.4)
    camera.CreateVerticalApertureAttr(0.4)
    camera.CreateFocalLengthAttr(50.0)
    dome(stage, "sun.exr")
    seen = render(load(stage), width=8, height=8, spp=4, max_depth=1)
    assert np.abs(seen - 1000.0 * sky.mean()).max() < 1e-3


def test_a_constant_map_is_the_constant_dome_and_a_white_sphere_in_it_a_white_furnace(tmp_path):
    write_image(tmp_path / "grey.exr", np.full((16, 32, 3), 0.25, np.float32))
    images = {}
    for name, texture, intensity in (("textured", "grey.exr", 4.0), ("constant", None, 1.0)):
        stage = new_stage(tmp_path, f"{name}.usda")
        from pxr import UsdGeom

        UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam")).AddTranslateOp().Set(Gf.Vec3d(0, 0, 4))
        sphere = uv_sphere(stage, "/W/Ball")
        material = preview_material(stage, "/W/White", diffuseColor=(1.0, 1.0, 1.0), roughness=1.0,
                                    specularColor=(0.0, 0.0, 0.0), useSpecularWorkflow=1)
        UsdShade.MaterialBindingAPI.Apply(sphere.GetPrim()).Bind(material)
        dome(stage, texture, intensity)
        images[name] = render(load(stage), spp=64)
    for image in images.values():
        assert image[0, 0] == pytest.approx([1.0, 1.0, 1.0])  # the map itself, behind the sphere
        # A convex white Lambertian surface under light of radiance 1 from everywhere reflects exactly 1.
        centre = image[12:20, 12:20]
        assert np.abs(centre.mean() - 1.0) < 0.02 and centre.max() < 1.15
    assert np.abs(images["textured"][12:20, 12:20].mean() - images["constant"][12:20, 12:20].mean()) < 0.02


def test_light_and_bsdf_sampling_agree_on_a_sun_and_mis_is_far_less_noisy(tmp_path):
    height, width = 64, 128
    image = np.full((height, width, 3), 0.05, np.float32)
    image[10:13, 60:63] = 2000.0  # a small sun high over +Z
    write_image(tmp_path / "sun.exr", image)
    stage = new_stage(tmp_path)
    from pxr import UsdGeom

    UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam")).AddTranslateOp().Set(Gf.Vec3d(0, 0, 3))
    floor = add_mesh(stage, "/W/Floor", [(-5, -1, -5), (5, -1, -5), (5, -1, 5), (-5, -1, 5)], [4], [0, 3, 2, 1])
    material = preview_material(stage, "/W/Grey", diffuseColor=(0.5, 0.5, 0.5), roughness=1.0,
                                specularColor=(0.0, 0.0, 0.0), useSpecularWorkflow=1)
    UsdShade.MaterialBindingAPI.Apply(floor.GetPrim()).Bind(material)
    dome(stage, "sun.exr")
    scene = load(stage)
    floor_rows = slice(20, None)
    reference = render(scene, spp=2048)[floor_rows]
    mis = render(scene, spp=64)[floor_rows]
    bsdf = render(scene, spp=1024, strategy="bsdf")[floor_rows]
    assert reference.mean() > 1.0  # the sun lights the floor
    assert bsdf.mean() == pytest.approx(reference.mean(), rel=0.05)  # what BSDF rays find, light sampling finds

    def rms(image):
        return float(np.sqrt(np.mean((image - reference) ** 2)))

    assert rms(mis) < 0.5 * rms(bsdf)  # with 16 times fewer samples


def test_an_unreadable_dome_texture_names_the_file_and_the_light(tmp_path):
    (tmp_path / "broken.exr").write_bytes(b"not an image")
    stage = new_stage(tmp_path)
    dome(stage, "broken.exr")
    with pytest.raises(SceneError, match=r"broken\.exr \(used by DomeLight /W/Env\)"):
        load(stage)


def test_a_second_textured_dome_and_other_layouts_give_their_colour_with_a_warning(tmp_path):
    write_image(tmp_path / "a.exr", np.full((8, 16, 3), 2.0, np.float32))
    stage = new_stage(tmp_path)
    dome(stage, "a.exr")
    second = UsdLux.DomeLight.Define(stage, "/W/Second")
    second.CreateTextureFileAttr("a.exr")
    ball = UsdLux.DomeLight.Define(stage, "/W/Ball")
    ball.CreateTextureFileAttr("a.exr")
    ball.CreateTextureFormatAttr("mirroredBall")
    scene = load(stage)
    assert scene.light_size[:, 0].tolist() == [1.0, 0.0, 0.0] and scene.light_environment.shape == (8, 16, 3)
    assert any("/W/Second" in w and "second DomeLight" in w for w in scene.warnings)
    assert any("/W/Ball" in w and "mirroredBall" in w for w in scene.warnings)
