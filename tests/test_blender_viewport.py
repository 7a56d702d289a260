"""Rendered viewport shading without a window: which depsgraph updates re-export, the camera a view's matrices
make, the passes and resolutions planned, the texture's clamping, the render thread on the local engine (and on
Ray, slow), and the session's export and re-sending against a real depsgraph in bpy 5.0.1. The interface itself
(drawing, Blender's own calls) is tested in test_blender_viewport_gui.py."""
from __future__ import annotations

import math
from dataclasses import replace
import threading
import time
from types import SimpleNamespace

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from engine_doubles import tiny_scene  # noqa: E402
from test_engine import running  # noqa: E402
from troupe.addon import viewport  # noqa: E402
from troupe.addon.viewport import (ProgressivePasses, ViewportOptions, ViewportRenderer, ViewState,  # noqa: E402
                                   camera_from_view, display_rgba, needs_export, pass_targets, resolution_dividers,
                                   update_kinds)
from troupe.backend.engines.local import LocalEngine  # noqa: E402
from troupe.backend.render.camera import CameraRays  # noqa: E402
from troupe.backend.render.work import RenderSettings  # noqa: E402


@pytest.fixture(autouse=True)
def warm_kernels():
    """Compile the tracer here (or load it: then this takes a moment) before each test starts actors, so that
    they load it and the timings below measure rendering, not a compilation."""
    from troupe.backend.render.tracer import PathTracer

    PathTracer.warm()


# --- which updates re-export ---------------------------------------------------------------------------------
def fake_depsgraph(*updates, tagged=()):
    """A depsgraph with `updates` as (id_type, object type, geometry, transform, shading) and `tagged` ID types."""
    return SimpleNamespace(
        updates=[SimpleNamespace(id=SimpleNamespace(id_type=t, type=o), is_updated_geometry=g,
                                 is_updated_transform=x, is_updated_shading=s) for t, o, g, x, s in updates],
        id_type_updated=lambda id_type: id_type in tagged)


def test_selection_alone_exports_nothing_and_each_kind_of_edit_is_named():
    selection = fake_depsgraph(("SCENE", None, False, False, False), tagged=("OBJECT", "SCENE"))
    assert update_kinds(selection) == set() and not needs_export(update_kinds(selection))
    moved = fake_depsgraph(("OBJECT", "MESH", False, True, False))
    assert update_kinds(moved) == {"transform"} and needs_export(update_kinds(moved))
    light = fake_depsgraph(("OBJECT", "LIGHT", True, False, True), ("LIGHT", None, True, True, True))
    assert update_kinds(light) == {"geometry", "material", "light"}
    # A material edit that depsgraph.updates leaves out (as bpy 5.0.1 does) is still seen through its ID type.
    assert update_kinds(fake_depsgraph(tagged=("MATERIAL",))) == {"material"}
    assert update_kinds(fake_depsgraph(("WORLD", None, True, True, True))) == {"world"}
    # The scene camera is what the view shows: view_draw sees it, no export.
    camera = fake_depsgraph(("OBJECT", "CAMERA", False, True, False), ("CAMERA", None, True, False, False))
    assert update_kinds(camera) == {"camera"} and not needs_export(update_kinds(camera))


def depsgraph_updates(change) -> list[set[str]]:
    """update_kinds of each depsgraph update that `change()` causes in bpy."""
    seen = []
    handler = lambda scene, depsgraph: seen.append(update_kinds(depsgraph))  # noqa: E731
    view_layer = bpy.context.view_layer
    view_layer.update()
    bpy.app.handlers.depsgraph_update_post.append(handler)
    try:
        change()
        view_layer.update()
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(handler)
    return seen


def test_real_depsgraph_updates_are_classified_as_blender_sends_them():
    bpy.ops.wm.read_homefile(use_empty=False)
    cube, light = bpy.data.objects["Cube"], bpy.data.objects["Light"]
    assert depsgraph_updates(lambda: cube.select_set(not cube.select_get())) == [set()]
    assert depsgraph_updates(lambda: setattr(bpy.context.view_layer.objects, "active", light)) == [set()]
    assert needs_export(set().union(*depsgraph_updates(lambda: setattr(cube.location, "x", 1.0))))
    assert "light" in set().union(*depsgraph_updates(lambda: setattr(light.data, "energy", 50.0)))
    material = cube.active_material
    assert "material" in set().union(*depsgraph_updates(lambda: setattr(material, "roughness", 0.3)))


# --- the camera of a view --------------------------------------------------------------------------------------
def blender_view(camera_type="PERSP", shift=(0.0, 0.0), size=(96, 64)):
    """A camera's view and window matrices as Blender computes them for a region of `size`."""
    bpy.ops.wm.read_homefile(use_empty=True)
    scene = bpy.context.scene
    data = bpy.data.cameras.new("View")
    data.type, data.shift_x, data.shift_y, data.ortho_scale = camera_type, *shift, 6.0
    data.clip_start, data.clip_end = 0.1, 100.0
    camera = bpy.data.objects.new("View", data)
    scene.collection.objects.link(camera)
    camera.location, camera.rotation_euler = (1.0, -7.0, 2.0), (math.radians(80), 0.0, math.radians(10))
    bpy.context.view_layer.update()
    window = camera.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=size[0], y=size[1])
    return np.array(camera.matrix_world.inverted()), np.array(window)


@pytest.mark.parametrize("camera_type, shift", [("PERSP", (0.0, 0.0)), ("PERSP", (0.2, -0.1)),
                                                 ("ORTHO", (0.1, 0.0))])
def test_a_views_camera_traces_through_the_pixels_where_blender_draws_each_point(camera_type, shift):
    width, height = 96, 64
    view, window = blender_view(camera_type, shift, (width, height))
    camera = camera_from_view(view, window, camera_type == "PERSP", width, height)
    rays = CameraRays(camera, width, height)
    points = np.random.default_rng(3).uniform((-3, -3, -2), (3, 3, 4), (50, 3))
    clip = np.c_[points, np.ones(len(points))] @ (window @ view).T
    ndc = clip[:, :2] / clip[:, 3:]
    px, py = (ndc[:, 0] + 1) / 2 * width, (1 - ndc[:, 1]) / 2 * height
    origin, direction, _, _ = rays.generate(px, py, np.zeros((len(points), 2)))
    # Each point lies on the ray through its pixel: its distance from the ray is a tiny part of its distance.
    to_point = points - origin
    along = np.sum(to_point * direction, axis=1)
    off_ray = np.linalg.norm(to_point - along[:, None] * direction, axis=1)
    assert (along > 0).all()
    assert off_ray.max() < 1e-6 * along.max() if camera_type == "PERSP" else off_ray.max() < 1e-2
    # Blender's clipping range carries over (ortho: the distant pinhole's range includes what the view clips).
    if camera_type == "PERSP":
        assert camera.near == pytest.approx(0.1) and camera.far == pytest.approx(100.0)


def test_view_state_reads_the_regions_matrices_and_compares_exactly():
    view, window = blender_view()
    region = SimpleNamespace(width=96, height=64)
    data = SimpleNamespace(view_matrix=view.tolist(), window_matrix=window.tolist(), is_perspective=True,
                           view_perspective="CAMERA", view_camera_zoom=0.0, view_camera_offset=(0.0, 0.0))
    scene = SimpleNamespace(render=SimpleNamespace(use_border=False))
    context = SimpleNamespace(region=region, region_data=data, scene=scene, space_data=SimpleNamespace())
    state = ViewState.of(context)
    assert state == ViewState.of(context) and state.border == ()
    data.view_camera_offset = (0.1, 0.0)  # the camera frame moved within the region
    assert ViewState.of(context) != state
    assert state.camera(48, 32).resolution == (48, 32)


def test_a_views_own_render_region_is_its_border_in_fractions_rows_from_the_top():
    view, window = blender_view()
    region = SimpleNamespace(width=96, height=64)
    data = SimpleNamespace(view_matrix=view.tolist(), window_matrix=window.tolist(), is_perspective=True,
                           view_perspective="PERSP")
    space = SimpleNamespace(use_render_border=True, render_border_min_x=0.25, render_border_max_x=0.75,
                            render_border_min_y=0.5, render_border_max_y=1.0)
    state = ViewState.of(SimpleNamespace(region=region, region_data=data, scene=None, space_data=space))
    assert state.border == (0.25, 0.0, 0.75, 0.5)  # Blender's y runs up: the top half of the view
    assert viewport.border_pixels(state.border, 96, 64) == (24, 0, 72, 32)
    assert viewport.border_pixels(state.border, 12, 8) == (3, 0, 9, 4)  # a start-resolution pass's
    space.use_render_border = False
    assert ViewState.of(SimpleNamespace(region=region, region_data=data, scene=None, space_data=space)).border == ()


def test_a_viewport_render_region_traces_only_its_pixels_bitwise_the_whole_views_there():
    whole = render_to_the_end(OPTIONS)[1].rgba
    bordered = replace(looking_down(), border=(0.25, 0.125, 0.75, 0.625))  # pixels 16..47, 6..29 of 64 × 48
    renderer = ViewportRenderer(LocalEngine(actors=2), lambda: None)
    try:
        renderer.set_scene(tiny_scene(), 1)
        renderer.set_options(OPTIONS)
        renderer.set_view(bordered)
        wait_for(finished(renderer), renderer=renderer)
        region = renderer.latest().rgba[::-1]  # rows from the top
    finally:
        renderer.stop()
    whole = whole[::-1]
    assert np.array_equal(region[6:30, 16:48], whole[6:30, 16:48])
    outside = np.ones(region.shape[:2], bool)
    outside[6:30, 16:48] = False
    assert not region[outside].any() and whole[outside][..., :3].mean() > 0  # transparent black around it


# --- passes, resolutions and the texture ----------------------------------------------------------------------
def test_passes_double_up_to_the_samples():
    assert pass_targets(16) == [1, 2, 4, 8, 16]
    assert pass_targets(20) == [1, 2, 4, 8, 16, 20]
    assert pass_targets(1) == [1]


def test_a_change_starts_at_a_low_resolution_then_renders_at_the_preview_pixel_size():
    assert resolution_dividers(800, 600, 64, 1) == [16, 4, 1]
    assert resolution_dividers(800, 600, 64, 2) == [16, 4, 2]
    assert resolution_dividers(800, 600, 0, 1) == [1]
    assert resolution_dividers(100, 50, 64, 2) == [2]


def test_the_texture_holds_only_finite_half_floats_rows_from_the_bottom():
    rgb = np.array([[[1.0, np.inf, -1.0]], [[np.nan, 1e6, 0.5]]], np.float32)
    rgba = display_rgba(rgb)
    assert rgba.shape == (2, 1, 4) and rgba.dtype == np.float32
    assert np.isfinite(rgba.astype(np.float16)).all()
    assert rgba[1, 0].tolist() == [1.0, 65504.0, 0.0, 1.0] and rgba[0, 0].tolist() == [0.0, 65504.0, 0.5, 1.0]


def test_normals_that_differ_in_their_last_bit_keep_the_geometrys_hash():
    from dataclasses import replace

    from troupe.backend.frame.payloads import group_digests

    scene = tiny_scene()
    jittered = replace(scene, normals=np.nextafter(scene.normals, np.float32(2.0)))
    steady = viewport.steady_normals(scene, jittered)
    assert group_digests(steady.to_arrays()[0])["geometry"] == group_digests(scene.to_arrays()[0])["geometry"]
    turned = replace(scene, normals=scene.normals[:, :, [1, 0, 2]])  # a real change is kept
    assert viewport.steady_normals(scene, turned).normals is turned.normals


def test_the_planner_gives_every_tile_the_next_sample_range_in_small_rounds_until_superseded():
    settings = RenderSettings(40, 20, spp=64)
    passes, stop = [], threading.Event()
    planner = ProgressivePasses(settings, [1, 2, 4, 64], tile=32, round_paths=2 * 32 * 20 * 16,
                                superseded=stop.is_set, on_pass=lambda rasterizer, samples: passes.append(samples))
    rounds = [planner.first_round(), planner.next_round(None), planner.next_round(None)]
    assert [sorted({(u.s0, u.s1) for u in r}) for r in rounds] == [[(0, 1)], [(1, 2)], [(2, 4)]]
    assert all(sorted((u.x0, u.y0, u.x1, u.y1) for u in r) == [(0, 0, 32, 20), (32, 0, 40, 20)] for r in rounds)
    assert passes == [1, 2]
    # The last pass, 60 samples a pixel, in units of at most 16 samples and rounds of at most round_paths paths.
    last = [planner.next_round(None) for _ in range(3)]
    assert passes == [1, 2, 4]
    units = [u for r in last for u in r]
    assert all(sum((u.x1 - u.x0) * (u.y1 - u.y0) * (u.s1 - u.s0) for u in r) <= 2 * 32 * 20 * 16 for r in last)
    for rect in ((0, 0, 32, 20), (32, 0, 40, 20)):  # each tile's ranges follow each other, 4 to 64
        ranges = [(u.s0, u.s1) for u in units if (u.x0, u.y0, u.x1, u.y1) == rect]
        assert ranges == [(4, 16), (16, 32), (32, 48), (48, 64)][:len(ranges)] and max(b - a for a, b in ranges) <= 16
    stop.set()
    assert planner.next_round(None) == []


# --- the render thread ----------------------------------------------------------------------------------------
def looking_down(height: float = 3.0, size=(64, 48)) -> ViewState:
    """A view from `height` above tiny_scene's floor, looking down -Y, as a region's matrices."""
    eye = tiny_scene().camera.to_world.copy()
    eye[1, 3] = height
    near, far, tan = 0.01, 100.0, 0.5
    window = np.array([[1 / (tan * size[0] / size[1]), 0, 0, 0], [0, 1 / tan, 0, 0],
                       [0, 0, -(far + near) / (far - near), -2 * far * near / (far - near)], [0, 0, -1, 0]])
    return ViewState(*size, tuple(np.linalg.inv(eye).ravel()), tuple(window.ravel()), True)


OPTIONS = ViewportOptions(RenderSettings(1, 1, spp=8, max_depth=4, seed=3), samples=8, start_resolution=24,
                          pixel_size=1)


def wait_for(condition, seconds=60.0, renderer=None):
    deadline = time.monotonic() + seconds
    while not condition():
        if renderer is not None and renderer.error is not None:
            raise renderer.error
        assert time.monotonic() < deadline, "timed out" + ("" if renderer is None else (
            f": generation {renderer.generation}, counters {renderer.counters}, passes {renderer.passes[-3:]}"))
        time.sleep(0.02)


def passes_of(renderer, generation):
    return [(p["width"], p["samples"]) for p in renderer.passes if p["generation"] == generation]


def finished(renderer, samples=8):
    def done():
        image = renderer.latest()
        return image is not None and image.generation == renderer.generation and image.samples == samples
    return done


def test_the_render_thread_renders_progressive_passes_and_resends_only_what_changed():
    redraws = []
    renderer = ViewportRenderer(LocalEngine(actors=2), lambda: redraws.append(time.monotonic()))
    try:
        scene = tiny_scene()
        renderer.set_scene(scene, 1)
        renderer.set_options(OPTIONS)
        renderer.set_view(looking_down())
        wait_for(finished(renderer), renderer=renderer)
        first = renderer.generation
        # A quarter-size pass at 1 sample, then 1, 2, 4, 8 samples at the region's size.
        assert passes_of(renderer, first) == [(16, 1), (64, 1), (64, 2), (64, 4), (64, 8)]
        image = renderer.latest()
        assert image.rgba.shape == (48, 64, 4) and np.isfinite(image.rgba).all() and image.rgba[..., :3].mean() > 0
        assert set(renderer.placed) == {"geometry", "materials", "lights", "camera"} and redraws

        renderer.set_view(looking_down(2.5))  # the view moved: only the camera is sent again
        wait_for(finished(renderer), renderer=renderer)
        assert renderer.generation == first + 1 and passes_of(renderer, first + 1)[0] == (16, 1)
        assert renderer.last_placed == ["camera"] and renderer.placed["geometry"] == 1
        assert not np.array_equal(renderer.latest().rgba, image.rgba)

        brighter = tiny_scene()
        brighter.camera = scene.camera
        brighter.light_radiance = brighter.light_radiance * 2
        renderer.set_scene(brighter, 2)  # a light changed: only the lights are sent again
        wait_for(finished(renderer), renderer=renderer)
        assert renderer.last_placed == ["lights"] and renderer.placed["geometry"] == 1
        assert renderer.latest().scene_version == 2
        pids = renderer.backend.pids
    finally:
        renderer.stop()
    assert not any(running(pid) for pid in pids)
    count = len(redraws)
    time.sleep(0.3)
    assert len(redraws) == count  # nothing is drawn once stop() returned


def test_each_pass_is_the_same_image_for_any_number_of_actors():
    images = []
    for actors in (1, 2):
        renderer = ViewportRenderer(LocalEngine(actors=actors), lambda: None)
        try:
            renderer.set_scene(tiny_scene(), 1)
            renderer.set_options(OPTIONS)
            renderer.set_view(looking_down())
            wait_for(finished(renderer), renderer=renderer)
            images.append(renderer.latest().rgba)
        finally:
            renderer.stop()
    assert np.array_equal(*images)


def test_a_restart_during_a_long_pass_waits_only_for_the_round_in_progress():
    renderer = ViewportRenderer(LocalEngine(actors=2), lambda: None, round_paths=64 * 48 * 2)
    slow = ViewportOptions(OPTIONS.settings, samples=100_000, start_resolution=0, pixel_size=1)
    try:
        renderer.set_scene(tiny_scene(), 1)
        renderer.set_options(slow)
        renderer.set_view(looking_down())
        wait_for(lambda: renderer.latest() is not None and renderer.latest().samples >= 8, renderer=renderer)
        moved = time.monotonic()
        renderer.set_view(looking_down(2.0))
        wait_for(lambda: renderer.latest().generation == renderer.generation and renderer.latest().samples >= 1,
                 renderer=renderer)
        assert time.monotonic() - moved < 2.0
    finally:
        renderer.stop()


def render_to_the_end(options: ViewportOptions, idle: float = 1.0):
    """The viewport's passes of tiny_scene under `options` until no pass has come for `idle` seconds: the passes
    of the request, the last image and the renderer's counters."""
    renderer = ViewportRenderer(LocalEngine(actors=2), lambda: None)
    try:
        renderer.set_scene(tiny_scene(), 1)
        renderer.set_options(options)
        renderer.set_view(looking_down())
        wait_for(lambda: renderer.latest() is not None and renderer.latest().samples >= 1, renderer=renderer)
        count, since = len(renderer.passes), time.monotonic()
        while time.monotonic() - since < idle:
            if len(renderer.passes) != count:
                count, since = len(renderer.passes), time.monotonic()
            if renderer.passes and renderer.passes[-1]["samples"] == options.samples:
                break
            time.sleep(0.05)
        time.sleep(0.2)
        return passes_of(renderer, renderer.generation), renderer.latest(), dict(renderer.counters), renderer.passes
    finally:
        renderer.stop()


def test_a_viewport_noise_threshold_stops_the_converged_tiles_passes_after_min_samples():
    settings = replace(OPTIONS.settings, spp=256)
    everything, _, _, _ = render_to_the_end(replace(OPTIONS, settings=settings, samples=256))
    assert everything[-1] == (64, 256)
    passes, image, _, _ = render_to_the_end(replace(OPTIONS, settings=settings, samples=256, noise_threshold=0.3,
                                                    min_samples=4))
    assert passes[-1][1] < 256 and passes[-1][1] >= 4 and np.isfinite(image.rgba).all()
    strict, _, _, _ = render_to_the_end(replace(OPTIONS, settings=settings, samples=256, noise_threshold=1e-6,
                                                min_samples=4))
    assert strict[-1] == (64, 256)  # the control: a threshold no tile reaches stops none


def test_a_viewport_time_limit_stops_the_passes():
    slow = replace(OPTIONS, settings=replace(OPTIONS.settings, spp=1 << 20), samples=1 << 20, time_limit=1.0)
    passes, image, _, _ = render_to_the_end(slow, idle=3.0)
    assert passes and passes[-1][1] < 1 << 20 and image.samples < 1 << 20


def test_viewport_denoise_denoises_each_full_resolution_pass():
    """Which passes are denoised; how much closer OIDN brings an image is test_blender_denoise.py's (F12 and the
    viewport call the same backend.frame.denoise)."""
    _, noisy, _, _ = render_to_the_end(OPTIONS)
    features = replace(OPTIONS.settings, features=True)
    _, denoised, counters, passes = render_to_the_end(replace(OPTIONS, settings=features, denoise=True))
    assert counters["denoised"] == 4 and [p["denoised"] for p in passes if p["width"] == 64] == [True] * 4
    assert [p["denoised"] for p in passes if p["width"] == 16] == [False]  # the start resolution's pass is not
    assert np.isfinite(denoised.rgba).all() and not np.array_equal(denoised.rgba, noisy.rgba)
    assert np.abs(denoised.rgba - noisy.rgba).mean() < 0.05 * noisy.rgba[..., :3].mean()  # the same picture


# --- the session against a real depsgraph ---------------------------------------------------------------------
@pytest.fixture
def addon():
    import troupe.addon

    troupe.addon.register()
    yield
    troupe.addon.unregister()


class FakeEngine:
    """What the session uses of a RenderEngine, without a window."""

    def __init__(self):
        self.reports, self.redraws = [], 0

    def report(self, kind, message):
        self.reports.append(message)

    def tag_redraw(self):
        self.redraws += 1


def viewport_scene():
    from test_blender_export import add_camera, add_light, new_scene

    scene = new_scene((64, 48))
    bpy.ops.mesh.primitive_plane_add(size=10)
    bpy.ops.mesh.primitive_uv_sphere_add(radius=1, location=(0, 0, 1))
    ball = bpy.context.object
    material = bpy.data.materials.new("Ball")
    if material.node_tree is None:  # Blender before 5 makes a material without nodes
        material.use_nodes = True
    ball.data.materials.append(material)
    add_camera((0, -8, 3), (75, 0, 0))
    lamp = add_light("AREA", energy=300, location=(0, 0, 4), size=2)
    scene.render.engine = "TROUPE"
    scene.render.preview_pixel_size = "1"
    scene.troupe.actors, scene.troupe.preview_samples = 2, 4
    return scene, ball, lamp, material


def test_the_session_exports_once_and_resends_only_the_changed_groups(addon):
    scene, ball, lamp, material = viewport_scene()
    engine, session = FakeEngine(), None
    context = SimpleNamespace(preferences=bpy.context.preferences)

    def view_update(scene, depsgraph):
        session.view_update(engine, context, depsgraph)

    session = viewport.ViewportSession(engine)
    session.view_update(engine, context, bpy.context.evaluated_depsgraph_get())
    bpy.app.handlers.depsgraph_update_post.append(view_update)
    try:
        renderer = session.renderer
        renderer.set_view(looking_down_on_blender_scene(scene))
        wait_for(finished(renderer, 4), renderer=renderer)
        assert session.exports == 1 and set(renderer.placed) >= {"geometry", "materials", "lights"}
        assert session in viewport.sessions()

        ball.select_set(not ball.select_get())  # selection: nothing is exported or rendered again
        bpy.context.view_layer.update()
        assert session.exports == 1 and renderer.generation == renderer.latest().generation

        lamp.location.z = 3.0  # a light moved: the lights alone are sent
        bpy.context.view_layer.update()
        assert session.exports == 2
        wait_for(finished(renderer, 4), renderer=renderer)
        assert renderer.last_placed == ["lights"]

        material.node_tree.nodes["Principled BSDF"].inputs["Base Color"].default_value = (0.1, 0.9, 0.1, 1.0)
        bpy.context.view_layer.update()
        assert session.exports == 3
        wait_for(finished(renderer, 4), renderer=renderer)
        assert renderer.last_placed == ["materials"] and renderer.placed["geometry"] == 1
        stats = session.stats()
        assert stats["exports"] == 3 and stats["engine"] == "LocalEngine" and stats["placed"]["geometry"] == 1
    finally:
        bpy.app.handlers.depsgraph_update_post.remove(view_update)
        session.free()
    assert session not in viewport.sessions() and session.renderer is None


def looking_down_on_blender_scene(scene) -> ViewState:
    """The scene camera's view, as a region of its render size would show it."""
    camera = scene.camera
    window = camera.calc_matrix_camera(bpy.context.evaluated_depsgraph_get(), x=64, y=48)
    return ViewState(64, 48, tuple(v for row in camera.matrix_world.inverted() for v in row),
                     tuple(v for row in window for v in row), True)


# --- the Ray engine -------------------------------------------------------------------------------------------
@pytest.mark.slow
def test_the_viewport_renders_on_the_ray_engine_too():
    ray = pytest.importorskip("ray")
    from troupe.backend.engines.ray import RayEngine

    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING", log_to_driver=False)
    try:
        renderer = ViewportRenderer(RayEngine(actors=2), lambda: None)
        try:
            renderer.set_scene(tiny_scene(), 1)
            renderer.set_options(OPTIONS)
            renderer.set_view(looking_down())
            wait_for(finished(renderer), 180, renderer)
            assert passes_of(renderer, renderer.generation) == [(16, 1), (64, 1), (64, 2), (64, 4), (64, 8)]
            image = renderer.latest().rgba
            renderer.set_view(looking_down(2.5))
            wait_for(finished(renderer), 60, renderer)
            assert renderer.last_placed == ["camera"] and not np.array_equal(renderer.latest().rgba, image)
        finally:
            renderer.stop()
    finally:
        ray.shutdown()
