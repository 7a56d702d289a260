"""The Ray engine on a three-node cluster made by Ray's own test utility: the local engine's image, bit for bit,
also when an actor is killed, a node is removed, an actor freezes or hangs; a clear error when all are gone; the
connect-time version check."""
from __future__ import annotations

import os
import signal
import threading
import time
from pathlib import Path

import numpy as np
import pytest

ray = pytest.importorskip("ray", reason="the Ray engine needs the cluster extra: pip install 'troupe[cluster]'")

from engine_doubles import PatternTracer, tiny_scene  # noqa: E402
from ray.cluster_utils import Cluster  # noqa: E402
from troupe.backend.engines import ray as ray_engine, ray_hosting  # noqa: E402
from troupe.backend.engines.local import LocalEngine  # noqa: E402
from troupe.backend.frame.master import RenderFailed, plan_frame  # noqa: E402
from troupe.backend.engines.ray import (RayEngine, RayEngineError, VersionMismatch, check_versions,  # noqa: E402
                                       mismatch_from_ray, version_differences)
from troupe.backend.render.work import RenderSettings  # noqa: E402

TESTS = Path(__file__).resolve().parent
# Enough units (2048) that a victim still holds some when the first tile is in: a compiled unit takes well under 1 ms.
SETTINGS = RenderSettings(64, 64, spp=32, max_depth=6, seed=5, features=True)
UNITS = {"tile": 8, "samples_per_unit": 1}
N_UNITS = len(plan_frame(SETTINGS, 0, **UNITS))
# The test doubles live in tests/, which the cluster's worker processes only see through their runtime env.
DOUBLES_ENV = {"env_vars": {"PYTHONPATH": str(TESTS)}}
# Ray notices a removed node within about 2 s instead of 15 s.
FAST_HEALTH_CHECKS = {"health_check_initial_delay_ms": 0, "health_check_period_ms": 500,
                      "health_check_failure_threshold": 3}


class HangingTracer(PatternTracer):
    """Hangs for an hour on unit 100 in the first process that reaches it (the marker file decides), so the
    unit re-issued elsewhere completes."""

    def trace(self, unit):
        if unit.unit_id % N_UNITS == 100:
            try:
                os.close(os.open(os.environ["TROUPE_TEST_HANG_MARK"], os.O_CREAT | os.O_EXCL))
                time.sleep(3600)
            except FileExistsError:
                pass
        return super().trace(unit)


@pytest.fixture(scope="module")
def cluster():
    cluster = Cluster(initialize_head=True, head_node_args={
        "num_cpus": 1, "include_dashboard": False, "object_store_memory": 100 * 2**20,
        "_system_config": FAST_HEALTH_CHECKS})
    for _ in range(2):
        cluster.add_node(num_cpus=1, object_store_memory=100 * 2**20)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, logging_level="WARNING", log_to_driver=False)
    try:
        yield cluster
    finally:
        ray.shutdown()
        cluster.shutdown()


@pytest.fixture(scope="module")
def cornell():
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.scenes.catalog import scene_path

    return load_usd(scene_path("cornell"))


@pytest.fixture(scope="module")
def local_result(cornell):
    with LocalEngine(actors=2) as engine:
        return engine.render(cornell, SETTINGS, **UNITS)


@pytest.fixture(scope="module")
def local_image(local_result):
    return local_result.image


@pytest.mark.slow
def test_cornell_on_three_nodes_is_bitwise_the_local_engine_image(cluster, cornell, local_image, local_result):
    with RayEngine() as engine:
        first = engine.render(cornell, SETTINGS, **UNITS)
        engine.handle("actor-0").deliver.remote(b"not a troupe message")  # the actor survives it
        engine.handle("actor-1").deliver.remote(["not", "bytes"])
        second = engine.render(cornell, SETTINGS, steal=False, **UNITS)
        actors, nodes = engine.actors, {info["node"] for info in engine.placement().values()}
    assert actors == 3 and len(nodes) == 3  # one actor per CPU, spread over the nodes
    assert first.image.shape == (64, 64, 3) and first.image.mean() > 0
    assert np.array_equal(first.image, local_image) and np.array_equal(second.image, local_image)
    for feature in ("even", "odd", "albedo", "normal"):
        assert np.array_equal(getattr(first, feature), getattr(local_result, feature)), feature
    assert sum(s["units"] for s in first.actor_stats.values()) == N_UNITS and first.duplicates == 0
    assert second.actor_stats["actor-0"]["time"]["load"] == 0.0  # the scene and BVH stayed warm
    assert [second.actor_stats[a]["messages"].get("bad_messages") for a in ("actor-0", "actor-1", "actor-2")] == \
        [1, 1, None]


@pytest.mark.slow
def test_the_command_renders_adaptively_on_ray_as_on_the_local_engine(cluster, tmp_path):
    from troupe.backend.cli import main
    from troupe.backend.frame.image_io import read_exr

    common = ["--spp", "128", "--resolution", "96x64", "--tile", "16", "--max-depth", "6", "--seed", "5",
              "--noise-threshold", "0.06", "--min-spp", "16", "--passes"]
    assert main(["render", "cornell", "-o", str(tmp_path / "local.exr"), "--actors", "2", *common]) == 0
    assert main(["render", "cornell", "-o", str(tmp_path / "ray.exr"), "--backend", "ray", *common]) == 0
    (local, local_meta), (on_ray, ray_meta) = (read_exr(tmp_path / f"{name}.exr") for name in ("local", "ray"))
    assert ray_meta["actors"] == 3 and 16 < ray_meta["meanSamples"] < 128  # some tiles stopped early
    assert ray_meta["meanSamples"] == local_meta["meanSamples"] and np.array_equal(on_ray, local)
    assert ray.is_initialized()  # the command used this process's connection and left it open


@pytest.mark.slow
def test_hosts_without_kernels_get_the_masters_or_say_that_they_compile(cluster, tmp_path):
    # A scene with every feature the kernel reads (textures, cut-outs, glass, sheets, an environment map), on hosts
    # whose kernel caches are empty, as on nodes that never ran Troupe. The loading limit (here 10 s) is shorter than
    # a compile: a host that compiled without saying so would be taken as lost.
    from test_first_run import every_feature_stage
    from troupe.backend.scene.usd_loader import load_usd

    scene = load_usd(every_feature_stage(tmp_path))
    with LocalEngine(actors=2) as local:
        reference = local.render(scene, SETTINGS, **UNITS).image

    def render(folder: str, ship_kernels: bool):
        env = {"env_vars": {"TROUPE_KERNEL_CACHE": str(tmp_path / folder)}}
        with RayEngine(actors=2, runtime_env=env, silence_floor=5.0, ship_kernels=ship_kernels) as engine:
            result = engine.render(scene, SETTINGS, **UNITS)
            sources = ray.get([engine.handle(name).kernel_source.remote() for name in engine.names()])
        return result, {source["source"] for source in sources}

    # The two actors share this machine's folder: the first to take its lock installs or compiles, the other loads.
    shipped, sources = render("shipped", ship_kernels=True)
    assert sources <= {"bundle", "cache"} and "bundle" in sources and not shipped.lost
    assert np.array_equal(shipped.image, reference)
    compiled, sources = render("compiled", ship_kernels=False)
    assert sources <= {"compiled", "cache"} and "compiled" in sources and not compiled.lost
    assert np.array_equal(compiled.image, reference)


@pytest.mark.slow
def test_an_interrupted_render_leaves_no_actor_behind(cluster, cornell):
    def interrupt(tile, rasterizer):
        raise KeyboardInterrupt

    with RayEngine() as engine:
        engine.start()
        pids = [info["pid"] for info in engine.placement().values()]
        with pytest.raises(KeyboardInterrupt):
            engine.render(cornell, SETTINGS, on_tile=interrupt, **UNITS)
        assert engine.actors == 0
    deadline = time.monotonic() + 10
    while any(_running(pid) for pid in pids) and time.monotonic() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in pids if _running(pid)], "actor processes left behind"


@pytest.mark.slow
def test_stealing_works_between_ray_actors(cluster):
    env = {"env_vars": {**DOUBLES_ENV["env_vars"], "TROUPE_TEST_DELAY": "0.01", "TROUPE_TEST_SLOW_FACTOR": "8"}}
    settings = RenderSettings(48, 48, spp=8, seed=3)
    with RayEngine(tracer="engine_doubles:PatternTracer", runtime_env=env) as engine:
        stolen = engine.render(tiny_scene(), settings, tile=16, samples_per_unit=2)
        fixed = engine.render(tiny_scene(), settings, steal=False, tile=16, samples_per_unit=2)
    # actor-0 holds the expensive top third: the others steal from it.
    assert stolen.actor_stats["actor-0"]["steals_served"] > 0
    moved_in = sum(s["units_in"] for s in stolen.actor_stats.values())
    assert moved_in == sum(s["units_out"] for s in stolen.actor_stats.values()) > 0
    assert all(s["units_in"] == 0 for s in fixed.actor_stats.values())
    assert np.array_equal(stolen.image, fixed.image)
    assert stolen.trace_seconds < fixed.trace_seconds


def _check_survived(result, victim: str, tiles: list[int], local_image) -> None:
    assert result.lost == [victim] and result.reissued > 0 and victim not in result.actor_stats
    assert len(tiles) == len(set(tiles)) == N_UNITS  # no unit lost, none counted twice
    assert np.array_equal(result.image, local_image)


@pytest.mark.slow
@pytest.mark.parametrize("owners", [2, 3])
def test_k_rasterizer_owners_on_ray_give_the_local_image_bit_for_bit(cluster, cornell, local_result, owners):
    with RayEngine(actors=3, owners=owners) as engine:
        result = engine.render(cornell, SETTINGS, **UNITS)
        placed = engine.placement()
    assert engine.owner_names() == [f"owner-{i}" for i in range(owners)]
    assert sorted(placed) == sorted([f"actor-{i}" for i in range(3)] + engine.owner_names())
    for layer in ("image", "even", "odd", "albedo", "normal"):
        assert np.array_equal(getattr(result, layer), getattr(local_result, layer)), layer
    # The owners took the tiles in: the master summed none of them itself.
    assert result.lost == [] and result.duplicates == 0
    assert sum(s["units"] for s in result.actor_stats.values()) == N_UNITS


@pytest.mark.slow
def test_a_ray_owner_killed_mid_frame_has_its_tiles_traced_again_bit_for_bit(cluster, cornell, local_result):
    with RayEngine(actors=3, owners=2) as engine:
        def kill_at_a_third(master):
            if master.progress >= 1 / 3 and "owner-1" in master.owners:
                ray.kill(engine.handle("owner-1"))

        result = engine.render(cornell, SETTINGS, on_progress=kill_at_a_third, **UNITS)
        again = engine.render(cornell, SETTINGS, **UNITS)  # a whole troupe again, its owners included
    assert result.lost == ["owner-1"] and result.reissued > 0 and again.lost == []
    assert np.array_equal(result.image, local_result.image) and np.array_equal(again.image, local_result.image)


@pytest.mark.slow
def test_an_actor_killed_mid_frame_is_replaced_and_the_image_is_identical(cluster, cornell, local_image):
    with RayEngine() as engine:
        engine.start()
        tiles = []

        def kill_at_the_first_tile(tile, rasterizer):  # at once, for the reason in the frozen actor's test
            tiles.append(tile.unit.unit_id)
            if len(tiles) == 1:
                ray.kill(engine.handle("actor-1"))

        result = engine.render(cornell, SETTINGS, on_tile=kill_at_the_first_tile, **UNITS)
        _check_survived(result, "actor-1", tiles, local_image)
        again = engine.render(cornell, SETTINGS, **UNITS)  # a whole troupe again
        assert again.lost == [] and engine.actors == 3
    assert np.array_equal(again.image, local_image)


@pytest.mark.slow
def test_a_node_removed_mid_frame_loses_only_its_actor(cluster, cornell, local_image):
    extra = cluster.add_node(num_cpus=1, object_store_memory=100 * 2**20)
    cluster.wait_for_nodes()
    where = None
    try:
        with RayEngine() as engine:
            engine.start()
            assert engine.actors == 4
            victim, where = next((n, w) for n, w in engine.placement().items() if w["node"] == extra.node_id)
            tiles = []

            def remove_at_the_first_tile(tile, rasterizer):  # at once, as in the frozen actor's test
                tiles.append(tile.unit.unit_id)
                if len(tiles) == 1:
                    # A host that goes away takes its processes with it at once. Removing the node only kills its
                    # raylet, and the worker would go on tracing, and could finish its units, until it noticed.
                    os.kill(where["pid"], signal.SIGSTOP)
                    cluster.remove_node(extra, allow_graceful=False)

            t0 = time.monotonic()
            result = engine.render(cornell, SETTINGS, on_tile=remove_at_the_first_tile, **UNITS)
            assert time.monotonic() - t0 < 30
    finally:
        if extra in cluster.worker_nodes:
            cluster.remove_node(extra)
        if where is not None:
            _end(where["pid"])
        # The next test's engine counts the cluster's CPUs: the removed node's must be gone from them first.
        deadline = time.monotonic() + 60
        while ray.cluster_resources().get("CPU", 0) > 3 and time.monotonic() < deadline:
            time.sleep(0.2)
    _check_survived(result, victim, tiles, local_image)


@pytest.mark.slow
def test_a_frozen_actor_is_detected_by_its_heartbeat(cluster, cornell, local_image):
    with RayEngine(heartbeat_timeout=2.0) as engine:
        engine.start()
        pid = engine.placement()["actor-2"]["pid"]
        tiles = []

        def freeze_at_the_first_tile(tile, rasterizer):
            # At once: the compiled tracer traces a 64-path unit in well under a millisecond, so a victim frozen
            # later may already have sent every tile it was given, leaving nothing to re-issue.
            tiles.append(tile.unit.unit_id)
            if len(tiles) == 1:
                os.kill(pid, signal.SIGSTOP)

        try:
            result = engine.render(cornell, SETTINGS, on_tile=freeze_at_the_first_tile, **UNITS)
        finally:
            _end(pid)
    _check_survived(result, "actor-2", tiles, local_image)


@pytest.mark.slow
def test_a_hung_actor_is_detected_as_stalled(cluster, tmp_path):
    env = {"env_vars": {**DOUBLES_ENV["env_vars"], "TROUPE_TEST_HANG_MARK": str(tmp_path / "hung")}}
    settings = RenderSettings(64, 64, spp=8, seed=2)
    with LocalEngine(actors=1, tracer="engine_doubles:PatternTracer") as local:
        reference = local.render(tiny_scene(), settings, **UNITS)
    with RayEngine(tracer="test_ray_engine:HangingTracer", runtime_env=env, stall_timeout=2.0) as engine:
        tiles = []
        result = engine.render(tiny_scene(), settings, on_tile=lambda t, _: tiles.append(t.unit.unit_id), **UNITS)
    assert len(result.lost) == 1 and result.reissued > 0
    assert len(tiles) == len(set(tiles)) == len(plan_frame(settings, 0, **UNITS))
    assert np.array_equal(result.image, reference.image)


@pytest.mark.slow
def test_losing_every_actor_ends_the_frame_with_a_clear_error(cluster, cornell):
    with RayEngine(heartbeat_timeout=5.0) as engine:
        engine.start()

        def kill_all(tile, rasterizer):
            for name in engine.names():
                ray.kill(engine.handle(name))

        t0 = time.monotonic()
        with pytest.raises(RenderFailed, match="every actor was lost"):
            engine.render(cornell, SETTINGS, on_tile=kill_all, **UNITS)
        assert time.monotonic() - t0 < 5.0 + 10


@pytest.mark.slow
def test_a_protocol_mismatch_is_refused_at_connect_time_naming_both_versions(cluster, monkeypatch):
    theirs = ray_engine.host_versions()
    monkeypatch.setattr(ray_engine, "host_versions", lambda: {**theirs, "protocol": theirs["protocol"] + 98})
    engine = RayEngine()
    with pytest.raises(VersionMismatch) as caught:
        engine.start()
    message = str(caught.value)
    assert f"troupe wire protocol: the master has {theirs['protocol'] + 98}" in message
    assert f" {theirs['protocol']}" in message and "node " in message
    assert engine.actors == 0  # nothing left running


def test_version_differences_name_every_differing_host_and_both_values():
    master = {"python": "3.11.7", "ray": "2.60.0", "troupe": "0.1.0", "protocol": 1}
    hosts = {"10.0.0.2": {**master, "python": "3.12.1"}, "10.0.0.3": {**master, "python": "3.12.1", "ray": "2.9.0"},
             "10.0.0.4": dict(master)}
    lines = version_differences(master, hosts)
    assert lines == ["Python: the master has 3.11.7, 10.0.0.2, 10.0.0.3 3.12.1",
                     "Ray: the master has 2.60.0, 10.0.0.3 2.9.0"]
    ray_says = RuntimeError("Version mismatch: The cluster was started with:\n    Ray: 2.59.0\n    Python: 3.11.7\n"
                            "This process on node 10.0.0.1 was started with:\n    Ray: 2.60.0\n    Python: 3.11.7\n")
    mismatch = mismatch_from_ray(ray_says, master)
    assert isinstance(mismatch, VersionMismatch) and "Ray: the master has 2.60.0, the cluster 2.59.0" in str(mismatch)
    assert mismatch_from_ray(RuntimeError("connection refused"), master) is None


def test_hosts_that_may_differ_in_the_last_bits_are_warned_of_or_refused_when_strict(caplog):
    master = ray_engine.host_versions()
    assert {"numpy", "numba", "embree", "cpu"} <= set(master) and master["cpu"]
    other = "x86-64-v2" if master["cpu"] != "x86-64-v2" else "x86-64-v3"  # a class this machine is not
    hosts = {"node a": dict(master), "node b": {**master, "cpu": other, "numba": "0.67.0"}}
    with caplog.at_level("WARNING"):
        check_versions(master, hosts)
    assert f"CPU instruction set: the master has {master['cpu']}, node b {other}" in caplog.text
    assert f"numba: the master has {master['numba']}, node b 0.67.0" in caplog.text
    with pytest.raises(VersionMismatch, match="CPU instruction set"):
        check_versions(master, hosts, strict=True)
    caplog.clear()
    check_versions(master, {"node a": dict(master)}, strict=True)  # the same everywhere: nothing to say
    assert not caplog.text


def test_the_masters_messages_to_an_actor_leave_as_one_batch_in_order_between_two_handlers():
    sent = []

    class Host:  # stands in for an ActorHost's handle
        class deliver_all:
            remote = sent.append

    unsent = []
    channel = ray_engine._BatchedChannel(Host, unsent)
    for data in (b"RAY 1", b"RAY 2", b"END_OF_FRAME"):
        channel.send_bytes(data)
    assert sent == [] and unsent == [channel]  # nothing leaves while the handler runs
    unsent.pop().flush()
    channel.send_bytes(b"RAY 3")
    unsent.pop().flush()
    assert sent == [[b"RAY 1", b"RAY 2", b"END_OF_FRAME"], [b"RAY 3"]] and unsent == []


def test_an_actors_outbox_answers_the_poll_once_its_event_loop_runs_out_of_work():
    outbox = ray_hosting.Outbox()
    assert outbox.take(0.05) == []  # a heartbeat: nothing to bring
    outbox.send_bytes(b"TILE 1")
    outbox.send_bytes(b"TILE 2")
    t0 = time.monotonic()
    assert outbox.take(10.0) == [b"TILE 1", b"TILE 2"]
    assert ray_hosting._LINGER <= time.monotonic() - t0 < 10.0  # still busy: it waited for more, not for the poll
    outbox.set_idle(True)
    outbox.send_bytes(b"TERMINATE")
    t0 = time.monotonic()
    assert outbox.take(10.0) == [b"TERMINATE"] and time.monotonic() - t0 < ray_hosting._LINGER
    outbox.set_idle(False)
    outbox.send_bytes(b"STATS")
    threading.Timer(0.02, outbox.set_idle, (True,)).start()  # the event loop runs out of work meanwhile
    t0 = time.monotonic()
    assert outbox.take(10.0) == [b"STATS"] and time.monotonic() - t0 < ray_hosting._LINGER


def _running(pid: int) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


def _end(pid: int) -> None:
    """Make sure the frozen worker process is gone (the engine asked Ray to kill it)."""
    for sig in (signal.SIGCONT, signal.SIGKILL):
        try:
            os.kill(pid, sig)
        except ProcessLookupError:
            return


# What Ray 2.61's client proxy returned in CI when the per-client server's shim exited under load (abridged).
_ZOMBIE_SPECIFIC_SERVER = ConnectionAbortedError(
    "Initialization failure from server:\nTraceback (most recent call last):\n"
    '  File "ray/util/client/server/proxier.py", line 750, in Datapath\n'
    "    if not self.proxy_manager.start_specific_server(\n"
    '  File "ray/util/client/server/proxier.py", line 387, in start_specific_server\n'
    "    cmd = psutil_proc.cmdline()\n"
    "psutil.ZombieProcess: PID still exists but it's a zombie (pid=27007)\n")


def test_a_client_session_whose_server_died_while_starting_is_tried_again(monkeypatch, caplog):
    calls = []

    def init(**kwargs):
        calls.append(kwargs["address"])
        if len(calls) == 1:
            raise _ZOMBIE_SPECIFIC_SERVER

    monkeypatch.setattr(ray_engine.ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray_engine.ray, "init", init)
    with caplog.at_level("WARNING"):
        RayEngine(address="ray://10.0.0.1:10001").connect()
    assert calls == ["ray://10.0.0.1:10001"] * 2
    assert "failed to start a session; trying again" in caplog.text


def test_a_client_session_that_keeps_failing_or_fails_otherwise_is_a_clear_error(monkeypatch):
    def init(**kwargs):
        raise _ZOMBIE_SPECIFIC_SERVER

    monkeypatch.setattr(ray_engine.ray, "is_initialized", lambda: False)
    monkeypatch.setattr(ray_engine.ray, "init", init)
    with pytest.raises(RayEngineError, match="cannot connect to the Ray cluster at ray://10.0.0.1:10001"):
        RayEngine(address="ray://10.0.0.1:10001").connect()
    # Joining a cluster directly has no client server to restart: the first failure is the answer.
    calls = []
    monkeypatch.setattr(ray_engine.ray, "init", lambda **kwargs: calls.append(1) or init())
    with pytest.raises(RayEngineError, match="10.0.0.1:6379"):
        RayEngine(address="10.0.0.1:6379").connect()
    assert calls == [1]


def test_what_the_engine_hands_ray_is_serialised_without_pickle(cluster, cornell):
    from ray._private import ray_constants
    from ray._private.worker import global_worker

    from troupe.backend.engines.faults import Faults
    from troupe.protocol import Message, MessageType, encode

    context = global_worker.get_serialization_context()
    pickled = ray_constants.OBJECT_METADATA_TYPE_PYTHON
    wire = encode(Message(MessageType.RAY, "master", [1, 0, 0, 0, 16, 16, 0, 2]))
    faults = Faults.parse("drop:0.03,kill:0.01", seed=4)
    group = encode(Message(MessageType.SCENE, "master", {"digest": "d", "arrays": cornell.to_arrays()[0]}))
    # deliver / deliver_all, collect's answer, an array group in the object store, run's faults.
    for value in (wire, [wire, wire], {"messages": [wire], "busy": 0.25}, group, faults.spec, faults.seed):
        assert context.serialize(value).metadata != pickled, type(value)
    assert Faults.parse(faults.spec, faults.seed) == faults  # the faults arrive as they were asked for
    # The control: what the engine used to hand Ray (a numpy view of the scene's bytes, the Faults object) is
    # pickled.
    for value in (np.frombuffer(group, dtype=np.uint8), faults):
        assert context.serialize(value).metadata == pickled


@pytest.mark.slow
def test_a_textured_scene_renders_on_ray_with_its_images_gone_from_disk(cluster, tmp_path):
    """The images travel in the scene's "textures" group: once the master has read them the files can go (a Ray
    host has none of the master's files), and a later frame that changes a material sends the images no more."""
    from dataclasses import replace

    from test_environment_render import dome
    from test_textures_render import bind, colour_levels, plane_stage, textured
    from troupe.backend.scene.usd_loader import load_stage

    stage = plane_stage(tmp_path)
    bind(stage, "/W/Plane", textured(stage, "/W/Mat", {"diffuseColor": dict(file=colour_levels(tmp_path),
                                                                            colour_space="sRGB")}, roughness=0.6))
    dome(stage)
    scene = load_stage(stage, "textured")
    for image in tmp_path.glob("*.png"):
        image.unlink()
    with LocalEngine(actors=2) as engine:
        expected = engine.render(scene, SETTINGS, **UNITS).image
    recoloured = replace(scene, roughness=np.full_like(scene.roughness, 0.3))
    with RayEngine() as engine:
        first = engine.render(scene, SETTINGS, **UNITS)
        second = engine.render(recoloured, SETTINGS, **UNITS)
    assert "textures" in first.placed and np.array_equal(first.image, expected) and expected.std() > 0.05
    assert list(second.placed) == ["materials"] and "textures" in second.reused
