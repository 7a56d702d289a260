"""Prints the path tracer's accuracy figures that the tests assert: closed forms, Mitsuba 3's Cornell box, 1/N.

    .venv/bin/python benchmarks/accuracy.py [--actors N]

Renders with the local engine (all cores by default): the white furnace (1024 spp), the plane under a rect light
(1024 spp) against its closed form, the Cornell box at 64 spp against Mitsuba 3's 16384-spp reference (mean per
channel), and relative MSE at 64, 256 and 1024 spp on five windows of the Cornell box (light, shadow, both walls,
a box) with independent random numbers (`--sampler independent`), whose ratio an unbiased renderer keeps at
(1/64 + 1/16384) / (1/1024 + 1/16384) ≈ 15.06; the default Sobol sampler's errors fall at least that fast.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from troupe.backend.frame.image_io import read_exr
from troupe.backend.engines.local import LocalEngine
from troupe.backend.scene.usd_loader import load_usd
from troupe.backend.render.work import RenderSettings
from troupe.scenes.analytic import rect_plane_expected_radiance
from troupe.scenes.catalog import SHARED_DIR, scene_path

REFERENCE = SHARED_DIR / "refs" / "cornell-mitsuba-16384spp.exr"
WINDOWS = [(112, 0, 144, 32), (32, 200, 64, 232), (8, 100, 40, 132), (216, 100, 248, 132), (160, 170, 192, 202)]


def relative_mse(image: np.ndarray, reference: np.ndarray) -> float:
    return float(np.mean((image - reference) ** 2 / (reference ** 2 + 1e-2)))


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--actors", type=int, default=None)
    args = parser.parse_args(argv)
    start = time.perf_counter()
    reference = read_exr(REFERENCE)[0].astype(np.float64)
    with LocalEngine(actors=args.actors) as engine:
        def render(name, spp, max_depth=6, seed=0, sampler="sobol"):
            scene = load_usd(scene_path(name))
            width, height = scene.camera.resolution
            settings = RenderSettings(width, height, spp, max_depth, seed, sampler)
            return engine.render(scene, settings).image.astype(np.float64)

        furnace = render("furnace", 1024, max_depth=-1)[16:48, 16:48]
        print(f"white furnace, 1024 spp: mean {furnace.mean():.5f} (expected 1, error "
              f"{abs(furnace.mean() - 1) * 100:.3f} %)")
        plane = render("rect_plane", 1024)
        h, w = plane.shape[:2]
        centre = plane[h // 2 - 2:h // 2 + 2, w // 2 - 2:w // 2 + 2].mean()
        expected = rect_plane_expected_radiance()
        print(f"plane under a rect light, 1024 spp: centre {centre:.5f}, closed form {expected:.5f} "
              f"(error {abs(centre / expected - 1) * 100:.3f} %)")
        cornell = {spp: render("cornell", spp, seed=11, sampler="independent") for spp in (64, 256, 1024)}
        cornell_mean = render("cornell", 64)
    theirs = reference.mean(axis=(0, 1))
    for label, image in (("Sobol, seed 0", cornell_mean), ("independent, seed 11", cornell[64])):
        print(f"Cornell box, 64 spp ({label}), mean per channel against Mitsuba 3 (16384 spp): "
              + ", ".join(f"{c} {100 * (o / t - 1):+.3f} %" for c, o, t in zip("RGB", image.mean(axis=(0, 1)), theirs)))
    errors = {spp: np.mean([relative_mse(image[y0:y1, x0:x1], reference[y0:y1, x0:x1])
                            for x0, y0, x1, y1 in WINDOWS]) for spp, image in cornell.items()}
    print("Cornell box relMSE on five windows: " + ", ".join(f"{spp} spp {e:.3e}" for spp, e in errors.items()))
    expected_ratio = (1 / 64 + 1 / 16384) / (1 / 1024 + 1 / 16384)
    print(f"relMSE(64) / relMSE(1024) = {errors[64] / errors[1024]:.2f} (unbiased: {expected_ratio:.2f}); "
          f"whole image relMSE at 1024 spp {relative_mse(cornell[1024], reference):.3e}")
    print(f"({time.perf_counter() - start:.0f} s)")


if __name__ == "__main__":
    main()
