"""The Ray engine against the local engine on the same cores: render time, parallel efficiency, message cost.

    .venv/bin/python benchmarks/ray_overhead.py [--actors N] [--resolution 128] [--spp 64] [--repeats 3]
                                                [--messages 2000] [--idle 10]

Renders the Cornell box (scenes/cornell.usda) on the local engine and on a one-node Ray cluster, each with 1 actor
and with N actors (default: all cores). The cluster is `ray start --head --num-cpus=N`, run as a child of this
process, in exactly the set-up that README.md's cluster section gives (`CLUSTER_FLAGS`, `CLUSTER_ENV`: no dashboard,
no log monitor, no usage stats, no idle worker processes), with one addition for a fair race: its workers run at
nice 0 like the local engine's (Ray's default, 15, alone decides the race on cores that other work shares). It has
a private temp dir and ports, so that it neither disturbs nor joins another Ray cluster on this machine.

Every time is one `render()` on a warm engine (actors started, scene placed and BVH built by an untimed render with
the same settings), the fastest of --repeats rounds; the rounds alternate between the engines so that other work
on the machine hurts both alike. Next to each time is the CPU time the render cost, which stays meaningful when
other work shares the cores and wall time does not: for the local engine, this process (the master) and its worker
processes; for the Ray engine, this process and every process of the Ray node (GCS, raylet, agents, the actors'
workers); neither counts the other engine's idle processes. "CPU s not tracing" is that less the CPU time the actors
count inside the tracer: what hosting the actors costs, without the tracer's own ups and downs on shared cores.
Parallel efficiency is S_n / n = T_1 / (n T_n) within each engine. Target: the Ray engine with N actors within 10 %
of the local engine's time.

Per-message cost, for small wire messages (an encoded STATS of a few bytes):
- Ray, round trip: `ray.get(actor.deliver.remote(msg))`, one at a time — a message and its acknowledgement.
- Ray, streamed: N deliveries fired back to back, then one round trip on the same lane (which runs in order), so
  the time per message is what the engine pays when it sends a burst of RAY units.
- Local engine, round trip: a multiprocessing queue to an echo process and back, for comparison.

Last, with no engine running, the CPU time per second that each of the Ray node's processes uses while it waits for
work, to tell that fixed cost apart from the engine's messaging.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import secrets
import shutil
import socket
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
TARGET_RATIO = 1.10
# README.md, "Rendering on a cluster": what every host's `ray start` is given (the dashboard and usage-stats flags
# matter on the head only).
CLUSTER_FLAGS = ["--include-dashboard=false", "--disable-usage-stats", "--include-log-monitor=false"]
CLUSTER_ENV = {"RAY_num_workers_soft_limit": "0"}


def cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def processes() -> dict[int, tuple[int, float]]:
    """{pid: (parent pid, user + system CPU seconds so far)} of every live process, from /proc."""
    found = {}
    tick = os.sysconf("SC_CLK_TCK")
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except OSError:
            continue  # it ended meanwhile
        found[int(entry)] = (int(fields[1]), (int(fields[11]) + int(fields[12])) / tick)
    return found


def descendants(found: dict[int, tuple[int, float]], root: int) -> set[int]:
    """The processes below `root` in `found`, not `root` itself."""
    children: dict[int, list[int]] = {}
    for pid, (parent, _) in found.items():
        children.setdefault(parent, []).append(pid)
    below, todo = set(), list(children.get(root, []))
    while todo:
        pid = todo.pop()
        below.add(pid)
        todo.extend(children.get(pid, []))
    return below


def engine_cpu_seconds(ray_node: int) -> dict[str, float]:
    """CPU seconds so far of what each engine runs on: {"local": this process (the master) and the local engine's
    workers, "ray": this process and the Ray node's processes, those below `ray_node` (the `ray start` process
    itself only keeps them company here; on a cluster it has long returned)}."""
    found = processes()
    ray_side = descendants(found, ray_node)
    local_side = descendants(found, os.getpid()) - ray_side - {ray_node}
    master = found[os.getpid()][1]
    return {"local": master + sum(found[pid][1] for pid in local_side),
            "ray": master + sum(found[pid][1] for pid in ray_side)}


def process_name(pid: int) -> str:
    """A Ray process's name: its title (ray::IDLE, ray::DashboardAgent), else its program, script or module."""
    try:
        words = Path(f"/proc/{pid}/cmdline").read_text().split("\0")
    except OSError:
        return "?"
    if words[0].startswith("ray::"):
        return words[0]
    if "-m" in words[:-1]:
        return words[words.index("-m") + 1]
    return Path(next((w for w in words[1:] if w.endswith(".py")), words[0])).name


def free_port() -> int:
    # From the kernel's ephemeral range, which lies outside the range Ray gives its workers (10002-19999).
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_ray_node(cpus: int, temp: str) -> tuple[subprocess.Popen, str]:
    """A one-node Ray cluster as README.md sets it up, as a child of this process; returns it and its address. It
    takes its authentication token from this process's environment."""
    port = free_port()
    env = {**os.environ, **CLUSTER_ENV, "RAY_worker_niceness": "0"}
    command = [str(Path(sys.executable).parent / "ray"), "start", "--head", "--block", f"--port={port}",
               f"--num-cpus={cpus}", f"--temp-dir={temp}", f"--ray-client-server-port={free_port()}",
               f"--dashboard-port={free_port()}", f"--dashboard-agent-listen-port={free_port()}", *CLUSTER_FLAGS]
    with open(Path(temp) / "ray-start.log", "w") as log:
        node = subprocess.Popen(command, env=env, stdout=log, stderr=subprocess.STDOUT)
    return node, f"127.0.0.1:{port}"


def stop_ray_node(node: subprocess.Popen) -> None:
    """End the node: `ray start --block` stops its processes on SIGTERM; any that outlive it are killed by id."""
    left = descendants(processes(), node.pid)
    node.terminate()
    try:
        node.wait(30)
    except subprocess.TimeoutExpired:
        node.kill()
    deadline = time.monotonic() + 10
    while left and time.monotonic() < deadline:
        left = {pid for pid in left if Path(f"/proc/{pid}").exists()}
        time.sleep(0.2)
    for pid in left:
        try:
            os.kill(pid, 9)
        except ProcessLookupError:
            pass


def _echo(inbox, outbox) -> None:
    while (data := inbox.get()) is not None:
        outbox.put(data)


def local_round_trip(message: bytes, count: int) -> float:
    """Seconds per round trip of `message` through two multiprocessing queues and an echo process."""
    context = mp.get_context("spawn")
    inbox, outbox = context.Queue(), context.Queue()
    echo = context.Process(target=_echo, args=(inbox, outbox), daemon=True)
    echo.start()
    try:
        for _ in range(50):  # warm-up: the feeder threads start, the echo process imports
            inbox.put(message)
            outbox.get()
        t0 = time.perf_counter()
        for _ in range(count):
            inbox.put(message)
            outbox.get()
        return (time.perf_counter() - t0) / count
    finally:
        inbox.put(None)
        echo.join(5)
        if echo.is_alive():
            echo.kill()


def ray_message_costs(message: bytes, count: int) -> tuple[float, float]:
    """(round trip, streamed) seconds per small message delivered to an ActorHost's mail lane."""
    import ray

    from troupe.backend.engines.ray_hosting import ActorHost

    host = ActorHost.options(num_cpus=0).remote("echo", "troupe.backend.render.tracer:PathTracer")
    try:
        ray.get([host.deliver.remote(message) for _ in range(50)])
        t0 = time.perf_counter()
        for _ in range(count):
            ray.get(host.deliver.remote(message))
        round_trip = (time.perf_counter() - t0) / count
        t0 = time.perf_counter()
        for _ in range(count):
            host.deliver.remote(message)
        ray.get(host.deliver.remote(message))
        streamed = (time.perf_counter() - t0) / (count + 1)
    finally:
        ray.kill(host)
    return round_trip, streamed


def main(argv: list[str] | None = None) -> int:
    cli = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    cli.add_argument("--actors", type=int, default=os.cpu_count() or 1)
    cli.add_argument("--resolution", type=int, default=128, help="square image side in pixels (default 128)")
    cli.add_argument("--spp", type=int, default=64)
    cli.add_argument("--max-depth", type=int, default=6)
    cli.add_argument("--repeats", type=int, default=3)
    cli.add_argument("--messages", type=int, default=2000, help="small messages per message-cost measurement")
    cli.add_argument("--idle", type=float, default=10.0, help="seconds to measure Ray's CPU use at idle")
    args = cli.parse_args(argv)

    # Token authentication, as on a real cluster: the node and this process (the master) share one token, which Ray
    # reads when it is imported.
    os.environ.update(RAY_AUTH_MODE="token", RAY_AUTH_TOKEN=secrets.token_hex(32))
    import logging

    import ray

    from troupe.backend.engines.local import LocalEngine
    from troupe.backend.engines.ray import RayEngine
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.backend.render.work import RenderSettings
    from troupe.protocol import Message, MessageType, encode
    from troupe.scenes.catalog import scene_path

    n = args.actors
    scene = load_usd(scene_path("cornell"))
    settings = RenderSettings(args.resolution, args.resolution, spp=args.spp, max_depth=args.max_depth)
    print(f"# Ray engine against the local engine — {datetime.now(timezone.utc):%Y-%m-%d %H:%M} UTC")
    print(f"machine: {cpu_model()}, {os.cpu_count()} cores; Python {platform.python_version()}, "
          f"Ray {ray.__version__}, numpy {np.__version__}")
    print(f"command: {' '.join([Path(sys.executable).name, *sys.argv])}")
    print(f"load average before: {' '.join(f'{v:.1f}' for v in os.getloadavg())} (other work on these cores)")
    print(f"scene: Cornell box {settings.width}×{settings.height}, {settings.spp} spp, max depth "
          f"{settings.max_depth}; 1 and {n} actors; fastest of {args.repeats} rounds on warm engines")

    temp = tempfile.mkdtemp(prefix="troupe-ray-")
    node, address = start_ray_node(n, temp)
    counts = sorted({1, n})
    best, overhead, images, cpu, untraced = {}, {}, {}, {}, {}
    try:
        deadline = time.monotonic() + 120
        while True:
            try:
                ray.init(address=address, logging_level=logging.WARNING, log_to_driver=False)
                break
            except ConnectionError:
                if node.poll() is not None or time.monotonic() > deadline:
                    log = (Path(temp) / "ray-start.log").read_text()[-3000:]
                    raise RuntimeError(f"the Ray node did not start; ray start said:\n{log}") from None
                time.sleep(1)
        print(f"Ray node: ray start --head --num-cpus={n} {' '.join(CLUSTER_FLAGS)}, "
              f"{' '.join(f'{k}={v}' for k, v in CLUSTER_ENV.items())}, workers at nice 0")

        for actors in counts:  # one pair of warm engines at a time: the cluster has n CPUs for n actors
            with LocalEngine(actors=actors) as local, RayEngine(actors=actors) as on_ray:
                engines = {("local", actors): local, ("ray", actors): on_ray}
                for key, engine in engines.items():  # warm: actors started, scene placed, BVH built
                    images[key] = engine.render(scene, settings).image
                for _ in range(args.repeats):
                    for key, engine in engines.items():
                        before = engine_cpu_seconds(node.pid)[key[0]]
                        result = engine.render(scene, settings)
                        spent = engine_cpu_seconds(node.pid)[key[0]] - before
                        cpu[key] = min(cpu.get(key, float("inf")), spent)
                        traced = sum(s["cpu"]["trace"] for s in result.actor_stats.values())
                        untraced[key] = min(untraced.get(key, float("inf")), spent - traced)
                        if result.seconds < best.get(key, float("inf")):
                            best[key], overhead[key] = result.seconds, result.overhead
        identical = all(np.array_equal(image, images["local", counts[0]]) for image in images.values())

        message = encode(Message(MessageType.STATS, "bench", {"frame": 0}))
        ray_round_trip, ray_streamed = ray_message_costs(message, args.messages)
        local_trip = local_round_trip(message, args.messages)

        # What the node's processes burn while they wait for work (health checks, resource reports, metrics), once
        # the last actors' processes have gone: a share of the Ray engine's CPU time above that is not the engine's.
        time.sleep(3)
        before, t0 = processes(), time.perf_counter()
        time.sleep(args.idle)
        after, seconds = processes(), time.perf_counter() - t0
        idle_by_process: dict[str, float] = {}
        for pid in descendants(after, node.pid) & set(before):
            name = process_name(pid)
            idle_by_process[name] = idle_by_process.get(name, 0.0) + (after[pid][1] - before[pid][1]) / seconds
        ray_idle = sum(idle_by_process.values())
    finally:
        ray.shutdown()
        stop_ray_node(node)
        shutil.rmtree(temp, ignore_errors=True)

    paths = settings.width * settings.height * settings.spp
    print()
    print("| engine | actors | render s | paths/s | S_n | e = S_n/n | runtime overhead | CPU s | CPU s not tracing |")
    print("|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for engine in ("local", "ray"):
        for actors in counts:
            t = best[engine, actors]
            speedup = best[engine, 1] / t
            print(f"| {engine} | {actors} | {t:.3f} | {paths / t:,.0f} | {speedup:.2f} | {speedup / actors:.3f} | "
                  f"{100 * overhead[engine, actors]:.2f} % | {cpu[engine, actors]:.3f} | "
                  f"{untraced[engine, actors]:.3f} |")
    ratio = best["ray", n] / best["local", n]
    print()
    print(f"Ray / local render time with {n} actors: {ratio:.3f} (target ≤ {TARGET_RATIO:.2f}: "
          f"{'met' if ratio <= TARGET_RATIO else 'NOT met'}); with 1 actor: "
          f"{best['ray', 1] / best['local', 1]:.3f}")
    print(f"Ray / local CPU time with {n} actors: {cpu['ray', n] / cpu['local', n]:.3f}; with 1 actor: "
          f"{cpu['ray', 1] / cpu['local', 1]:.3f}")
    print(f"Ray's processes at idle (no engine running): {ray_idle:.3f} CPU s per s ("
          + ", ".join(f"{name} {v:.4f}" for name, v in sorted(idle_by_process.items(), key=lambda kv: -kv[1]))
          + f"); without it, Ray / local CPU time with {n} actors: "
          f"{(cpu['ray', n] - ray_idle * best['ray', n]) / cpu['local', n]:.3f}")
    print(f"load average after: {' '.join(f'{v:.1f}' for v in os.getloadavg())}")
    print(f"images bitwise identical across engines and actor counts: {identical}")
    print(f"small message ({len(message)} bytes), {args.messages} each: Ray round trip "
          f"{1e6 * ray_round_trip:.0f} µs, Ray streamed {1e6 * ray_streamed:.0f} µs per message; local engine "
          f"queue round trip {1e6 * local_trip:.0f} µs")
    return 0 if identical else 1


if __name__ == "__main__":
    sys.exit(main())
