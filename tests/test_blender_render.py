"""The Troupe render engine inside bpy 5.0.1: F12's code path (`bpy.ops.render.render`), bitwise against
`troupe render` of the exported USD, brightness against Cycles per light type, the persistent backend, Esc, and
the messages of failures."""
from __future__ import annotations

import math
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
import OpenEXR  # noqa: E402

from test_blender_export import add_camera, add_light, cornell_box, diffuse, instances_scene, new_scene, \
    new_world  # noqa: E402
from troupe.addon import engine as engine_module  # noqa: E402
from troupe.addon import session  # noqa: E402
from troupe.addon.export import export_depsgraph  # noqa: E402

TROUPE = Path(sys.executable).with_name("troupe")


@pytest.fixture(scope="module", autouse=True)
def addon():
    import troupe.addon

    troupe.addon.register()
    yield
    troupe.addon.unregister()


def read_rgb(path) -> np.ndarray:
    with OpenEXR.File(str(path)) as exr:
        channels = exr.channels()
        pixels = channels["RGBA"].pixels if "RGBA" in channels else channels["RGB"].pixels
        return np.array(pixels[..., :3], np.float32)


def troupe_settings(scene, samples=16, bounces=4, seed=7, actors=2):
    scene.render.engine = "TROUPE"
    scene.troupe.samples, scene.troupe.max_bounces, scene.troupe.seed = samples, bounces, seed
    scene.troupe.actors = actors


def render_still(scene, path) -> np.ndarray:
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    return read_rgb(path)


def child_processes() -> list[str]:
    """Command lines of this process's live children (actor processes among them)."""
    found = []
    for pid in filter(str.isdigit, os.listdir("/proc")):
        try:
            with open(f"/proc/{pid}/stat") as stat:
                fields = stat.read().rsplit(")", 1)[1].split()
            if int(fields[1]) == os.getpid() and fields[0] != "Z":
                with open(f"/proc/{pid}/cmdline", "rb") as cmdline:
                    found.append(cmdline.read().replace(b"\0", b" ").decode())
        except (FileNotFoundError, ProcessLookupError, IndexError):
            continue
    return [c for c in found if "multiprocessing.spawn" in c]


# --- registration: the engine, its settings and panels -----------------------------------------------------------
def test_troupe_is_a_render_engine_with_cycles_style_settings():
    from types import SimpleNamespace

    from troupe.addon import ui

    scene = new_scene((200, 100))
    scene.render.resolution_percentage = 50
    scene.render.engine = "TROUPE"
    assert engine_module.TroupeRenderEngine.bl_label == "Troupe"
    props = scene.troupe
    assert (props.samples, props.max_bounces, props.seed, props.actors) == (64, 4, 0, 0)
    assert props.backend == "LOCAL" and props.use_load_balancing
    # Cycles' defaults: no noise threshold, no time limit, the same noise pattern every frame.
    assert not props.use_adaptive_sampling and props.adaptive_threshold == pytest.approx(0.03)
    assert (props.adaptive_min_samples, props.time_limit, props.use_animated_seed) == (16, 0.0, False)
    assert session.Sampling.of(scene) == session.Sampling(None, 16, 0.0)
    settings = session.render_settings(scene)
    assert (settings.width, settings.height, settings.spp, settings.max_depth) == (100, 50, 64, 6)
    assert props.sampler == "SOBOL" and settings.sampler == "sobol"
    props.sampler = "INDEPENDENT"
    assert session.render_settings(scene).sampler == "independent"
    world = bpy.data.worlds.new("Panels")
    for panel in ui.classes:  # (the world's Preview panel needs a world too)
        assert panel.poll(SimpleNamespace(engine="TROUPE", world=world))
        assert not panel.poll(SimpleNamespace(engine="CYCLES", world=world))
    # Blender's own material, light and world panels are shown for Troupe; EEVEE's own settings are not.
    from bl_ui import properties_data_light, properties_material, properties_world

    assert "TROUPE" in properties_material.EEVEE_MATERIAL_PT_surface.COMPAT_ENGINES
    assert "TROUPE" in properties_material.MATERIAL_PT_preview.COMPAT_ENGINES  # previews are Troupe's
    assert "TROUPE" in properties_data_light.DATA_PT_preview.COMPAT_ENGINES
    assert "TROUPE" in properties_data_light.DATA_PT_EEVEE_light.COMPAT_ENGINES
    assert "TROUPE" in properties_world.EEVEE_WORLD_PT_surface.COMPAT_ENGINES
    assert "TROUPE" not in properties_world.EEVEE_WORLD_PT_mist.COMPAT_ENGINES


# --- bitwise: Blender's render is `troupe render` of the exported scene ------------------------------------------
def lights_and_depth_of_field_scene():
    """The instances scene lit by every light type, seen through a camera with depth of field."""
    scene = instances_scene()
    add_light("POINT", "Bulb", energy=200.0, location=(-2, -1, 3), shadow_soft_size=0.0)
    add_light("POINT", "Globe", energy=200.0, location=(2, -1, 3), shadow_soft_size=0.4)
    add_light("SPOT", "Spot", energy=400.0, location=(0, -3, 4), rotation_deg=(40, 0, 0), shadow_soft_size=0.0,
              spot_size=math.radians(50), spot_blend=0.3)
    add_light("AREA", "Square", energy=200.0, location=(-3, 1, 3), size=0.8)
    add_light("AREA", "Rectangle", energy=200.0, location=(3, 1, 3), shape="RECTANGLE", size=0.5, size_y=1.5)
    add_light("AREA", "Disk", energy=200.0, location=(0, 2, 3), shape="DISK", size=1.0)
    camera = scene.camera.data
    camera.dof.use_dof = True
    camera.dof.aperture_fstop = 1.4
    camera.dof.focus_distance = 9.0
    return scene


def blender_and_troupe_render(scene, tmp_path, spp=16) -> tuple[np.ndarray, np.ndarray, str]:
    """The scene rendered by Blender with Troupe (frame 1, max depth 6, seed 7, not animated: the noise of frame
    0), and its exported stage rendered by `troupe render` likewise: (Blender's image, the command's image, the
    command's stderr)."""
    troupe_settings(scene, samples=spp, bounces=4)
    scene.frame_set(1)
    image = render_still(scene, tmp_path / "blender.exr")
    usd = tmp_path / "scene.usda"
    stage = export_depsgraph(bpy.context.evaluated_depsgraph_get()).stage  # the stage owns its in-memory layer
    stage.GetRootLayer().Export(str(usd))
    width, height = scene.render.resolution_x, scene.render.resolution_y
    done = subprocess.run([str(TROUPE), "render", str(usd), "-o", str(tmp_path / "troupe.exr"), "--spp", str(spp),
                           "--resolution", f"{width}x{height}", "--max-depth", "6", "--seed", "7", "--actors", "1"],
                          capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    return image, read_rgb(tmp_path / "troupe.exr"), done.stderr


@pytest.mark.parametrize("build", [cornell_box, instances_scene, lights_and_depth_of_field_scene],
                         ids=["cornell", "instances", "lights-and-dof"])
def test_blender_render_is_bitwise_troupe_render_of_the_exported_usd(build, tmp_path):
    scene = build()
    image, reference, _ = blender_and_troupe_render(scene, tmp_path)
    assert image.shape == (scene.render.resolution_y, scene.render.resolution_x, 3)
    assert np.isfinite(image).all() and image.mean() > 0.01
    assert np.array_equal(image, reference)


def test_an_animated_seed_changes_the_noise_each_frame_and_an_unanimated_one_does_not(tmp_path):
    scene = cornell_box((32, 32))
    troupe_settings(scene, samples=4)
    scene.frame_set(1)
    still = [render_still(scene, tmp_path / "still1.exr")]
    scene.frame_set(2)
    still.append(render_still(scene, tmp_path / "still2.exr"))
    assert np.array_equal(still[0], still[1])  # nothing moved, and the noise is frame 0's in both
    scene.troupe.use_animated_seed = True
    animated = [render_still(scene, tmp_path / "animated2.exr")]
    scene.frame_set(1)
    animated.append(render_still(scene, tmp_path / "animated1.exr"))
    # The random numbers are a function of the frame: the noise differs, the mean does not.
    assert not np.array_equal(animated[0], animated[1]) and not np.array_equal(animated[1], still[0])
    assert animated[0].mean() == pytest.approx(animated[1].mean(), rel=0.1)
    scene.frame_set(0)
    assert np.array_equal(render_still(scene, tmp_path / "animated0.exr"), still[0])


def test_an_animated_frame_is_the_still_render_of_its_pose(tmp_path):
    # Frames differ only by what moved: frame 3 of an animation in which the tall box slides is bitwise the render of
    # a still scene with the box put where frame 3 has it, and differs from frame 1.
    scene = cornell_box((32, 32))
    troupe_settings(scene, samples=4)
    tall = bpy.data.objects["Tall"]
    start, shift = tall.location.x, 0.3 * tall.dimensions.x
    tall.keyframe_insert("location", frame=1)
    tall.location.x = start + shift
    tall.keyframe_insert("location", frame=3)
    scene.frame_set(1)
    first = render_still(scene, tmp_path / "frame1.exr")
    scene.frame_set(3)
    animated = render_still(scene, tmp_path / "frame3.exr")
    tall.animation_data_clear()
    tall.location.x = start + shift
    scene.frame_set(3)
    still = render_still(scene, tmp_path / "still.exr")
    assert np.array_equal(animated, still)
    assert not np.array_equal(animated, first)


# --- the persistent backend --------------------------------------------------------------------------------------
def test_the_backend_stays_warm_and_an_unchanged_scene_is_not_placed_again(tmp_path):
    scene = cornell_box((32, 32))
    troupe_settings(scene, samples=4)
    render_still(scene, tmp_path / "a.exr")
    backend = session.session().backend
    pids, blocks = backend.pids, backend.shared_memory_names
    render_still(scene, tmp_path / "b.exr")
    assert session.session().backend is backend and backend.pids == pids
    assert backend.shared_memory_names == blocks
    bpy.data.objects["Tall"].location.x += 0.1
    render_still(scene, tmp_path / "c.exr")
    assert backend.pids == pids and backend.shared_memory_names != blocks
    scene.troupe.actors = 1  # a different backend configuration starts a new troupe
    render_still(scene, tmp_path / "d.exr")
    assert session.session().backend.pids != pids and len(session.session().backend.pids) == 1
    session.free()
    assert child_processes() == []


def test_an_animation_where_only_the_camera_moves_places_the_geometry_once(tmp_path):
    scene = cornell_box((24, 24))
    troupe_settings(scene, samples=2)
    camera = scene.camera
    for frame, x in ((1, -0.2), (2, 0.0), (3, 0.2)):
        camera.location.x = x
        camera.keyframe_insert("location", frame=frame)
    scene.frame_start, scene.frame_end = 1, 3
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.filepath = str(tmp_path / "frame_")
    frames = []

    def record(*_):
        result = session.session().last_result
        frames.append((scene.frame_current, dict(result.placed), set(result.reused), result.bvh_built))

    bpy.app.handlers.render_post.append(record)
    try:
        bpy.ops.render.render(animation=True)
    finally:
        bpy.app.handlers.render_post.remove(record)
    assert [f[0] for f in frames] == [1, 2, 3]
    assert "geometry" in frames[0][1] and frames[0][3] == ["actor-0", "actor-1"]
    for _, placed, reused, bvh_built in frames[1:]:
        assert list(placed) == ["camera"] and "geometry" in reused and bvh_built == []
    images = [read_rgb(tmp_path / f"frame_{n:04d}.exr") for n in (1, 2, 3)]
    assert all(np.isfinite(i).all() and i.mean() > 0.01 for i in images)
    assert not np.array_equal(images[0], images[2])


# --- Esc and failures ----------------------------------------------------------------------------------------------
class _EscAfter:
    """The render engine as the session sees it, with Esc pressed `seconds` after the render starts."""

    def __init__(self, engine, seconds):
        self._engine, self._deadline = engine, time.monotonic() + seconds
        self.pressed_at = None

    def test_break(self):
        if time.monotonic() < self._deadline:
            return False
        self.pressed_at = self.pressed_at or time.monotonic()
        return True

    def __getattr__(self, name):
        return getattr(self._engine, name)


class EscTestEngine(bpy.types.RenderEngine):
    """Troupe with a simulated Esc key: bpy has no keyboard, and RenderEngine.test_break cannot be overridden."""

    bl_idname = "TROUPE_ESC_TEST"
    bl_label = "Troupe (Esc test)"
    esc_after = 1.5
    last = None

    def render(self, depsgraph):
        proxy = EscTestEngine.last = _EscAfter(self, self.esc_after)
        engine_module._reported(proxy, lambda: session.session().render(proxy, depsgraph))


def test_esc_stops_the_render_within_a_second_and_leaves_no_actor_process(tmp_path):
    bpy.utils.register_class(EscTestEngine)
    try:
        scene = cornell_box((128, 128))
        troupe_settings(scene, samples=4096)
        scene.render.engine = "TROUPE_ESC_TEST"
        bpy.ops.render.render()
        returned = time.monotonic()
    finally:
        bpy.utils.unregister_class(EscTestEngine)
    assert EscTestEngine.last.pressed_at is not None
    assert returned - EscTestEngine.last.pressed_at < 1.0
    session.free()
    assert child_processes() == []


def test_an_unreachable_backend_is_a_clear_message(tmp_path):
    scene = cornell_box((16, 16))
    troupe_settings(scene, samples=1)
    bpy.context.preferences.system.use_online_access = True  # the bpy module starts with it off
    scene.troupe.backend = "REMOTE"
    scene.troupe.backend_address = "127.0.0.1:9"  # discard: nothing listens there
    with pytest.raises(RuntimeError, match=r"Troupe: cannot reach the backend at 127\.0\.0\.1:9: Connection refused"):
        bpy.ops.render.render()
    assert child_processes() == []


def test_the_remote_backend_refuses_when_online_access_is_off(tmp_path):
    scene = cornell_box((16, 16))
    troupe_settings(scene, samples=1)
    bpy.context.preferences.system.use_online_access = False
    scene.troupe.backend = "REMOTE"
    scene.troupe.backend_address = "127.0.0.1:9"
    with pytest.raises(RuntimeError, match=r"Troupe: the Remote backend connects to a cluster over the network, and "
                                           r"Blender's online access is off"):
        bpy.ops.render.render()
    assert child_processes() == []


def test_a_scene_with_nothing_to_render_is_a_clear_message():
    scene = new_scene((16, 16))
    add_camera((0, -5, 0), (90, 0, 0))
    troupe_settings(scene, samples=1)
    with pytest.raises(RuntimeError, match=r"Troupe: scene 'Scene' at frame 1: the scene has no triangles and "
                                           r"no lights"):
        bpy.ops.render.render()
    assert child_processes() == []


def test_warnings_reach_blender_by_name(tmp_path, capfd):
    scene = cornell_box((16, 16))
    troupe_settings(scene, samples=1)
    skin = bpy.data.materials.new("Skin")
    skin.node_tree.nodes["Principled BSDF"].inputs["Subsurface Weight"].default_value = 1.0
    bpy.data.objects["Short"].data.materials[0] = skin
    render_still(scene, tmp_path / "w.exr")
    assert "Troupe: material 'Skin': Principled BSDF subsurface (1) is not supported" in capfd.readouterr().out


# --- brightness against Cycles, per light type ---------------------------------------------------------------------
def _white_floor_and_ball(resolution, ball):
    scene = new_scene(resolution)
    white = diffuse("White", (0.8, 0.8, 0.8))
    bpy.ops.mesh.primitive_plane_add(size=40)
    bpy.context.object.data.materials.append(white)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1.0, location=ball)
    bpy.ops.object.shade_smooth()
    bpy.context.object.data.materials.append(white)
    return scene


def _lit_floor(light):
    """A white diffuse floor and sphere seen from above, lit by one light that the camera does not see."""
    scene = _white_floor_and_ball((48, 48), (0, 0, 1))
    add_camera((0, 0, 9), (0, 0, 0), lens=50.0)
    light()
    return scene


LIGHTS = {
    "point": lambda: add_light("POINT", energy=300.0, location=(2.5, 0.5, 3.0), shadow_soft_size=0.0),
    "sphere": lambda: add_light("POINT", energy=300.0, location=(2.5, 0.5, 3.0), shadow_soft_size=0.3,
                                use_soft_falloff=False),
    # A 180° cone lights the whole half-space below, where everything the camera sees is.
    "spot": lambda: add_light("SPOT", energy=300.0, location=(2.5, 0.5, 3.0), shadow_soft_size=0.0,
                              spot_size=math.pi, spot_blend=0.0),
    "sun": lambda: add_light("SUN", energy=2.0, rotation_deg=(30, 10, 0), angle=0.0),
    "square": lambda: add_light("AREA", energy=300.0, location=(2.5, 0.5, 3.0), size=0.8),
    "rectangle": lambda: add_light("AREA", energy=300.0, location=(2.5, 0.5, 3.0), shape="RECTANGLE", size=0.5,
                                   size_y=1.5),
    "disk": lambda: add_light("AREA", energy=300.0, location=(2.5, 0.5, 3.0), shape="DISK", size=1.0),
    "world": lambda: _constant_world((0.4, 0.5, 0.6)),
}


def _constant_world(color):
    world = new_world("Constant")
    world.node_tree.nodes["Background"].inputs["Color"].default_value = (*color, 1.0)
    bpy.context.scene.world = world


def direct_light_renders(scene, tmp_path) -> tuple[np.ndarray, np.ndarray]:
    """The scene by Cycles and by Troupe, direct light only, 256 spp, Cycles' pixel filter a one-pixel box."""
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 256
    scene.cycles.max_bounces = 0
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.filter_width = 1.0
    scene.cycles.pixel_filter_type = "BOX"
    scene.render.threads_mode = "FIXED"
    scene.render.threads = 2
    cycles = render_still(scene, tmp_path / "cycles.exr")
    troupe_settings(scene, samples=256, bounces=0, seed=1)
    return cycles, render_still(scene, tmp_path / "troupe.exr")


@pytest.mark.slow
@pytest.mark.parametrize("light", sorted(LIGHTS))
def test_mean_brightness_matches_cycles(light, tmp_path):
    """Direct lighting only (Cycles' 0 bounces, Troupe's max depth 2), so that the comparison is of the light units
    and not of two integrators' indirect light. Tolerance 1%: at 256 spp over 48 × 48 pixels the mean moves by
    under 0.1% from one seed to another, and Troupe and Cycles were measured within 0.05% of each other for every
    light here; 1% leaves room for the engines' different pixel sampling (Cycles' filter is made a one-pixel box)
    while any slip in a conversion factor (π, 4π, an area, a radius for a diameter) is far larger."""
    scene = _lit_floor(LIGHTS[light])
    cycles, troupe = direct_light_renders(scene, tmp_path)
    assert cycles.mean() > 0.02
    assert troupe.mean(axis=(0, 1)) == pytest.approx(cycles.mean(axis=(0, 1)), rel=0.01)


# --- an HDRI world against Cycles ----------------------------------------------------------------------------------
def _hdri(path, sun: bool = True) -> None:
    """A lat-long test sky no two directions confuse: hue by longitude, brightness by latitude, and a small sun."""
    import OpenImageIO as oiio

    height, width = 64, 128
    rows, columns = np.mgrid[0:height, 0:width]
    hue = 2 * np.pi * (columns + 0.5) / width
    brightness = 0.2 + 0.8 * (1.0 - (rows + 0.5) / height)
    sky = np.stack([1.0 + np.cos(hue), 1.0 + np.cos(hue - 2.1), 1.0 + np.cos(hue + 2.1)], axis=-1)
    sky = (sky * brightness[..., None] * 0.5).astype(np.float32)
    if sun:
        sky[14:17, 40:43] = 400.0  # above the horizon, a third of the way round
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(width, height, 3, "float"))
    out.write_image(sky)
    out.close()


def _hdri_world(path, strength=1.5, rotation_deg=None):
    world = new_world("HDRI")
    nodes, links = world.node_tree.nodes, world.node_tree.links
    texture = nodes.new("ShaderNodeTexEnvironment")
    texture.image = bpy.data.images.load(str(path))
    background = nodes["Background"]
    background.inputs["Strength"].default_value = strength
    links.new(texture.outputs["Color"], background.inputs["Color"])
    if rotation_deg is not None:
        mapping = nodes.new("ShaderNodeMapping")
        mapping.inputs["Rotation"].default_value = [math.radians(a) for a in rotation_deg]
        coordinates = nodes.new("ShaderNodeTexCoord")
        links.new(coordinates.outputs["Generated"], mapping.inputs["Vector"])
        links.new(mapping.outputs["Vector"], texture.inputs["Vector"])
    bpy.context.scene.world = world


@pytest.mark.slow
@pytest.mark.parametrize("rotation", [None, (0, 0, 70)], ids=["as-is", "mapping-turned-70-about-z"])
def test_an_hdri_world_matches_cycles_region_by_region(rotation, tmp_path):
    """The sky seen directly and the floor and sphere it lights (direct light only, as in the brightness test), in
    a 4 × 4 grid of regions: each region's mean within 3 % of Cycles'. At 256 spp a region's mean moves by under
    0.5 % between seeds; a map turned the wrong way, mirrored or off by a quarter turn moves a region's hue and
    brightness by tens of per cent."""
    _hdri(tmp_path / "sky.exr")
    scene = _white_floor_and_ball((64, 48), (0, 4, 1))
    add_camera((0, -6, 2.5), (80, 0, 0), lens=18.0)  # looking along +Y, the horizon a third of the way down
    _hdri_world(tmp_path / "sky.exr", rotation_deg=rotation)
    cycles, troupe = direct_light_renders(scene, tmp_path)
    regions = [(slice(r * 12, (r + 1) * 12), slice(c * 16, (c + 1) * 16)) for r in range(4) for c in range(4)]
    for region in regions:
        expected = cycles[region].mean(axis=(0, 1))
        assert expected.max() > 0.05
        assert troupe[region].mean(axis=(0, 1)) == pytest.approx(expected, rel=0.03, abs=0.01), region


def _glass(name, roughness):
    material = bpy.data.materials.new(name)
    if bpy.app.version < (5, 0, 0):
        material.use_nodes = True
    principled = material.node_tree.nodes["Principled BSDF"]
    principled.distribution = "GGX"  # single scattering, as Troupe's rough glass (not Cycles' multiscatter default)
    principled.inputs["Base Color"].default_value = (1.0, 1.0, 1.0, 1.0)
    principled.inputs["Transmission Weight"].default_value = 1.0
    principled.inputs["Roughness"].default_value = roughness
    principled.inputs["IOR"].default_value = 1.45
    return material


@pytest.mark.slow
@pytest.mark.parametrize("roughness", [0.0, 0.3], ids=["smooth", "rough"])
def test_a_glass_ball_under_an_hdri_matches_cycles_region_by_region(roughness, tmp_path):
    """A glass ball on the white floor under the HDRI of the test above, seen close up: the sky seen through the
    glass, bent and reflected, in a 4 × 4 grid of regions within 4 % of Cycles' (16 bounces each; Troupe's 16 + 2
    is its max depth for Cycles' 16 bounces). The sky has no sun here: the floor under the ball is lit through it
    (a caustic, which both trace by BSDF sampling), and a sun's caustic would be noise in both. 4 %, not 3: the
    caustic is the noisiest part of both images at 512 spp; a ball that refracts with 1/η instead of η, or misses
    its Fresnel reflection, is 7–10 per cent off in the regions through it (measured: 1/η for η puts them at
    0.93–1.10)."""
    _hdri(tmp_path / "sky.exr", sun=False)
    scene = _white_floor_and_ball((64, 48), (0, 0, 1))
    bpy.data.objects["Sphere"].data.materials[0] = _glass("Glass", roughness)
    add_camera((0, -4.5, 1.6), (85, 0, 0), lens=35.0)
    _hdri_world(tmp_path / "sky.exr")
    assert worst_region_against_cycles(scene, tmp_path) < 0.04


def worst_region_against_cycles(scene, tmp_path, samples=512) -> float:
    """The scene by Cycles and by Troupe, 16 bounces, caustics on, Cycles' pixel filter a one-pixel box: the largest
    relative difference of a channel's mean over a 4 × 4 grid of regions of the 64 × 48 image."""
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = samples
    for bounces in ("max_bounces", "transmission_bounces", "glossy_bounces", "diffuse_bounces"):
        setattr(scene.cycles, bounces, 16)
    scene.cycles.transparent_max_bounces = 16
    scene.cycles.use_denoising = False
    scene.cycles.use_adaptive_sampling = False
    scene.cycles.filter_width = 1.0
    scene.cycles.pixel_filter_type = "BOX"
    scene.cycles.caustics_reflective = scene.cycles.caustics_refractive = True
    scene.cycles.blur_glossy = 0.0
    scene.render.threads_mode = "FIXED"
    scene.render.threads = 2
    cycles = render_still(scene, tmp_path / "cycles.exr")
    troupe_settings(scene, samples=samples, bounces=16, seed=1)
    for bounces in ("transmission_bounces", "glossy_bounces", "diffuse_bounces", "transparent_max_bounces"):
        setattr(scene.troupe, bounces, 16)  # the same light paths by type as Cycles' above
    troupe = render_still(scene, tmp_path / "troupe.exr")
    regions = [(slice(r * 12, (r + 1) * 12), slice(c * 16, (c + 1) * 16)) for r in range(4) for c in range(4)]
    return max(float(np.max(np.abs(troupe[region].mean(axis=(0, 1)) / cycles[region].mean(axis=(0, 1)) - 1)))
               for region in regions)
