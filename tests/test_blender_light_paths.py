"""Cycles' Light Paths (bounce limits by type, clamping) and Film › Transparent through Blender's render loop
(`bpy.ops.render.render`, bpy 5.0.1 here and 5.3 in test_blender_bpy53.py): region by region against Cycles with
each limit set low, alpha against Cycles' Combined alpha, and a control that the region test must fail."""
from __future__ import annotations

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")
import OpenEXR  # noqa: E402

from test_blender_export import add_camera, add_light, cornell_box  # noqa: E402
from test_blender_render import _constant_world, _glass, _white_floor_and_ball  # noqa: E402
from troupe.addon import session  # noqa: E402

# Cycles' defaults, but for the total (Troupe's default is 4, Cycles' 12).
DEFAULTS = dict(max_bounces=4, diffuse_bounces=4, glossy_bounces=4, transmission_bounces=12,
                transparent_max_bounces=8, sample_clamp_direct=0.0, sample_clamp_indirect=0.0)


@pytest.fixture(scope="module", autouse=True)
def addon():
    import troupe.addon

    troupe.addon.register()
    yield
    troupe.addon.unregister()
    session.free()


def render_rgba(scene, path) -> np.ndarray:
    scene.render.image_settings.file_format = "OPEN_EXR"
    scene.render.image_settings.color_mode = "RGBA"
    scene.render.image_settings.color_depth = "32"
    scene.render.filepath = str(path)
    bpy.ops.render.render(write_still=True)
    with OpenEXR.File(str(path)) as exr:
        return np.array(exr.channels()["RGBA"].pixels, np.float32)


def cycles_and_troupe(scene, tmp_path, samples=256, transparent=False, **light_paths) -> tuple[np.ndarray, ...]:
    """The scene rendered by Cycles and by Troupe with the same Light Paths (DEFAULTS, with `light_paths` changed)
    and Film › Transparent: (Cycles' RGBA, Troupe's RGBA). Cycles' pixel filter is a one-pixel box, as Troupe's,
    with caustics on and no denoising, adaptive sampling or glossy filter."""
    settings = {**DEFAULTS, **light_paths}
    scene.render.film_transparent = transparent
    scene.render.engine = "CYCLES"
    cycles = scene.cycles
    cycles.device = "CPU"
    cycles.samples = samples
    cycles.use_denoising = cycles.use_adaptive_sampling = False
    cycles.filter_width, cycles.pixel_filter_type = 1.0, "BOX"
    cycles.caustics_reflective = cycles.caustics_refractive = True
    cycles.blur_glossy = 0.0
    for name, value in settings.items():
        setattr(cycles, name, value)
    scene.render.threads_mode, scene.render.threads = "FIXED", 2
    reference = render_rgba(scene, tmp_path / f"cycles-{len(list(tmp_path.iterdir()))}.exr")
    scene.render.engine = "TROUPE"
    troupe = scene.troupe
    troupe.samples, troupe.seed, troupe.actors = samples, 1, 2
    for name, value in settings.items():
        setattr(troupe, name, value)
    return reference, render_rgba(scene, tmp_path / f"troupe-{len(list(tmp_path.iterdir()))}.exr")


def regions(image: np.ndarray, rows: int = 4, columns: int = 4) -> np.ndarray:
    """(rows · columns, channels): the mean of each region of a grid over the image."""
    h, w = image.shape[0] // rows, image.shape[1] // columns
    return np.array([image[r * h:(r + 1) * h, c * w:(c + 1) * w].mean(axis=(0, 1)) for r in range(rows)
                     for c in range(columns)])


def worst_region(image: np.ndarray, reference: np.ndarray, floor: float = 0.01) -> float:
    """The largest relative difference of a region's colour channel mean from the reference's; regions darker
    than `floor` count by their absolute difference over the floor."""
    mine, theirs = regions(image[..., :3]), regions(reference[..., :3])
    return float(np.max(np.abs(mine - theirs) / np.maximum(theirs, floor)))


def test_the_light_paths_and_film_settings_are_cycles_and_reach_the_backend():
    from troupe.addon import ui

    scene = cornell_box((32, 32))
    props = scene.troupe
    assert {name: getattr(props, name) for name in DEFAULTS} == DEFAULTS
    settings = session.render_settings(scene)
    assert (settings.diffuse_bounces, settings.glossy_bounces, settings.transmission_bounces,
            settings.transparent_bounces, settings.clamp_direct, settings.clamp_indirect,
            settings.film_transparent) == (4, 4, 12, 8, 0.0, 0.0, False)
    props.diffuse_bounces, props.sample_clamp_indirect, scene.render.film_transparent = 1, 2.5, True
    settings = session.render_settings(scene)
    assert (settings.diffuse_bounces, settings.clamp_indirect, settings.film_transparent) == (1, 2.5, True)
    assert {"TROUPE_PT_light_paths_max_bounces", "TROUPE_PT_light_paths_clamping", "TROUPE_PT_film"} <= \
        {panel.__name__ for panel in ui.classes}


def mirror_ball_on_a_floor():
    """A mirror ball on a white floor under a blue sky, seen close up: the ball shows the lit floor below its middle
    and the sky above. (No sun: a sun's reflection in a mirror is a highlight that Cycles' ideal mirror cannot show
    and Troupe's near-mirror GGX lobe does, whatever the limits.)"""
    scene = _white_floor_and_ball((64, 48), (0, 0, 1))
    mirror = bpy.data.materials.new("Mirror")
    if bpy.app.version < (5, 0, 0):
        mirror.use_nodes = True
    principled = mirror.node_tree.nodes["Principled BSDF"]
    principled.inputs["Base Color"].default_value = (0.9, 0.9, 0.9, 1.0)
    principled.inputs["Metallic"].default_value = 1.0
    principled.inputs["Roughness"].default_value = 0.0
    bpy.data.objects["Sphere"].data.materials[0] = mirror
    add_camera((0, -4.5, 1.6), (85, 0, 0), lens=35.0)
    _constant_world((0.4, 0.6, 1.0))
    return scene


@pytest.mark.slow
def test_glossy_0_removes_the_mirror_balls_reflections_of_the_floor_as_in_cycles(tmp_path):
    scene = mirror_ball_on_a_floor()
    reference, image = cycles_and_troupe(scene, tmp_path, glossy_bounces=0)
    assert worst_region(image, reference) < 0.03
    _, reflecting = cycles_and_troupe(scene, tmp_path, glossy_bounces=4)
    # The ball's lower middle regions lose the lit floor it reflects (about half their light), and keep the sky.
    lower_middle = [9, 10]
    assert regions(image[..., :3])[lower_middle].mean() < 0.6 * regions(reflecting[..., :3])[lower_middle].mean()


@pytest.mark.slow
def test_diffuse_0_is_cycles_diffuse_0_and_the_region_test_tells_it_from_diffuse_4(tmp_path):
    scene = cornell_box((64, 64))
    reference, image = cycles_and_troupe(scene, tmp_path, diffuse_bounces=0)
    assert worst_region(image, reference) < 0.04
    # The control: the same test against Cycles' default diffuse bounces fails, by far.
    default, _ = cycles_and_troupe(scene, tmp_path, samples=64)
    assert worst_region(image, default) > 0.15


@pytest.mark.slow
def test_transmission_0_darkens_a_glass_ball_as_in_cycles(tmp_path):
    scene = _white_floor_and_ball((64, 48), (0, 0, 1))
    bpy.data.objects["Sphere"].data.materials[0] = _glass("Glass", 0.0)
    add_camera((0, -4.5, 1.6), (85, 0, 0), lens=35.0)
    _constant_world((0.6, 0.7, 0.9))
    reference, image = cycles_and_troupe(scene, tmp_path, transmission_bounces=0)
    assert worst_region(image, reference) < 0.05


@pytest.mark.slow
def test_clamping_direct_and_indirect_light_as_cycles_does(tmp_path):
    """A white floor and ball lit by a sun alone, one bounce: every contribution is the sun's light sample at a
    vertex, the same number in both engines (a delta light, and cosine-weighted diffuse bounces), so the clamps cut
    alike. Direct light (0.76 · cos on the floor) is clamped to 0.5 where the sun is high on it, the indirect
    light (at most 0.61) to 0.1."""
    scene = _white_floor_and_ball((64, 48), (0, 0, 1))
    add_camera((0, -4.5, 1.6), (85, 0, 0), lens=35.0)
    add_light("SUN", energy=3.0, rotation_deg=(30, 0, 30), angle=0.0)
    reference, image = cycles_and_troupe(scene, tmp_path, max_bounces=1, sample_clamp_direct=0.5,
                                         sample_clamp_indirect=0.1)
    assert worst_region(image, reference) < 0.03
    # The clamps took a good part of the light: the test above compares what they left.
    _, free = cycles_and_troupe(scene, tmp_path, samples=64, max_bounces=1)
    assert image[..., :3].mean() < 0.8 * free[..., :3].mean()


@pytest.mark.slow
def test_a_transparent_film_has_cycles_alpha_region_by_region(tmp_path):
    """A white floor and ball under a sky seen above the horizon: the sky is alpha 0, and each region's mean alpha
    is within 0.01 of Cycles' Combined alpha (the horizon and the ball's outline are partly covered pixels)."""
    scene = _white_floor_and_ball((64, 48), (0, 4, 1))
    add_camera((0, -6, 2.5), (80, 0, 0), lens=18.0)
    add_light("SUN", energy=2.0, rotation_deg=(30, 10, 0), angle=0.0)
    _constant_world((0.4, 0.5, 0.6))
    reference, image = cycles_and_troupe(scene, tmp_path, samples=128, transparent=True)
    alpha, cycles_alpha = regions(image[..., 3:]), regions(reference[..., 3:])
    assert cycles_alpha.min() < 0.05 and cycles_alpha.max() > 0.95  # the sky shows, and the floor hides it
    assert np.abs(alpha - cycles_alpha).max() < 0.01
    # Premultiplied, as Blender's render result holds Combined: no colour where alpha is 0, and the world still
    # lights the floor and ball as Cycles' does.
    assert (image[..., :3][image[..., 3] == 0.0] == 0.0).all()
    opaque = cycles_alpha[:, 0] > 0.95
    np.testing.assert_allclose(regions(image[..., :3])[opaque], regions(reference[..., :3])[opaque], rtol=0.05)


@pytest.mark.slow
def test_a_transparent_limit_of_1_ends_camera_paths_behind_the_first_cut_out_as_in_cycles(tmp_path):
    """Three leaf cards one behind another: where the camera looks past the leaves' discs it crosses the masked
    part of each card, three transparent bounces; with a limit of 1 the path ends at the second card, black there
    in both renderers, and the control (Cycles' default of 8) sees the sky and floor behind all three. With a
    transparent film, the cards' masked parts let alpha through as Cycles' do."""
    from test_blender_textures import cut_out, leaf, plane

    scene = _white_floor_and_ball((64, 48), (0, 6, 0.5))
    leaf_material = cut_out("Leaf", leaf(tmp_path / "leaf.png"))
    for depth in (0.0, 0.6, 1.2):
        plane(2.4, location=(0, depth, 1.2), rotation_deg=(90, 0, 0), material=leaf_material)
    add_camera((0, -3.5, 1.2), (90, 0, 0), lens=30.0)
    add_light("SUN", energy=3.0, rotation_deg=(-30, 0, 0), angle=0.0)
    _constant_world((0.5, 0.6, 0.7))
    reference, image = cycles_and_troupe(scene, tmp_path, samples=128, transparent_max_bounces=1)
    assert worst_region(image, reference, floor=0.05) < 0.05
    _, unlimited = cycles_and_troupe(scene, tmp_path, samples=64, transparent_max_bounces=8)
    assert worst_region(unlimited, reference, floor=0.05) > 0.3
    # With a transparent film, the sky seen past the leaves through the cards' masked parts is alpha 0, as Cycles'.
    film, image = cycles_and_troupe(scene, tmp_path, samples=64, transparent=True)
    alpha, cycles_alpha = regions(image[..., 3:]), regions(film[..., 3:])
    assert cycles_alpha.min() < 0.05 and 0.3 < cycles_alpha.mean() < 0.95
    assert np.abs(alpha - cycles_alpha).max() < 0.01
