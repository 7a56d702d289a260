"""The glass BSDF (bsdfs/dielectric.py): its sampler against its pdf (χ²), broken pdfs that must fail, the smooth
interface against Snell's law and the textbook Fresnel equations, white furnaces, and eval against pdf.

The rough lobes lie on the great circle through the normal and wo (reflection on one side of the normal,
transmission on the other), so the χ² cells are laid out about the axis perpendicular to that plane: both lobes
then sit on its equator, where the (θ, φ) cells are smallest and nearly square, and one histogram covers the whole
sphere.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from chi2 import chi2_test, uniform_theta_edges
from troupe.backend.render import sampling
from troupe.backend.render.bsdfs import dielectric

ETA = 1.5
# About 41.8°: seen from inside at a larger angle, a smooth surface only reflects.
CRITICAL_DEGREES = math.degrees(math.asin(1 / ETA))
ALPHAS = (0.1, 0.3, 0.7)
INCIDENT_DEGREES = (10.0, 50.0, 80.0)
SIDES = ("outside", "inside")  # from inside, 50° and 80° lie beyond the critical angle
# The χ² tests expected to pass, for the Šidák correction (the broken pdfs are judged at the same level).
TEST_COUNT = len(ALPHAS) * len(INCIDENT_DEGREES) * len(SIDES)
CHI2_SAMPLES = 300_000
PLANE_NORMAL = (0.0, 1.0, 0.0)  # wo lies in the xz plane
EDGES = uniform_theta_edges(60, math.pi)  # 3° bands
PHI_CELLS = 120  # 3° along the equator


def local_direction(degrees: float, side: str = "outside") -> np.ndarray:
    angle = math.radians(degrees)
    return np.array([math.sin(angle), 0.0, math.cos(angle) if side == "outside" else -math.cos(angle)])


def relative_eta(wo: np.ndarray, eta: float = ETA) -> np.ndarray:
    """η(wi's side) / η(wo's side) of a crossing, per row of wo."""
    return np.where(wo[:, 2] >= 0, eta, 1.0 / eta)


def repeat(w: np.ndarray, n: int) -> np.ndarray:
    return np.broadcast_to(w, (n, 3)).copy()


def draw_rough(alpha: float, eta: float, wo_local: np.ndarray):
    def draw(n, generator):
        wi, weight, _ = dielectric.sample(1.0, alpha, eta, repeat(wo_local, n), generator.random((n, 3)))
        return wi, weight[:, 0] > 0  # a sample on the wrong side of the surface has zero weight: discarded
    return draw


def rough_density(alpha: float, eta: float, wo_local: np.ndarray):
    return lambda wi: dielectric.pdf(alpha, eta, repeat(wo_local, len(wi)), wi)


def rough_chi2(draw, density, name):
    return chi2_test(draw, density, name=name, axis=PLANE_NORMAL, theta_edges=EDGES, phi_count=PHI_CELLS,
                     n_samples=CHI2_SAMPLES, test_count=TEST_COUNT)


# --- the rough sampler against its pdf -----------------------------------------------------------------------------
@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize("degrees", INCIDENT_DEGREES)
@pytest.mark.parametrize("alpha", ALPHAS)
def test_rough_sampling_matches_the_pdf_over_the_sphere(alpha, degrees, side):
    wo = local_direction(degrees, side)
    result = rough_chi2(draw_rough(alpha, ETA, wo), rough_density(alpha, ETA, wo),
                        f"rough glass alpha {alpha} at {degrees}° from {side}")
    assert result.passed, result.report


# --- broken pdfs must fail ---------------------------------------------------------------------------------------
def test_chi2_rejects_a_pdf_with_eta_off_by_ten_percent():
    wo = local_direction(50.0)
    result = rough_chi2(draw_rough(0.3, ETA, wo), rough_density(0.3, ETA * 1.1, wo), "pdf with eta 1.1 x")
    assert not result.passed and result.p_value < 1e-6, result.report


def test_chi2_rejects_a_pdf_with_alpha_off_by_ten_percent():
    wo = local_direction(50.0, "inside")
    result = rough_chi2(draw_rough(0.3, ETA, wo), rough_density(0.33, ETA, wo), "pdf with alpha 1.1 x")
    assert not result.passed and result.p_value < 1e-6, result.report


def transmission_jacobian(wo: np.ndarray, wi: np.ndarray) -> np.ndarray:
    """|dωm / dωi| of refraction, eta_rel² |wi·m| / (wo·m + eta_rel wi·m)², m the generalised half vector."""
    eta_rel = relative_eta(wo)
    m = sampling.normalize(wo + eta_rel[:, None] * wi)
    cos_om, cos_im = (wo * m).sum(axis=1), (wi * m).sum(axis=1)
    return eta_rel ** 2 * np.abs(cos_im) / (cos_om + eta_rel * cos_im) ** 2


def test_chi2_rejects_a_pdf_that_forgets_the_transmission_jacobian():
    wo = local_direction(10.0)
    density = rough_density(0.3, ETA, wo)

    def without_jacobian(wi):
        wo_rows = repeat(wo, len(wi))
        transmitted = wi[:, 2] * wo[2] < 0
        jacobian = np.where(transmitted, transmission_jacobian(wo_rows, wi), 1.0)
        return density(wi) / jacobian
    result = rough_chi2(draw_rough(0.3, ETA, wo), without_jacobian, "pdf without dωm/dωi of refraction")
    assert not result.passed, result.report


# --- the smooth interface ----------------------------------------------------------------------------------------
def textbook_reflectance(theta_i: np.ndarray, n1: float, n2: float) -> np.ndarray:
    """Unpolarised Fresnel reflectance in its angle form: Rs = sin²(θi − θt) / sin²(θi + θt), Rp with tan."""
    theta_t = np.arcsin(n1 / n2 * np.sin(theta_i))
    rs = np.sin(theta_i - theta_t) ** 2 / np.sin(theta_i + theta_t) ** 2
    rp = np.tan(theta_i - theta_t) ** 2 / np.tan(theta_i + theta_t) ** 2
    return 0.5 * (rs + rp)


@pytest.mark.parametrize("eta", (1.33, 1.5, 2.4))
def test_fresnel_at_normal_incidence(eta):
    reflectance, cos_t = dielectric.fresnel(np.array([1.0, -1.0]), eta)
    np.testing.assert_allclose(reflectance, ((eta - 1) / (eta + 1)) ** 2, rtol=1e-12)
    np.testing.assert_allclose(cos_t, [-1.0, 1.0], rtol=1e-12)


def test_fresnel_at_oblique_incidence_matches_the_textbook():
    # Glass (1.5) in air at 45°: Rs = 0.0920 and Rp = 0.0085, so R = 0.0502.
    assert dielectric.fresnel(np.array([math.cos(math.pi / 4)]), 1.5)[0][0] == pytest.approx(0.050240, abs=1e-6)
    theta = np.radians(np.linspace(1.0, 89.0, 89))
    outside, _ = dielectric.fresnel(np.cos(theta), ETA)
    np.testing.assert_allclose(outside, textbook_reflectance(theta, 1.0, ETA), rtol=1e-9)
    inside_theta = theta[np.degrees(theta) < CRITICAL_DEGREES]
    inside, _ = dielectric.fresnel(-np.cos(inside_theta), ETA)
    np.testing.assert_allclose(inside, textbook_reflectance(inside_theta, ETA, 1.0), rtol=1e-9)
    # At Brewster's angle p-polarised light is wholly transmitted, so R is half of Rs.
    brewster = math.atan(ETA)
    rs = math.sin(brewster - (math.pi / 2 - brewster)) ** 2
    assert dielectric.fresnel(np.array([math.cos(brewster)]), ETA)[0][0] == pytest.approx(0.5 * rs, rel=1e-9)


def test_fresnel_reflectance_and_transmittance_sum_to_one():
    # T from the transmitted amplitudes ts, tp and the beam's change of cross-section, independently of R.
    cos_i = np.cos(np.radians(np.linspace(0.0, 89.5, 180)))
    for eta, sign in ((ETA, 1.0), (1 / ETA, 1.0), (ETA, -1.0)):
        reflectance, cos_t = dielectric.fresnel(sign * cos_i, eta)
        n1, n2 = (1.0, eta) if sign > 0 else (eta, 1.0)
        ok = cos_t != 0
        ci, ct = cos_i[ok], np.abs(cos_t[ok])
        ts = 2 * n1 * ci / (n1 * ci + n2 * ct)
        tp = 2 * n1 * ci / (n2 * ci + n1 * ct)
        transmittance = n2 * ct / (n1 * ci) * 0.5 * (ts ** 2 + tp ** 2)
        np.testing.assert_allclose(reflectance[ok] + transmittance, 1.0, rtol=1e-12)
        assert (reflectance[~ok] == 1.0).all()


def random_sphere(n: int, seed: int) -> np.ndarray:
    return sampling.normalize(sampling.square_to_uniform_sphere(np.random.default_rng(seed).random((n, 2))))


@pytest.mark.parametrize("eta", (1.33, ETA, 2.4))
def test_smooth_transmission_obeys_snells_law(eta):
    wo = random_sphere(20_000, 1)
    wi, weight, transmitted = dielectric.sample_smooth(eta, wo, np.full(len(wo), np.nextafter(1.0, 0.0)))
    eta_rel = relative_eta(wo, eta)
    sin_o = np.hypot(wo[:, 0], wo[:, 1])
    beyond_critical = sin_o > eta_rel
    np.testing.assert_array_equal(transmitted, ~beyond_critical)  # u just below 1: transmits unless F = 1
    t, wo_t, eta_t = wi[transmitted], wo[transmitted], eta_rel[transmitted]
    np.testing.assert_allclose(np.linalg.norm(t, axis=1), 1.0, rtol=1e-12)
    assert (t[:, 2] * wo_t[:, 2] < 0).all()
    np.testing.assert_allclose(eta_t * np.hypot(t[:, 0], t[:, 1]), sin_o[transmitted], atol=1e-12)
    # In the plane of wo and the normal, on the far side of the normal from wo.
    np.testing.assert_allclose(np.cross(wo_t, t)[:, 2], 0.0, atol=1e-12)
    assert ((t[:, :2] * wo_t[:, :2]).sum(axis=1) <= 1e-12).all()
    np.testing.assert_allclose(weight[transmitted], 1.0 / eta_t ** 2, rtol=1e-12)


def test_smooth_total_internal_reflection_always_reflects():
    n = 10_000
    u = np.random.default_rng(2).random(n)
    for degrees in (CRITICAL_DEGREES + 0.01, 50.0, 80.0, 89.9):
        wo = repeat(local_direction(degrees, "inside"), n)
        wi, weight, transmitted = dielectric.sample_smooth(ETA, wo, u)
        assert not transmitted.any()
        np.testing.assert_array_equal(wi, wo * [-1, -1, 1])
        assert (weight == 1.0).all()
        reflectance, cos_t = dielectric.fresnel(wo[:1, 2], ETA)
        assert reflectance[0] == 1.0 and cos_t[0] == 0.0
    # Just short of the critical angle some light still escapes.
    wo = repeat(local_direction(CRITICAL_DEGREES - 0.5, "inside"), n)
    assert dielectric.sample_smooth(ETA, wo, u)[2].any()


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize("degrees", (0.0, 30.0, 60.0, 85.0))
def test_smooth_chooses_reflection_with_probability_f(degrees, side):
    n = 200_000
    wo = repeat(local_direction(degrees, side), n)
    _, _, transmitted = dielectric.sample_smooth(ETA, wo, np.random.default_rng(3).random(n))
    n1, n2 = (1.0, ETA) if side == "outside" else (ETA, 1.0)
    theta = math.radians(degrees)
    if n1 * math.sin(theta) >= n2:
        expected = 1.0
    elif degrees == 0.0:
        expected = ((ETA - 1) / (ETA + 1)) ** 2
    else:
        expected = float(textbook_reflectance(np.array([theta]), n1, n2)[0])
    reflected = 1.0 - transmitted.mean()
    assert abs(reflected - expected) <= 5 * math.sqrt(expected * (1 - expected) / n) + 1e-12, (reflected, expected)


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize("degrees", INCIDENT_DEGREES)
def test_smooth_white_furnace(degrees, side):
    # A path turned back into importance (each transmitted weight times eta_rel², undoing radiance's 1 / eta_rel²)
    # keeps all its energy; the radiance weights average F + (1 − F) / eta_rel².
    n = 100_000
    wo = repeat(local_direction(degrees, side), n)
    _, weight, transmitted = dielectric.sample_smooth(ETA, wo, np.random.default_rng(4).random(n))
    eta_rel = relative_eta(wo)
    np.testing.assert_allclose(np.where(transmitted, weight * eta_rel ** 2, weight), 1.0, rtol=1e-12)
    f = dielectric.fresnel(wo[:1, 2], ETA)[0][0]
    mean = f + (1 - f) / eta_rel[0] ** 2
    spread = (1 - 1 / eta_rel[0] ** 2) * math.sqrt(f * (1 - f) / n)
    assert abs(weight.mean() - mean) <= 5 * abs(spread) + 1e-12


# --- the rough surface: energy, eval against pdf, reciprocity -------------------------------------------------------
def importance_weight(wo: np.ndarray, wi: np.ndarray, value: np.ndarray) -> np.ndarray:
    """A radiance weight or f|cos| with the 1 / eta_rel² of transmission undone."""
    transmitted = wi[:, 2] * wo[:, 2] < 0
    return np.where(transmitted, value * relative_eta(wo) ** 2, value)


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize("alpha", ALPHAS)
def test_rough_white_furnace_never_creates_energy(alpha, side):
    n = 200_000
    generator = np.random.default_rng(5)
    for degrees in INCIDENT_DEGREES:
        wo = repeat(local_direction(degrees, side), n)
        wi, weight, _ = dielectric.sample(1.0, alpha, ETA, wo, generator.random((n, 3)))
        sampled = importance_weight(wo, wi, weight[:, 0])
        albedo, error = sampled.mean(), sampled.std() / math.sqrt(n)
        assert sampled.max() <= 1.0 + 1e-9, (degrees, sampled.max())  # G2 / G1 ≤ 1
        assert albedo <= 1.0 + 3 * error, (degrees, albedo)
        # The same integral with uniform directions: no pdf, no sampler.
        uniform_wi = random_sphere(n, 6 + int(degrees))
        uniform = importance_weight(wo, uniform_wi, dielectric.eval_cos(1.0, alpha, ETA, wo, uniform_wi)[:, 0])
        uniform = uniform * 4 * math.pi
        assert abs(uniform.mean() - albedo) < 4 * math.hypot(error, uniform.std() / math.sqrt(n)), degrees
        if alpha == 0.1 and degrees <= 50.0:  # a near-smooth surface loses little to masking
            assert albedo > 0.96, (degrees, albedo)


@pytest.mark.parametrize("side", SIDES)
@pytest.mark.parametrize("alpha", ALPHAS)
def test_rough_sample_weight_is_eval_over_pdf(alpha, side):
    tint = np.array([0.9, 0.5, 0.2])
    n = 20_000
    generator = np.random.default_rng(7)
    for degrees in INCIDENT_DEGREES:
        wo = repeat(local_direction(degrees, side), n)
        wi, weight, transmitted = dielectric.sample(tint, alpha, ETA, wo, generator.random((n, 3)))
        kept = weight[:, 0] > 0
        assert kept.mean() > 0.5 and transmitted[kept].any() and (~transmitted[kept]).any()
        np.testing.assert_array_equal(transmitted[kept], wi[kept, 2] * wo[kept, 2] < 0)
        wo, wi, weight, transmitted = wo[kept], wi[kept], weight[kept], transmitted[kept]
        density = dielectric.pdf(alpha, ETA, wo, wi)
        assert (density > 0).all()
        np.testing.assert_allclose(dielectric.eval_cos(tint, alpha, ETA, wo, wi) / density[:, None], weight,
                                   rtol=1e-9)
        # The tint colours what is transmitted only.
        np.testing.assert_allclose(weight[~transmitted], weight[~transmitted, :1].repeat(3, axis=1), rtol=1e-15)
        np.testing.assert_allclose(weight[transmitted] / weight[transmitted, :1],
                                   np.broadcast_to(tint / tint[0], (transmitted.sum(), 3)), rtol=1e-12)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_rough_glass_is_reciprocal_up_to_the_squared_indices(alpha):
    # Walter et al. (2007), for radiance: f(wo, wi) / η_o² = f(wi, wo) / η_i², η the index on each one's side.
    wo, wi = random_sphere(20_000, 8), random_sphere(20_000, 9)
    keep = (np.abs(wo[:, 2]) > 1e-3) & (np.abs(wi[:, 2]) > 1e-3)
    wo, wi = wo[keep], wi[keep]
    forward = dielectric.eval_cos(1.0, alpha, ETA, wo, wi)[:, 0] / np.abs(wi[:, 2])
    backward = dielectric.eval_cos(1.0, alpha, ETA, wi, wo)[:, 0] / np.abs(wo[:, 2])
    transmits = (forward > 0) & (wo[:, 2] * wi[:, 2] < 0)
    assert transmits.mean() > 0.05 and (forward > 0)[~transmits].any()
    eta_o, eta_i = np.where(wo[:, 2] > 0, 1.0, ETA), np.where(wi[:, 2] > 0, 1.0, ETA)
    # Near total internal reflection 1 − F cancels to a few digits, but there f itself is nearly zero.
    np.testing.assert_allclose(forward / eta_o ** 2, backward / eta_i ** 2, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("alpha", ALPHAS)
def test_seen_from_inside_is_the_mirrored_surface_with_the_inverse_index(alpha):
    # The surface seen from inside, in a medium of index eta, is the surface seen from outside, mirrored in its
    # plane, with index 1 / eta: the inside cases follow from the outside ones, not from code of their own.
    wo, wi = random_sphere(20_000, 10), random_sphere(20_000, 11)
    wo[:, 2] = -np.abs(wo[:, 2])
    flip = np.array([1.0, 1.0, -1.0])
    inside = dielectric.eval_cos(1.0, alpha, ETA, wo, wi)
    assert (inside > 0).mean() > 0.1
    np.testing.assert_allclose(inside, dielectric.eval_cos(1.0, alpha, 1 / ETA, wo * flip, wi * flip),
                               rtol=1e-12, atol=1e-300)
    np.testing.assert_allclose(dielectric.pdf(alpha, ETA, wo, wi),
                               dielectric.pdf(alpha, 1 / ETA, wo * flip, wi * flip), rtol=1e-12, atol=1e-300)
