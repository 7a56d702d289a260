"""Every sampling routine against its pdf (χ² goodness of fit), eval against pdf, and broken samplers that fail.

Directions are histogrammed about the axis where each distribution is concentrated (the normal, the mirror
direction, the direction to a light), with fine θ bands there, so a narrow lobe fills many cells.
"""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

from chi2 import (chi2_survival, chi2_test, equal_area_edges, integrate_cells, frame_about, sidak_level,
                  uniform_theta_edges)
from troupe.backend.render import sampling
from troupe.backend.render.bsdfs import ggx, lambert, surface
from troupe.backend.render.lights.emissive_mesh import EmissiveMesh
from troupe.backend.render.lights.light_set import Light, LightSet
from troupe.backend.scene.scene_data import DISK, DISTANT, DOME, RECT, SPHERE, Camera, SceneData

GGX_ALPHAS = (0.05, 0.3, 1.0)
INCIDENT_DEGREES = (0.0, 45.0, 85.0)
# name: (diffuseColor, metallic, roughness, dielectric F0)
MATERIALS = {
    "plastic": ((0.8, 0.5, 0.2), 0.0, 0.5, 0.04),
    "glossy plastic": ((0.3, 0.6, 0.9), 0.0, 0.15, 0.08),
    "rough metal": ((0.9, 0.6, 0.3), 1.0, 0.6, 0.04),
    "half metal": ((0.7, 0.7, 0.7), 0.5, 0.3, 0.04),
    "lambertian": ((0.5, 0.5, 0.5), 0.0, 0.5, 0.0),
}
MATERIAL_DEGREES = (30.0, 80.0)
LIGHTS = ("rect", "rect grazing", "disk", "sphere near", "sphere far", "distant cone narrow", "distant cone wide",
          "dome", "emissive mesh", "light set")
# The χ² tests expected to pass, for the Šidák correction (the broken samplers are judged at the same level).
TEST_COUNT = (3 + 2 + len(GGX_ALPHAS) * len(INCIDENT_DEGREES) + len(MATERIALS) * len(MATERIAL_DEGREES)
              + len(LIGHTS))


def uniform_pair(sampler):
    """A sampler of (n, 2) uniform numbers to directions, as the χ² test's draws; every draw valid."""
    def draw(n, generator):
        return sampler(generator.random((n, 2))), np.ones(n, dtype=bool)
    return draw


def local_direction(degrees: float) -> np.ndarray:
    angle = math.radians(degrees)
    return np.array([math.sin(angle), 0.0, math.cos(angle)])


def mirror(wo: np.ndarray) -> np.ndarray:
    return np.array([-wo[0], -wo[1], wo[2]])


def lobe_edges(alpha: float, cells: int = 24) -> np.ndarray:
    """Fine θ bands out to where a GGX lobe of this alpha has spent most of its mass, then equal-area bands."""
    theta_max = min(math.pi, 10.0 * alpha)
    if theta_max >= math.pi:
        return uniform_theta_edges(cells, math.pi)
    inner = np.linspace(0.0, theta_max, cells + 1)
    outer = np.arccos(np.linspace(math.cos(theta_max), -1.0, 9))[1:]
    return np.concatenate([inner, outer])


def cone_edges(half_angle: float, cells: int = 24) -> np.ndarray:
    """Bands uniform in solid angle inside a cone (its rim on an edge, where the pdf jumps), then the rest."""
    return equal_area_edges(cells, half_angle)


# --- the χ² machinery itself -------------------------------------------------------------------------------------
def test_chi2_p_values_match_closed_forms():
    # χ²(2) survival is exp(-x/2); χ²(1) survival is erfc(sqrt(x/2)); large dof is close to normal.
    for x in (0.01, 0.5, 3.0, 20.0, 200.0):
        assert chi2_survival(x, 2) == pytest.approx(math.exp(-x / 2), rel=1e-12)
        assert chi2_survival(x, 1) == pytest.approx(math.erfc(math.sqrt(x / 2)), rel=1e-9)
    assert chi2_survival(1000.0, 1000) == pytest.approx(0.4940, abs=2e-3)
    assert sidak_level(0.01, 1) == pytest.approx(0.01)
    assert sidak_level(0.01, 30) == pytest.approx(0.01 / 30, rel=0.01)


def test_cell_integration_recovers_a_known_solid_angle():
    # A discontinuous pdf (a cone's indicator, off the grid's axis) must still integrate to its solid angle.
    axis = sampling.normalize(np.array([[0.3, -0.2, 1.0]]))[0]
    cos_max = math.cos(0.4)
    expected = integrate_cells(lambda d: (d @ axis >= cos_max).astype(float), frame_about((0, 0, 1)),
                               equal_area_edges(12), 24, n_samples=1_000_000) / 1_000_000
    # The cubature's tolerance is in expected samples: one in 1e6 draws is far below any cell's noise.
    assert expected.sum() == pytest.approx(2 * math.pi * (1 - cos_max), rel=2e-4)


# --- warps -------------------------------------------------------------------------------------------------------
def test_cosine_hemisphere():
    result = chi2_test(uniform_pair(sampling.square_to_cosine_hemisphere), lambda d: np.maximum(d[:, 2], 0) / math.pi,
                       name="cosine hemisphere", theta_edges=equal_area_edges(16, math.pi / 2),
                       test_count=TEST_COUNT)
    assert result.passed, result.report


def test_uniform_sphere():
    result = chi2_test(uniform_pair(sampling.square_to_uniform_sphere), lambda d: np.full(len(d), 1 / (4 * math.pi)),
                       name="uniform sphere", test_count=TEST_COUNT)
    assert result.passed, result.report


def test_concentric_disk_is_uniform():
    # Lift the disk to the hemisphere (z = sqrt(1 - r²)): a uniform disk becomes the cosine density.
    def draw(n, generator):
        disk = sampling.square_to_disk(generator.random((n, 2)))
        z = np.sqrt(np.maximum(0.0, 1.0 - (disk ** 2).sum(axis=1)))
        return np.concatenate([disk, z[:, None]], axis=1), np.ones(n, dtype=bool)
    result = chi2_test(draw, lambda d: np.maximum(d[:, 2], 0) / math.pi, name="concentric disk",
                       theta_edges=equal_area_edges(16, math.pi / 2), test_count=TEST_COUNT)
    assert result.passed, result.report


@pytest.mark.parametrize("half_angle", [0.2, 1.2])
def test_uniform_cone(half_angle):
    cos_max = math.cos(half_angle)
    result = chi2_test(uniform_pair(lambda u: sampling.square_to_uniform_cone(u, np.full(len(u), cos_max))),
                       lambda d: np.where(d[:, 2] >= cos_max, 1 / (2 * math.pi * (1 - cos_max)), 0.0),
                       name=f"uniform cone {half_angle}", theta_edges=cone_edges(half_angle), test_count=TEST_COUNT)
    assert result.passed, result.report


# --- GGX visible normals -----------------------------------------------------------------------------------------
def ggx_pair(alpha: float, wo_local: np.ndarray):
    def draw(n, generator):
        wo = np.broadcast_to(wo_local, (n, 3)).copy()
        wi = ggx.sample(np.full(n, alpha), wo, generator.random((n, 2)))
        return wi, wi[:, 2] > 0  # the renderer discards reflections below the surface
    def density(wi):
        return ggx.pdf(np.full(len(wi), alpha), np.broadcast_to(wo_local, wi.shape).copy(), wi)
    return draw, density


@pytest.mark.parametrize("degrees", INCIDENT_DEGREES)
@pytest.mark.parametrize("alpha", GGX_ALPHAS)
def test_ggx_visible_normal_sampling(alpha, degrees):
    wo = local_direction(degrees)
    draw, density = ggx_pair(alpha, wo)
    result = chi2_test(draw, density, name=f"GGX alpha {alpha} at {degrees}°", axis=mirror(wo),
                       theta_edges=lobe_edges(alpha), test_count=TEST_COUNT)
    assert result.passed, result.report


# --- the UsdPreviewSurface lobe mixture --------------------------------------------------------------------------
def material_lobes(name: str, n: int) -> surface.SurfaceLobes:
    base, metallic, roughness, f0 = MATERIALS[name]
    table = SimpleNamespace(base_color=np.array([base], np.float32), metallic=np.array([metallic], np.float32),
                            roughness=np.array([roughness], np.float32),
                            specular_f0=np.array([[f0] * 3], np.float32))
    return surface.lobes(table, np.zeros(n, dtype=np.int64))


@pytest.mark.parametrize("degrees", MATERIAL_DEGREES)
@pytest.mark.parametrize("name", MATERIALS)
def test_surface_lobe_mixture_sampling(name, degrees):
    wo_local = local_direction(degrees)

    def draw(n, generator):
        wo = np.broadcast_to(wo_local, (n, 3)).copy()
        wi = surface.sample(material_lobes(name, n), wo, generator.random(n), generator.random((n, 2)))
        return wi, wi[:, 2] > 0

    def density(wi):
        return surface.pdf(material_lobes(name, len(wi)), np.broadcast_to(wo_local, wi.shape).copy(), wi)

    alpha = float(material_lobes(name, 1).alpha[0])
    result = chi2_test(draw, density, name=f"surface {name} at {degrees}°", axis=mirror(wo_local),
                       theta_edges=lobe_edges(alpha), test_count=TEST_COUNT)
    assert result.passed, result.report


# --- lights, sampled from a shading point ------------------------------------------------------------------------
SHADING_POINT = np.array([0.3, -0.2, 0.1])
GRAZING_RECT_EMITS = np.array([-0.2, 0.0, -1.0])  # seen from SHADING_POINT at about 75° from its normal


def transform(origin, z_axis) -> np.ndarray:
    """A light's to_world: origin, and local +Z along z_axis (so it emits along −z_axis)."""
    frame = frame_about(z_axis)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2], m[:3, 3] = frame[0], frame[1], frame[2], origin
    return m


def intersect_triangles(o, d, triangles):
    """Nearest hit (t, triangle index or −1) of rays with triangles, by Embree as the tracer finds them."""
    embree = rtcore_scene.EmbreeScene()
    TriangleMesh(embree, np.ascontiguousarray(triangles, np.float32))
    hit = embree.run(np.ascontiguousarray(o, np.float32), np.ascontiguousarray(d, np.float32),
                     dists=np.full(len(d), 1e30, np.float32), output=1)
    triangle = hit["primID"]
    return np.where(triangle >= 0, hit["tfar"].astype(np.float64), np.inf), triangle


def emissive_scene() -> SceneData:
    """Four emitting triangles of different radiance and area (one double-sided, one facing away from the
    shading point) and one dark triangle; none overlaps another as seen from SHADING_POINT."""
    triangles = np.array([
        [[-1.0, -1.0, 2.0], [-1.0, 0.0, 2.0], [0.0, -1.0, 2.0]],  # faces −z, towards the point: lit
        [[0.5, 0.5, 2.5], [0.5, 2.0, 2.5], [2.0, 0.5, 2.5]],  # faces −z: lit, larger and brighter
        [[-2.0, 1.0, 1.5], [-1.0, 1.0, 1.5], [-2.0, 2.0, 1.5]],  # faces +z, away from the point, double-sided
        [[1.0, -2.0, 1.8], [2.0, -2.0, 1.8], [1.0, -1.0, 1.8]],  # faces +z, away, single-sided: never lit
        [[-0.5, 1.0, 3.0], [0.5, 1.0, 3.0], [-0.5, 2.0, 3.0]],  # not emissive
    ])
    emission = np.array([[3.0, 2.0, 1.0], [10.0, 10.0, 10.0], [1.0, 4.0, 1.0], [5.0, 5.0, 5.0], [0.0, 0.0, 0.0]])
    return scene_of(triangles, emission, double_sided=[False, False, True, False, False])


def scene_of(triangles, emission, double_sided, lights=()) -> SceneData:
    t = len(triangles)
    cross = np.cross(triangles[:, 1] - triangles[:, 0], triangles[:, 2] - triangles[:, 0])
    normals = np.repeat((cross / np.linalg.norm(cross, axis=1, keepdims=True))[:, None], 3, axis=1)
    kinds, to_world, radiance, size = (list(x) for x in zip(*lights)) if lights else ([], [], [], [])
    return SceneData(
        triangles=np.asarray(triangles, np.float32), normals=normals.astype(np.float32),
        material_ids=np.arange(t, dtype=np.int32), double_sided=np.asarray(double_sided, bool),
        base_color=np.full((t, 3), 0.5, np.float32), emission=np.asarray(emission, np.float32),
        metallic=np.zeros(t, np.float32), roughness=np.ones(t, np.float32), specular_f0=np.zeros((t, 3), np.float32),
        light_kind=np.array(kinds, np.int32), light_to_world=np.array(to_world, np.float64).reshape(-1, 4, 4),
        light_radiance=np.array(radiance, np.float32).reshape(-1, 3),
        light_size=np.array(size, np.float32).reshape(-1, 2),
        camera=Camera(to_world=np.eye(4), tan_half_x=1.0, tan_half_y=1.0))


def mesh_density(mesh: EmissiveMesh, scene: SceneData, p: np.ndarray):
    """The solid-angle density of `mesh.sample` as the tracer prices a BSDF ray that hits an emitter."""
    triangles = scene.triangles.astype(np.float64)

    def density(d):
        o = np.broadcast_to(p, d.shape)
        t, triangle = intersect_triangles(o, d, triangles)
        hit = triangle >= 0
        value = np.zeros(len(d))
        if hit.any():
            glowing = mesh.emitted(triangle[hit], d[hit]).any(axis=1)
            value[np.flatnonzero(hit)[glowing]] = mesh.pdf_hit(triangle[hit][glowing], d[hit][glowing],
                                                               t[hit][glowing])
        return value
    return density


def area_density(light, p):
    """The density the tracer assigns to a BSDF ray that reaches a finite light."""
    def density(d):
        o = np.broadcast_to(p, d.shape).copy()
        t = light.intersect(o, d)
        seen = np.isfinite(t)
        value = np.zeros(len(d))
        value[seen] = light.pdf_hit(o[seen], d[seen], t[seen])
        return value
    return density


def infinite_density(light):
    return lambda d: np.where(light.seen(d), light.pdf_direction(d), 0.0)


def light_case(name: str):
    """(sample, density, axis, θ edges) for one light seen from SHADING_POINT, where
    `sample(n, generator) -> LightSample` draws with that light's own code path."""
    p = SHADING_POINT
    if name.startswith("rect"):
        centre = np.array([0.5, 0.4, 2.0]) if name == "rect" else np.array([2.5, 0.0, 0.25])
        light = Light.of(RECT, transform(centre, [0.3, 0.1, 1.0] if name == "rect" else -GRAZING_RECT_EMITS),
                          np.array([4.0, 4.0, 4.0]), np.array([1.5, 0.7]))
        density, axis, edges = area_density(light, p), centre - p, uniform_theta_edges(24, 0.6)
    elif name == "disk":
        centre = np.array([-0.4, 0.6, 1.5])
        light = Light.of(DISK, transform(centre, [-0.2, 0.3, 1.0]), np.array([2.0, 1.0, 0.5]), np.array([0.6, 0.0]))
        density, axis, edges = area_density(light, p), centre - p, uniform_theta_edges(24, 0.5)
    elif name.startswith("sphere"):
        centre = np.array([0.5, 0.2, 0.6]) if name == "sphere near" else np.array([3.0, -4.0, 10.0])
        light = Light.of(SPHERE, transform(centre, [0, 0, 1]), np.array([1.0, 1.0, 1.0]), np.array([0.4, 0.0]))
        half = math.asin(0.4 / np.linalg.norm(centre - p))
        density, axis, edges = area_density(light, p), centre - p, cone_edges(half)
    elif name.startswith("distant"):
        half = 0.05 if name.endswith("narrow") else 0.7
        toward = np.array([0.2, -0.5, 1.0])
        light = Light.of(DISTANT, transform([0, 0, 0], toward), np.array([1.0, 1.0, 1.0]), np.array([half, 0.0]),
                         scene_radius=5.0)
        density, axis, edges = infinite_density(light), toward, cone_edges(half)
    elif name == "dome":
        light = Light.of(DOME, np.eye(4), np.array([0.5, 0.5, 0.5]), np.zeros(2), scene_radius=5.0)
        density, axis, edges = infinite_density(light), (0, 0, 1), equal_area_edges(24)
    elif name == "emissive mesh":
        scene = emissive_scene()
        light = EmissiveMesh(scene)

        def sample(n, generator):
            return light.sample(np.broadcast_to(p, (n, 3)).copy(), generator.random(n), generator.random((n, 2)))
        return sample, mesh_density(light, scene, p), (0, 0, 1), equal_area_edges(48, math.pi / 2)
    else:
        return light_set_case()

    def sample(n, generator):
        return light.sample(np.broadcast_to(p, (n, 3)).copy(), generator.random((n, 2)))
    return sample, density, axis, edges


def light_set_case():
    """Lights chosen by power, the emissive triangles' choice reusing the same number: the mixture density."""
    lights = [(RECT, transform([0.5, 0.4, 2.0], [0.3, 0.1, 1.0]), [4.0, 4.0, 4.0], [1.5, 0.7]),
              (SPHERE, transform([-2.0, -1.0, 1.0], [0, 0, 1]), [20.0, 20.0, 20.0], [0.3, 0.0]),
              (DOME, np.eye(4), [0.05, 0.05, 0.05], [0.0, 0.0])]
    base = emissive_scene()
    scene = scene_of(base.triangles.astype(np.float64), base.emission, base.double_sided, lights)
    light_set = LightSet(scene, 3.0)
    p = SHADING_POINT
    finite = light_set.area_lights + light_set.infinite_lights
    parts = [area_density(light, p) for light in light_set.area_lights]
    parts += [infinite_density(light) for light in light_set.infinite_lights]
    parts.append(mesh_density(light_set.mesh, scene, p))
    weights = [light_set.pmf_of[id(light)] for light in finite + [light_set.mesh]]

    def sample(n, generator):
        return light_set.sample(np.broadcast_to(p, (n, 3)).copy(), generator.random(n), generator.random((n, 2)))[0]

    def density(d):
        return sum(w * part(d) for w, part in zip(weights, parts))
    return sample, density, (0, 0, 1), equal_area_edges(32)


def as_draw(sample):
    def draw(n, generator):
        s = sample(n, generator)
        return s.wi, s.pdf > 0
    return draw


@pytest.mark.parametrize("name", LIGHTS)
def test_light_sampling(name):
    sample, density, axis, edges = light_case(name)
    result = chi2_test(as_draw(sample), density, name=f"{name} light", axis=axis, theta_edges=edges,
                       test_count=TEST_COUNT)
    assert result.passed, result.report


@pytest.mark.parametrize("name", [name for name in LIGHTS if name != "light set"])
def test_light_sample_carries_the_density_the_tracer_prices_hits_with(name):
    # MIS needs the pdf a light sample carries to equal the pdf of a BSDF ray that hits the same point. (The
    # light set prices each light on its own, so only its mixture, above, has one density to compare with.)
    sample, density, _, _ = light_case(name)
    s = sample(20_000, np.random.default_rng(5))
    valid = s.pdf > 0
    assert valid.mean() > 0.3
    np.testing.assert_allclose(s.pdf[valid], density(s.wi[valid]), rtol=1e-6)
    assert np.isfinite(s.radiance).all() and (s.radiance[~valid] == 0).all()


# --- eval against pdf --------------------------------------------------------------------------------------------
def directional_albedo(eval_cos, pdf, sample, wo_local, n=400_000, seed=3):
    """∫ f cosθi dωi from the sampler's weights f cos / pdf: (mean, standard error, largest weight)."""
    generator = np.random.default_rng(seed)
    wo = np.broadcast_to(wo_local, (n, 3)).copy()
    wi = sample(wo, generator)
    density = pdf(wo, wi)
    ok = (density > 0) & (wi[:, 2] > 0)
    weight = np.where(ok, eval_cos(wo, wi)[:, 0] / np.where(ok, density, 1.0), 0.0)
    return weight.mean(), weight.std() / math.sqrt(n), weight.max()


def uniform_albedo(eval_cos, wo_local, n=400_000, seed=4):
    """The same integral with uniformly sampled directions: no pdf involved."""
    generator = np.random.default_rng(seed)
    wi = sampling.square_to_uniform_sphere(generator.random((n, 2)))
    wi[:, 2] = np.abs(wi[:, 2])
    value = eval_cos(np.broadcast_to(wo_local, (n, 3)).copy(), wi)[:, 0] * 2.0 * math.pi
    return value.mean(), value.std() / math.sqrt(n)


def ggx_functions(alpha: float, f0: float = 1.0):
    return (lambda wo, wi: ggx.eval_cos(np.full((len(wo), 3), f0), np.full(len(wo), alpha), wo, wi),
            lambda wo, wi: ggx.pdf(np.full(len(wo), alpha), wo, wi),
            lambda wo, g: ggx.sample(np.full(len(wo), alpha), wo, g.random((len(wo), 2))))


def surface_functions(name: str):
    return (lambda wo, wi: surface.eval_cos(material_lobes(name, len(wo)), wo, wi),
            lambda wo, wi: surface.pdf(material_lobes(name, len(wo)), wo, wi),
            lambda wo, g: surface.sample(material_lobes(name, len(wo)), wo, g.random(len(wo)), g.random((len(wo), 2))))


def test_lambert_eval_over_pdf_is_the_albedo():
    generator = np.random.default_rng(0)
    albedo = generator.random((1000, 3))
    wi = lambert.sample(generator.random((1000, 2)))
    ok = wi[:, 2] > 1e-9
    np.testing.assert_allclose(lambert.eval_cos(albedo, wi)[ok] / lambert.pdf(wi)[ok, None], albedo[ok], rtol=1e-12)
    below = wi * [1, 1, -1]
    assert (lambert.eval_cos(albedo, below) == 0).all() and (lambert.pdf(below) == 0).all()


@pytest.mark.parametrize("alpha", (ggx.MIN_ALPHA * 20, 0.05, 0.3, 1.0))
def test_ggx_distributions_are_normalised(alpha):
    # ∫ D(m) cosθm dm = 1, and for every view ∫ D_wo(m) dm = 1 (the visible normals' density, G1 included).
    n = 10_000_000  # the cubature's tolerance is in expected samples out of n
    frame = frame_about((0, 0, 1))
    edges = lobe_edges(alpha / 2)
    projected = integrate_cells(lambda m: ggx.distribution(m, np.full(len(m), alpha)) * np.maximum(m[:, 2], 0),
                                frame, edges, 48, n) / n
    assert projected.sum() == pytest.approx(1.0, abs=1e-4)
    for degrees in INCIDENT_DEGREES:
        wo = local_direction(degrees)

        def visible(m, wo=wo):
            a = np.full(len(m), alpha)
            w = np.broadcast_to(wo, m.shape)
            return ggx.smith_g1(w, a) * np.maximum(m @ wo, 0) * ggx.distribution(m, a) / wo[2]
        assert (integrate_cells(visible, frame, edges, 48, n) / n).sum() == pytest.approx(1.0, abs=1e-4)


@pytest.mark.parametrize("degrees", INCIDENT_DEGREES)
@pytest.mark.parametrize("alpha", GGX_ALPHAS)
def test_ggx_pdf_integrates_to_the_share_of_samples_above_the_surface(alpha, degrees):
    # The visible-normal reflections that go below the surface are discarded, and pdf() is zero there, so
    # ∫ pdf over the sphere (by Monte Carlo with uniform directions) is the share of samples kept: 1 for a smooth
    # lobe seen from above, less for rough or grazing ones.
    wo = local_direction(degrees)
    _, pdf, sample = ggx_functions(alpha)
    generator = np.random.default_rng(11)
    n = 1_000_000
    kept = (sample(np.broadcast_to(wo, (n, 3)).copy(), generator)[:, 2] > 0).mean()
    d = sampling.square_to_uniform_sphere(generator.random((n, 2)))
    estimate = pdf(np.broadcast_to(wo, (n, 3)).copy(), d) * 4 * math.pi
    error = estimate.std() / math.sqrt(n) + math.sqrt(kept * (1 - kept) / n)
    assert abs(estimate.mean() - kept) < 4 * error + 1e-9
    if alpha <= 0.05 and degrees < 80:
        assert kept > 0.99


@pytest.mark.parametrize("degrees", (0.0, 45.0, 70.0))
@pytest.mark.parametrize("name", ["GGX 0.3", "GGX 1.0", *MATERIALS])
def test_sampled_and_uniform_estimates_of_the_albedo_agree(name, degrees):
    # E[f cos / pdf] under the sampler equals ∫ f cos by uniform directions only if eval and pdf agree.
    functions = ggx_functions(float(name.split()[1]), f0=0.9) if name.startswith("GGX") else surface_functions(name)
    wo = local_direction(degrees)
    sampled, sampled_error, _ = directional_albedo(*functions, wo)
    uniform, uniform_error = uniform_albedo(functions[0], wo)
    assert abs(sampled - uniform) < 4 * math.hypot(sampled_error, uniform_error)


@pytest.mark.parametrize("name", ["GGX 0.05", "GGX 0.5", *MATERIALS])
def test_bsdfs_are_reciprocal(name):
    # f(wo, wi) = f(wi, wo): eval_cos(wo, wi) / cosθi == eval_cos(wi, wo) / cosθo.
    eval_cos = ggx_functions(float(name.split()[1]), f0=0.7)[0] if name.startswith("GGX") else \
        surface_functions(name)[0]
    generator = np.random.default_rng(2)
    # Unit to double precision: the warp's single-precision trigonometry leaves its directions within 1e-7 of unit.
    wo = sampling.normalize(sampling.square_to_cosine_hemisphere(generator.random((5000, 2))))
    wi = sampling.normalize(sampling.square_to_cosine_hemisphere(generator.random((5000, 2))))
    keep = (wo[:, 2] > 1e-3) & (wi[:, 2] > 1e-3)
    wo, wi = wo[keep], wi[keep]
    np.testing.assert_allclose(eval_cos(wo, wi) / wi[:, 2:3], eval_cos(wi, wo) / wo[:, 2:3], rtol=1e-9, atol=1e-12)


FURNACE_DEGREES = (0.0, 30.0, 60.0, 80.0, 85.0, 89.0, 89.9)


@pytest.mark.parametrize("roughness", (0.0, 0.05, 0.5, 1.0))
def test_ggx_white_furnace_never_creates_energy(roughness):
    # F0 = 1: every weight F G2 / G1 is at most 1, so the albedo is at most 1 at every angle; a near-mirror keeps
    # nearly all of it (until the grazing shadowing of its few visible facets).
    alpha = float(ggx.alpha_from_roughness(np.array(roughness)))
    for degrees in FURNACE_DEGREES:
        albedo, error, largest = directional_albedo(*ggx_functions(alpha), local_direction(degrees))
        assert largest <= 1.0 + 1e-9, (degrees, largest)
        assert albedo <= 1.0 + 3 * error + 1e-9, (degrees, albedo)
        if roughness == 0.0 and degrees <= 85.0:
            assert albedo > 0.995, (degrees, albedo)


@pytest.mark.parametrize("roughness", (0.0, 0.5, 1.0))
@pytest.mark.parametrize("metallic", (0.0, 0.5))
def test_white_preview_surface_furnace_never_creates_energy(metallic, roughness):
    # A white diffuse base under a dielectric coat (F0 0.04): what the coat reflects must not also be reflected
    # by the base, so the albedo stays at most 1 at every angle.
    table = SimpleNamespace(base_color=np.ones((1, 3), np.float32), metallic=np.array([metallic], np.float32),
                            roughness=np.array([roughness], np.float32), specular_f0=np.full((1, 3), 0.04, np.float32))

    def lobes(n):
        return surface.lobes(table, np.zeros(n, dtype=np.int64))
    functions = (lambda wo, wi: surface.eval_cos(lobes(len(wo)), wo, wi),
                 lambda wo, wi: surface.pdf(lobes(len(wo)), wo, wi),
                 lambda wo, g: surface.sample(lobes(len(wo)), wo, g.random(len(wo)), g.random((len(wo), 2))))
    albedos = {degrees: directional_albedo(*functions, local_direction(degrees), n=200_000)[:2]
               for degrees in FURNACE_DEGREES}
    creating = {d: round(a, 4) for d, (a, e) in albedos.items() if a > 1.0 + 3 * e + 1e-6}
    assert not creating, f"albedo above 1 at these view angles (degrees: albedo): {creating}"


@pytest.mark.parametrize("degrees", (0.0, 60.0, 89.0))
@pytest.mark.parametrize("name", MATERIALS)
def test_surface_sample_weights_are_bounded(name, degrees):
    # The mixture weight (fd + fs) / ((1-p) pd + p ps) lies between the lobes' own weights: at most
    # max(diffuse albedo / (1-p), max F / p), since fd / pd is the albedo and fs / ps = F G2 / G1 ≤ F ≤ 1.
    lobes = material_lobes(name, 1)
    p = float(lobes.p_specular[0])
    bound = max(lobes.diffuse.max() / (1 - p) if p < 1 else 0.0, 1.0 / p if p > 0 else 0.0)
    eval_cos, pdf, sample = surface_functions(name)
    _, _, largest = directional_albedo(eval_cos, pdf, sample, local_direction(degrees), n=200_000)
    assert np.isfinite(largest) and largest <= bound * (1 + 1e-9)


# --- broken samplers must fail -----------------------------------------------------------------------------------
def test_chi2_rejects_a_cosine_sampler_with_the_wrong_exponent():
    def cos_power_sampler(u):  # density ∝ cos^1.3 θ instead of cos θ
        z = u[:, 0] ** (1.0 / 2.3)
        r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
        phi = 2 * math.pi * u[:, 1]
        return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=-1)
    result = chi2_test(uniform_pair(cos_power_sampler), lambda d: np.maximum(d[:, 2], 0) / math.pi,
                       name="broken cosine", theta_edges=equal_area_edges(16, math.pi / 2), test_count=TEST_COUNT)
    assert not result.passed and result.p_value < 1e-6
    assert "observed" in result.report and "expected" in result.report


def test_chi2_rejects_a_ggx_sampler_with_alpha_off_by_ten_percent():
    wo = local_direction(45.0)
    draw, _ = ggx_pair(0.33, wo)
    _, density = ggx_pair(0.3, wo)
    result = chi2_test(draw, density, name="GGX with alpha 1.1 x", axis=mirror(wo), theta_edges=lobe_edges(0.3),
                       test_count=TEST_COUNT)
    assert not result.passed and result.p_value < 1e-6, result.report


def test_chi2_rejects_a_light_pdf_that_forgets_the_cosine():
    sample, density, axis, edges = light_case("rect grazing")
    light_normal = GRAZING_RECT_EMITS / np.linalg.norm(GRAZING_RECT_EMITS)

    def wrong_density(d):  # the area-to-solid-angle factor without the cosine at the light
        return density(d) * np.abs(d @ light_normal)
    result = chi2_test(as_draw(sample), wrong_density, name="rect light without cosine", axis=axis,
                       theta_edges=edges, test_count=TEST_COUNT)
    assert not result.passed, result.report


def test_chi2_rejects_a_pdf_that_is_three_percent_too_low():
    # A correctly shaped pdf with the wrong total: the rejected-draws cell catches it.
    result = chi2_test(uniform_pair(sampling.square_to_uniform_sphere), lambda d: np.full(len(d), 0.97 / (4 * math.pi)),
                       name="uniform sphere, pdf 3% low", test_count=TEST_COUNT)
    assert not result.passed, result.report
