"""The tracer alone on the paper's office and the Cornell box, as CPU microseconds a path: the fastest of five
traces of one 128×128×16 unit at max depth 6. Run it before and after a change to the kernel, in one session on one
machine, to see what the change costs scenes that do not use it.

    .venv/bin/python benchmarks/tracer_ab.py LABEL
"""
from __future__ import annotations

import sys
import time

from troupe.backend.render.tracer import PathTracer
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.backend.scene.usd_loader import load_usd
from troupe.scenes.catalog import scene_path

SIZE, SPP, REPEATS = 128, 16, 5


def main(label: str) -> None:
    for name in ("cornell", "office"):
        tracer = PathTracer(load_usd(scene_path(name)), RenderSettings(SIZE, SIZE, spp=SPP, max_depth=6, seed=1))
        tracer.trace(WorkUnit(0, 0, 0, 0, 8, 8, 0, 1))  # compiled and warm
        best = float("inf")
        for _ in range(REPEATS):
            start = time.process_time()
            tracer.trace(WorkUnit(0, 0, 0, 0, SIZE, SIZE, 0, SPP))
            best = min(best, time.process_time() - start)
        print(f"{label} {name}: {best / (SIZE * SIZE * SPP) * 1e6:.3f} µs a path", flush=True)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "")
