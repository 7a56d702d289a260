"""Thin glass (bsdfs/thin_dielectric.py, troupe:thinWalled): the sheet's reflectance and transmittance against the
series they sum, its sampler's choice against its probability (χ², with a broken control), a white furnace, and
in the kernel: light through a sheet found by light samples (shadow rays that cross it), by paths that cross it and
by both under MIS, against the closed form of a floor under a sheet under a uniform sky, and the same at every
path length, since crossing a sheet is no bounce."""
from __future__ import annotations

import math

import numpy as np
import pytest
from pxr import Gf, Sdf, UsdGeom, UsdLux, UsdShade

from chi2 import chi2_survival, sidak_level
from test_environment_render import dome, look, render
from test_usd_loader import add_mesh, load, new_stage, preview_material
from troupe.backend.render.bsdfs import dielectric, thin_dielectric

ETA = 1.5
DEGREES = (0.0, 30.0, 60.0, 85.0)
TINTS = ((1.0, 1.0, 1.0), (0.9, 0.6, 0.3))
CHI2_TESTS = len(DEGREES) * len(TINTS)


def wo_at(degrees: float) -> np.ndarray:
    angle = math.radians(degrees)
    return np.array([math.sin(angle), 0.0, math.cos(angle)])


def series(r: float, t: float, bounces: int = 400) -> tuple[float, float]:
    """The sheet's R and T by following the light: each pass keeps t, each face reflects r."""
    reflected, transmitted = r, 0.0
    inside = (1.0 - r) * t  # entered, crossed once, arriving at the far face
    for _ in range(bounces):
        transmitted += inside * (1.0 - r)
        inside *= r * t  # reflected at the far face, crossed back to the near one
        reflected += inside * (1.0 - r)
        inside *= r * t
    return reflected, transmitted


@pytest.mark.parametrize("degrees", DEGREES)
@pytest.mark.parametrize("tint", TINTS)
def test_the_sheet_sums_the_series_of_its_inner_reflections(degrees, tint):
    cos = math.cos(math.radians(degrees))
    reflect, transmit = thin_dielectric.reflectance_transmittance(tint, ETA, np.array([cos]))
    r = float(dielectric.fresnel(np.array([cos]), ETA)[0][0])
    cos_inside = math.sqrt(1 - math.sin(math.radians(degrees)) ** 2 / ETA ** 2)  # Snell
    for c, t in enumerate(tint):
        expected = series(r, t ** (1 / cos_inside))  # an oblique pass is longer: Beer–Lambert
        assert reflect[0, c] == pytest.approx(expected[0], rel=1e-12)
        assert transmit[0, c] == pytest.approx(expected[1], rel=1e-12)
    if tint == (1.0, 1.0, 1.0):  # clear: nothing is lost, R = 2r / (1 + r)
        np.testing.assert_allclose(reflect + transmit, 1.0, rtol=1e-14)
        assert reflect[0, 0] == pytest.approx(2 * r / (1 + r), rel=1e-14)


def test_at_grazing_the_sheet_only_reflects_and_seen_from_behind_it_is_the_same():
    reflect, transmit = thin_dielectric.reflectance_transmittance((0.9, 0.9, 0.9), ETA, np.array([0.0, 0.5, -0.5]))
    assert (reflect[0] == 1.0).all() and (transmit[0] == 0.0).all()
    np.testing.assert_array_equal(reflect[1], reflect[2])
    np.testing.assert_array_equal(transmit[1], transmit[2])


def choice_p_value(transmitted: np.ndarray, p_reflect: float) -> float:
    """χ² with one degree of freedom: reflections and transmissions against p_reflect."""
    n = len(transmitted)
    observed = np.array([n - transmitted.sum(), transmitted.sum()], np.float64)
    expected = np.array([p_reflect, 1.0 - p_reflect]) * n
    return chi2_survival(float(((observed - expected) ** 2 / expected).sum()), 1)


def draw(tint, degrees, n=200_000, seed=5):
    wo = np.broadcast_to(wo_at(degrees), (n, 3))
    return wo, *thin_dielectric.sample(tint, ETA, wo, np.random.default_rng(seed).random(n))


@pytest.mark.parametrize("degrees", DEGREES[:3])
@pytest.mark.parametrize("tint", TINTS)
def test_the_sampler_reflects_with_its_probability_chi2(degrees, tint):
    wo, wi, weight, transmitted = draw(tint, degrees)
    p = thin_dielectric.reflection_probability(tint, ETA, wo[0, 2])
    assert choice_p_value(transmitted, p) > sidak_level(0.01, CHI2_TESTS)
    # The two deltas: the mirror direction, and wo's own line on through the sheet, exactly.
    np.testing.assert_array_equal(wi[~transmitted], wo[~transmitted] * [-1.0, -1.0, 1.0])
    np.testing.assert_array_equal(wi[transmitted], -wo[transmitted])
    # Each weight is the event's value over its probability; the mean is R + T.
    reflect, transmit = thin_dielectric.reflectance_transmittance(tint, ETA, wo[:1, 2])
    np.testing.assert_allclose(weight[~transmitted], np.broadcast_to(reflect / p, weight[~transmitted].shape))
    np.testing.assert_allclose(weight[transmitted], np.broadcast_to(transmit / (1 - p), weight[transmitted].shape))


def test_chi2_rejects_a_probability_from_an_index_ten_percent_off():
    _, _, _, transmitted = draw(TINTS[1], 30.0)
    wrong = thin_dielectric.reflection_probability(TINTS[1], ETA * 1.1, math.cos(math.radians(30.0)))
    assert choice_p_value(transmitted, wrong) < sidak_level(0.01, CHI2_TESTS)


@pytest.mark.parametrize("degrees", DEGREES)
def test_a_clear_sheet_in_a_white_furnace_keeps_every_path_at_one(degrees):
    _, _, weight, _ = draw((1.0, 1.0, 1.0), degrees, n=10_000)
    np.testing.assert_allclose(weight, 1.0, rtol=1e-14)


# --- in the kernel ----------------------------------------------------------------------------------------------
SIZE = 2000.0  # the floor and the sheet: planes, as seen from a point a unit above the floor
LAMP = 2.5  # half the side of a lamp two units above the sheet: its light density is about the floor's BSDF's


def plane(stage, path, height, facing_up=True):
    s = SIZE / 2
    points = [(-s, height, -s), (s, height, -s), (s, height, s), (-s, height, s)]
    return add_mesh(stage, path, points, [4], [0, 3, 2, 1] if facing_up else [0, 1, 2, 3])


def sheet_material(stage, path, tint=(1.0, 1.0, 1.0), roughness=0.0, thin=True):
    material = preview_material(stage, path, diffuseColor=(0.0, 0.0, 0.0), opacity=0.0, ior=ETA,
                                roughness=roughness)
    shader = UsdShade.Shader(stage.GetPrimAtPath(path + "/Surface"))
    shader.CreateInput("troupe:transmissionColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*tint))
    shader.CreateInput("troupe:thinWalled", Sdf.ValueTypeNames.Bool).Set(thin)
    return material


def camera_at(stage, position, direction=None, fov_tan=0.2):
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam"))
    camera.CreateClippingRangeAttr(Gf.Vec2f(0.01, 1e6))
    camera.AddTranslateOp().Set(Gf.Vec3d(*position))
    if direction is not None:
        look(stage, direction, fov_tan=fov_tan)
    return camera


def bind(prim, material):
    UsdShade.MaterialBindingAPI.Apply(prim.GetPrim()).Bind(material)


def floor_under_a_sheet(tmp_path, tint, albedo=0.5, light="sky", name="floor.usda"):
    """A grey floor at y = 0 under a sheet of thin glass at y = 1, the camera between them looking down."""
    stage = new_stage(tmp_path, name)
    camera_at(stage, (0, 0.5, 0), "-Y")
    bind(plane(stage, "/W/Floor", 0.0), preview_material(stage, "/W/Grey", diffuseColor=(albedo,) * 3, ior=1.0))
    bind(plane(stage, "/W/Sheet", 1.0), sheet_material(stage, "/W/Glass", tint))
    if light == "sky":
        dome(stage)
    elif light == "rect":  # a lamp above the sheet, facing down, that light samples and paths find alike often
        lamp = UsdLux.RectLight.Define(stage, "/W/Lamp")
        lamp.CreateWidthAttr(2 * LAMP)
        lamp.CreateHeightAttr(2 * LAMP)
        lamp.CreateIntensityAttr(2.0)
        lamp.AddTranslateOp().Set(Gf.Vec3d(0.3, 3.0, 0.0))
        lamp.AddRotateXOp().Set(-90.0)
    else:  # the same lamp as an emissive mesh
        s = LAMP
        panel = add_mesh(stage, "/W/Panel", [(0.3 - s, 3, -s), (0.3 + s, 3, -s), (0.3 + s, 3, s), (0.3 - s, 3, s)],
                         [4], [0, 1, 2, 3])
        bind(panel, preview_material(stage, "/W/Glow", diffuseColor=(0.0, 0.0, 0.0), emissiveColor=(2.0,) * 3))
    return load(stage)


def hemispherical_means(tint) -> tuple[np.ndarray, np.ndarray]:
    """R and T averaged over the hemisphere with the cosine, 2 ∫ X(θ) cosθ sinθ dθ (midpoint rule)."""
    n = 20_000
    theta = (np.arange(n) + 0.5) * (math.pi / 2) / n
    reflect, transmit = thin_dielectric.reflectance_transmittance(tint, ETA, np.cos(theta))
    w = (2 * np.cos(theta) * np.sin(theta) * (math.pi / 2) / n)[:, None]
    return (reflect * w).sum(axis=0), (transmit * w).sum(axis=0)


@pytest.mark.parametrize("strategy", ["mis", "bsdf", "light"])
@pytest.mark.parametrize("max_depth", [2, -1])
def test_a_floor_under_a_sheet_under_the_sky_matches_the_closed_form(tmp_path, strategy, max_depth):
    tint, albedo = (0.9, 0.6, 0.3), 0.5
    scene = floor_under_a_sheet(tmp_path, tint, albedo)
    assert scene.thin_walled is not None and scene.thin_walled.sum() == 1
    image = render(scene, width=16, height=16, spp=1024, strategy=strategy, max_depth=max_depth)
    r_mean, t_mean = hemispherical_means(tint)
    # The sky through the sheet, and (unbounded) the floor's own light that the sheet sends back, again and again.
    expected = albedo * t_mean if max_depth == 2 else albedo * t_mean / (1 - albedo * r_mean)
    np.testing.assert_allclose(image.mean(axis=(0, 1)), expected, rtol=0.005)
    if max_depth == -1:  # and the sheet's reflection is what makes the difference: more than the tolerance
        assert (expected / (albedo * t_mean) > 1.01).all()


@pytest.mark.parametrize("light", ["rect", "mesh"])
def test_a_lamp_behind_a_sheet_is_lit_alike_by_light_samples_by_paths_and_by_both(tmp_path, light):
    scene = floor_under_a_sheet(tmp_path, (0.9, 0.6, 0.3), light=light, name=f"{light}.usda")
    means = {strategy: render(scene, width=16, height=16, spp=1024, strategy=strategy, max_depth=2).mean()
             for strategy in ("mis", "bsdf", "light")}
    # MIS weighs a path that hits the lamp across the sheet by the density of a light sample from the floor, whose
    # distance runs across the sheet: measured from the sheet instead (a third short), the weights would sum to
    # more than one: a third too bright here.
    assert means["light"] > 0.0
    assert means["mis"] == pytest.approx(means["light"], rel=0.01)
    assert means["bsdf"] == pytest.approx(means["light"], rel=0.01)


def test_a_clear_sheet_under_a_white_sky_is_invisible(tmp_path):
    stage = new_stage(tmp_path)
    camera_at(stage, (0, -1, 0)).AddRotateXOp().Set(60.0)  # up through the sheet, 30° from its normal
    bind(plane(stage, "/W/Sheet", 0.0), sheet_material(stage, "/W/Glass"))
    dome(stage)
    image = render(load(stage), spp=16, max_depth=8)
    np.testing.assert_allclose(image, 1.0, rtol=1e-6)


def test_seen_only_directly_an_emitter_behind_a_sheet_shows_through_it(tmp_path):
    # max_depth 1 renders what the camera sees of emitters: across a sheet too, dimmed by its transmittance.
    tint = (0.9, 0.6, 0.3)
    stage = new_stage(tmp_path)
    camera_at(stage, (0, 0, 0), "+Y", fov_tan=0.02)
    bind(plane(stage, "/W/Sheet", 1.0), sheet_material(stage, "/W/Glass", tint))
    backdrop = plane(stage, "/W/Backdrop", 2.0, facing_up=False)
    bind(backdrop, preview_material(stage, "/W/Glow", diffuseColor=(0.0, 0.0, 0.0), emissiveColor=(2.0, 2.0, 2.0)))
    spp = 64
    image = render(load(stage), spp=spp, max_depth=1)
    _, transmit = thin_dielectric.reflectance_transmittance(tint, ETA, np.array([1.0]))
    # Each path crosses with probability 1 − P, carrying T / (1 − P): binomial noise around T.
    p = thin_dielectric.reflection_probability(tint, ETA, 1.0)
    spread = math.sqrt(p / ((1 - p) * image.shape[0] * image.shape[1] * spp))
    np.testing.assert_allclose(image.mean(axis=(0, 1)), 2.0 * transmit[0], rtol=5 * spread)


def test_the_loader_reads_thin_walled_glass_and_warns_that_it_is_smooth(tmp_path, caplog):
    stage = new_stage(tmp_path)
    bind(plane(stage, "/W/Sheet", 0.0), sheet_material(stage, "/W/Glass", roughness=0.3))
    bind(plane(stage, "/W/Ball", 1.0), sheet_material(stage, "/W/Solid", thin=False))
    dome(stage)
    scene = load(stage)
    rows = [scene.material_names.index(p) for p in ("/W/Glass", "/W/Solid")]
    assert scene.thin_walled[rows].tolist() == [True, False]
    assert any("/W/Glass: a thin-walled glass is smooth; its roughness 0.3" in w for w in scene.warnings)


def test_a_sheet_travels_to_the_actors_and_renders_bitwise_alike_on_one_and_on_two(tmp_path):
    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.render.work import RenderSettings

    scene = floor_under_a_sheet(tmp_path, (0.9, 0.6, 0.3), light="rect")
    settings = RenderSettings(24, 24, spp=8, max_depth=4, seed=5)
    images = []
    for actors in (1, 2):
        with LocalEngine(actors=actors) as engine:
            images.append(engine.render(scene, settings, tile=8, samples_per_unit=2).image)
    assert np.array_equal(images[0], images[1])
    alone = render(scene, width=24, height=24, spp=8, max_depth=4)  # the tracer in this process, another seed
    assert images[0].mean() == pytest.approx(alone.mean(), rel=0.05)
    solid = floor_under_a_sheet(tmp_path, (0.9, 0.6, 0.3), light="rect", name="solid.usda")
    solid.thin_walled[:] = False  # the same glass as the boundary of a solid: what a lost flag would render
    assert abs(render(solid, width=24, height=24, spp=8, max_depth=4).mean() / alone.mean() - 1) > 0.1
