"""What Embree through embreex costs a path on the Cornell box: the floor under Troupe's paths per CPU-second.

    .venv/bin/python benchmarks/embree_floor.py [--rays 1048576] [--spp 4] [--repeats 3]

Measures, in this process and in CPU time:
- nanoseconds per ray of each `EmbreeScene.run` query the tracer could use, on rays from random points inside the
  box in random directions (incoherent, as bounce and shadow rays are): INTERSECT with `output=1` (distance,
  barycentrics and primitive, what the tracer asks for), INTERSECT for the primitive alone, and OCCLUDED;
- rays per path of each kind, counted while tracing the benchmark's frame (max depth 6);
- hence the Embree time per path, and the paths per CPU-second that Troupe could reach if everything but Embree
  cost nothing.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent
CORNELL_USD = REPO / "scenes" / "cornell.usda"
QUERIES = {"intersect, output=1": {"output": 1}, "intersect, primitive only": {}, "occluded": {"query": "OCCLUDED"}}


def ns_per_ray(embree, origins, directions, repeats: int) -> dict[str, float]:
    """Each query's fastest CPU time of `repeats`, per ray."""
    best = {}
    for name, kwargs in QUERIES.items():
        for _ in range(repeats):
            far = np.full(len(origins), 1e30, np.float32)
            start = time.process_time()
            embree.run(origins, directions, dists=far, **kwargs)
            seconds = time.process_time() - start
            best[name] = min(best.get(name, np.inf), seconds / len(origins) * 1e9)
    return best


def rays_per_path(scene, spp: int) -> dict[str, float]:
    """Intersection and shadow rays per path while the tracer renders the 256² frame at `spp`."""
    from troupe.backend.frame.master import plan_frame
    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.render.work import RenderSettings

    settings = RenderSettings(256, 256, spp, max_depth=6)
    tracer = PathTracer(scene, settings)
    counts = {"intersect": 0, "occluded": 0}
    intersect, occluded = tracer._intersect, tracer._occluded

    def counted(kind, query):
        def run(o, d, t_max):
            counts[kind] += len(o)
            return query(o, d, t_max)
        return run

    tracer._intersect, tracer._occluded = counted("intersect", intersect), counted("occluded", occluded)
    for unit in plan_frame(settings, frame=0):
        tracer.trace(unit)
    paths = settings.width * settings.height * spp
    return {kind: n / paths for kind, n in counts.items()}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--rays", type=int, default=1 << 20)
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args(argv)

    from troupe.backend.render.tracer import PathTracer
    from troupe.backend.scene.usd_loader import load_usd
    from troupe.backend.render.work import RenderSettings

    scene = load_usd(CORNELL_USD)
    embree = PathTracer(scene, RenderSettings(16, 16)).embree
    corners = scene.triangles.reshape(-1, 3)
    low, high = corners.min(axis=0), corners.max(axis=0)
    rng = np.random.default_rng(1)
    origins = (low + (high - low) * rng.uniform(0.1, 0.9, (args.rays, 3))).astype(np.float32)
    directions = rng.standard_normal((args.rays, 3))
    directions = (directions / np.linalg.norm(directions, axis=1)[:, None]).astype(np.float32)

    cost = ns_per_ray(embree, origins, directions, args.repeats)
    per_path = rays_per_path(scene, args.spp)
    print(f"Cornell box, {len(scene.triangles)} triangles; {args.rays} incoherent rays, fastest of {args.repeats}")
    print()
    print("| query | ns per ray (CPU) |")
    print("|---|---:|")
    for name, ns in cost.items():
        print(f"| {name} | {ns:.0f} |")
    print()
    print(f"Rays per path at max depth 6 ({args.spp} spp, 256²): {per_path['intersect']:.2f} intersections, "
          f"{per_path['occluded']:.2f} shadow rays")
    for name in ("intersect, output=1", "intersect, primitive only"):
        ns = per_path["intersect"] * cost[name] + per_path["occluded"] * cost["occluded"]
        print(f"- with {name}: Embree costs {ns / 1000:.2f} µs per path; with nothing else, at most "
              f"{1e3 / ns:.2f} M paths per CPU-second")
    return 0


if __name__ == "__main__":
    sys.exit(main())
