"""What Embree costs a path on the Cornell box, and what the compiled tracer spends outside it.

    .venv/bin/python benchmarks/embree_floor.py [--rays 1048576] [--spp 4] [--repeats 3]

Measures, in this process and in CPU time:
- nanoseconds per ray of each query the kernel makes (`embree.intersect`, `embree.occluded`, called from a compiled
  loop as the kernel calls them), on rays from random points inside the box in random directions (incoherent, as
  bounce and shadow rays are);
- rays per path of each kind, counted by the kernel while it traces the benchmark's frame (256², max depth 6);
- the tracer's CPU time per path over that frame (fastest of --repeats), hence Embree's share of it and the cost per
  path outside Embree (issue 11's target: at most 0.35 µs).
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
CORNELL_USD = REPO / "scenes" / "cornell.usda"
QUERIES = ("intersect", "occluded")


def _query_loop():
    from troupe.backend.render.embree import intersect, occluded
    from troupe.backend.render.jit import njit

    @njit(cache=False)
    def run(handle, scratch, origins, directions, query):
        found = 0
        for i in range(len(origins)):
            o, d = origins[i], directions[i]
            if query == 0:
                found += intersect(handle, scratch, o[0], o[1], o[2], d[0], d[1], d[2], 0.0, 1e30)[1] >= 0
            else:
                found += occluded(handle, scratch, o[0], o[1], o[2], d[0], d[1], d[2], 0.0, 1e30)
        return found
    return run


def ns_per_ray(geometry, origins, directions, repeats: int) -> dict[str, float]:
    """Each query's fastest CPU time of `repeats`, per ray, on the tracer's own Embree scene."""
    from troupe.backend.render.embree import ray_scratch

    run, scratch = _query_loop(), ray_scratch()
    run(geometry.embree.handle, scratch, origins[:1], directions[:1], 0)  # compiles
    best = {}
    for code, name in enumerate(QUERIES):
        for _ in range(repeats):
            start = time.process_time()
            run(geometry.embree.handle, scratch, origins, directions, code)
            best[name] = min(best.get(name, np.inf), (time.process_time() - start) / len(origins) * 1e9)
    return best


def trace_frame(tracer, settings) -> float:
    """CPU seconds to trace the frame's units."""
    from troupe.backend.frame.master import plan_frame

    start = time.process_time()
    for unit in plan_frame(settings, frame=0):
        tracer.trace(unit)
    return time.process_time() - start


def rays_per_path(scene, spp: int) -> dict[str, float]:
    """Intersection and shadow rays per path while the tracer renders the 256² frame at `spp`."""
    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.render.work import RenderSettings

    settings = RenderSettings(256, 256, spp, max_depth=6)
    tracer = PathTracer(scene, settings)
    trace_frame(tracer, settings)
    paths = settings.width * settings.height * spp
    return {kind: n / paths for kind, n in tracer.ray_counts.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rays", type=int, default=1 << 20)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.render.work import RenderSettings
    from troupe.backend.scene.usd_loader import load_usd

    scene = load_usd(CORNELL_USD)
    settings = RenderSettings(256, 256, args.spp, max_depth=6)
    tracer = PathTracer(scene, settings)
    corners = scene.triangles.reshape(-1, 3)
    low, high = corners.min(axis=0), corners.max(axis=0)
    rng = np.random.default_rng(1)
    origins = (low + (high - low) * rng.uniform(0.1, 0.9, (args.rays, 3)))
    directions = rng.standard_normal((args.rays, 3))
    directions /= np.linalg.norm(directions, axis=1)[:, None]

    cost = ns_per_ray(tracer.geometry, origins, directions, args.repeats)
    trace_frame(tracer, settings)  # warm
    tracer.ray_counts = dict.fromkeys(tracer.ray_counts, 0)
    seconds = min(trace_frame(tracer, settings) for _ in range(args.repeats))
    paths = settings.width * settings.height * settings.spp
    per_path = {kind: n / paths / args.repeats for kind, n in tracer.ray_counts.items()}
    embree_us = (per_path["intersect"] * cost["intersect"] + per_path["occluded"] * cost["occluded"]) / 1000
    total_us = seconds / paths * 1e6
    print(f"Cornell box, {len(scene.triangles)} triangles; {args.rays} incoherent rays, fastest of {args.repeats}")
    print()
    print("| query | ns per ray (CPU) |")
    print("|---|---:|")
    for name, ns in cost.items():
        print(f"| {name} | {ns:.0f} |")
    print()
    print(f"Rays per path at max depth 6 ({args.spp} spp, 256²): {per_path['intersect']:.2f} intersections, "
          f"{per_path['occluded']:.2f} shadow rays")
    print(f"- the tracer: {total_us:.3f} µs per path ({1 / total_us:.2f} M paths per CPU-second)")
    print(f"- Embree: {embree_us:.3f} µs per path ({embree_us / total_us:.0%}); with nothing else, at most "
          f"{1 / embree_us:.2f} M paths per CPU-second")
    print(f"- outside Embree: {total_us - embree_us:.3f} µs per path (target ≤ 0.35)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
