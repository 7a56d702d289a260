"""The simulated engine: the real master and rendering actors on a virtual clock. It must give the local engine's
images and unit assignment, survive a lost actor as the other engines do, charge what it is told to charge, and
give the same answer every time."""
from __future__ import annotations

import importlib.util
import json
import os
from pathlib import Path

import numpy as np
import pytest

from engine_doubles import PatternTracer, tiny_scene
from troupe.backend.engines.local import LocalEngine
from troupe.backend.engines.simulated import SimulatedEngine, ring_of, scene_arrivals
from troupe.backend.engines.simulated_costs import (NO_COSTS, Calibration, LinearCost, MessageCosts, SetupCosts,
                                                    UnitCosts)
from troupe.backend.engines.simulated_events import EventQueue, Host, Links, Network, NetworkChannel, message_type
from troupe.protocol import MessageType
from troupe.backend.frame.master import RenderFailed, blocks, plan_frame, spread_over_image
from troupe.backend.render.work import RenderSettings, WorkUnit

SETTINGS = RenderSettings(48, 48, spp=8, max_depth=4, seed=3, features=True)
UNITS = {"tile": 16, "samples_per_unit": 2}  # 36 units, as in test_engine.py
PATTERN = "engine_doubles:PatternTracer"
INSTANT = Network(0.0, 1e15)  # no latency, no transmission time
SCALE = Path(__file__).resolve().parent.parent / "benchmarks" / "scale.py"


class PidTracer(PatternTracer):
    """PatternTracer's tiles with the tracing process's pid in `rays`: which actor of a real engine traced a unit."""

    def trace(self, unit: WorkUnit):
        tile = super().trace(unit)
        tile.rays = os.getpid()
        return tile


def calibration(unit_seconds=0.01, slow_top=1.0, master=NO_COSTS, actor=NO_COSTS, setup=SetupCosts(),
                width=48, height=48) -> Calibration:
    """Every unit of a 16² × 2-sample plan costs `unit_seconds`, `slow_top` times more in the top third."""
    units = plan_frame(RenderSettings(width, height, spp=2), 0, **UNITS)
    records = [(u, unit_seconds * (slow_top if u.y0 < height / 3 else 1.0)) for u in units]
    return Calibration(records, width, height, 0.0, master, actor, setup)


@pytest.fixture(autouse=True)
def instant_pattern_tracer(monkeypatch):
    # The simulated actors' tiles come from PatternTracer, whose cost is virtual: its real sleep would only slow
    # the tests. Worker processes of the local engine started in a test inherit this too.
    monkeypatch.setenv("TROUPE_TEST_DELAY", "0")


@pytest.fixture(scope="module")
def local_two_actors():
    """The local engine at 2 actors (PatternTracer's 2 ms a unit), with and without stealing: each result, and
    which actor traced each unit (numbered from 0)."""
    runs = {}
    with LocalEngine(actors=2, tracer="test_simulated_engine:PidTracer") as engine:
        for steal in (True, False):
            tiles = {}
            result = engine.render(tiny_scene(), SETTINGS, steal=steal,
                                   on_tile=lambda t, _: tiles.__setitem__(t.unit.unit_id, t.rays), **UNITS)
            names = {pid: name for name, pid in zip(engine.names(), engine.pids)}
            first = min(tiles)
            runs[steal] = (result, {u - first: names[pid] for u, pid in tiles.items()})
    return runs


def simulate(actors, steal=True, cal=None, network=INSTANT, **options):
    with SimulatedEngine(actors, cal or calibration(), network=network, tracer=PATTERN,
                         **{k: options.pop(k) for k in ("speeds", "topology", "spread") if k in options}) as engine:
        result = engine.render(tiny_scene(), SETTINGS, steal=steal, **UNITS, **options)
    first = min(result.traced_by)
    return result, {u - first: a for u, a in result.traced_by.items()}


# --- the protocol, as on the other engines ---
@pytest.mark.parametrize("actors", [1, 2, 3, 7])
@pytest.mark.parametrize("steal", [True, False])
def test_frames_complete_with_the_local_engines_image_bit_for_bit(local_two_actors, actors, steal):
    reference = local_two_actors[True][0]
    result, traced = simulate(actors, steal, cal=calibration(slow_top=8.0))
    assert result.image.std() > 0 and len(traced) == len(plan_frame(SETTINGS, 0, **UNITS))
    for name in ("image", "even", "odd", "albedo", "normal"):
        assert np.array_equal(getattr(result, name), getattr(reference, name)), name


def test_without_stealing_it_assigns_every_unit_to_the_actor_the_local_engine_did(local_two_actors):
    local = local_two_actors[False][1]
    _, simulated = simulate(2, steal=False)
    units = plan_frame(SETTINGS, 0, **UNITS)
    by_block = {u.unit_id: a for a, block in blocks(units, ["actor-0", "actor-1"]).items() for u in block}
    assert simulated == local == by_block


def test_with_stealing_at_equal_costs_only_the_tail_of_a_block_moves(local_two_actors):
    units = plan_frame(SETTINGS, 0, **UNITS)
    owner = {u.unit_id: (a, i, len(block)) for a, block in blocks(units, ["actor-0", "actor-1"]).items()
             for i, u in enumerate(block)}
    _, simulated = simulate(2, steal=True)
    assert simulated == {u: a for u, (a, _, _) in owner.items()}  # both finish together: nothing to steal
    # On real processes one actor may finish a little early and steal the newest units of the other's block.
    local = local_two_actors[True][1]
    for unit, actor in local.items():
        victim, index, size = owner[unit]
        if actor != victim:
            later = [u for u, (a, i, _) in owner.items() if a == victim and i > index]
            assert all(local[u] == actor for u in later), f"unit {unit} was stolen from the middle of a block"


def test_stealing_balances_an_imbalanced_frame_and_no_steal_turns_it_off():
    cal = calibration(slow_top=8.0)  # actor-0's block, the top third of the image, costs 8 times more
    stolen, _ = simulate(3, steal=True, cal=cal)
    fixed, traced = simulate(3, steal=False, cal=cal)
    assert stolen.actor_stats["actor-0"]["steals_served"] > 0
    assert sum(s["units_in"] for s in stolen.actor_stats.values()) == sum(
        s["units_out"] for s in stolen.actor_stats.values()) > 0
    assert [s["units"] for _, s in sorted(fixed.actor_stats.items())] == [12, 12, 12]
    assert stolen.trace_seconds < 0.75 * fixed.trace_seconds
    assert np.array_equal(stolen.image, fixed.image)


def test_a_lost_actors_units_are_reissued_and_the_image_is_unchanged(local_two_actors):
    cal = calibration()
    engine = SimulatedEngine(3, cal, network=INSTANT, tracer=PATTERN, loss_detection=0.05)
    tiles = []

    def kill_after_three(tile, rasterizer):
        tiles.append(tile.unit.unit_id)
        if len(tiles) == 3:
            engine.kill("actor-1")

    result = engine.render(tiny_scene(), SETTINGS, on_tile=kill_after_three, **UNITS)
    assert result.lost == ["actor-1"] and result.reissued > 0 and set(result.actor_stats) == {"actor-0", "actor-2"}
    assert len(set(tiles)) == len(tiles) == len(plan_frame(SETTINGS, 0, **UNITS))
    assert np.array_equal(result.image, local_two_actors[True][0].image)


def test_losing_every_actor_ends_the_frame_with_a_clear_error():
    engine = SimulatedEngine(2, calibration(), tracer=PATTERN)

    def kill_all(tile, rasterizer):
        for name in engine.names():
            engine.kill(name)

    with pytest.raises(RenderFailed, match="every actor was lost"):
        engine.render(tiny_scene(), SETTINGS, on_tile=kill_all, **UNITS)


def test_a_unit_that_cannot_be_traced_fails_the_frame():
    engine = SimulatedEngine(2, calibration(), tracer="engine_doubles:FailingTracer")
    with pytest.raises(RenderFailed, match="deliberate failure"):
        engine.render(tiny_scene(), SETTINGS, **UNITS)


# --- what it charges ---
def test_one_actor_takes_the_sum_of_its_units_costs_plus_what_each_message_costs():
    actor = MessageCosts({"RAY": LinearCost(1e-3)}, LinearCost(2e-3))
    plain, _ = simulate(1, cal=calibration(unit_seconds=0.01))
    charged, _ = simulate(1, cal=calibration(unit_seconds=0.01, actor=actor))
    assert plain.trace_seconds == pytest.approx(36 * 0.01)
    # Per unit: the RAY taken in (1 ms) and the TILE sent (2 ms); then its END_OF_FRAME and TERMINATE_REQUEST.
    assert charged.trace_seconds == pytest.approx(36 * 0.013 + 2e-3 + 2e-3)
    assert charged.losses["messages"] == pytest.approx((36 * 0.003 + 0.004) / charged.trace_seconds)


def test_a_busy_master_holds_the_frame_back():
    master = MessageCosts({"TILE": LinearCost(0.01)})  # a tile costs the master as much as tracing it
    result, _ = simulate(4, cal=calibration(unit_seconds=0.01, master=master))
    assert result.trace_seconds == pytest.approx(36 * 0.01, rel=0.05)  # not 36 × 0.01 / 4
    assert result.master_busy / result.trace_seconds > 0.95 and result.losses["master_queue"] > 0.3


def test_a_slower_actor_traces_each_unit_slower_and_loses_work_to_stealing():
    cal = calibration()
    even, traced_even = simulate(4, steal=True, cal=cal)
    slow, traced_slow = simulate(4, steal=True, cal=cal, speeds={"actor-2": 0.25})
    stuck, _ = simulate(4, steal=False, cal=cal, speeds={"actor-2": 0.25})
    assert list(traced_slow.values()).count("actor-2") < list(traced_even.values()).count("actor-2")
    assert stuck.trace_seconds == pytest.approx(4 * even.trace_seconds, rel=0.01)
    assert even.trace_seconds < slow.trace_seconds < 0.6 * stuck.trace_seconds


def test_a_message_takes_latency_plus_size_over_bandwidth_and_queues_on_a_busy_link():
    events = EventQueue()
    links = Links(events, Network(latency=1.0, bandwidth=100.0))
    arrivals = []
    receiver = Host("r", events, NO_COSTS)
    receiver.deliver = lambda data: arrivals.append((events.now, len(data)))
    senders = [Host(f"s{i}", events, NO_COSTS) for i in range(2)]
    channel = NetworkChannel(receiver, links)
    for sender in senders:
        events.running = sender
        channel.send_bytes(bytes(100))  # 1 s on each link
    events.running = senders[0]
    channel.send_bytes(bytes(50))
    while events.run_next():
        pass
    # The first arrives after 1 + 1 s; the second sender's waits for the receiver's link; the first sender's
    # second message left its own link at 1.5 s and waits behind both.
    assert arrivals == [(2.0, 100), (3.0, 100), (3.5, 50)]


def test_scene_set_up_is_modelled_from_its_size_load_and_bvh():
    setup = SetupCosts(scene_bytes=1_000_000, load_seconds=0.2, bvh_seconds=0.3)
    network = Network(latency=0.01, bandwidth=1e6)  # 1 s per copy
    names = [f"a{i}" for i in range(64)]
    serial, tree = (scene_arrivals(names, setup.scene_bytes, network, d) for d in ("master", "tree"))
    assert serial["a63"] == pytest.approx(0.01 + 64.0) and max(tree.values()) < 0.25 * max(serial.values())
    result, _ = simulate(8, cal=calibration(setup=setup), network=network)
    assert result.setup_seconds == pytest.approx(0.01 + 8.0 + 0.2 + 0.3, rel=0.01)
    assert result.trace_seconds < 1.0  # set-up is reported apart from the frame


def test_ring_neighbours_at_larger_offsets():
    names = [f"a{i}" for i in range(10)]
    assert ring_of(names, 2)["a0"] == ["a9", "a1"]
    assert ring_of(names, 4)["a0"] == ["a9", "a1", "a8", "a2"]
    with pytest.raises(ValueError):
        ring_of(names, 3)


def test_unit_costs_scale_linearly_by_samples_from_a_calibration():
    low = [(u, 0.001 + 2e-6 * u.paths) for u in plan_frame(RenderSettings(64, 32, spp=4), 0, 32, 4)]
    costs = UnitCosts.from_records(low, 64, 32, per_unit=0.001)
    unit = WorkUnit(0, 0, 0, 0, 32, 32, 16, 32)
    assert costs.seconds(unit) == pytest.approx(0.001 + 2e-6 * unit.paths)


# --- determinism ---
def test_the_benchmark_writes_the_same_json_twice(tmp_path):
    spec = importlib.util.spec_from_file_location("scale_benchmark", SCALE)
    scale = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(scale)
    cal = calibration(slow_top=3.0, width=64, height=48,
                      master=MessageCosts({"TILE": LinearCost(50e-6, 1e-9)}, LinearCost(5e-6, 1e-9)),
                      actor=MessageCosts({"RAY": LinearCost(30e-6)}, LinearCost(10e-6, 1e-9)),
                      setup=SetupCosts(10_000, 0.01, 0.02))
    path = tmp_path / "calibration.json"
    path.write_text(json.dumps(cal.to_json()))
    with pytest.raises(SystemExit, match="holds no validation"):  # --validated needs a validated calibration
        scale.main(["--scene", "cornell", "--resolution", "64x48", "--spp", "8", "--actors", "1",
                    "--calibration", str(path), "--validated"])
    kept = [{"actors": 1, "engine": "local", "measured_s": 1.0, "simulated_s": 0.99, "measured": "then"}]
    path.write_text(json.dumps({**cal.to_json(), "validation": kept}))
    outputs = []
    for run in range(2):
        out = tmp_path / f"run{run}.json"
        scale.main(["--scene", "cornell", "--resolution", "64x48", "--spp", "8", "--actors", "1", "2", "5",
                    "--samples-per-unit", "2", "--tile", "16", "--straggler", "4", "--latency-us", "200",
                    "--calibration", str(path), "--validated", "--json", str(out)])
        outputs.append(out.read_text())
    assert outputs[0] == outputs[1]
    report = json.loads(outputs[0])
    assert {"scene", "resolution", "spp", "rows", "validation"} <= set(report)
    assert report["validation"] == kept  # the run carries the validation of the calibration it used
    assert [(r["actors"], r["steal"]) for r in report["rows"]] == [(1, True), (2, True), (5, True), (1, False),
                                                                   (2, False), (5, False)]
    assert all({"actors", "steal", "seconds", "speedup", "efficiency"} <= set(r) for r in report["rows"])


# --- the fix: blocks spread over the image ---
def test_spread_deals_sample_ranges_first_only_with_as_many_actors_as_ranges():
    units = plan_frame(SETTINGS, 0, **UNITS)  # 9 tiles × 4 sample ranges
    assert spread_over_image(units, 3) == units
    spread = spread_over_image(units, 4)
    assert sorted(spread, key=lambda u: u.unit_id) == units
    assert [u.s0 for u in spread] == [0] * 9 + [2] * 9 + [4] * 9 + [6] * 9
    first = blocks(spread, [f"a{i}" for i in range(4)])["a0"]
    assert len({(u.x0, u.y0) for u in first}) == 9  # one block covers the whole image


def test_a_spread_frame_balances_without_stealing_and_gives_the_same_image():
    cal = calibration(slow_top=8.0)
    plain, traced = simulate(4, steal=False, cal=cal, spread=False)
    spread, _ = simulate(4, steal=False, cal=cal)
    assert np.array_equal(spread.image, plain.image) and np.array_equal(spread.even, plain.even)
    assert spread.trace_seconds < 0.6 * plain.trace_seconds


def test_a_tile_lost_on_the_way_is_handed_out_again_after_the_masters_grace_period(local_two_actors, monkeypatch):
    lost = []
    carry = Links.carry

    def lose_the_first_tile(self, sender, receiver, data, depart):
        if receiver.name == "master" and message_type(data) == MessageType.TILE and not lost:
            lost.append(depart)
            return
        carry(self, sender, receiver, data, depart)

    monkeypatch.setattr(Links, "carry", lose_the_first_tile)
    result = SimulatedEngine(2, calibration(), network=INSTANT, tracer=PATTERN).render(tiny_scene(), SETTINGS,
                                                                                        **UNITS)
    assert lost and result.reissued == 1
    assert np.array_equal(result.image, local_two_actors[True][0].image)
