"""Materials that are mixtures of BSDFs (Mix Shader, Add Shader; render/closures.py): the closure a hit scatters
as, picked in proportion to its weight; the loader's reading of troupe:MixShader and troupe:AddShader trees; and
white furnaces, where a mixture's image is the weighted sum of its closures' exactly and a Mix never gains
energy."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Sdf, Usd, UsdShade

from chi2 import chi2_survival, sidak_level
from test_tracer import render
from troupe.backend.render import closures
from troupe.backend.render.bsdfs import dielectric
from troupe.backend.scene.scene_data import FAC_FRESNEL, FAC_LAYER_FACING, FAC_LAYER_FRESNEL
from troupe.backend.scene.usd_loader import ADD_SHADER, FRESNEL_NODE, LAYER_WEIGHT_NODE, MIX_SHADER, SceneError, \
    load_usd
from troupe.scenes.catalog import scene_path

FURNACE_MATERIAL = "/Furnace/Looks/White"
CONSTANT = (0, 0.0, 1.0, 0.0)  # a factor that reads no angle: (kind, parameter, offset, slope)


def constant(rows) -> np.ndarray:
    """SceneData.closures rows [material, row, r, g, b] with constant factors."""
    rows = np.asarray(rows, np.float64).reshape(-1, 5)
    return np.column_stack([rows, np.tile(CONSTANT, (len(rows), 1))])


def head_on(n):
    return np.ones(n), False


def test_a_closure_is_picked_in_proportion_to_its_weight_and_scaled_by_weight_over_probability():
    table = np.array([[0, 0, 3, 5], [1, 0.5, 0.5, 0.5], [0, 0, 0, 0], [2, 1, 2, 0.0]])  # material 0: rows 0, 1, 2, 3
    spans, listed = closures.tables(constant(np.column_stack([np.zeros(4), table])), 1)
    assert spans.tolist() == [[0, 4]] and listed.shape == (4, closures.WIDTH)
    n = 200_000
    rows, scales = closures.pick_array(spans, listed, 0, np.random.default_rng(3).random(n), *head_on(n))
    weights = listed[:, 1:4].sum(axis=1)
    expected = n * weights / weights.sum()
    observed = np.array([np.count_nonzero(rows == r) for r in (0, 1, 2)])
    keep = expected[[0, 1, 3]]  # the zero-weight closure is never picked
    assert np.count_nonzero(rows == -1) == 0
    statistic = float(((observed - keep) ** 2 / keep).sum())
    assert chi2_survival(statistic, 2) > sidak_level(0.01, 1), (observed, keep)
    for row, closure in ((0, 0), (1, 1), (2, 3)):
        picked = scales[rows == row]
        np.testing.assert_allclose(picked, np.broadcast_to(listed[closure, 1:4] * weights.sum() / weights[closure],
                                                           picked.shape))
    # The estimate's expectation is the weighted sum: scale × (the picked closure's value) averages to Σ weights.
    np.testing.assert_allclose(scales.mean(axis=0), listed[:, 1:4].sum(axis=0), rtol=0.02)


def test_a_material_whose_weights_are_all_zero_scatters_nothing():
    spans, listed = closures.tables(constant([0, 0, 0.0, 0.0, 0.0]), 2)
    assert spans.tolist() == [[0, 1], [0, 0]]
    rows, scales = closures.pick_array(spans, listed, 0, np.array([0.0, 0.5, 0.999]), *head_on(3))
    assert rows.tolist() == [-1, -1, -1] and not scales.any()


def test_closures_of_a_material_must_be_together():
    with pytest.raises(ValueError, match="grouped by material"):
        closures.tables(constant([[1, 0, 1, 1, 1.0], [0, 1, 1, 1, 1.0], [1, 2, 1, 1, 1.0]]), 2)


def test_the_angle_factors_are_blenders_fresnel_and_layer_weight():
    cos = np.array([1.0, 0.7, 0.3, 0.05])
    fresnel = closures.angle_factor_array(FAC_FRESNEL, 1.5, cos, False)
    assert fresnel[0] == pytest.approx(0.04) and np.all(np.diff(fresnel) > 0)
    exact = np.array([dielectric.fresnel1(c, 1.5)[0] for c in cos])
    np.testing.assert_allclose(fresnel, exact)
    # Seen from the back, the Fresnel node's index is inverted (total internal reflection at grazing angles).
    assert closures.angle_factor_array(FAC_FRESNEL, 1.5, np.array([0.3]), True)[0] == 1.0
    # Layer Weight › Fresnel is the Fresnel of IOR 1 / (1 − Blend); › Facing is 1 − cosθ^(2 Blend or
    # 0.5 / (1 − Blend)), 1 − cosθ at 0.5.
    np.testing.assert_allclose(closures.angle_factor_array(FAC_LAYER_FRESNEL, 0.5, cos, False),
                               closures.angle_factor_array(FAC_FRESNEL, 2.0, cos, False))
    for blend, power in ((0.5, 1.0), (0.25, 0.5), (0.75, 2.0)):
        np.testing.assert_allclose(closures.angle_factor_array(FAC_LAYER_FACING, blend, cos, False), 1.0 - cos ** power)


def test_a_mix_by_fresnel_picks_its_sides_by_the_angle():
    # A Mix Shader whose Fac is a Fresnel of IOR 1.5: its first side weighs 1 − F, its second F, at each angle.
    table = np.array([[0, 0, 1, 1, 1, FAC_FRESNEL, 1.5, 1.0, -1.0], [0, 1, 1, 1, 1, FAC_FRESNEL, 1.5, 0.0, 1.0]])
    spans, listed = closures.tables(table, 1)
    n = 100_000
    u = np.random.default_rng(5).random(n)
    for cos in (1.0, 0.4, 0.1):
        f = dielectric.fresnel1(cos, 1.5)[0]
        rows, scales = closures.pick_array(spans, listed, 0, u, np.full(n, cos), False)
        np.testing.assert_allclose(np.count_nonzero(rows == 1) / n, f, atol=0.005)
        np.testing.assert_allclose(scales, 1.0)  # the two factors sum to 1 at every angle: a Mix gains nothing


# --- stages ---
def _surface(stage, path: str, color, emission=(0.0, 0.0, 0.0)) -> UsdShade.Shader:
    shader = UsdShade.Shader.Define(stage, path)
    shader.CreateIdAttr("UsdPreviewSurface")
    shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set(tuple(color))
    shader.CreateInput("emissiveColor", Sdf.ValueTypeNames.Color3f).Set(tuple(emission))
    shader.CreateInput("useSpecularWorkflow", Sdf.ValueTypeNames.Int).Set(1)
    shader.CreateInput("specularColor", Sdf.ValueTypeNames.Color3f).Set((0.0, 0.0, 0.0))
    shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    return shader


def _combine(stage, path: str, kind: str, first, second, fac: float | None = None) -> UsdShade.Shader:
    shader = UsdShade.Shader.Define(stage, path)
    shader.CreateIdAttr(kind)
    if fac is not None:
        shader.CreateInput("fac", Sdf.ValueTypeNames.Float).Set(fac)
    for name, side in (("shader1", first), ("shader2", second)):
        if side is not None:
            shader.CreateInput(name, Sdf.ValueTypeNames.Token).ConnectToSource(side.ConnectableAPI(), "surface")
    shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)
    return shader


def furnace_with(tmp_path, build) -> str:
    """The white furnace with its sphere's material replaced by what `build(stage, material_path)` returns."""
    stage = Usd.Stage.Open(str(scene_path("furnace")))
    material = UsdShade.Material.Get(stage, FURNACE_MATERIAL)
    stage.RemovePrim(f"{FURNACE_MATERIAL}/PreviewSurface")
    top = build(stage, FURNACE_MATERIAL)
    material.CreateSurfaceOutput().ConnectToSource(top.ConnectableAPI(), "surface")
    path = tmp_path / "furnace.usda"
    stage.GetRootLayer().Export(str(path))
    return str(path)


def mix_of(first, second, fac):
    def build(stage, at):
        return _combine(stage, f"{at}/Mix", MIX_SHADER, _surface(stage, f"{at}/A", first),
                        _surface(stage, f"{at}/B", second), fac)
    return build


def sphere_mean(scene, spp=256) -> float:
    # The sphere fills the middle of the view; the furnace's dome is 1 everywhere.
    return float(render(scene, spp, max_depth=-1, window=(24, 24, 40, 40)).mean())


def fresnel_mix(stage, at, first, second, node=FRESNEL_NODE, output="fac", **inputs):
    fac = UsdShade.Shader.Define(stage, f"{at}/Fac")
    fac.CreateIdAttr(node)
    for key, value in inputs.items():
        fac.CreateInput(key, Sdf.ValueTypeNames.Float).Set(value)
    mix = _combine(stage, f"{at}/Mix", MIX_SHADER, _surface(stage, f"{at}/A", first), _surface(stage, f"{at}/B", second))
    mix.CreateInput("fac", Sdf.ValueTypeNames.Float).ConnectToSource(fac.ConnectableAPI(), output)
    return mix


@pytest.mark.parametrize("node, output, inputs, kind, parameter", [
    (FRESNEL_NODE, "fac", {"ior": 1.45}, FAC_FRESNEL, 1.45),
    (LAYER_WEIGHT_NODE, "facing", {"blend": 0.3}, FAC_LAYER_FACING, 0.3),
    (LAYER_WEIGHT_NODE, "fresnel", {"blend": 0.2}, FAC_LAYER_FRESNEL, 0.2)])
def test_the_loader_reads_a_mix_by_fresnel_or_layer_weight(tmp_path, node, output, inputs, kind, parameter):
    scene = load_usd(furnace_with(tmp_path, lambda stage, at: fresnel_mix(
        stage, at, (0.2, 0.2, 0.2), (1, 1, 1), node=node, output=output, **inputs)))
    listed = scene.closures[scene.closures[:, 0] == scene.material_ids[0]]
    np.testing.assert_allclose(listed[:, 5:], [[kind, parameter, 1.0, -1.0], [kind, parameter, 0.0, 1.0]], rtol=1e-6)


def test_a_mix_by_fresnel_in_a_white_furnace_is_one_minus_fresnel_of_black_and_white(tmp_path):
    # White diffuse under black (F): the ball reflects 1 − F(θ) of the dome, darker at its rim; never above 1.
    scene = load_usd(furnace_with(tmp_path, lambda stage, at: fresnel_mix(stage, at, (1, 1, 1), (0, 0, 0),
                                                                        ior=1.5)))
    image = render(scene, 256, max_depth=-1)
    centre = image[30:34, 30:34].mean()
    assert abs(centre - 0.96) < 0.01 and image.max() <= 1.0 + 1e-6


def test_the_loader_reads_a_mix_shader_tree_into_weighted_closures(tmp_path):
    def build(stage, at):
        red, green = _surface(stage, f"{at}/Red", (1, 0, 0)), _surface(stage, f"{at}/Green", (0, 1, 0))
        glow = _surface(stage, f"{at}/Glow", (0, 0, 0), emission=(4, 4, 4))
        inner = _combine(stage, f"{at}/Inner", MIX_SHADER, red, green, 0.25)
        return _combine(stage, f"{at}/Outer", ADD_SHADER, inner, _combine(stage, f"{at}/Half", MIX_SHADER, glow,
                                                                         None, 0.5))
    scene = load_usd(furnace_with(tmp_path, build))
    own = scene.material_ids[0]
    listed = scene.closures[scene.closures[:, 0] == own]
    names = [scene.material_names[int(row)] for row in listed[:, 1]]
    assert names == [f"{FURNACE_MATERIAL}:Red", f"{FURNACE_MATERIAL}:Green"]  # the Emission scatters nothing
    np.testing.assert_allclose(listed[:, 2:5], [[0.75] * 3, [0.25] * 3])
    # The glow's half of the mix of it and nothing: its emission halved, in the material's own row.
    np.testing.assert_allclose(scene.emission[own], [2.0, 2.0, 2.0])
    assert not scene.base_color[own].any()


def test_a_mixture_nested_in_a_cycle_is_a_clear_error(tmp_path):
    def build(stage, at):
        loop = _combine(stage, f"{at}/Loop", ADD_SHADER, None, None)
        loop.CreateInput("shader1", Sdf.ValueTypeNames.Token).ConnectToSource(loop.ConnectableAPI(), "surface")
        return loop
    with pytest.raises(SceneError, match="nested deeper"):
        load_usd(furnace_with(tmp_path, build))


@pytest.mark.parametrize("fac", [0.0, 0.3, 1.0])
def test_a_mix_in_a_white_furnace_is_the_weighted_sum_of_its_closures_and_gains_no_energy(tmp_path, fac):
    scene = load_usd(furnace_with(tmp_path, mix_of((1, 1, 1), (0.5, 0.5, 0.5), fac)))
    expected = (1.0 - fac) * 1.0 + fac * 0.5
    mean = sphere_mean(scene)
    assert abs(mean - expected) < 0.01 and mean <= 1.0 + 0.005


def test_an_add_shader_adds_its_closures_light_as_cycles_does(tmp_path):
    def build(stage, at):
        return _combine(stage, f"{at}/Add", ADD_SHADER, _surface(stage, f"{at}/A", (0.5, 0.5, 0.5)),
                        _surface(stage, f"{at}/B", (0.25, 0.25, 0.25)))
    scene = load_usd(furnace_with(tmp_path, build))
    # A convex sphere sees only the dome, so one bounce: 0.5 + 0.25 of the dome's 1.
    assert abs(sphere_mean(scene) - 0.75) < 0.01


def test_a_mix_of_two_diffuse_closures_renders_as_one_diffuse_of_the_mixed_albedo(tmp_path):
    mixed = load_usd(furnace_with(tmp_path, mix_of((0.9, 0.2, 0.1), (0.1, 0.6, 0.9), 0.4)))
    (tmp_path / "plain").mkdir()

    def plain(stage, at):
        return _surface(stage, f"{at}/Plain", 0.6 * np.array([0.9, 0.2, 0.1]) + 0.4 * np.array([0.1, 0.6, 0.9]))
    single = load_usd(furnace_with(tmp_path / "plain", plain))
    a = render(mixed, 256, max_depth=-1, window=(24, 24, 40, 40)).mean(axis=(0, 1))
    b = render(single, 256, max_depth=-1, window=(24, 24, 40, 40)).mean(axis=(0, 1))
    np.testing.assert_allclose(a, b, atol=0.01)
    assert not np.allclose(a, [0.9, 0.2, 0.1], atol=0.05)  # neither closure alone


def glossy_ball(color, glossy=True):
    def build(stage, at):
        shader = UsdShade.Shader.Define(stage, f"{at}/Gloss")
        shader.CreateIdAttr("UsdPreviewSurface")
        shader.CreateInput("diffuseColor", Sdf.ValueTypeNames.Color3f).Set((color,) * 3)
        shader.CreateInput("metallic", Sdf.ValueTypeNames.Float).Set(1.0)
        shader.CreateInput("roughness", Sdf.ValueTypeNames.Float).Set(0.5)
        shader.CreateInput("troupe:glossy", Sdf.ValueTypeNames.Bool).Set(glossy)
        shader.CreateOutput("surface", Sdf.ValueTypeNames.Token)
        return shader
    return build


def test_a_glossy_bsdf_reflects_its_colour_at_every_angle_without_fresnel(tmp_path):
    images = {}
    for key, color, glossy in (("half", 0.5, True), ("white", 1.0, True), ("metal", 0.5, False)):
        (tmp_path / key).mkdir()
        scene = load_usd(furnace_with(tmp_path / key, glossy_ball(color, glossy)))
        images[key] = render(scene, 64, max_depth=2)  # one bounce: the whole ball, its rim seen at grazing angles
    ball = images["white"].mean(axis=2) < 0.999  # the dome is 1 around it
    assert ball.mean() > 0.2
    # Pixels wholly on the ball, two pixels in from its silhouette (a pixel's samples that miss it see the dome).
    inside = ball.copy()
    for _ in range(2):
        shrunk = inside.copy()
        for dy in (-1, 0, 1):
            for dx in (-1, 0, 1):
                shrunk &= np.roll(np.roll(inside, dy, axis=0), dx, axis=1)
        inside = shrunk
    assert inside.sum() > 500
    # No Fresnel: the lobe is linear in its colour, path for path (the same directions whatever the colour).
    np.testing.assert_allclose(images["half"][inside], 0.5 * images["white"][inside], rtol=1e-6, atol=1e-7)
    # A metal of the same colour rises towards white at grazing angles (Schlick), so it reflects more.
    assert images["metal"][ball].mean() > images["half"][ball].mean() * 1.02
    assert images["white"].mean() <= 1.0 + 1e-6  # single-scattering GGX never gains energy
