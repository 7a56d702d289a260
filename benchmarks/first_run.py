"""What a host that never ran this version of Troupe waits for: the kernels' cold compile and warm load, the first
`troupe render` with an empty kernel cache, and a Ray host joining with and without its master's kernels.

    .venv/bin/python benchmarks/first_run.py [--json benchmarks/results/first_run.json]

Every figure is a whole process or a whole engine start, with `TROUPE_KERNEL_CACHE` set to a new folder:
- cold compile: `troupe warm` into the empty cache; warm load: `troupe warm` again (Python, numba and troupe
  imported, the cache read);
- first render: `troupe render cornell --resolution 256x256 --spp 16 --actors 2` into an empty cache, the local
  engine compiling while its workers start; the same again, warm;
- joining host: a Ray cluster of a head without CPUs and one node of one CPU, whose actor's kernel cache is empty;
  from the engine's start (the actor process started, the scene placed) to the first tile, once with the master's
  kernels shipped to it (`ship_kernels`) and once compiling them itself; and the actor's own time to make its kernels
  ready (installing the bundle, or compiling), which it does as its first mail queues up.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

TROUPE = str(Path(sys.executable).with_name("troupe"))


def cpu_name() -> str:
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            return line.split(":", 1)[1].strip()
    return platform.processor()


def whole_process(command: list[str], env: dict) -> float:
    start = time.perf_counter()
    subprocess.run(command, env=env, check=True, capture_output=True, timeout=1800)
    return time.perf_counter() - start


def joining_host(folder: Path, ship_kernels: bool) -> dict:
    import ray
    from ray.cluster_utils import Cluster

    from troupe.backend.engines.ray import RayEngine
    from troupe.backend.render.work import RenderSettings
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.scenes.catalog import scene_path

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 0, "include_dashboard": False})
    cluster.add_node(num_cpus=1)
    cluster.wait_for_nodes()
    ray.init(address=cluster.address, logging_level="WARNING", log_to_driver=False)
    try:
        env = {"env_vars": {"TROUPE_KERNEL_CACHE": str(folder)}}
        scene = load_usd(scene_path("cornell"))
        first: list[float] = []
        start = time.perf_counter()
        with RayEngine(actors=1, runtime_env=env, ship_kernels=ship_kernels) as engine:
            engine.render(scene, RenderSettings(128, 128, spp=16, seed=1),
                          on_tile=lambda tile, _: first or first.append(time.perf_counter()))
            kernels = ray.get(engine.handle("actor-0").kernel_source.remote())
        return {"first_tile_seconds": first[0] - start, "kernels": kernels["source"],
                "actor_kernel_seconds": kernels["seconds"]}
    finally:
        ray.shutdown()
        cluster.shutdown()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--json", type=Path)
    args = parser.parse_args(argv)
    from troupe.backend.render import kernel_files  # the master's own kernels are compiled here, if need be
    from troupe.backend.render.tracer import PathTracer

    PathTracer.warm()
    results = {"cpu": cpu_name(), "cores": os.cpu_count(), "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "python": platform.python_version(), "host_key": kernel_files.host_key()}
    with tempfile.TemporaryDirectory(prefix="troupe-first-run-") as folder:
        root = Path(folder)
        env = {**os.environ, "TROUPE_KERNEL_CACHE": str(root / "warm")}
        results["cold_compile_seconds"] = whole_process([TROUPE, "warm"], env)
        results["warm_load_seconds"] = whole_process([TROUPE, "warm"], env)
        render = [TROUPE, "render", "cornell", "-o", str(root / "cornell.exr"), "--resolution", "256x256",
                  "--spp", "16", "--actors", "2"]
        fresh = {**os.environ, "TROUPE_KERNEL_CACHE": str(root / "render")}
        results["first_render_seconds"] = whole_process(render, fresh)
        results["warm_render_seconds"] = whole_process(render, fresh)
        results["joining_host_shipped"] = joining_host(root / "shipped", ship_kernels=True)
        results["joining_host_compiling"] = joining_host(root / "compiling", ship_kernels=False)
    print(json.dumps(results, indent=2))
    if args.json:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
