"""Glass in the compiled tracer: UsdPreviewSurface opacity below 1 refracting with its ior (smooth, and rough by its
roughness), tinted by troupe:transmissionColor; white furnaces, the loader's reading, and Cycles through bpy."""
from __future__ import annotations

import numpy as np
import pytest
from pxr import Gf, UsdGeom, UsdShade

from test_environment_render import dome, render, uv_sphere
from test_usd_loader import load, new_stage, preview_material


def glass_ball(tmp_path, roughness=0.0, tint=(1.0, 1.0, 1.0), opacity=0.0, ior=1.5, name="scene.usda"):
    stage = new_stage(tmp_path, name)
    UsdGeom.Camera(stage.GetPrimAtPath("/W/Cam")).AddTranslateOp().Set(Gf.Vec3d(0, 0, 4))
    ball = uv_sphere(stage, "/W/Ball", rings=48, segments=96)
    inputs = {"diffuseColor": (0.8, 0.8, 0.8), "roughness": roughness, "opacity": opacity, "ior": ior}
    material = preview_material(stage, "/W/Glass", **inputs)
    shader = UsdShade.Shader(stage.GetPrimAtPath("/W/Glass/Surface"))
    from pxr import Sdf

    shader.CreateInput("troupe:transmissionColor", Sdf.ValueTypeNames.Color3f).Set(Gf.Vec3f(*tint))
    UsdShade.MaterialBindingAPI.Apply(ball.GetPrim()).Bind(material)
    dome(stage)  # radiance 1 from every direction
    return load(stage)


def test_the_loader_reads_glass_from_opacity_ior_and_the_transmission_colour(tmp_path):
    scene = glass_ball(tmp_path, roughness=0.2, tint=(0.9, 0.5, 0.1), opacity=0.25, ior=1.33)
    row = scene.material_names.index("/W/Glass")
    assert scene.transmission[row] == pytest.approx(0.75) and scene.ior[row] == pytest.approx(1.33)
    assert np.allclose(scene.transmission_color[row], [0.9, 0.5, 0.1])
    opaque = glass_ball(tmp_path, opacity=1.0, name="opaque.usda")
    assert opaque.transmission is None and opaque.ior is None  # scenes without glass carry nothing of it


def test_a_smooth_clear_glass_ball_in_a_white_furnace_is_invisible(tmp_path):
    image = render(glass_ball(tmp_path), spp=64, max_depth=64)
    # Entering multiplies radiance by 1/η², leaving by η², and Fresnel splits without loss: exactly the sky. (The
    # ball fills the view; at its tessellated rim, where interpolated normals and facets disagree, a few paths are
    # bent onto the facet's side and lose the exact balance: the whole image is within half a per cent.)
    assert np.abs(image[8:24, 8:24] - 1.0).max() < 1e-4
    assert image.mean() == pytest.approx(1.0, abs=0.005)


@pytest.mark.parametrize("roughness, lowest", [(0.2, 0.98), (0.5, 0.85)])
def test_a_rough_glass_ball_in_a_white_furnace_never_brightens_it(tmp_path, roughness, lowest):
    image = render(glass_ball(tmp_path, roughness=roughness), spp=256, max_depth=64)
    ball = image[8:24, 8:24]
    # Single-scattering microfacets lose the light that would scatter again between facets, more the rougher
    # (Cycles' Principled BSDF adds it back with its multiscatter GGX; Troupe does not, see the Cycles test).
    assert lowest < ball.mean() <= 1.0 + 3 * ball.std() / np.sqrt(ball.size)
    assert ball.mean() < 0.999  # and something is lost: the rough lobes are in use


def test_a_tint_colours_what_passes_through(tmp_path):
    tinted = render(glass_ball(tmp_path, tint=(1.0, 0.5, 0.25)), spp=64, max_depth=64)[14:18, 14:18].mean(axis=(0, 1))
    # Seen head-on, most light crosses twice, each time tinted: about tint², with a few per cent reflected untinted.
    assert tinted[0] == pytest.approx(1.0, abs=0.01) and 0.25 < tinted[1] < 0.32 and 0.06 < tinted[2] < 0.12
