"""Rasterizer owners (issue 24): the image's tiles summed by k owner actors instead of the master. The image must be
bitwise the one-master image for any k, on every engine, and stay so when an owner is lost mid-frame."""
from __future__ import annotations

import os
import signal

import numpy as np
import pytest

from engine_doubles import tiny_scene
from test_simulated_engine import INSTANT, PATTERN, SETTINGS, UNITS, calibration
from troupe.backend.engines.local import LocalEngine
from troupe.backend.engines.simulated import SimulatedEngine
from troupe.backend.engines.simulated_costs import LinearCost, MessageCosts
from troupe.backend.frame.master import plan_frame
from troupe.backend.frame.ownership import owner_index, owner_names, owner_of
from troupe.backend.frame.rasterizer import Rasterizer
from troupe.backend.render.work import RenderSettings

LAYERS = ("image", "even", "odd", "albedo", "normal")


def same_image(a, b) -> bool:
    return all(np.array_equal(getattr(a, name), getattr(b, name)) for name in LAYERS)


@pytest.fixture(autouse=True)
def instant_pattern_tracer(monkeypatch):
    monkeypatch.setenv("TROUPE_TEST_DELAY", "0")


# Taking in a TILE costs a millisecond, wherever it is taken in: the master's share of it is then visible.
TILE_COSTS = MessageCosts({"TILE": LinearCost(1e-3)})


def simulate(owners: int, actors: int = 3, **render_options):
    with SimulatedEngine(actors, calibration(slow_top=8.0, master=TILE_COSTS), network=INSTANT, tracer=PATTERN,
                         owners=owners, loss_detection=0.05) as engine:
        return engine, engine.render(tiny_scene(), SETTINGS, **UNITS, **render_options)


# --- ownership ---
def test_every_tile_has_one_owner_and_the_bands_are_near_equal():
    settings = RenderSettings(640, 480, spp=64)
    units = plan_frame(settings, 0)
    for count in (2, 3, 4, 7):
        names = owner_names(count)
        by_owner = {name: 0 for name in names}
        tiles = {}
        for unit in units:
            owner = owner_of(unit, settings.width, settings.height, names)
            assert tiles.setdefault((unit.x0, unit.y0), owner) == owner  # a tile's ranges meet at one owner
            by_owner[owner] += 1
        assert max(by_owner.values()) - min(by_owner.values()) <= 64 * 20  # at most one row of tiles apart
    assert owner_names(1) == [] and owner_of(units[0], 640, 480, []) == "master"
    assert owner_of(units[-1], 640, 480, ["owner-0", "owner-1"], lost=["owner-1"]) == "master"
    assert owner_index(units[-1], 640, 480, 2) == 1


def test_a_finished_tile_installed_elsewhere_gives_the_same_bits():
    units = plan_frame(SETTINGS, 0, **UNITS)
    rng = np.random.default_rng(1)
    tiles = []
    for unit in units:
        from troupe.backend.render.work import TileResult
        shape = (unit.height, unit.width, 3)
        tiles.append(TileResult(unit, rng.random(shape, np.float32), rng.random(shape, np.float32), 0.0, 1,
                                rng.random(shape, np.float32), rng.random(shape, np.float32)))
    whole = Rasterizer(SETTINGS.width, SETTINGS.height, SETTINGS.spp, units, True)
    owner = Rasterizer(SETTINGS.width, SETTINGS.height, SETTINGS.spp, units, True)
    for tile in tiles:
        whole.add(tile)
    for tile in reversed(tiles):
        owner.add(tile)
    master = Rasterizer(SETTINGS.width, SETTINGS.height, SETTINGS.spp, units, True)
    for finished in owner.finished_tiles():
        master.install(*finished)
    assert master.complete
    for name in ("image", "even", "odd", "albedo", "normal"):
        assert np.array_equal(getattr(master.result(), name), getattr(whole.result(), name))
    with pytest.raises(ValueError, match="not a tile of this frame still to be summed"):
        master.install(*owner.finished_tiles()[0])


# --- the simulated engine ---
@pytest.mark.parametrize("owners", [2, 3])
def test_k_owners_give_the_one_master_image_bit_for_bit_in_simulation(owners):
    _, reference = simulate(1)
    engine, result = simulate(owners)
    assert reference.image.std() > 0 and same_image(result, reference)
    assert set(result.actor_stats) == set(engine.names())


def test_the_owners_take_in_the_tiles_and_the_master_hears_progress():
    _, reference = simulate(1)
    _, result = simulate(2)
    units = len(plan_frame(SETTINGS, 0, **UNITS))
    assert reference.owner_busy == 0 and reference.master_charged >= units * 1e-3
    assert result.owner_busy >= units / 2 * 1e-3 and result.master_charged < units * 1e-3 / 4
    progress = []
    _, result = simulate(3, on_progress=lambda master: progress.append(master.progress))
    assert progress and progress == sorted(progress) and progress[-1] == 1.0


@pytest.mark.parametrize("owner", ["owner-0", "owner-1"])
def test_an_owner_lost_mid_frame_has_its_units_reissued_and_the_image_is_unchanged(owner):
    _, reference = simulate(1)
    engines = []

    def kill_at_a_third(master):
        if master.progress >= 1 / 3 and owner in master.owners:
            engines[0].kill(owner)

    engine = SimulatedEngine(3, calibration(slow_top=8.0), network=INSTANT, tracer=PATTERN, owners=2,
                             loss_detection=0.05)
    engines.append(engine)
    result = engine.render(tiny_scene(), SETTINGS, on_progress=kill_at_a_third, **UNITS)
    assert result.lost == [owner] and result.reissued > 0
    assert same_image(result, reference)


# --- the local engine ---
@pytest.fixture(scope="module")
def local_reference():
    with LocalEngine(actors=2, tracer=PATTERN) as engine:
        return engine.render(tiny_scene(), SETTINGS, **UNITS)


@pytest.mark.parametrize("owners", [1, 2, 3])
def test_k_owners_give_the_one_master_image_bit_for_bit_on_the_local_engine(local_reference, owners):
    with LocalEngine(actors=2, tracer=PATTERN, owners=owners) as engine:
        result = engine.render(tiny_scene(), SETTINGS, **UNITS)
        assert len(engine.pids) == 2 + len(owner_names(owners))
    assert local_reference.image.std() > 0 and same_image(result, local_reference)


def test_a_local_owner_killed_mid_frame_is_recovered_bit_for_bit(local_reference, monkeypatch):
    monkeypatch.setenv("TROUPE_TEST_DELAY", "0.01")  # long enough a frame to kill an owner in the middle
    with LocalEngine(actors=2, tracer=PATTERN, owners=2) as engine:
        def kill_at_a_third(master):
            if master.progress >= 1 / 3 and "owner-1" in master.owners:
                os.kill(engine.owner_pids["owner-1"], signal.SIGKILL)

        result = engine.render(tiny_scene(), SETTINGS, on_progress=kill_at_a_third, **UNITS)
    assert result.lost == ["owner-1"] and result.reissued > 0
    assert same_image(result, local_reference)
