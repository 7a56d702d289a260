"""The tracer alone on the paper's office and the Cornell box (or the scenes named, by name or USD file), as CPU
microseconds a path: the fastest of five traces of one 128×128×16 unit at max depth 6. Run it before and after a
change to the kernel, in one session on one machine, to see what the change costs scenes that do not use it.

    .venv/bin/python benchmarks/tracer_ab.py LABEL [SCENE ...]
"""
from __future__ import annotations

import sys
import time
from pathlib import Path

from troupe.backend.render.tracer import PathTracer
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.backend.scene.usd_loader import load_usd
from troupe.scenes.catalog import scene_path

SIZE, SPP, REPEATS = 128, 16, 5


def main(label: str, scenes: list[str]) -> None:
    for name in scenes or ("cornell", "office"):
        path = Path(name) if name.endswith((".usd", ".usda", ".usdc", ".usdz")) else scene_path(name)
        tracer = PathTracer(load_usd(path), RenderSettings(SIZE, SIZE, spp=SPP, max_depth=6, seed=1))
        tracer.trace(WorkUnit(0, 0, 0, 0, 8, 8, 0, 1))  # compiled and warm
        best = float("inf")
        for _ in range(REPEATS):
            start = time.process_time()
            tracer.trace(WorkUnit(0, 0, 0, 0, SIZE, SIZE, 0, SPP))
            best = min(best, time.process_time() - start)
        print(f"{label} {name}: {best / (SIZE * SIZE * SPP) * 1e6:.3f} µs a path", flush=True)


if __name__ == "__main__":
    main(sys.argv[1] if len(sys.argv) > 1 else "", sys.argv[2:])
