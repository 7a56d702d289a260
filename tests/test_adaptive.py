"""Adaptive sampling: the error estimator, the allocation of samples to tiles, and determinism on the engine."""
from __future__ import annotations

from dataclasses import astuple, replace

import numpy as np
import pytest

from troupe.backend.render import rng
from troupe.backend.frame.adaptive import AdaptiveSampler, plan_region, region_tiles, relative_error, \
    render_adaptive, trace_adaptive
from troupe.backend.frame.master import plan_frame
from troupe.backend.frame.rasterizer import Rasterizer
from troupe.backend.render.work import RenderSettings, TileResult, WorkUnit

# --- the estimator on synthetic half-buffers --------------------------------------------------------------------


def _halves(mean: float, sigma: float, samples: int, shape=(32, 32, 3), seed: int = 1):
    """Half-buffer sums of `samples` Gaussian samples per pixel with the given mean and per-sample σ."""
    g = np.random.default_rng(seed)
    n_even, n_odd = (samples + 1) // 2, samples // 2
    even = g.normal(mean * n_even, sigma * np.sqrt(n_even), shape)
    odd = g.normal(mean * n_odd, sigma * np.sqrt(n_odd), shape)
    return even, odd


@pytest.mark.parametrize("samples", [16, 33, 256])
def test_relative_error_recovers_the_noise_of_the_mean(samples):
    # A pixel's noise of 12 % at 16 samples: the regime of a decision (a noisier pixel mean in the denominator
    # makes the estimate high, which only errs towards more samples).
    mean, sigma, floor = 2.0, 1.0, 0.5
    even, odd = _halves(mean, sigma, samples)
    expected = sigma / np.sqrt(samples) / np.sqrt(mean ** 2 + floor ** 2)
    assert relative_error(even, odd, samples, floor) == pytest.approx(expected, rel=0.06)


def test_relative_error_is_relative_above_the_floor_and_absolute_below_it():
    bright = relative_error(*_halves(100.0, 100.0, 64), 64, floor=1.0)
    dim = relative_error(*_halves(1.0, 1.0, 64, seed=2), 64, floor=1e-3)
    assert bright == pytest.approx(dim, rel=0.1)  # same relative noise, same error
    dark = relative_error(*_halves(0.0, 1.0, 64, seed=3), 64, floor=2.0)
    assert dark == pytest.approx(1.0 / 8.0 / 2.0, rel=0.06)  # σ/√n over the floor


def test_relative_error_of_noiseless_and_single_sample_tiles():
    flat = np.full((8, 8, 3), 4.0)
    assert relative_error(flat, flat, 8, floor=0.1) == 0.0
    assert np.isnan(relative_error(flat, np.zeros_like(flat), 1, floor=0.1))


# --- the allocation, with a tracer double ----------------------------------------------------------------------


class NoisyRightHalf:
    """Radiance 1 everywhere, plus noise of σ = `sigma` (per sample) in the right half of the image: a pure
    function of (seed, frame, pixel, sample), so the expected image is exactly 1."""

    def __init__(self, settings: RenderSettings, sigma: float = 2.0):
        self.settings, self.sigma = settings, sigma

    def trace(self, unit: WorkUnit) -> TileResult:
        s = self.settings
        ys, xs = np.mgrid[unit.y0:unit.y1, unit.x0:unit.x1]
        px, py = np.repeat(xs.ravel(), unit.samples), np.repeat(ys.ravel(), unit.samples)
        sample = np.tile(np.arange(unit.s0, unit.s1), unit.width * unit.height)
        keys = rng.path_keys(s.seed, unit.frame, py * s.width + px, sample)
        noise = np.stack([rng.uniform(keys, d) for d in range(3)], axis=-1) - 0.5
        value = 1.0 + np.where((px >= s.width // 2)[:, None], self.sigma * np.sqrt(12.0) * noise, 0.0)
        sums = np.zeros((2, unit.height * unit.width, 3), np.float32)
        np.add.at(sums, (sample % 2, (py - unit.y0) * unit.width + (px - unit.x0)), value.astype(np.float32))
        shape = (unit.height, unit.width, 3)
        return TileResult(unit, sums[0].reshape(shape), sums[1].reshape(shape), 0.0, unit.paths)


def _render(settings, threshold, min_spp=16, tile=16, sigma=2.0):
    return trace_adaptive(NoisyRightHalf(settings, sigma), settings, threshold, min_spp, tile=tile)


def test_noiseless_tiles_stop_after_round_zero_and_noisy_ones_go_on():
    settings = RenderSettings(64, 32, spp=1024)
    result = _render(settings, threshold=0.05)
    left, right = result.samples[:, :32], result.samples[:, 32:]
    assert (left == 16).all()
    assert right.min() > 64
    assert len(result.rounds) > 2


def test_the_image_reaches_the_error_it_was_asked_for():
    settings = RenderSettings(64, 64, spp=4096)
    for threshold in (0.1, 0.05):
        result = _render(settings, threshold, sigma=1.0)
        relative_mse = np.mean((result.image.astype(np.float64) - 1.0) ** 2 / (1.0 + result.floor ** 2))
        assert relative_mse == pytest.approx(threshold ** 2, rel=0.35)
        assert result.samples.max() < settings.spp  # the cap did not decide it


def test_fewer_samples_buy_the_same_error_as_uniform_sampling():
    settings = RenderSettings(64, 64, spp=4096)
    adaptive = _render(settings, 0.05, sigma=1.0)
    error = np.mean((adaptive.image.astype(np.float64) - 1.0) ** 2)
    uniform_spp = int(np.ceil(adaptive.paths / (64 * 64) / 16) * 16)
    uniform = _render(RenderSettings(64, 64, spp=uniform_spp), 0.0, sigma=1.0)
    assert error < np.mean((uniform.image.astype(np.float64) - 1.0) ** 2)


def test_samples_never_exceed_the_cap_and_ranges_sit_on_the_unit_grid():
    settings = RenderSettings(48, 40, spp=100)
    sampler = AdaptiveSampler(settings, noise_threshold=0.001, min_spp=5, tile=16)
    tracer = NoisyRightHalf(settings)
    units, rasterizer, first = sampler.first_round(), None, 0
    while units:
        assert all(u.s0 % 16 == 0 and (u.s1 % 16 == 0 or u.s1 == settings.spp) for u in units)
        assert all(u.samples <= 16 for u in units)
        units = [WorkUnit(first + i, *astuple(u)[1:]) for i, u in enumerate(units)]
        first += len(units)
        if rasterizer is None:
            rasterizer = Rasterizer(settings.width, settings.height, settings.spp, units)
        else:
            rasterizer.extend(units)
        for u in units:
            rasterizer.add(tracer.trace(u))
        units = sampler.next_round(rasterizer)
    result = sampler.result(rasterizer)
    assert result.samples.max() == 100
    assert result.samples.min() == 16  # min_spp 5 rounds up to the unit grid; the flat half stops there


def test_a_round_is_planned_only_from_a_whole_one_of_its_own():
    settings = RenderSettings(32, 32, spp=64)
    sampler = AdaptiveSampler(settings, 0.05)
    units = sampler.first_round()
    tracer = NoisyRightHalf(settings)
    rasterizer = Rasterizer(settings.width, settings.height, settings.spp, units)
    for u in units[:-1]:
        rasterizer.add(tracer.trace(u))
    with pytest.raises(ValueError, match="missing"):
        sampler.next_round(rasterizer)
    # A frame that holds other samples than the ones planned (here, the uniform plan's) is not this sampler's.
    uniform = plan_frame(settings, frame=0)
    other = Rasterizer(settings.width, settings.height, settings.spp, uniform)
    for u in uniform:
        other.add(tracer.trace(u))
    with pytest.raises(ValueError, match="does not hold the rounds"):
        sampler.next_round(other)


def test_a_later_round_must_lie_after_the_samples_before_it():
    settings = RenderSettings(32, 32, spp=64)
    units = plan_frame(settings, frame=0)
    rasterizer = Rasterizer(settings.width, settings.height, settings.spp, units[1:])
    with pytest.raises(ValueError, match="not after the tile's ranges"):
        rasterizer.extend([WorkUnit(99, *astuple(units[0])[1:])])


def test_bad_arguments_are_refused():
    settings = RenderSettings(32, 32, spp=64)
    for threshold in (-0.1, float("nan"), float("inf")):
        with pytest.raises(ValueError, match="noise-threshold"):
            AdaptiveSampler(settings, threshold)
    with pytest.raises(ValueError, match="min-spp"):
        AdaptiveSampler(settings, 0.1, min_spp=0)


def test_threshold_zero_is_the_uniform_render_bitwise():
    settings = RenderSettings(64, 48, spp=80, seed=3)
    tracer = NoisyRightHalf(settings)
    units = plan_frame(settings, frame=0)
    rasterizer = Rasterizer(settings.width, settings.height, settings.spp, units)
    for unit in reversed(units):  # arrival order must not matter
        rasterizer.add(tracer.trace(unit))
    uniform = rasterizer.result()
    adaptive = trace_adaptive(tracer, settings, 0.0, min_spp=1)
    assert len(adaptive.rounds) > 1
    for a, b in ((adaptive.image, uniform.image), (adaptive.even, uniform.even), (adaptive.odd, uniform.odd)):
        assert a.tobytes() == b.tobytes()


# --- a render region, a time limit ----------------------------------------------------------------------------


def _rounds(sampler: AdaptiveSampler, tracer, settings: RenderSettings, on_tile=lambda tile: None) -> Rasterizer:
    """Trace every round `sampler` plans, in this process; `on_tile(tile)` after each unit."""
    units, rasterizer, first = sampler.first_round(), None, 0
    while units:
        units = [WorkUnit(first + i, *astuple(u)[1:]) for i, u in enumerate(units)]
        first += len(units)
        if rasterizer is None:
            rasterizer = Rasterizer(settings.width, settings.height, settings.spp, units)
        else:
            rasterizer.extend(units)
        for unit in units:
            tile = tracer.trace(unit)
            rasterizer.add(tile)
            on_tile(tile)
        units = sampler.next_round(rasterizer)
    return rasterizer


def test_a_region_is_the_frames_tiles_clipped_to_it_with_the_frames_sample_ranges():
    settings = RenderSettings(100, 70, spp=40)
    region = (10, 33, 75, 64)
    assert plan_region(settings, 2) == plan_frame(settings, 2)
    assert region_tiles(settings, region, tile=32) == [(10, 33, 32, 64), (32, 33, 64, 64), (64, 33, 75, 64)]
    ranges = {}
    for unit in plan_frame(settings, 0):
        ranges.setdefault((unit.x0, unit.y0), []).append((unit.s0, unit.s1))
    units = plan_region(settings, 0, region)
    assert [u.unit_id for u in units] == list(range(len(units)))
    for unit in units:
        assert 10 <= unit.x0 < unit.x1 <= 75 and 33 <= unit.y0 < unit.y1 <= 64
        assert (unit.s0, unit.s1) in ranges[(unit.x0 - unit.x0 % 32, unit.y0 - unit.y0 % 32)]
    for bad in ((0, 0, 0, 10), (-1, 0, 10, 10), (0, 0, 101, 10), (20, 10, 10, 20)):
        with pytest.raises(ValueError, match="not a rectangle"):
            plan_region(settings, 0, bad)


@pytest.mark.parametrize("threshold", [0.0, 0.05])
def test_a_region_is_sampled_alone(threshold):
    settings = RenderSettings(80, 48, spp=128, seed=2)
    region = (20, 5, 70, 40)
    tracer = NoisyRightHalf(settings)
    rasterizer = _rounds(AdaptiveSampler(settings, threshold, region=region, tile=16), tracer, settings)
    image, samples = rasterizer.result().image, rasterizer.samples()
    inside = (slice(5, 40), slice(20, 70))
    outside = np.ones(samples.shape, bool)
    outside[inside] = False
    assert not image[outside].any() and not samples[outside].any()
    assert samples[inside].min() >= 16
    if threshold == 0:  # every tile to the cap: the region's pixels are bitwise the whole frame's
        whole = trace_adaptive(tracer, settings, 0.0, tile=16)
        assert image[inside].tobytes() == whole.image[inside].tobytes()


def test_a_time_limit_cuts_the_rounds_to_the_time_left_and_then_stops():
    settings = RenderSettings(64, 32, spp=1 << 20)
    now = [0.0]
    seconds_per_path, loading = 1e-6, 5.0  # the double's rays are its paths

    def traced(tile):
        if now[0] == 0.0:  # the actors load the scene before they trace the first unit
            now[0] = loading
        now[0] += tile.unit.paths * seconds_per_path
        sampler.tile_in(replace(tile, seconds=tile.unit.paths * seconds_per_path))

    sampler = AdaptiveSampler(settings, 0.0, time_limit=1.0, clock=lambda: now[0], tile=16)
    samples = _rounds(sampler, NoisyRightHalf(settings), settings, traced).samples()
    # The limit counts from the first unit's start, after the loading. The rounds are cut to what the time left
    # can trace at the rate of the round before: this double's rate is exact, so the render ends before the
    # limit, by less than one 16-sample pass over the image.
    one_pass = settings.width * settings.height * 16 * seconds_per_path
    assert loading + 1.0 - one_pass < now[0] <= loading + 1.0 + 1e-12
    assert len(sampler.rounds) > 3
    # Without a noise threshold no tile stops: every pixel has the same samples.
    assert (samples == samples[0, 0]).all() and 16 < samples[0, 0] < settings.spp


def test_without_a_time_limit_the_clock_is_never_read():
    def clock():
        raise AssertionError("the clock was read")

    settings = RenderSettings(32, 32, spp=64)
    _rounds(AdaptiveSampler(settings, 0.05, clock=clock), NoisyRightHalf(settings), settings)
    with pytest.raises(ValueError, match="time limit"):
        AdaptiveSampler(settings, 0.05, time_limit=-1.0)


# --- on the engine: bitwise the same for any number of actors and any stealing -----------------------------------


@pytest.mark.slow
def test_adaptive_renders_are_bitwise_identical_across_actors_and_stealing():
    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.scenes.catalog import scene_path

    scene = load_usd(scene_path("cornell"))
    settings = RenderSettings(96, 64, spp=96, max_depth=6, seed=5, features=True)
    results = []
    for actors, steal in ((1, True), (2, True), (2, False), (3, True)):
        with LocalEngine(actors=actors) as engine:
            rendered = render_adaptive(engine, scene, settings, 0.06, min_spp=16, steal=steal)
            assert rendered.image.tobytes() == rendered.adaptive.image.tobytes()
            # Every round's units were traced within the one frame session whose statistics the result holds.
            rounds = rendered.adaptive.rounds
            assert len(rounds) > 1 and sum(s["units"] for s in rendered.actor_stats.values()) == sum(rounds)
            results.append(rendered.adaptive)
            if actors == 1:
                uniform = engine.render(scene, settings)
                exhaustive = render_adaptive(engine, scene, settings, 0.0).adaptive
    first = results[0]
    assert len(np.unique(first.samples)) > 1  # some tiles stopped before others: the rounds were adaptive
    for other in results[1:]:
        assert other.samples.tobytes() == first.samples.tobytes()
        assert other.image.tobytes() == first.image.tobytes()
        assert other.albedo.tobytes() == first.albedo.tobytes() and other.normal.tobytes() == first.normal.tobytes()
    for a, b in ((exhaustive.image, uniform.image), (exhaustive.albedo, uniform.albedo),
                 (exhaustive.normal, uniform.normal)):
        assert a.tobytes() == b.tobytes()
    # A tile's features are means over its own samples, however many it received: close to the uniform render's.
    for feature, full in ((first.albedo, uniform.albedo), (first.normal, uniform.normal)):
        assert np.abs(feature - full).mean() < 0.01 * np.abs(full).mean()


# --- the command ---------------------------------------------------------------------------------------------------


@pytest.mark.slow
def test_the_command_renders_adaptively_with_the_denoising_passes(tmp_path, capsys):
    import OpenEXR

    from troupe.backend.cli import main
    from troupe.backend.frame.image_io import read_exr

    exr = tmp_path / "adaptive.exr"
    code = main(["render", "cornell", "-o", str(exr), "--spp", "256", "--resolution", "64x32", "--actors", "1",
                 "--max-depth", "3", "--noise-threshold", "0.08", "--min-spp", "16", "--stats", "--passes"])
    assert code == 0
    image, meta = read_exr(exr)
    assert np.isfinite(image).all() and image.mean() > 0
    assert meta["noiseThreshold"] == pytest.approx(0.08) and meta["minSamples"] == 16
    assert 16 <= meta["meanSamples"] < 256
    assert "adaptive sampling" in capsys.readouterr().out
    with OpenEXR.File(str(exr), separate_channels=True) as file:
        channels = {name: np.array(c.pixels) for name, c in file.channels().items()}
    albedo = np.stack([channels[f"albedo.{c}"] for c in "RGB"], axis=-1)
    assert albedo.shape == image.shape and 0 <= albedo.min() and albedo.max() <= 1 and albedo.mean() > 0.1


def test_the_command_refuses_a_negative_noise_threshold(capsys):
    from troupe.backend.cli import main

    with pytest.raises(SystemExit) as stop:
        main(["render", "cornell", "-o", "x.exr", "--noise-threshold", "-0.1"])
    assert stop.value.code == 2
    assert "--noise-threshold" in capsys.readouterr().err
