"""The lat-long environment light: its sampler against its pdf (χ²), broken samplers that fail, the pdf's and the
radiance's integrals, and the USD and Cycles orientations of the image.

The identity-rotation χ² tests bin directions texel by texel (θ bands on the rows' edges, φ cells on the columns'),
about the map's up axis, so that every texel's probability is checked on its own and the cells' expected counts are
exact; the rotated map is binned about a world axis that has nothing to do with the map.
"""
from __future__ import annotations

import math

import numpy as np
import pytest

from chi2 import chi2_test, equal_area_edges, frame_about, integrate_cells
from troupe.backend.render.lights import dome
from troupe.backend.render.lights.environment import (CYCLES_EQUIRECTANGULAR, USD_LATLONG, EnvironmentMap,
                                                      directions_to_uv, uv_to_directions)

WIDTH, HEIGHT = 64, 32
CONVENTIONS = {"USD": USD_LATLONG, "Cycles": CYCLES_EQUIRECTANGULAR}
MAP_UP = {USD_LATLONG: np.array([0.0, 1.0, 0.0]), CYCLES_EQUIRECTANGULAR: np.array([0.0, 0.0, 1.0])}
# The χ² tests expected to pass, for the Šidák correction (the broken samplers are judged at the same level).
TEST_COUNT = 2 * len(CONVENTIONS)


def rotation(axis, angle: float) -> np.ndarray:
    """Rodrigues' rotation by `angle` about `axis`."""
    k = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    cross = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * cross + (1.0 - math.cos(angle)) * cross @ cross


TILTED = rotation([1.0, 2.0, 3.0], 0.7)


def sky_map() -> np.ndarray:
    """A synthetic HDRI, row 0 at the top: a blue-to-white sky that varies with azimuth, a dark ground, and a 2×2
    texel sun a few hundred times brighter than the sky."""
    v = (np.arange(HEIGHT) + 0.5) / HEIGHT
    u = (np.arange(WIDTH) + 0.5) / WIDTH
    image = np.empty((HEIGHT, WIDTH, 3))
    toward_horizon = np.clip(v / 0.5, 0.0, 1.0)[:, None, None]
    azimuth = (1.0 + 0.5 * np.cos(2 * math.pi * u))[None, :, None]
    image[:] = (np.array([0.3, 0.5, 1.0]) + toward_horizon * np.array([0.7, 0.5, 0.0])) * azimuth
    image[HEIGHT // 2:] = [0.03, 0.025, 0.02]
    image[9:11, 40:42] = [800.0, 700.0, 600.0]
    return image.astype(np.float32)


def texel_edges() -> np.ndarray:
    return math.pi * np.arange(HEIGHT + 1) / HEIGHT


def texel_solid_angles() -> np.ndarray:
    """(H,) solid angle of one texel of each row: (2π / W)(cos θ_top − cos θ_bottom)."""
    edges = texel_edges()
    return 2 * math.pi / WIDTH * (np.cos(edges[:-1]) - np.cos(edges[1:]))


def draw(environment: EnvironmentMap):
    def sample(n, generator):
        directions, _, pdf = environment.sample(generator.random((n, 2)))
        return directions, pdf > 0
    return sample


def per_texel_test(environment: EnvironmentMap, convention: int, pdf, name: str):
    return chi2_test(draw(environment), pdf, name=name, axis=MAP_UP[convention], theta_edges=texel_edges(),
                     phi_count=WIDTH, test_count=TEST_COUNT)


# --- the sampler against its pdf ---------------------------------------------------------------------------------
@pytest.mark.parametrize("name", CONVENTIONS)
def test_sampler_matches_pdf_texel_by_texel(name):
    convention = CONVENTIONS[name]
    environment = EnvironmentMap(sky_map(), convention=convention)
    result = per_texel_test(environment, convention, environment.pdf, f"{name} sky, per texel")
    assert result.passed, result.report


@pytest.mark.parametrize("name", CONVENTIONS)
def test_rotated_sampler_matches_pdf(name):
    environment = EnvironmentMap(sky_map(), TILTED, CONVENTIONS[name])
    # Bands about where the rotation takes the map's up (the pdf's 1/sin θ pole stays on the grid's axis, where the
    # cubature is exact); the φ cells cut across the texels.
    result = chi2_test(draw(environment), environment.pdf, name=f"{name} sky, rotated",
                       axis=TILTED @ MAP_UP[CONVENTIONS[name]], test_count=TEST_COUNT)
    assert result.passed, result.report


def test_sampled_radiance_and_pdf_are_what_evaluation_gives():
    # MIS prices a BSDF ray that leaves the scene with pdf and radiance evaluated there: they must be the sample's.
    environment = EnvironmentMap(sky_map(), TILTED, USD_LATLONG)
    directions, radiance, pdf = environment.sample(np.random.default_rng(3).random((100_000, 2)))
    assert np.allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-12)
    np.testing.assert_array_equal(environment.radiance(directions), radiance)
    # The pdf's only difference is v recovered through acos, which loses digits near the poles.
    np.testing.assert_allclose(environment.pdf(directions), pdf, rtol=1e-6)


# --- broken samplers must fail -----------------------------------------------------------------------------------
def test_chi2_rejects_a_pdf_without_the_sine_of_its_jacobian():
    # The density in (u, v) converted to solid angle without dividing by sin θ.
    environment = EnvironmentMap(sky_map())

    def without_sine(d):
        return environment.pdf(d) * np.sqrt(np.maximum(0.0, 1.0 - d[:, 1] ** 2))
    result = per_texel_test(environment, USD_LATLONG, without_sine, "pdf without sin θ")
    assert not result.passed and result.p_value < 1e-6, result.report


def test_chi2_rejects_a_pdf_shifted_by_one_texel_row():
    # Each texel priced with the probability of the texel below it: still normalised, so only the shape is wrong.
    environment = EnvironmentMap(sky_map())

    def shifted(d):
        uv = directions_to_uv(USD_LATLONG, d)
        column = np.minimum((uv[:, 0] * WIDTH).astype(int), WIDTH - 1)
        row = np.minimum((uv[:, 1] * HEIGHT).astype(int), HEIGHT - 1)
        pmf = environment.texel_pmf[(row + 1) % HEIGHT, column]
        return pmf * WIDTH * HEIGHT / (2 * math.pi ** 2 * np.sin(math.pi * uv[:, 1]))
    assert integrate_cells(shifted, frame_about(MAP_UP[USD_LATLONG]), texel_edges(), WIDTH, 1).sum() == (
        pytest.approx(1.0, abs=1e-9))
    result = per_texel_test(environment, USD_LATLONG, shifted, "pdf one row off")
    assert not result.passed and result.p_value < 1e-6, result.report


# --- integrals ---------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", CONVENTIONS)
def test_pdf_integrates_to_one(name):
    convention = CONVENTIONS[name]
    # Over the texels themselves the integrand pdf · sin θ is constant on each cell, so the cubature is exact.
    aligned = EnvironmentMap(sky_map(), convention=convention)
    total = integrate_cells(aligned.pdf, frame_about(MAP_UP[convention]), texel_edges(), WIDTH, 1).sum()
    assert total == pytest.approx(1.0, abs=1e-12)
    # Rotated, the texels' edges cut the cells and the adaptive cubature settles to its tolerance.
    rotated = EnvironmentMap(sky_map(), TILTED, convention)
    n = 1_000_000  # the tolerance is in expected samples of n draws
    total = integrate_cells(rotated.pdf, frame_about(TILTED @ MAP_UP[convention]), equal_area_edges(24), 48, n)
    assert total.sum() / n == pytest.approx(1.0, abs=1e-5)


def test_radiance_over_pdf_estimates_the_texel_sum():
    image = sky_map()
    environment = EnvironmentMap(image, TILTED, USD_LATLONG)
    exact = (image.astype(np.float64) * texel_solid_angles()[:, None, None]).sum(axis=(0, 1))
    _, radiance, pdf = environment.sample(np.random.default_rng(5).random((400_000, 2)))
    ratio = radiance / pdf[:, None]
    estimate, error = ratio.mean(axis=0), ratio.std(axis=0) / math.sqrt(len(ratio))
    assert (error < 2e-3 * exact).all(), (error, exact)  # the sampler follows the light, so this is tight
    assert (np.abs(estimate - exact) < 5 * error).all(), (estimate, exact, error)
    luminance = exact @ np.array([0.2126, 0.7152, 0.0722])
    assert environment.power(2.0) == pytest.approx(math.pi * 4.0 * luminance, rel=1e-9)


def test_constant_map_has_the_constant_dome_power():
    colour = np.array([0.5, 1.0, 2.0])
    environment = EnvironmentMap(np.broadcast_to(colour, (HEIGHT, WIDTH, 3)), TILTED)
    assert environment.power(3.0) == pytest.approx(dome.make_row(colour, 3.0)[1], rel=1e-12)
    directions = uv_to_directions(USD_LATLONG, np.random.default_rng(6).random((1000, 2)))
    np.testing.assert_array_equal(environment.radiance(directions), np.broadcast_to(colour, (1000, 3)))


def test_black_map_has_no_power_and_no_nan():
    environment = EnvironmentMap(np.zeros((HEIGHT, WIDTH, 3), np.float32))
    assert environment.power(10.0) == 0.0
    directions, radiance, pdf = environment.sample(np.random.default_rng(7).random((10_000, 2)))
    assert np.isfinite(directions).all() and np.isfinite(pdf).all() and (pdf > 0).all()
    assert not radiance.any()
    assert np.isfinite(environment.pdf(directions)).all()
    total = integrate_cells(environment.pdf, frame_about(MAP_UP[USD_LATLONG]), texel_edges(), WIDTH, 1).sum()
    assert total == pytest.approx(1.0, abs=1e-9)


def test_bad_input_is_refused():
    with pytest.raises(ValueError):
        EnvironmentMap(np.full((4, 8, 3), np.nan))
    with pytest.raises(ValueError):
        EnvironmentMap(np.ones((4, 8)))
    with pytest.raises(ValueError):
        EnvironmentMap(np.ones((4, 8, 3)), 2.0 * np.eye(3))


# --- orientation -------------------------------------------------------------------------------------------------
# Probe directions in the map's frame, each well inside one texel (a texel is 2π/64 ≈ 0.098 rad wide and π/32 high):
# NUDGE off the equator or pole, and off a meridian by NUDGE (or, beside a pole, by an azimuth of SLIGHT / NUDGE).
NUDGE, SLIGHT = 0.03, 0.0015
CENTRE, QUARTER, THREE_QUARTERS = WIDTH // 2, WIDTH // 4, 3 * WIDTH // 4
ABOVE_EQUATOR = HEIGHT // 2 - 1
# Each case: (row, column) of the one bright texel, and the direction that must see it. A column starting at
# u = k/4 spans a little more than that u; the row above the equator is seen slightly up.
# USD, from the schema's OpenEXR text: longitude λ runs from +π at the left edge to −π at the right edge, so
# λ = π(1 − 2u) falls as u grows; latitude from +π/2 at the top (+Y) to −π/2 at the bottom (−Y); (lat 0, λ 0) is +Z
# and (lat 0, λ π/2) is +X, so a direction is (cos lat sin λ, sin lat, cos lat cos λ).
USD_CASES = {
    "image centre is +Z": (ABOVE_EQUATOR, CENTRE, (-NUDGE, NUDGE, 1.0)),
    "u = 1/4 is +X": (ABOVE_EQUATOR, QUARTER, (1.0, NUDGE, NUDGE)),
    "u = 3/4 is -X": (ABOVE_EQUATOR, THREE_QUARTERS, (-1.0, NUDGE, -NUDGE)),
    "left edge is -Z": (ABOVE_EQUATOR, 0, (NUDGE, NUDGE, -1.0)),
    "top row is +Y": (0, CENTRE, (-SLIGHT, 1.0, NUDGE)),
    "bottom row is -Y": (HEIGHT - 1, CENTRE, (-SLIGHT, -1.0, NUDGE)),
}
# Cycles, from direction_to_equirectangular: u = ½ − atan2(y, x)/2π, so the azimuth atan2(y, x) = π(1 − 2u) falls
# as u grows: u = ½ is +X, u = ¼ is +Y, the left edge −X; and acos(z)/π is v from the top (Cycles' own v, 1 − acos(z)/π,
# counts from the bottom row, which it stores first), so the top row is +Z.
CYCLES_CASES = {
    "image centre is +X": (ABOVE_EQUATOR, CENTRE, (1.0, -NUDGE, NUDGE)),
    "u = 1/4 is +Y": (ABOVE_EQUATOR, QUARTER, (NUDGE, 1.0, NUDGE)),
    "u = 3/4 is -Y": (ABOVE_EQUATOR, THREE_QUARTERS, (-NUDGE, -1.0, NUDGE)),
    "left edge is -X": (ABOVE_EQUATOR, 0, (-1.0, NUDGE, NUDGE)),
    "top row is +Z": (0, CENTRE, (NUDGE, -SLIGHT, 1.0)),
    "bottom row is -Z": (HEIGHT - 1, CENTRE, (NUDGE, -SLIGHT, -1.0)),
}


def check_orientation(convention: int, cases: dict, label: str, world_from_map: np.ndarray):
    """Only `label`'s probe sees its bright texel, and the sampler draws it from around there."""
    probes = {name: world_from_map @ (np.array(d) / np.linalg.norm(d)) for name, (_, _, d) in cases.items()}
    row, column, _ = cases[label]
    image = np.zeros((HEIGHT, WIDTH, 3), np.float32)
    image[row, column] = 100.0
    environment = EnvironmentMap(image, world_from_map, convention)
    seen = {name: float(environment.radiance(p[None])[0, 0]) for name, p in probes.items()}
    assert seen == {name: (100.0 if name == label else 0.0) for name in probes}, seen
    # The sampler maps the other way, uv to direction: it must find the texel in the same place.
    directions, _, _ = environment.sample(np.random.default_rng(8).random((2000, 2)))
    assert (directions @ probes[label] > math.cos(0.15)).all()


@pytest.mark.parametrize("label", USD_CASES)
def test_usd_latlong_orientation(label):
    check_orientation(USD_LATLONG, USD_CASES, label, np.eye(3))


@pytest.mark.parametrize("label", CYCLES_CASES)
def test_cycles_equirectangular_orientation(label):
    check_orientation(CYCLES_EQUIRECTANGULAR, CYCLES_CASES, label, np.eye(3))


def test_rotation_takes_the_map_into_the_world():
    # +90° about X takes the USD map's up +Y to world +Z and its image centre +Z to world −Y.
    quarter_turn = rotation([1.0, 0.0, 0.0], math.pi / 2)
    np.testing.assert_allclose(quarter_turn @ [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], [[0, 0], [0, -1], [1, 0]],
                               atol=1e-15)
    for label in USD_CASES:
        check_orientation(USD_LATLONG, USD_CASES, label, quarter_turn)
    image = np.zeros((HEIGHT, WIDTH, 3), np.float32)
    image[0] = 1.0
    seen = EnvironmentMap(image, quarter_turn).radiance(np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0]]))
    assert seen[:, 0].tolist() == [1.0, 0.0]


@pytest.mark.parametrize("name", CONVENTIONS)
def test_uv_and_direction_round_trip(name):
    convention = CONVENTIONS[name]
    generator = np.random.default_rng(9)
    uv = np.stack([generator.random(10_000), 0.01 + 0.98 * generator.random(10_000)], axis=1)
    directions = uv_to_directions(convention, uv)
    np.testing.assert_allclose(np.linalg.norm(directions, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(directions_to_uv(convention, directions), uv, atol=1e-12)
    unit = generator.normal(size=(10_000, 3))
    unit /= np.linalg.norm(unit, axis=1, keepdims=True)
    np.testing.assert_allclose(uv_to_directions(convention, directions_to_uv(convention, unit)), unit, atol=1e-7)


def test_cycles_frame_is_the_usd_frame_with_axes_cycled():
    # The same (u, v) looks along USD's (x, y, z) and Cycles' (z, x, y): Cycles' centre +X is USD's centre +Z, its
    # u = ¼ meridian +Y is USD's +X, its up +Z is USD's +Y.
    uv = np.random.default_rng(10).random((1000, 2))
    usd, cycles = uv_to_directions(USD_LATLONG, uv), uv_to_directions(CYCLES_EQUIRECTANGULAR, uv)
    np.testing.assert_allclose(cycles, usd[:, [2, 0, 1]], atol=1e-15)
