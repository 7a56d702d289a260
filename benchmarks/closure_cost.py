"""What a Mix Shader costs a path: the Cornell box as it is, and with every material made a troupe:MixShader of its
own UsdPreviewSurface and a copy of it (Fac 0.5: the same image in expectation, one closure picked at every hit),
as CPU microseconds a path, the fastest of five traces of one 128×128×16 unit at max depth 6, alternating.

    .venv/bin/python benchmarks/closure_cost.py [--rounds N]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from pxr import Sdf, Usd, UsdShade

from troupe.backend.render.tracer import PathTracer
from troupe.backend.render.work import RenderSettings, WorkUnit
from troupe.backend.scene.usd_loader import MIX_SHADER, load_usd
from troupe.scenes.catalog import scene_path

SIZE, SPP, REPEATS = 128, 16, 5


def mixed_copy(source: Path, folder: Path) -> Path:
    """`source` with each material's surface a Mix Shader of that surface and a copy of it."""
    stage = Usd.Stage.Open(str(source))
    for prim in [p for p in stage.Traverse() if p.IsA(UsdShade.Material)]:
        material = UsdShade.Material(prim)
        surface = material.ComputeSurfaceSource()[0]
        if not surface:
            continue
        twin = prim.GetPath().AppendChild("Twin")
        Sdf.CopySpec(stage.GetRootLayer(), surface.GetPath(), stage.GetRootLayer(), twin)
        mix = UsdShade.Shader.Define(stage, prim.GetPath().AppendChild("Mix"))
        mix.CreateIdAttr(MIX_SHADER)
        mix.CreateInput("fac", Sdf.ValueTypeNames.Float).Set(0.5)
        for side, shader in (("shader1", surface), ("shader2", UsdShade.Shader.Get(stage, twin))):
            mix.CreateInput(side, Sdf.ValueTypeNames.Token).ConnectToSource(shader.ConnectableAPI(), "surface")
        material.CreateSurfaceOutput().ConnectToSource(mix.CreateOutput("surface", Sdf.ValueTypeNames.Token))
    path = folder / "mixed.usda"
    stage.GetRootLayer().Export(str(path))
    return path


def per_path(tracer: PathTracer) -> float:
    best = float("inf")
    for _ in range(REPEATS):
        start = time.process_time()
        tracer.trace(WorkUnit(0, 0, 0, 0, SIZE, SIZE, 0, SPP))
        best = min(best, time.process_time() - start)
    return best / (SIZE * SIZE * SPP) * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    settings = RenderSettings(SIZE, SIZE, spp=SPP, max_depth=6, seed=1)
    with tempfile.TemporaryDirectory() as folder:
        plain = load_usd(scene_path("cornell"))
        mixed = load_usd(mixed_copy(scene_path("cornell"), Path(folder)))
    tracers = {"plain": PathTracer(plain, settings), "mixed": PathTracer(mixed, settings)}
    for tracer in tracers.values():
        tracer.trace(WorkUnit(0, 0, 0, 0, 8, 8, 0, 1))  # compiled and warm
    times: dict[str, list[float]] = {name: [] for name in tracers}
    for _ in range(args.rounds):
        for name, tracer in tracers.items():
            times[name].append(per_path(tracer))
    ratio = sorted(m / p for m, p in zip(times["mixed"], times["plain"]))[args.rounds // 2]
    for name, values in times.items():
        ordered = sorted(values)
        print(f"{name}: median {ordered[len(ordered) // 2]:.3f} µs a path (fastest {ordered[0]:.3f})")
    print(f"mixed / plain: {ratio:.3f} (median of the rounds' ratios)")


if __name__ == "__main__":
    main()
