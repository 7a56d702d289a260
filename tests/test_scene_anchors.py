"""The paper scenes' anchors (benchmarks/scene_anchors.py): Mitsuba 3 and Cycles render the same SceneData arrays
as Troupe and get its image means, and a wrong conversion is caught by the same check.

Each anchor renders in a process of its own (Mitsuba and bpy each bring an LLVM; bpy its own USD).

Noise, measured at 32×24 with six seeds: a channel's image mean varies by 0.3–0.7 % (relative standard deviation)
for Mitsuba's independent sampler at 512 spp, so 0.2–0.5 % at the 1024 spp used here, and by 0.05–0.4 % for
Troupe's Sobol points at 512 spp. The models differ by at most 0.4 % (Mitsuba) and 1.2 % (Cycles) on these scenes
(`scene_anchors.material_model`), so the 3 % tolerance (`scene_anchors.MEAN_TOLERANCE`) leaves about three
standard deviations of the difference's noise. The one-light, one-material scenes are nearly noise-free at
256 spp and are held to 1 %.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

BENCHMARKS = Path(__file__).resolve().parents[1] / "benchmarks"
sys.path.insert(0, str(BENCHMARKS))
import anchors  # noqa: E402
import scene_anchors as sa  # noqa: E402

from troupe.backend.render.bsdfs import ggx  # noqa: E402
from troupe.backend.render.camera import TAN_X, TAN_Y, CameraRays  # noqa: E402
from troupe.backend.scene.scene_data import DISK, DISTANT, DOME, RECT, SPHERE, Camera, SceneData  # noqa: E402

WIDTH, HEIGHT = 32, 24
TROUPE_SPP = 512
MITSUBA_SPP = 1024
CYCLES_SPP = 512
MAX_DEPTH = 6


@pytest.fixture(scope="module")
def paper(tmp_path_factory):
    """Per paper scene: its SceneData, its arrays file for the workers, and Troupe's image means."""
    folder = tmp_path_factory.mktemp("arrays")
    out = {}
    for name in sa.SCENES:
        scene = sa.load_scene(name)
        image, variance = sa.render_troupe_tracer(scene, WIDTH, HEIGHT, TROUPE_SPP, MAX_DEPTH, seed=1)
        assert np.isfinite(image).all()
        out[name] = {"scene": scene, "arrays": sa.save_arrays(scene, folder / f"{name}.npz"),
                     "mean": np.array(anchors.channel_means(image)), "noise": sa.mean_noise(variance)}
    return out


def _anchor_ratio(renderer: str, entry: dict, spp: int, emission_scale: float = 1.0) -> np.ndarray:
    results = sa.run_worker(renderer, entry["arrays"], WIDTH, HEIGHT, [spp], MAX_DEPTH, 0, None,
                            emission_scale=emission_scale, timeout=600)
    image = results[-1]["image"]
    assert image.shape == (HEIGHT, WIDTH, 3) and np.isfinite(image).all()
    assert results[-1]["paths"] == WIDTH * HEIGHT * spp and results[-1]["cpu_seconds"] > 0
    return sa.mean_ratio(image, entry["mean"])


@pytest.mark.parametrize("name", sa.SCENES)
def test_mitsuba_renders_each_paper_scene_with_troupes_mean(paper, name):
    ratio = _anchor_ratio("mitsuba", paper[name], MITSUBA_SPP)
    sa.check_means("mitsuba", ratio)


def test_cycles_renders_the_conference_room_with_troupes_mean(paper):
    ratio = _anchor_ratio("cycles", paper["conference"], CYCLES_SPP)
    sa.check_means("cycles", ratio)


@pytest.mark.parametrize("scale", [2.0, 1.06])
def test_a_wrong_emission_is_caught_by_the_mean_check(paper, scale):
    """The control: the same conversion with the emitters' radiance doubled (a units error), and 6 % too bright
    (the check's resolution at this noise), fails the check that the right one passes."""
    ratio = _anchor_ratio("mitsuba", paper["conference"], MITSUBA_SPP, emission_scale=scale)
    with pytest.raises(sa.MeanMismatch):
        sa.check_means("mitsuba", ratio)


# --- UsdLux lights (not in the paper's scenes), on a floor under one light -----------------------------------------

def _light_to_world(position, direction) -> np.ndarray:
    """A rigid transform whose local −Z (where UsdLux lights emit or travel) points along `direction`."""
    z = -np.asarray(direction, np.float64) / np.linalg.norm(direction)
    helper = np.array([1.0, 0.0, 0.0]) if abs(z[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = x, np.cross(z, x), z, position
    return m


def _floor_under(kind: int, radiance, size, position=(1.6, 1.0, 0.2), direction=(0.0, -1.0, 0.0)) -> SceneData:
    """A grey Lambertian floor seen from above; the light stays outside the view, where Mitsuba's emitting
    shapes (which block rays, unlike Troupe's lights) cannot hide the floor."""
    floor = np.array([[[-3, 0, -3], [-3, 0, 3], [3, 0, 3]], [[-3, 0, -3], [3, 0, 3], [3, 0, -3]]], np.float32)
    camera = np.eye(4)
    camera[:3, 1], camera[:3, 2], camera[:3, 3] = (0, 0, -1), (0, 1, 0), (0, 4, 0)
    return SceneData(
        triangles=floor, normals=np.tile(np.float32([0, 1, 0]), (2, 3, 1)), material_ids=np.zeros(2, np.int32),
        double_sided=np.zeros(2, bool), base_color=np.full((1, 3), 0.5, np.float32),
        emission=np.zeros((1, 3), np.float32), metallic=np.zeros(1, np.float32), roughness=np.ones(1, np.float32),
        specular_f0=np.zeros((1, 3), np.float32), light_kind=np.array([kind], np.int32),
        light_to_world=_light_to_world(position, direction)[None], light_radiance=np.array([radiance], np.float32),
        light_size=np.array([size], np.float32), material_names=["/World/Looks/floor"],
        camera=Camera(to_world=camera, tan_half_x=0.4, tan_half_y=0.3, resolution=(WIDTH, HEIGHT)))


LIGHTS = {
    "point": (SPHERE, (2.0, 1.0, 0.5), (0.0, 0.0)),
    "sphere": (SPHERE, (5.0, 3.0, 1.0), (0.2, 0.0)),
    "distant": (DISTANT, (1.0, 0.8, 0.5), (0.0, 0.0)),
    "disk": (DISK, (4.0, 4.0, 2.0), (0.3, 0.0)),
    "rect": (RECT, (4.0, 2.0, 2.0), (0.5, 0.3)),
    "dome": (DOME, (0.7, 0.7, 1.0), (0.0, 0.0)),
}


@pytest.mark.parametrize("light", sorted(LIGHTS))
def test_lights_keep_troupes_units_in_both_anchors(tmp_path, light):
    kind, radiance, size = LIGHTS[light]
    direction = (0.3, -1.0, 0.2) if kind == DISTANT else (0.0, -1.0, 0.0)
    scene = _floor_under(kind, radiance, size, direction=direction)
    image, _ = sa.render_troupe_tracer(scene, WIDTH, HEIGHT, 256, MAX_DEPTH, seed=1)
    entry = {"arrays": sa.save_arrays(scene, tmp_path / f"{light}.npz"),
             "mean": np.array(anchors.channel_means(image))}
    for renderer in sa.ANCHORS:
        sa.check_means(renderer, _anchor_ratio(renderer, entry, 256), tolerance=0.01)


MATERIALS = {  # diffuseColor, specular F0, metallic, roughness
    "rough plastic": ((0.8, 0.6, 0.3), 0.04, 0.0, 0.4),
    "near-mirror coat": ((0.7, 0.7, 0.7), 0.1, 0.0, 0.0),
    "metal": ((0.9, 0.6, 0.3), 0.04, 1.0, 0.4),
    "half metal": ((0.8, 0.6, 0.3), 0.04, 0.5, 0.4),
}


@pytest.mark.parametrize("material", sorted(MATERIALS))
def test_materials_reflect_what_troupes_do_at_normal_incidence(tmp_path, material):
    """A dome-lit floor seen from above: its radiance is the material's directional albedo near normal
    incidence, where `mitsuba_bsdf` anchors roughplastic's diffuse albedo to Troupe's (1 − F0) base; it is 16 %
    darker without that for the rough plastic."""
    base, f0, metallic, roughness = MATERIALS[material]
    scene = _floor_under(DOME, (1.0, 1.0, 1.0), (0.0, 0.0))
    scene.base_color, scene.specular_f0 = np.float32([base]), np.full((1, 3), f0, np.float32)
    scene.metallic, scene.roughness = np.float32([metallic]), np.float32([roughness])
    image, _ = sa.render_troupe_tracer(scene, WIDTH, HEIGHT, 256, MAX_DEPTH, seed=1)
    entry = {"arrays": sa.save_arrays(scene, tmp_path / "floor.npz"),
             "mean": np.array(anchors.channel_means(image))}
    for renderer in sa.ANCHORS:
        sa.check_means(renderer, _anchor_ratio(renderer, entry, 256), tolerance=0.01)


def _floor_under_a_sheet(tint) -> SceneData:
    """The dome-lit floor seen from above across a pane of thin glass (troupe:thinWalled) that covers it."""
    scene = _floor_under(DOME, (1.0, 1.0, 1.0), (0.0, 0.0))
    scene.triangles = scene.triangles * np.float32([10, 1, 10])  # 60 wide: the pane covers nearly all the sky
    pane = scene.triangles.copy()
    pane[..., 1] = 1.5
    scene.triangles = np.concatenate([scene.triangles, pane])
    scene.normals = np.concatenate([scene.normals, scene.normals])
    scene.material_ids = np.int32([0, 0, 1, 1])
    scene.double_sided = np.zeros(4, bool)
    for name, value in (("base_color", [0.0, 0.0, 0.0]), ("emission", [0, 0, 0]), ("specular_f0", [0, 0, 0])):
        setattr(scene, name, np.concatenate([getattr(scene, name), np.float32([value])]))
    scene.metallic, scene.roughness = np.zeros(2, np.float32), np.float32([1.0, 0.0])
    scene.transmission, scene.ior = np.float32([0.0, 1.0]), np.float32([1.5, 1.52])
    scene.transmission_color, scene.thin_walled = np.float32([[1, 1, 1], tint]), np.array([False, True])
    scene.material_names = ["/World/Looks/floor", "/World/Looks/pane"]
    return scene


def test_thin_glass_lets_through_and_reflects_what_troupes_does(tmp_path):
    """The office window's tint (measured: Mitsuba within 0.2 %, Cycles within 0.1 %); without the pane the floor is
    7–8 % brighter, so a pane that an anchor dropped fails, as does one it rendered opaque. (Mitsuba's sheet cannot
    lengthen an oblique pass: with a tint of 0.9 in blue it was 1.1 % off there.)"""
    scene = _floor_under_a_sheet((0.9604, 0.9617, 0.9649))  # the office window's, scenes/README.md
    assert sa.material_model(scene, 1).kind == "sheet"
    image, _ = sa.render_troupe_tracer(scene, WIDTH, HEIGHT, 256, MAX_DEPTH, seed=1)
    entry = {"arrays": sa.save_arrays(scene, tmp_path / "pane.npz"),
             "mean": np.array(anchors.channel_means(image))}
    for renderer in sa.ANCHORS:
        sa.check_means(renderer, _anchor_ratio(renderer, entry, 256), tolerance=0.01)


def _floor_and_emitter(double_sided: bool) -> SceneData:
    """The floor, lit by an emissive quad that faces it, whose back the camera sees (black unless double-sided)."""
    scene = _floor_under(DOME, (0.0, 0.0, 0.0), (0.0, 0.0))
    quad = np.array([[[-0.5, 1.5, -0.4], [0.5, 1.5, -0.4], [0.5, 1.5, 0.4]],
                     [[-0.5, 1.5, -0.4], [0.5, 1.5, 0.4], [-0.5, 1.5, 0.4]]], np.float32)  # front face: −Y
    scene.triangles = np.concatenate([scene.triangles, quad])
    scene.normals = np.concatenate([scene.normals, np.tile(np.float32([0, -1, 0]), (2, 3, 1))])
    scene.material_ids = np.int32([0, 0, 1, 1])
    scene.double_sided = np.array([False, False, double_sided, double_sided])
    for name, value in (("base_color", [0.0, 0.0, 0.0]), ("emission", [3.0, 2.0, 1.0]), ("specular_f0", [0, 0, 0])):
        setattr(scene, name, np.concatenate([getattr(scene, name), np.float32([value])]))
    scene.metallic, scene.roughness = np.zeros(2, np.float32), np.ones(2, np.float32)
    scene.material_names = ["/World/Looks/floor", "/World/Looks/lamp"]
    return scene


@pytest.mark.parametrize("double_sided", [False, True], ids=["one-sided", "double-sided"])
def test_emissive_triangles_emit_from_the_sides_troupe_does(tmp_path, double_sided):
    scene = _floor_and_emitter(double_sided)
    image, _ = sa.render_troupe_tracer(scene, WIDTH, HEIGHT, 256, MAX_DEPTH, seed=1)
    entry = {"arrays": sa.save_arrays(scene, tmp_path / "emitter.npz"),
             "mean": np.array(anchors.channel_means(image))}
    for renderer in sa.ANCHORS:
        sa.check_means(renderer, _anchor_ratio(renderer, entry, 256), tolerance=0.01)


# --- the conversion's parts ---------------------------------------------------------------------------------------

def test_film_tangents_conform_the_aperture_as_troupes_camera_does(paper):
    camera = paper["office"]["scene"].camera
    for width, height in ((640, 480), (32, 24), (100, 300), (400, 100)):
        row = CameraRays(camera, width, height).row
        assert sa.film_tangents(camera, width, height) == pytest.approx((row[TAN_X], row[TAN_Y]), rel=1e-12)


def test_material_model_chooses_the_lobes():
    scene = _floor_under(DOME, (1.0, 1.0, 1.0), (0.0, 0.0))
    scene.base_color = np.float32([[0.5, 0.4, 0.3]] * 4)
    scene.specular_f0 = np.float32([[0, 0, 0], [0.04, 0.04, 0.04], [0.57, 0.38, 0.095], [0.04, 0.04, 0.04]])
    scene.metallic = np.float32([0, 0, 0, 0.5])
    scene.roughness = np.float32([1.0, 0.3, 0.0, 0.5])
    kinds = [sa.material_model(scene, m) for m in range(4)]
    assert [k.kind for k in kinds] == ["diffuse", "plastic", "plastic", "blend"]
    brass = kinds[2]
    f0 = ((brass.ior - 1) / (brass.ior + 1)) ** 2
    assert np.allclose(np.array(brass.tint) * f0, scene.specular_f0[2], rtol=1e-5) and max(brass.tint) <= 1.0
    assert brass.alpha == sa.MIN_ALPHA == ggx.MIN_ALPHA and kinds[1].alpha == pytest.approx(0.09)
    scene.metallic[3] = 1.0
    assert sa.material_model(scene, 3).kind == "metal"
    assert sa.mitsuba_bsdf(kinds[1])["type"] == "twosided"


def test_mesh_groups_keep_every_triangle_and_split_emitters_by_side(paper):
    scene = paper["office"]["scene"]
    groups = sa.mesh_groups(scene)
    assert sum(len(g.triangles) for g in groups) == len(scene.triangles)
    assert all(g.normals is None for g in groups if g.emission is not None)
    smooth = [g for g in groups if g.normals is not None]
    assert smooth and all(np.allclose(np.linalg.norm(g.normals, axis=2), 1.0, atol=1e-4) for g in smooth)


def test_arrays_survive_the_trip_to_a_worker(paper, tmp_path):
    scene = paper["soda"]["scene"]
    back = sa.load_arrays(sa.save_arrays(scene, tmp_path / "soda.npz"))
    assert np.array_equal(back.triangles, scene.triangles) and np.array_equal(back.emission, scene.emission)
    assert np.array_equal(back.camera.to_world, scene.camera.to_world)
    assert back.material_names == scene.material_names


def test_check_means_and_time_to_error():
    sa.check_means("x", [1.0, 0.98, 1.02])
    for bad in ([1.0, 1.0, 1.05], [np.nan, 1.0, 1.0], [0.5, 0.5, 0.5]):
        with pytest.raises(sa.MeanMismatch):
            sa.check_means("x", bad)
    # relMSE ∝ 1/t: 0.04 at 1 s, 0.02 at 2 s, 0.005 at 8 s → 1e-2 at 4 s, whether interpolated or extrapolated.
    assert sa.time_to_error([(1.0, 0.04), (2.0, 0.02), (8.0, 0.005)])["cpu_seconds"] == pytest.approx(4.0)
    assert sa.time_to_error([(1.0, 0.04), (2.0, 0.02)])["cpu_seconds"] == pytest.approx(4.0)
    assert sa.time_to_error([(8.0, 0.005)])["how"].startswith("extrapolated")
    assert sa.error_series(64) == [8, 16, 32, 64] and sa.error_series(2) == [1, 2]
