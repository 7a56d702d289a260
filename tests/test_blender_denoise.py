"""Render › Sampling › Denoise through F12's code path (`bpy.ops.render.render`, as `blender -b` renders) in bpy
5.0.1: Combined is the frame denoised by Open Image Denoise on the features the actors gather, "Noisy Image" the
frame as rendered (bitwise the render without Denoise), and at 16 spp the denoised Combined is at least 4× closer to
a 4096-spp render than the noisy one in relMSE. Passes other than Combined are read through the compositor
(test_blender_passes.composite): bpy 5.0.1 saves only Combined of a multilayer EXR."""
from __future__ import annotations

import sys

import numpy as np
import pytest

bpy = pytest.importorskip("bpy")

from test_blender_export import cornell_box  # noqa: E402
from test_blender_passes import composite  # noqa: E402
from test_blender_region import set_region  # noqa: E402
from test_blender_render import addon, child_processes, render_still, troupe_settings  # noqa: E402,F401 - addon
from test_denoise import FACTOR, SIZE, relative_mse  # noqa: E402
from troupe.addon import session, ui  # noqa: E402
from troupe.backend.frame.denoise import denoise  # noqa: E402


def denoise_scene(resolution=(48, 48), samples=16):
    scene = cornell_box(resolution)
    troupe_settings(scene, samples=samples)
    scene.troupe.use_denoising = True
    return scene


def test_denoise_is_off_by_default_a_checkbox_of_sampling_render_and_adds_the_noisy_image_pass():
    scene = cornell_box((8, 8))
    troupe_settings(scene)
    assert scene.troupe.use_denoising is False  # unlike Cycles: off, F12 stays bitwise `troupe render`
    assert ui.TROUPE_PT_sampling_render_denoise.bl_parent_id == "TROUPE_PT_sampling_render"
    tree = bpy.data.node_groups.new("Sockets", "CompositorNodeTree")
    scene.compositing_node_group = tree
    try:
        layers = tree.nodes.new("CompositorNodeRLayers")
        assert "Noisy Image" not in layers.outputs or not layers.outputs["Noisy Image"].enabled
        scene.troupe.use_denoising = True  # its update registers the passes again, as Cycles' does
        assert layers.outputs["Noisy Image"].enabled
    finally:
        scene.compositing_node_group = None
        bpy.data.node_groups.remove(tree)


def test_combined_is_the_denoised_frame_and_noisy_image_the_frame_as_rendered(tmp_path):
    scene = denoise_scene()
    combined = render_still(scene, tmp_path / "combined.exr")
    result = session.session().last_result
    assert result.albedo is not None  # the actors gathered the features, though Denoising Data is off
    noisy = composite(scene, tmp_path / "noisy.exr", "Noisy Image")
    scene.troupe.use_denoising = False
    plain = render_still(scene, tmp_path / "plain.exr")
    assert np.array_equal(noisy, plain) and np.array_equal(plain, result.image)
    np.testing.assert_allclose(combined, denoise(result.image, result.albedo, result.normal), atol=1e-6)
    assert np.isfinite(combined).all() and not np.allclose(combined, plain, atol=1e-3)


def test_a_cropped_render_region_is_denoised_on_its_own(tmp_path):
    scene = denoise_scene((72, 56), samples=8)
    x0, y0, x1, y1 = set_region(scene, crop=True)
    combined = render_still(scene, tmp_path / "region.exr")
    result = session.session().last_result
    crop = (slice(y0, y1), slice(x0, x1))
    assert combined.shape == (y1 - y0, x1 - x0, 3)
    np.testing.assert_allclose(combined, denoise(*(a[crop] for a in (result.image, result.albedo, result.normal))),
                               atol=1e-6)


@pytest.mark.slow
def test_at_16_spp_the_denoised_combined_is_at_least_4x_closer_to_a_4096_spp_render(tmp_path):
    scene = denoise_scene((SIZE, SIZE))
    combined = render_still(scene, tmp_path / "combined.exr")
    noisy = session.session().last_result.image
    scene.troupe.use_denoising = False
    troupe_settings(scene, samples=4096, seed=11)
    reference = render_still(scene, tmp_path / "reference.exr")
    error_noisy, error_denoised = relative_mse(noisy, reference), relative_mse(combined, reference)
    print(f"Blender, relMSE at 16 spp against 4096 spp: noisy {error_noisy:.3e}, denoised {error_denoised:.3e}, "
          f"ratio {error_noisy / error_denoised:.1f}")
    assert error_noisy / error_denoised >= FACTOR


def test_without_pyoidn_the_render_fails_at_once_with_a_message_naming_it(monkeypatch):
    scene = denoise_scene((16, 16), samples=1)
    monkeypatch.setitem(sys.modules, "pyoidn", None)
    with pytest.raises(RuntimeError, match=r"Troupe: denoising needs Open Image Denoise, the Python package pyoidn"):
        bpy.ops.render.render()
    assert child_processes() == []
