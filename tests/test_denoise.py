"""Denoising a frame (backend/frame/denoise.py): Open Image Denoise on a 16-spp Cornell box brings it at least 4×
closer to a 4096-spp reference in relMSE, which neither the image as rendered, nor a blur of it, nor the denoised
image a pixel off comes near; its output is never NaN; a missing pyoidn is an error naming it; and `troupe render
--denoise` writes the denoised image as the EXR's main layer (and the PNG) and the image as rendered as "Noisy
Image"."""
from __future__ import annotations

import sys

import numpy as np
import pytest

from troupe.backend.cli import main
from troupe.backend.frame.denoise import DenoiseError, denoise, require_denoiser
from troupe.backend.frame.image_io import read_exr, write_png
from troupe.backend.render.work import RenderSettings

# At 64 × 64 the box's edges, the lamp's above all, are too large a share of the pixels: the denoised image is only
# 3 to 4 times closer there, where at 128 × 128 it is about 8 times.
NOISY_SPP, REFERENCE_SPP, SIZE = 16, 4096, 128
FACTOR = 4.0  # the acceptance: relMSE(noisy) / relMSE(denoised) at least this


def relative_mse(image, reference) -> float:
    """As tests/test_tracer.py and benchmarks/accuracy.py measure it (ε = 1e-2)."""
    image, reference = np.asarray(image, np.float64), np.asarray(reference, np.float64)
    return float(np.mean((image - reference) ** 2 / (reference ** 2 + 1e-2)))


@pytest.fixture(scope="module")
def cornell():
    """The Cornell box at 16 spp with its features, its 4096-spp reference (of another seed), and the 16-spp image
    denoised."""
    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.scenes.catalog import scene_path

    scene = load_usd(scene_path("cornell"))
    with LocalEngine(actors=2) as engine:
        noisy = engine.render(scene, RenderSettings(SIZE, SIZE, spp=NOISY_SPP, max_depth=6, seed=3, features=True))
        reference = engine.render(scene, RenderSettings(SIZE, SIZE, spp=REFERENCE_SPP, max_depth=6, seed=11))
    return noisy.image, reference.image, denoise(noisy.image, noisy.albedo, noisy.normal)


def closer(image, noisy, reference) -> float:
    """How many times smaller `image`'s relMSE against `reference` is than `noisy`'s."""
    return relative_mse(noisy, reference) / relative_mse(image, reference)


@pytest.mark.slow
def test_at_16_spp_the_denoised_image_is_at_least_4x_closer_to_the_4096_spp_reference(cornell):
    noisy, reference, denoised = cornell
    print(f"relMSE at {NOISY_SPP} spp against {REFERENCE_SPP} spp, {SIZE}×{SIZE}: noisy "
          f"{relative_mse(noisy, reference):.3e}, denoised {relative_mse(denoised, reference):.3e}, "
          f"{closer(denoised, noisy, reference):.1f}× closer")
    assert closer(denoised, noisy, reference) >= FACTOR
    assert denoised.mean() == pytest.approx(reference.mean(), rel=0.02)  # no light lost or made


@pytest.mark.slow
def test_the_criterion_fails_for_the_noisy_image_a_blur_of_it_and_the_denoised_image_a_pixel_off(cornell):
    noisy, reference, denoised = cornell
    padded = np.pad(noisy, ((1, 1), (1, 1), (0, 0)), mode="edge")
    blurred = sum(padded[dy:dy + SIZE, dx:dx + SIZE] for dy in range(3) for dx in range(3)) / 9.0
    # Smoothing alone trades the noise for the edges' error, and the criterion sees where each pixel landed.
    shifted = np.roll(denoised, 1, axis=1)
    for name, image in (("noisy", noisy), ("blurred 3×3", blurred), ("denoised, a pixel off", shifted)):
        print(f"{name}: {closer(image, noisy, reference):.3f}× closer")
        assert closer(image, noisy, reference) < FACTOR, name


def test_the_denoised_image_is_never_nan_whatever_the_input():
    g = np.random.default_rng(1)
    image = g.gamma(1.0, 0.5, (24, 32, 3)).astype(np.float32)
    image[3, 4], image[5, 6, 1], image[7, 8], image[9, 10] = np.nan, np.inf, -1.0, 3e38
    albedo = g.uniform(0.0, 1.0, image.shape).astype(np.float32)
    albedo[1, 2] = np.nan
    normal = np.zeros_like(image)
    normal[..., 2] = 1.0
    normal[2, 3] = -np.inf
    denoised = denoise(image, albedo, normal)
    assert denoised.shape == image.shape and denoised.dtype == np.float32
    assert np.isfinite(denoised).all() and denoised.min() >= 0.0


def test_the_features_are_required_and_the_shapes_must_agree():
    image = np.ones((8, 8, 3), np.float32)
    with pytest.raises(DenoiseError, match="albedo and normal"):
        denoise(image, None, None)
    with pytest.raises(ValueError, match=r"\(H, W, 3\)"):
        denoise(image, np.ones((8, 4, 3), np.float32), image)


def test_without_pyoidn_denoising_is_an_error_that_names_the_package(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyoidn", None)  # what an import of a package that is not installed meets
    with pytest.raises(DenoiseError, match="pip install pyoidn"):
        require_denoiser()
    image = np.ones((8, 8, 3), np.float32)
    with pytest.raises(DenoiseError, match="pyoidn"):
        denoise(image, image, image)


# --- the command ---------------------------------------------------------------------------------------------------
def exr_layer(path, layer: str, names: str = "RGB") -> np.ndarray:
    import OpenEXR

    with OpenEXR.File(str(path), separate_channels=True) as exr:
        channels = exr.channels()
        return np.stack([np.array(channels[f"{layer}.{c}"].pixels) for c in names], axis=-1)


def test_the_command_writes_the_denoised_image_as_the_main_layer_and_the_png_and_the_noisy_one_beside(tmp_path):
    common = ["--spp", "4", "--resolution", "32x24", "--actors", "1", "--max-depth", "4", "--seed", "2"]
    plain, denoised = tmp_path / "plain.exr", tmp_path / "denoised.exr"
    assert main(["render", "cornell", "-o", str(plain), "--passes", *common]) == 0
    assert main(["render", "cornell", "-o", str(denoised), "--png", str(tmp_path / "denoised.png"), "--denoise",
                 *common]) == 0
    rendered = read_exr(plain)[0]
    image, meta = read_exr(denoised)
    noisy = exr_layer(denoised, "Noisy Image")
    assert np.array_equal(noisy, rendered)  # the image as rendered, bitwise
    albedo, normal = exr_layer(plain, "albedo"), exr_layer(plain, "normal", "XYZ")
    np.testing.assert_allclose(image, denoise(rendered, albedo, normal), atol=1e-6)
    assert np.isfinite(image).all() and not np.allclose(image, rendered, atol=1e-3)
    assert meta["denoiser"] == "Open Image Denoise"
    write_png(tmp_path / "expected.png", image)
    assert (tmp_path / "denoised.png").read_bytes() == (tmp_path / "expected.png").read_bytes()


def test_the_command_without_pyoidn_refuses_before_rendering(tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "pyoidn", None)
    output = tmp_path / "x.exr"
    assert main(["render", "cornell", "-o", str(output), "--spp", "1", "--resolution", "8x8", "--denoise"]) == 2
    err = capsys.readouterr().err.strip()
    assert "pip install pyoidn" in err and "\n" not in err and "Traceback" not in err
    assert not output.exists()
